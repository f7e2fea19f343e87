"""The FastAPI application: ``uvicorn service.app:app``.

:func:`create_app` assembles settings, the store, the pipeline, the routers (their
request models capped at the settings' resolution) and the error handlers; ``app`` is
the instance built from the environment (``VOXCAST_*``). Tests build their own with
other settings.
"""

from __future__ import annotations

import gc
import logging
import sys
import threading
from contextlib import asynccontextmanager
from typing import Any, AsyncIterator

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

import engine  # (engine._numba tells libgomp's threads not to spin between parallel loops)

from . import __version__
from .admission import ArrivalClock, Busy, ClientGone, RenderGate, Slots
from .bodylimit import BodyLimit
from .caching import Counter, NoStoreErrors
from .costmodel import CostModel
from .first_frame import FirstFrames
from .pipeline import MeshGone, Pipeline
from .rendering import PixelBudget, warm_up
from .routes import routers
from .schemas import FrameSchemas
from .settings import Settings
from .routes.meshes import MULTIPART_SLACK
from .store import MeshStore, StorageFull, Store, StoreUnavailable

log = logging.getLogger("voxcast")

# The event loop (and /health on it) needs the GIL between the render threads' Python steps:
# hand it over every millisecond instead of every 5, so that a loop waiting behind several
# busy threads waits a few milliseconds, not tens.
sys.setswitchinterval(0.001)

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


_METHODS = ("DELETE", "GET", "HEAD", "OPTIONS", "PATCH", "POST", "PUT")


def _allowed_methods(request: Request) -> str:
    """Every method some route of this path answers, asking the router itself: Starlette's own
    405 names only the first route that matched the path, and GET and POST of one path are two."""
    return ", ".join(m for m in _METHODS if any(
        route.matches({**request.scope, "method": m})[0] == Match.FULL for route in request.app.router.routes))


async def _on_http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    headers = dict(getattr(exc, "headers", None) or {})
    if exc.status_code == 405:
        headers["Allow"] = _allowed_methods(request)
    return JSONResponse(
        status_code=exc.status_code,
        content={"detail": exc.detail if isinstance(exc.detail, str) else str(exc.detail)},
        headers=headers or None,
    )


async def _on_store_unavailable(request: Request, exc: StoreUnavailable) -> JSONResponse:
    # The store's outage is temporary by nature: every request asks it again, so the
    # service recovers by itself once it answers.
    log.warning("store unavailable serving %s: %s", request.url.path, exc)
    return JSONResponse(status_code=503, content={"detail": f"store unavailable: {exc}; retry shortly"},
                        headers={"Retry-After": "1"})


async def _on_storage_full(request: Request, exc: StorageFull) -> JSONResponse:
    log.error("data volume full serving %s: %s", request.url.path, exc)
    return JSONResponse(status_code=507, content={"detail": str(exc)})


async def _on_busy(request: Request, exc: Busy) -> JSONResponse:
    return JSONResponse(status_code=503, content={"detail": str(exc)},
                        headers={"Retry-After": str(exc.retry_after)})


async def _on_client_gone(request: Request, exc: ClientGone) -> JSONResponse:
    # Nobody reads this answer: the client left while its request waited for a render slot.
    return JSONResponse(status_code=503, content={"detail": "the client disconnected before its render started"})


async def _on_mesh_gone(request: Request, exc: MeshGone) -> JSONResponse:
    return JSONResponse(status_code=404, content={"detail": f"mesh_id: mesh {exc.args[0]!r} was deleted"})


async def _on_mesh_too_large(request: Request, exc: engine.MeshTooLarge) -> JSONResponse:
    return JSONResponse(status_code=413, content={"detail": f"mesh: {exc} (VOXCAST_MAX_TRIANGLES)"})


def _body_limits(settings: Settings):
    upload = settings.max_upload_bytes + MULTIPART_SLACK
    upload_detail = f"body: over the limit of {upload} bytes (VOXCAST_MAX_UPLOAD_BYTES plus {MULTIPART_SLACK} for a form)"
    other_detail = f"body: over the limit of {settings.max_body_bytes} bytes (VOXCAST_MAX_BODY_BYTES)"

    def limit_for(method: str, path: str) -> tuple[int, str]:
        if method == "POST" and path.rstrip("/") == "/meshes":
            return upload, upload_detail
        return settings.max_body_bytes, other_detail

    return limit_for


async def _on_unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unexpected error serving %s", request.url.path, exc_info=exc)
    return JSONResponse(status_code=500, content={"detail": "internal server error"})


#: uvicorn's own logger, which shows INFO by default: the warm-up belongs in the startup log
startup_log = logging.getLogger("uvicorn.error")


