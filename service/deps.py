"""FastAPI dependencies: state access, auth, id lookup (404) and frame query parsing."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import ValidationError

from .cache import Pipeline
from .rendering import PixelBudget
from .schemas import (
    DEFAULT_RESOLUTION,
    MAX_RESOLUTION,
    MAX_SIDE,
    MIN_RESOLUTION,
    FrameParams,
    Mode,
    Structure,
)
from .settings import Settings
from .store import MeshRecord, MeshStore


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> MeshStore:
    return request.app.state.store


def get_pipeline(request: Request) -> Pipeline:
    return request.app.state.pipeline


def get_budget(request: Request) -> PixelBudget:
    return request.app.state.render_budget


_bearer = HTTPBearer(auto_error=False, description="needed only when the server runs with VOXCAST_TOKEN set")


def require_token(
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


def mesh_record(
    mesh_id: Annotated[str, Path(description="mesh id: a built-in's file stem (e.g. `bunny`) or an upload's id")],
    store: Annotated[MeshStore, Depends(get_store)],
) -> MeshRecord:
    record = store.get(mesh_id)
    if record is None:
        raise HTTPException(status_code=404, detail=f"mesh_id: no mesh with id {mesh_id!r}")
    return record


def validation_error(exc: ValidationError, where: str = "query") -> RequestValidationError:
    """A pydantic error on a params model, as FastAPI's own 422 (loc prefixed by ``where``)."""
    errors = []
    for err in exc.errors(include_url=False, include_context=False, include_input=False):
        errors.append({**err, "loc": (where, *err["loc"])})
    return RequestValidationError(errors)


def frame_params(
    structure: Annotated[Structure, Query(description="structure to cast through")] = "k3tree",
    resolution: Annotated[
        int,
        Query(
            ge=MIN_RESOLUTION,
            le=MAX_RESOLUTION,
            description=f"voxel grid resolution: a power of two from {MIN_RESOLUTION} to {MAX_RESOLUTION}",
        ),
    ] = DEFAULT_RESOLUTION,
    width: Annotated[int, Query(ge=1, le=MAX_SIDE, description="frame width in pixels (width*height at most 4 Mpixel)")] = 640,
    height: Annotated[int, Query(ge=1, le=MAX_SIDE, description="frame height in pixels (width*height at most 4 Mpixel)")] = 480,
    eye: Annotated[
        str | None,
        Query(description="camera position `x,y,z` in the mesh's own coordinates; default: a diagonal view framing the mesh",
              examples=["0.3,0.2,0.3"]),
    ] = None,
    target: Annotated[
        str | None,
        Query(description="point the camera looks at, `x,y,z`; default: the centre of the mesh's bounds"),
    ] = None,
    up: Annotated[
        str | None,
        Query(description="camera up vector `x,y,z`, not parallel to the view direction; default `0,1,0`"),
    ] = None,
    fov: Annotated[float, Query(gt=1.0, lt=179.0, description="vertical field of view in degrees, 1 < fov < 179")] = 60.0,
    mode: Annotated[
        Mode,
        Query(description="`shaded` (Lambert headlight), `depth` (grey by distance), `normals` (normal as colour), "
                          "`jumps` (heatmap of traversal steps per ray)"),
    ] = "shaded",
) -> FrameParams:
    try:
        return FrameParams(
            structure=structure, resolution=resolution, width=width, height=height,
            eye=eye, target=target, up=up, fov=fov, mode=mode,
        )
    except ValidationError as e:
        raise validation_error(e) from None
