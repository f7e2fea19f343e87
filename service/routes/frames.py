"""/meshes/{id}/frame: a rendered PNG or a raw .npy, from a query string (GET) or a JSON body (POST).

No ``from __future__ import annotations`` here: the routes are defined inside
:func:`router` and name that app's body model, a local that FastAPI could not resolve
from a string annotation.
"""

import io
import time
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Body, Depends, Header, Request, Response

import engine

from ..admission import RenderGate
from ..caching import frame_etag, not_modified
from ..deps import get_budget, get_gate, get_pipeline, get_settings, mesh_record, require_json, require_token
from ..params import query_dependency
from ..pipeline import Pipeline
from ..rendering import PixelBudget, Rendered, ray_counts, render
from ..schemas import FrameQuery, FrameRequest, FrameSchemas
from ..settings import Settings
from ..store import MeshRecord
from .errors import errors

_RAY_DOCS = {"primary": "camera rays cast (one per pixel)",
             **{p.rays: f"rays cast by the `{p.name}` pass ({p.doc}); 0 unless mode=shaded and the scene "
                        "asks for it" for p in engine.PASSES if p.rays}}


def _ray_header(kind: str) -> str:
    return f"X-Rays-{engine.RAY_TITLES[kind]}"


_HEADERS = {
    "X-Render-Ms": "time the engine spent casting and shading the frame (ms)",
    "X-Total-Ms": "time of the whole request in the server, voxelizing, building and encoding the answer "
                  "included (ms)",
    "X-Encode-Ms": "time spent encoding the answer (the PNG or the .npy), part of X-Total-Ms (ms)",
    "X-Jumps-Mean": "mean traversal steps per camera ray",
    "X-Jumps-Max": "most traversal steps of one camera ray",
    "X-Hit-Ratio": "share of camera rays that hit a voxel (hit_rays / rays)",
    **{_ray_header(kind): _RAY_DOCS[kind] for kind in engine.RAY_KINDS},
    "X-Effects": "comma-separated effects that ran, in order, of "
                 f"{', '.join(f'`{p.name}`' for p in engine.PASSES)}; empty when none did (modes other than "
                 "`shaded`, and `format=npy`)",
    "X-Cache": "`hit` when the structure was already built, `miss` when this request built it",
    "X-Grid-Source": "where the grid came from: `memory`, `disk` (persisted locally), `store` (the shared "
                     "object store of VOXCAST_STORE), `level` (coarsened from a finer grid of the mesh in memory "
                     "or stored: exact, not voxelized again) or `voxelized`",
    "ETag": "strong entity tag of the answer: a hash of the mesh's SHA-256, the engine's (and for jpeg and "
            "webp Pillow's) version and the request with its defaults filled in (a GET and a POST of the "
            "same frame share it)",
    "Cache-Control": "`public, max-age=31536000, immutable` (`private, ...` when the server needs a token): a "
                     "frame is a pure function of the mesh's bytes and the request",
}

#: a raw frame (format=npy) is a download: NumPy's .npy format has no registered media type
_NPY = "application/octet-stream"
_BINARY = {"schema": {"type": "string", "format": "binary"}}

_MEDIA = {"png": "image/png", "jpeg": "image/jpeg", "webp": "image/webp"}

_RESPONSES = {
    200: {
        "content": {**{m: _BINARY for m in _MEDIA.values()}, _NPY: _BINARY},
        "description": "the frame as PNG (`format=png`; RGBA with `background=transparent`), JPEG or WebP "
                       "(`format=jpeg|webp`, at `quality`), or as a NumPy .npy file (`format=npy`, "
                       "`Content-Disposition: attachment; filename=depth.npy`): the depth per pixel, float32 "
                       "(h, w), world units along the unit view ray, inf where the ray hits nothing; with "
                       "`mode=jumps`, `jumps.npy`: the traversal steps per camera ray, int32 (h, w)",
        "headers": {k: {"description": v, "schema": {"type": "string"}} for k, v in _HEADERS.items()},
    },
    304: {"description": "`If-None-Match` matched the frame's ETag (or was `*`): not rendered, no body",
          "headers": {k: {"description": _HEADERS[k], "schema": {"type": "string"}}
                      for k in ("ETag", "Cache-Control")}},
    **errors(401, 404, 413, 422, 503, 507),
}

_SCENE_DOC = (
    " In `shaded` mode the scene decides what is simulated: lights (directional or point, each with "
    "or without shadow rays), ambient occlusion, smooth or blocky normals and fog; an effect that is "
    "not asked for is not run. `depth`, `normals` and `jumps` cast camera rays only, whatever the scene "
    "says, and so does `format=npy` (the depth is the same in every mode). The server keeps no frames (the "
    "grid and the structure it keeps); an answer carries a strong `ETag` and `Cache-Control: public, "
    "max-age=31536000, immutable` for HTTP caches, and `If-None-Match` with its ETag answers 304 unrendered; "
    "the `X-Rays-*` headers count the rays actually cast, by kind."
)


def _headers(r: Rendered, encode_ms: float) -> dict[str, str]:
    st = r.frame.stats
    rays = ray_counts(st)
    return {
        "X-Render-Ms": f"{float(st['seconds']) * 1000.0:.3f}",
        "X-Total-Ms": f"{r.total_ms + encode_ms:.3f}",
        "X-Encode-Ms": f"{encode_ms:.3f}",
        "X-Jumps-Mean": f"{float(st['jumps_mean']):.4f}",
        "X-Jumps-Max": str(int(st["jumps_max"])),
        "X-Hit-Ratio": f"{(int(st['hit_rays']) / rays['primary'] if rays['primary'] else 0.0):.6f}",
        **{_ray_header(kind): str(n) for kind, n in rays.items()},
        "X-Effects": ",".join(str(e) for e in st["effects"]),
        "X-Cache": "hit" if r.info.cached else "miss",
        "X-Grid-Source": r.info.grid.source,
    }


