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
from starlette.background import BackgroundTask

import engine

from ..admission import RenderGate, arrived
from ..caching import deadline_cache_control, frame_etag, not_modified
from ..costmodel import CostModel
from ..deps import get_budget, get_gate, get_pipeline, get_settings, mesh_record, require_json, require_token
from ..params import query_dependency
from ..pipeline import Pipeline
from ..rendering import (PixelBudget, Rendered, build_key, check_rays, frame_key, frame_work, plan_deadline,
                         prepare_floor, ray_counts, render, render_threads, scene_for, threads_for)
from ..schemas import FrameQuery, FrameRequest, FrameSchemas
from ..settings import Settings
from ..store import MeshRecord
from .errors import errors
from .tail import render_unless_matched

_RAY_DOCS = {"primary": "camera rays cast (one per pixel)",
             **{p.rays: f"rays cast by the `{p.name}` pass ({p.doc}); 0 unless mode=shaded and the scene "
                        "asks for it" for p in engine.PASSES if p.rays}}


def _ray_header(kind: str) -> str:
    return f"X-Rays-{engine.RAY_TITLES[kind]}"


#: the headers of a frame answered under ``deadline_ms`` (only those)
DEADLINE_HEADERS = {
    "X-Deadline-Ms": "with `deadline_ms`: the deadline asked for (ms)",
    "X-Deadline-Met": "with `deadline_ms`: `true` when the server's own measured time for the frame, from the "
                      "request reaching the server's app to the encoded answer (`X-Queue-Ms` + `X-Total-Ms`), was "
                      "within the deadline, else `false`",
    "X-Queue-Ms": "with `deadline_ms`: time from the request reaching the server's app to its render slot (the "
                  "event loop, parsing and validating, the wait for the slot), part of its deadline (ms)",
    "X-Deadline-Choice": "with `deadline_ms`: how the level was chosen: `model` (the finest the cost model "
                         "predicted within what was left of the deadline), `prior` (no frame of this mesh, "
                         "structure, mode and scene measured yet: the coarsest level) or `fallback` (none "
                         "predicted within it: the coarsest level)",
    "X-Deadline-Budget-Ms": "with `deadline_ms`: the time the level was chosen to fit (ms): what was left of the "
                            "deadline after `X-Queue-Ms`, less what the frames waiting behind it for a render slot "
                            "need of it to keep their own deadlines",
    "X-AO-Rays": "with `deadline_ms`: the AO rays a hit pixel was given (`ao`, or fewer with `deadline_effects`)",
    "X-Samples": "with `deadline_ms`: the primary rays a pixel was given (`samples`, or 1 with "
                 "`deadline_effects`)",
}

_HEADERS = {
    "X-Render-Ms": "time the engine spent casting and shading the frame (ms)",
    "X-Total-Ms": "time of the whole request in the server, voxelizing, building and encoding the answer "
                  "included (ms); under `deadline_ms` from its render slot on (the wait before: `X-Queue-Ms`)",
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
    "X-Resolution": "the grid resolution the frame was rendered at: `resolution`, or under `deadline_ms` the "
                    "level the server chose",
    "X-Surface": "the surface the rays hit (`surface`): `voxel` or `contour`",
    **DEADLINE_HEADERS,
    "ETag": "strong entity tag of the answer: a hash of the mesh's SHA-256, the engine's version, its PNG "
            "deflater's (and for jpeg and webp Pillow's) and the request with its defaults filled in (a GET and "
            "a POST of the same frame share it); under `deadline_ms`, the tag of the frame it gave (the same "
            "request at `X-Resolution`, `X-AO-Rays` and `X-Samples`, without a deadline: the same bytes)",
    "Cache-Control": "`public, max-age=31536000, immutable` (`private, ...` when the server needs a token): a "
                     "frame is a pure function of the mesh's bytes and the request; under `deadline_ms` "
                     "`public, no-cache` (or `private, no-cache`): the next answer may be finer",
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
                      for k in ("ETag", "Cache-Control", "X-Resolution", "X-Deadline-Ms", "X-Deadline-Choice",
                                "X-AO-Rays", "X-Samples")}},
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


