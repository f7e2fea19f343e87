"""The FastAPI application: ``uvicorn service.app:app``.

:func:`create_app` assembles settings, the store, the pipeline, the routers (their
request models capped at the settings' resolution) and the error handlers; ``app`` is
the instance built from the environment (``VOXCAST_*``). Tests build their own with
other settings.
"""

from __future__ import annotations

import logging
import threading
from contextlib import asynccontextmanager
from typing import Any, AsyncIterator

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

import engine

from . import __version__
from .pipeline import Pipeline
from .rendering import PixelBudget, warm_up
from .routes import routers
from .schemas import FrameSchemas
from .settings import Settings
from .store import MeshStore

log = logging.getLogger("voxcast")

DESCRIPTION = """
Exact voxel ray casting as an HTTP service. Upload a mesh (or use a built-in
sample such as `bunny`, `teapot`, `menger`), then GET rendered PNG frames (or
their raw depth as .npy) through a dense array, a pointer octree or a compact
k^3-tree, and GET their memory and traversal statistics.

Every error is JSON `{"detail": "..."}` naming the offending field.
When the server runs with `VOXCAST_TOKEN`, every route but `/health` needs
`Authorization: Bearer <token>`.
"""


def _loc(loc: Any) -> str:
    parts = [str(p) for p in loc if p not in ("query", "body", "path", "header")]
    return ".".join(parts)


#: Error types that are about the JSON body as a whole rather than one of its fields.
_WHOLE_BODY = {"missing", "model_attributes_type", "model_type", "dict_type"}


def _validation_detail(errors: list[dict[str, Any]]) -> str:
    msgs = []
    for err in errors:
        loc = tuple(err.get("loc", ()))
        where = _loc(loc)
        msg = str(err.get("msg", "invalid"))
        if err.get("type") == "json_invalid":  # loc is ("body", character position)
            where, msg = "body", f"invalid JSON ({msg}, at character {loc[-1] if len(loc) > 1 else 0})"
        elif not where and loc[:1] == ("body",) and err.get("type") in _WHOLE_BODY:
            where = "body"  # the body as a whole: missing, or not an object
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if where and not msg.startswith(where):
            msgs.append(f"{where}: {msg}")
        else:
            msgs.append(msg)
    return "; ".join(msgs) or "invalid request"


async def _on_validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    errs = [
        {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
        for e in exc.errors()
    ]
    return JSONResponse(status_code=422, content={"detail": _validation_detail(errs), "errors": errs})


#: engine error class -> the request field its 422 names (the first class along the error's MRO)
ERROR_FIELDS: dict[type[Exception], str] = {
    engine.CameraError: "camera",
    engine.StructureError: "structure",
    engine.MeshError: "mesh",
    engine.SceneError: "scene",
}


def _error_field(exc: Exception) -> str | None:
    return next((ERROR_FIELDS[cls] for cls in type(exc).__mro__ if cls in ERROR_FIELDS), None)


async def _on_value_error(request: Request, exc: ValueError) -> JSONResponse:
    # The engine's errors and any other ValueError: the request asked for something that
    # cannot be done; never a 500.
    prefix = _error_field(exc)
    msg = str(exc) or type(exc).__name__
    detail = f"{prefix}: {msg}" if prefix and not msg.startswith(prefix) else msg
    return JSONResponse(status_code=422, content={"detail": detail})


async def _on_memory_error(request: Request, exc: MemoryError) -> JSONResponse:
    log.error("out of memory serving %s", request.url.path)
    return JSONResponse(
        status_code=503,
        content={"detail": "out of memory: try a lower resolution or a smaller frame"},
    )


async def _on_http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    return JSONResponse(
        status_code=exc.status_code,
        content={"detail": exc.detail if isinstance(exc.detail, str) else str(exc.detail)},
        headers=getattr(exc, "headers", None),
    )


async def _on_unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unexpected error serving %s", request.url.path, exc_info=exc)
    return JSONResponse(status_code=500, content={"detail": "internal server error"})


#: uvicorn's own logger, which shows INFO by default: the warm-up belongs in the startup log
startup_log = logging.getLogger("uvicorn.error")


def _warm_up_in_background(state: Any) -> None:
    startup_log.info("compiling the engine's kernels in the background (a default frame's first); "
                     "/health says \"engine\": \"warming\" until they are ready")
    try:
        seconds = warm_up(startup_log)
    except Exception:  # a warm-up failure must never take the service down
        state.engine = "cold"
        log.exception("engine warm-up failed; the first requests will compile the kernels")
        return
    state.engine = "ready"
    startup_log.info("engine kernels ready in %.1f s", seconds)


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    if app.state.settings.warmup:
        app.state.engine = "warming"
        threading.Thread(target=_warm_up_in_background, args=(app.state,), name="voxcast-warmup",
                         daemon=True).start()
    yield


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    app = FastAPI(title="voxcast", version=__version__, description=DESCRIPTION, lifespan=_lifespan)
    app.state.settings = settings
    app.state.engine = "cold"  # no warm-up (yet): each kernel compiles at its first use
    app.state.store = MeshStore(settings.data, settings.models, settings.max_upload_bytes)
    app.state.pipeline = Pipeline(settings.data, settings.cache_bytes, settings.max_structure_bytes)
    app.state.render_budget = PixelBudget(settings.render_pixels)
    app.add_exception_handler(RequestValidationError, _on_validation_error)
    app.add_exception_handler(StarletteHTTPException, _on_http_error)
    app.add_exception_handler(ValueError, _on_value_error)
    app.add_exception_handler(MemoryError, _on_memory_error)
    app.add_exception_handler(Exception, _on_unexpected)
    for router in routers(FrameSchemas.capped(settings.max_resolution)):
        app.include_router(router)
    return app


app = create_app()