def _raw_mode(mode: str) -> str:
    """The mode a raw frame renders in: its depth is the same in every mode, so the scene's
    effects need not run; ``jumps`` stays, for its raw answer is the jumps."""
    return "jumps" if mode == "jumps" else "depth"


def _frame(pipeline: Pipeline, record: MeshRecord, request: FrameRequest, budget: PixelBudget,
           settings: Settings, cached: dict[str, str], counter) -> Response:
    image = request.format in _MEDIA
    mode = request.mode if image else _raw_mode(request.mode)
    r = render(pipeline, record, request, mode=mode, budget=budget, scene=request,
               max_rays=settings.max_rays, alpha=image and request.transparent)
    counter.add()
    t0 = time.perf_counter()
    if image:
        body = r.frame.encode(request.format, request.quality)
        return Response(content=body, media_type=_MEDIA[request.format],
                        headers={**_headers(r, _ms_since(t0)), **cached})
    name, raster = ("jumps", r.frame.jumps) if mode == "jumps" else ("depth", r.frame.depth)
    buf = io.BytesIO()
    np.save(buf, raster, allow_pickle=False)
    body = buf.getvalue()
    return Response(content=body, media_type=_NPY, headers={
        **_headers(r, _ms_since(t0)), **cached, "Content-Disposition": f'attachment; filename="{name}.npy"'})


def _not_modified(record: MeshRecord, request: FrameRequest, settings: Settings, if_none_match: str | None,
                  method: str) -> tuple[Response | None, dict[str, str]]:
    """(the answer to a request whose If-None-Match matched, else None; the caching headers):
    :func:`service.caching.not_modified` of the frame's ETag."""
    return not_modified(frame_etag(record.sha256, request), bool(settings.token), if_none_match, method)


def _ms_since(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


def router(schemas: FrameSchemas) -> APIRouter:
    """The frame routes of an app whose request models are ``schemas``."""
    router = APIRouter(tags=["frames"], dependencies=[Depends(require_token)])
    frame_query = query_dependency(schemas.query)

    # The frame renders on the render gate's threads (a bounded number, a bounded queue), never on
    # the event loop nor on the threadpool the other routes share.
    @router.get(
        "/meshes/{mesh_id}/frame",
        summary="Render a frame",
        description="Cast one ray per pixel through the chosen structure and return the frame as PNG, or "
                    "its raw depth (or jumps) as a NumPy .npy file with `format=npy`. "
                    "The grid and the structure are built on first use and cached." + _SCENE_DOC,
        response_class=Response,
        responses=_RESPONSES,
    )
    async def get_frame(
        request: Request,
        record: Annotated[MeshRecord, Depends(mesh_record)],
        query: Annotated[FrameQuery, Depends(frame_query)],
        pipeline: Annotated[Pipeline, Depends(get_pipeline)],
        budget: Annotated[PixelBudget, Depends(get_budget)],
        settings: Annotated[Settings, Depends(get_settings)],
        gate: Annotated[RenderGate, Depends(get_gate)],
        if_none_match: Annotated[str | None, Header(
            description="entity tags of frames the client holds (or `*`): a match answers 304 unrendered")] = None,
    ) -> Response:
        frame = query.request()
        done, cached = _not_modified(record, frame, settings, if_none_match, "GET")
        if done is not None:
            return done
        counter = request.app.state.frames_rendered
        return await gate.run(request, lambda: _frame(pipeline, record, frame, budget, settings, cached, counter))

    @router.post(
        "/meshes/{mesh_id}/frame",
        summary="Render a frame (camera and scene as JSON)",
        description="The same frame as `GET /meshes/{mesh_id}/frame`, with its camera and scene given as one "
                    "JSON object instead of a query string: vectors and colours are lists of three numbers and "
                    "`lights` is a list of objects. Every field is optional (the GET defaults); an unknown "
                    "field is a 422." + _SCENE_DOC,
        response_class=Response,
        responses={**{k: v for k, v in _RESPONSES.items() if k != 304}, **errors(400, 412, 415)},
    )
    async def post_frame(
        request: Request,
        record: Annotated[MeshRecord, Depends(mesh_record)],
        _json: Annotated[None, Depends(require_json)],
        body: Annotated[schemas.request, Body(description="camera and scene of the frame")],
        pipeline: Annotated[Pipeline, Depends(get_pipeline)],
        budget: Annotated[PixelBudget, Depends(get_budget)],
        settings: Annotated[Settings, Depends(get_settings)],
        gate: Annotated[RenderGate, Depends(get_gate)],
        if_none_match: Annotated[str | None, Header(
            description="entity tags of frames the client holds (or `*`): a match answers 412 unrendered "
                        "(a POST; RFC 9110)")] = None,
    ) -> Response:
        done, cached = _not_modified(record, body, settings, if_none_match, "POST")
        if done is not None:
            return done
        counter = request.app.state.frames_rendered
        return await gate.run(request, lambda: _frame(pipeline, record, body, budget, settings, cached, counter))

    return router