def _headers(r: Rendered, encode_ms: float, resolution: int) -> dict[str, str]:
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
        "X-Resolution": str(resolution),
        "X-Surface": str(r.frame.stats["surface"]),
    }


def _raw_mode(mode: str) -> str:
    """The mode a raw frame renders in: its depth is the same in every mode, so the scene's
    effects need not run; ``jumps`` stays, for its raw answer is the jumps."""
    return "jumps" if mode == "jumps" else "depth"


def _encode(r: Rendered, request: FrameRequest, mode: str) -> tuple[bytes, str, dict[str, str], float]:
    """(the answer's body, media type, its download headers, ms spent encoding)."""
    t0 = time.perf_counter()
    if request.format in _MEDIA:
        return r.frame.encode(request.format, request.quality), _MEDIA[request.format], {}, _ms_since(t0)
    name, raster = ("jumps", r.frame.jumps) if mode == "jumps" else ("depth", r.frame.depth)
    buf = io.BytesIO()
    np.save(buf, raster, allow_pickle=False)
    return buf.getvalue(), _NPY, {"Content-Disposition": f'attachment; filename="{name}.npy"'}, _ms_since(t0)


def _mode(request: FrameRequest) -> str:
    return request.mode if request.format in _MEDIA else _raw_mode(request.mode)


#: X-Grid-Source -> how the structure came, in the cost model's words (costmodel.HOWS)
_HOW = {"memory": "grid", "disk": "stored", "store": "stored", "level": "level", "voxelized": "voxelize"}


def _observe(model: CostModel, record: MeshRecord, frame: FrameRequest, mode: str, r: Rendered,
             total_ms: float, concurrency: int = 1) -> None:
    """Every frame rendered teaches the cost model (a frame asked without a deadline too: the
    viewer's full frame after a drag is the measurement of the resolution it asked for), with the
    renders in flight while it ran (``concurrency``, itself included)."""
    escene = scene_for(frame)
    st = r.frame.stats
    engine_ms, primary_ms = float(st["seconds"]) * 1000.0, float(st["primary_seconds"]) * 1000.0
    rays = ray_counts(st)
    if not r.info.cached:
        model.observe_build(build_key(record, frame), _HOW.get(r.info.grid.source, "voxelize"),
                            frame.resolution, r.build_ms)
    model.observe(frame_key(record, frame, mode, escene), frame.resolution, frame_work(frame, escene, mode),
                  primary_ms, engine_ms - primary_ms, total_ms - r.build_ms - engine_ms,
                  rays["shadow"] + rays["ao"], concurrency)


def _concurrency(gate: RenderGate, busy0: float, t0: float) -> float:
    """The mean renders in flight (this one included) since ``t0``, when the gate's ``busy()`` was
    ``busy0``."""
    elapsed = time.perf_counter() - t0
    return (gate.busy() - busy0) / elapsed if elapsed > 0 else 1.0


def _frame(pipeline: Pipeline, record: MeshRecord, request: FrameRequest, budget: PixelBudget,
           settings: Settings, cached: dict[str, str], counter, model: CostModel, gate: RenderGate) -> Response:
    mode = _mode(request)
    t0, busy0 = time.perf_counter(), gate.busy()
    r = render(pipeline, record, request, mode=mode, budget=budget, scene=request,
               max_rays=settings.max_rays, alpha=request.format in _MEDIA and request.transparent)
    counter.add()
    body, media, download, encode_ms = _encode(r, request, mode)
    # measured only when it ran alone: with the process's Numba threads, as a deadline frame alone
    # (one sharing the cores renders with fewer: threads_for)
    if round(_concurrency(gate, busy0, t0)) <= 1:
        _observe(model, record, request, mode, r, r.total_ms + encode_ms)
    return Response(content=body, media_type=media,
                    headers={**_headers(r, encode_ms, request.resolution), **cached, **download})