def freeze_long_lived(why: str) -> int:
    """Move every object the cyclic garbage collector tracks now into its permanent generation
    (``gc.freeze``), so no later collection walks them again; returns how many there were.

    Why: a full collection walks every tracked object while it holds the GIL, and the service's
    own are mostly the modules', the app's and the engine's loaded kernels (Numba's dispatchers,
    their types and signatures), alive as long as the process: about 113,000 after the imports
    and 163,000 after the warm-up, one full collection 150-190 ms (2 cores). Python runs one
    whenever the survivors since the last have grown by a quarter (a load test's server ran four
    in its first 10 s, the longest 169 ms), each a stall of every request in flight longer than
    a deadline frame's whole 100 ms. Frozen, a full collection walks what came after (the caches' entries, the
    requests'). Cost: O(tracked objects) once a call, no copy. What it gives up: a cycle among
    frozen objects that later becomes garbage is never collected; the objects frozen here are
    the process's own for its lifetime (the reference counts still free any that are not in a
    cycle). ``VOXCAST_GC_FREEZE=false`` leaves it off (an app inside another program)."""
    gc.freeze()
    count = gc.get_freeze_count()
    log.debug("gc.freeze (%s): %d objects in the permanent generation", why, count)
    return count


def _warm_up_in_background(state: Any) -> None:
    startup_log.info("compiling the engine's kernels in the background (a default frame's first); "
                     "/health says \"engine\": \"warming\" until they are ready")
    try:
        seconds = warm_up(startup_log)
    except Exception:  # a warm-up failure must never take the service down
        state.engine = "cold"
        log.exception("engine warm-up failed; the first requests will compile the kernels")
        return
    # logged before /health says so: whoever sees "ready" can read the line (a test read the log
    # as /health turned ready and, once in a CI run, found it not yet written)
    startup_log.info("engine kernels ready in %.1f s", seconds)
    if state.settings.gc_freeze:
        freeze_long_lived("after the warm-up: the loaded kernels")
    state.engine = "ready"


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    if app.state.settings.gc_freeze:
        freeze_long_lived("at startup: the modules and the app")
    if app.state.settings.warmup:
        app.state.engine = "warming"
        threading.Thread(target=_warm_up_in_background, args=(app.state,), name="voxcast-warmup",
                         daemon=True).start()
    yield
    app.state.first_frames.close()


def _open_store(settings: Settings) -> Store:
    if settings.store:
        from .store_s3 import S3Store  # boto3 is loaded only by a service that uses it

        return S3Store(settings.store, settings.data, settings.models, settings.max_upload_bytes)
    return MeshStore(settings.data, settings.models, settings.max_upload_bytes)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    engine.retain_freed_memory()  # a frame's arrays reuse the last frame's pages (engine.memory)
    app = FastAPI(title="voxcast", version=__version__, description=DESCRIPTION, lifespan=_lifespan)
    app.state.settings = settings
    app.state.engine = "cold"  # no warm-up (yet): each kernel compiles at its first use
    app.state.store = _open_store(settings)
    builds = Slots("builds", settings.max_builds, settings.build_queue, settings.build_memory_bytes,
                   "VOXCAST_BUILD_QUEUE")
    app.state.pipeline = Pipeline(app.state.store, settings.cache_bytes, settings.max_structure_bytes,
                                  settings.max_triangles, settings.max_voxelize_pairs, builds)
    app.state.first_frames = FirstFrames(app.state.pipeline)
    app.state.render_budget = PixelBudget(settings.render_pixels)
    app.state.render_gate = RenderGate(settings.max_renders, settings.render_queue)
    app.add_middleware(BodyLimit, limit_for=_body_limits(settings))
    app.add_middleware(NoStoreErrors)  # outside BodyLimit: its 413s are errors too
    app.add_middleware(ArrivalClock)  # outermost: a deadline counts from here
    app.state.frames_rendered = Counter()
    app.state.cost_model = CostModel()  # deadline_ms's, fitted from the frames this process measures
    app.add_exception_handler(RequestValidationError, _on_validation_error)
    app.add_exception_handler(StarletteHTTPException, _on_http_error)
    app.add_exception_handler(ValueError, _on_value_error)
    app.add_exception_handler(MemoryError, _on_memory_error)
    app.add_exception_handler(StoreUnavailable, _on_store_unavailable)
    app.add_exception_handler(StorageFull, _on_storage_full)
    app.add_exception_handler(Busy, _on_busy)
    app.add_exception_handler(ClientGone, _on_client_gone)
    app.add_exception_handler(engine.MeshTooLarge, _on_mesh_too_large)
    app.add_exception_handler(MeshGone, _on_mesh_gone)
    app.add_exception_handler(Exception, _on_unexpected)
    for router in routers(FrameSchemas.capped(settings.max_resolution)):
        app.include_router(router)
    return app


app = create_app()
