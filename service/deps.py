"""FastAPI dependencies: the app's state, auth, a JSON body (415) and mesh lookup (404).

The ones that only read the app's state or the request's headers are ``async``: FastAPI runs
a plain ``def`` dependency on its threadpool, a thread hop each, and a deadline frame's clock
runs from its arrival: in-process at load 7 (2 cores), arrival to the route 7.1-7.2 ms with
them all plain, 1.6-4.1 ms so (to its render thread 7.3 against 2.8-6.1). ``mesh_record``
stays plain: the store may read a file or ask S3.

Reading request models from a query string is :mod:`service.params`."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .admission import RenderGate
from .pipeline import Pipeline
from .rendering import PixelBudget
from .settings import Settings
from .store import MeshRecord, Store


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_pipeline(request: Request) -> Pipeline:
    return request.app.state.pipeline


async def get_budget(request: Request) -> PixelBudget:
    return request.app.state.render_budget


async def get_gate(request: Request) -> RenderGate:
    return request.app.state.render_gate


_bearer = HTTPBearer(auto_error=False, description="needed only when the server runs with VOXCAST_TOKEN set")


async def require_token(
    settings: Annotated[Settings, Depends(get_settings)],
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    if not settings.token:
        return
    if credentials is None or not hmac.compare_digest(
        credentials.credentials.encode(), settings.token.encode()
    ):
        raise HTTPException(
            status_code=401,
            detail="Authorization: missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


async def require_json(request: Request) -> None:
    """A JSON body (``Content-Type: application/json`` or ``application/*+json``); 415 otherwise."""
    ctype = request.headers.get("content-type") or ""
    media = ctype.split(";", 1)[0].strip().lower()
    if media != "application/json" and not (media.startswith("application/") and media.endswith("+json")):
        raise HTTPException(
            status_code=415,
            detail=f"Content-Type: expected application/json, got {media!r}" if media
                   else "Content-Type: missing, expected application/json",
        )


def mesh_record(
    mesh_id: Annotated[str, Path(description="mesh id: a built-in's file stem (e.g. `bunny`) or an upload's id")],
    store: Annotated[Store, Depends(get_store)],
) -> MeshRecord:
    record = store.get(mesh_id)
    if record is None:
        raise HTTPException(status_code=404, detail=f"mesh_id: no mesh with id {mesh_id!r}")
    return record