def _deadline_frame(pipeline: Pipeline, record: MeshRecord, request: FrameRequest, budget: PixelBudget,
                    settings: Settings, counter, model: CostModel, t_arrived: float, if_none_match: str | None,
                    method: str, gate: RenderGate) -> Response:
    """A frame under ``deadline_ms``, on a render thread: the wait for the slot is spent, so the
    choice (``rendering.plan_deadline``) gets what is left, less what the frames queued behind it
    need, predicted under the renders in flight; it renders with its share of the Numba threads
    (``threads_for``) and is then measured into the model under the mean concurrency it ran with.
    Its ETag is the chosen frame's (the same bytes), checked here since the choice decides it;
    ``no-cache`` because the same request may be answered finer next time."""
    started = time.perf_counter()
    busy0 = gate.busy()
    queue_ms = (started - t_arrived) * 1000.0
    mode = _mode(request)
    # the frame as asked is held to the ray limit, as without a deadline (fewer effects would not excuse it)
    check_rays(request, scene_for(request), mode, settings.max_rays)
    plan = plan_deadline(model, pipeline, record, request, mode, request.deadline_ms - queue_ms,
                         gate.load(started))
    frame = plan.request
    done, cached = not_modified(frame_etag(record.sha256, frame), bool(settings.token), if_none_match, method)
    cached["Cache-Control"] = deadline_cache_control(bool(settings.token))
    chosen = {"X-Resolution": str(frame.resolution), "X-Deadline-Ms": str(request.deadline_ms),
              "X-Deadline-Choice": plan.choice.basis, "X-AO-Rays": str(frame.ao), "X-Samples": str(frame.samples),
              "X-Deadline-Budget-Ms": f"{plan.budget_ms:.3f}"}
    if done is not None:
        if done.status_code == 304:
            done.headers["Cache-Control"] = cached["Cache-Control"]
        done.headers.update(chosen)
        return done
    with render_threads(threads_for(plan.concurrency)):
        r = render(pipeline, record, frame, mode=mode, budget=budget, scene=frame, max_rays=settings.max_rays,
                   alpha=request.format in _MEDIA and request.transparent)
    counter.add()
    body, media, download, encode_ms = _encode(r, frame, mode)
    total_ms = _ms_since(started)
    k = min(max(1, round(_concurrency(gate, busy0, started))), gate.slots)
    _observe(model, record, frame, mode, r, total_ms, k)
    met = queue_ms + total_ms <= request.deadline_ms
    floor, how = plan.floor
    # the coarsest level unbuilt: built once this answer is sent (rendering.prepare_floor)
    later = None if how == "built" else BackgroundTask(prepare_floor, pipeline, record, request, floor)
    return Response(content=body, media_type=media, background=later, headers={
        **_headers(r, encode_ms, frame.resolution), "X-Total-Ms": f"{total_ms:.3f}", **cached, **download,
        **chosen, "X-Queue-Ms": f"{queue_ms:.3f}", "X-Deadline-Met": "true" if met else "false"})


def _ms_since(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


async def _answer(request: Request, record: MeshRecord, frame: FrameRequest, pipeline: Pipeline,
                  budget: PixelBudget, settings: Settings, gate: RenderGate, if_none_match: str | None,
                  method: str) -> Response:
    model = request.app.state.cost_model
    if frame.deadline_ms is not None:
        # the deadline's clock: from the request reaching the app (admission.ArrivalClock), so the
        # wait for the event loop, the parsing and the wait for a render slot all count; its ETag
        # is the chosen frame's, known only on the render thread (_deadline_frame checks it there)
        start = arrived(request)
        counter = request.app.state.frames_rendered
        return await gate.run(request, lambda: _deadline_frame(pipeline, record, frame, budget, settings, counter,
                                                               model, start, if_none_match, method, gate),
                              arrived=start, deadline_ms=frame.deadline_ms)
    return await render_unless_matched(
        request, gate, settings, frame_etag(record.sha256, frame), if_none_match, method,
        lambda cached, counter: _frame(pipeline, record, frame, budget, settings, cached, counter, model, gate))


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
        return await _answer(request, record, query.request(), pipeline, budget, settings, gate, if_none_match,
                             "GET")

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
        return await _answer(request, record, body, pipeline, budget, settings, gate, if_none_match, "POST")

    return router
