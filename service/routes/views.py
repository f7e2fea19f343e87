"""/meshes/{id}/thumbnail and /meshes/{id}/turntable: auto-framed pictures of a whole mesh.

``POST /meshes/{id}/frames`` renders a batch of frames (a ZIP, or one contact sheet).
A thumbnail is one square frame of a named view (iso by default); a turntable an animated
image of ``frames`` square frames orbiting the mesh (``engine.Camera.orbit``), all rendered in
one pass through the one cached structure. Both pick the grid's resolution from the picture's
size (:func:`resolution_for`). No numerics here: the cameras are the engine's.

Thumbnails are transparent by default (an RGBA PNG, the alpha each pixel's coverage).

Every answer is a pure function of the mesh's bytes and the request, cached like a frame
(``service.caching``): a strong ETag, ``Cache-Control`` for a CDN, and ``If-None-Match``
answered 304 (412 for the batch's POST) before anything is rendered; a deleted mesh is a 404.

No ``from __future__ import annotations``: the routes are defined inside :func:`router` and
name that app's query models, locals that FastAPI could not resolve from a string annotation.
"""

import io
import math
import time
import zipfile
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, Body, Depends, Header, Request, Response
from pydantic import BaseModel, ConfigDict, Field, create_model

import engine
from engine.animation import ANIMATION_FORMATS, MAX_PICTURE_RESOLUTION, MEDIA_TYPES, encode_animation, picture_resolution

from ..admission import RenderGate
from ..caching import Counter, frame_etag
from ..deps import get_budget, get_gate, get_pipeline, get_settings, mesh_record, require_json, require_token
from ..params import query_dependency
from ..pipeline import Pipeline
from ..rendering import FrameCostError, PixelBudget, ray_units, render
from ..schemas import BatchFrame, FrameRequest, FrameSchemas, FrameSurface, Projection, Structure, Surface, View
from ..settings import Settings
from ..store import MeshRecord
from ..fieldtypes import Int
from .errors import errors, header_docs
from .tail import render_unless_matched

MAX_THUMBNAIL_SIZE = 1024
MAX_TURNTABLE_SIZE = 512
MAX_TURNTABLE_FRAMES = 120


def resolution_for(size: int, max_resolution: int) -> int:
    """The grid resolution of a ``size``-pixel picture (``engine.animation.picture_resolution``),
    at most the app's VOXCAST_MAX_RESOLUTION."""
    return picture_resolution(size, max_resolution)


def _surface_field(what: str) -> object:
    """``surface`` of a picture of a whole mesh: a frame's (``schemas.FrameSurface``), its default and names."""
    return Field(default=FrameSurface.model_fields["surface"].default,
                 description=f"what the {what} rays hit, as `/frame`'s `surface`: `voxel` (the voxels' boxes) or "
                             "`contour` (their conservative contours; the grid voxelized with them: never a level "
                             "nor a grid stored without them)")


class ThumbnailQuery(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    size: Int = Field(default=256, ge=1, le=MAX_THUMBNAIL_SIZE,
                      description=f"width and height in pixels, 1..{MAX_THUMBNAIL_SIZE}; the grid's resolution is "
                                  f"the next power of two >= size, from 16 to "
                                  f"{MAX_PICTURE_RESOLUTION} (and VOXCAST_MAX_RESOLUTION)")
    view: View = Field(default="iso", description="the named view (as `/frame`'s `view`)")
    projection: Projection = Field(default="perspective", description="`perspective` or `orthographic`")
    structure: Structure = Field(default="k3tree", description="structure to cast through (the same pixels)")
    transparent: bool = Field(default=True, description="`true`: an RGBA PNG, the alpha the pixel's coverage (as "
                                                        "`/frame`'s `background=transparent`); `false`: opaque, white")
    surface: Surface = _surface_field("thumbnail")


class TurntableQuery(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    frames: Int = Field(default=36, ge=1, le=MAX_TURNTABLE_FRAMES,
                        description=f"frames of one full turn, 1..{MAX_TURNTABLE_FRAMES}")
    size: Int = Field(default=256, ge=1, le=MAX_TURNTABLE_SIZE,
                      description=f"width and height of each frame in pixels, 1..{MAX_TURNTABLE_SIZE}; the grid's "
                                  "resolution as a thumbnail's")
    format: Literal[ANIMATION_FORMATS] = Field(
        default="webp", description="`webp` (lossy), `apng` (lossless: every frame's pixels exact) or `gif` "
                                    "(256 colours)")
    fps: Int = Field(default=12, ge=1, le=50, description="frames a second, 1..50")
    view: View = Field(default="iso", description="the view the turn starts from; the camera turns about +y")
    structure: Structure = Field(default="k3tree", description="structure to cast through (the same pixels)")
    surface: Surface = _surface_field("turntable's frames")


def _picture(record: MeshRecord, settings: Settings, size: int, structure: str, surface: str,
             **camera) -> FrameRequest:
    return FrameRequest(structure=structure, resolution=resolution_for(size, settings.max_resolution),
                        width=size, height=size, surface=surface, **camera)


def _thumbnail(pipeline: Pipeline, record: MeshRecord, q: ThumbnailQuery, budget: PixelBudget,
               settings: Settings, cached: dict[str, str], counter: Counter) -> Response:
    request = _picture(record, settings, q.size, q.structure, q.surface, view=q.view, projection=q.projection)
    # rendering.render: a contour thumbnail's structure is one with contours (pipeline.structure)
    r = render(pipeline, record, request, budget=budget, scene=request, max_rays=settings.max_rays,
               alpha=q.transparent)
    counter.add()
    return Response(content=r.frame.to_png(), media_type="image/png", headers={
        "X-Resolution": str(request.resolution), "X-Render-Ms": f"{float(r.frame.stats['seconds']) * 1000.0:.3f}",
        "X-Cache": "hit" if r.info.cached else "miss", "X-Grid-Source": r.info.grid.source,
        "X-Surface": str(r.frame.stats["surface"]), **cached})


def turntable_rays(frames: int, size: int) -> int:
    """Camera rays of a turntable (the default scene casts no others)."""
    return frames * size * size


def _turntable(pipeline: Pipeline, record: MeshRecord, q: TurntableQuery, budget: PixelBudget,
               settings: Settings, cached: dict[str, str], counter: Counter) -> Response:
    t0 = time.perf_counter()
    rays = turntable_rays(q.frames, q.size)
    if rays > settings.max_rays:  # the whole animation's rays, before anything is built
        raise FrameCostError(f"rays: {q.frames} frames of {q.size}x{q.size} pixels are {rays} rays, over the limit "
                             f"of {settings.max_rays} (VOXCAST_MAX_RAYS): fewer frames or a smaller size")
    request = _picture(record, settings, q.size, q.structure, q.surface)
    cams = engine.Camera.orbit(record.bounds, q.frames, q.size, q.size, view=q.view)
    info = pipeline.structure(record, request.resolution, request.structure, contours=q.surface == "contour")
    rgbs, render_s = [], 0.0
    for cam in cams:  # one structure, one frame at a time in the pixel budget
        with budget.hold(q.size * q.size):
            frame = engine.render(info.structure, cam, "shaded", surface=q.surface)
        counter.add()
        rgbs.append(frame.rgb)
        render_s += float(frame.stats["seconds"])
    t1 = time.perf_counter()
    body = encode_animation(rgbs, q.format, fps=q.fps)
    return Response(content=body, media_type=MEDIA_TYPES[q.format], headers={
        "X-Resolution": str(request.resolution), "X-Frames": str(len(rgbs)),
        "X-Render-Ms": f"{render_s * 1000.0:.3f}", "X-Encode-Ms": f"{(time.perf_counter() - t1) * 1000.0:.3f}",
        "X-Total-Ms": f"{(time.perf_counter() - t0) * 1000.0:.3f}", "X-Cache": "hit" if info.cached else "miss",
        "X-Grid-Source": info.grid.source, "X-Surface": q.surface, **cached})


_PNG = {"image/png": {"schema": {"type": "string", "format": "binary"}}}
_ANIMATED = {t: {"schema": {"type": "string", "format": "binary"}} for t in MEDIA_TYPES.values()}


_CACHING_HEADERS = {
    "ETag": "strong entity tag of the answer: a hash of the mesh's SHA-256, the engine's, its PNG deflater's, "
            "the service's (and, where Pillow encodes the answer, Pillow's) version, the kind of answer and the "
            "query with its defaults filled in (and the grid resolution chosen for it)",
    "Cache-Control": "`public, max-age=31536000, immutable` (`private, ...` when the server needs a token): the "
                     "answer is a pure function of the mesh's bytes and the request",
}

_COMMON_HEADERS = {
    "X-Resolution": "the voxel grid resolution the picture was rendered at (chosen from the size)",
    "X-Render-Ms": "time the engine spent casting and shading (ms; a turntable's: all its frames)",
    "X-Cache": "`hit` when the structure was already built, `miss` when this request built it",
    "X-Grid-Source": "where the grid came from, as `/frame`'s: `memory`, `disk`, `store`, `level` or `voxelized`",
    "X-Surface": "the surface the rays hit (`surface`): `voxel` or `contour`",
    **_CACHING_HEADERS,
}

_NOT_MODIFIED = {304: {"description": "`If-None-Match` matched the answer's ETag (or was `*`): not rendered, no body",
                       "headers": header_docs(_CACHING_HEADERS)}}


def _if_none_match(answer: str) -> object:
    return Header(description=f"entity tags of {answer} the client holds (or `*`): a match answers 304 unrendered")


def _resolution_extra(size: int, settings: Settings) -> dict[str, int]:
    """What decides a picture's bytes beside its query: the grid resolution chosen for its size,
    which the server's VOXCAST_MAX_RESOLUTION caps."""
    return {"resolution": resolution_for(size, settings.max_resolution)}


def router() -> APIRouter:
    router = APIRouter(tags=["views"], dependencies=[Depends(require_token)])
    thumbnail_query = query_dependency(ThumbnailQuery)
    turntable_query = query_dependency(TurntableQuery)

    @router.get(
        "/meshes/{mesh_id}/thumbnail",
        summary="A square thumbnail",
        description="The whole mesh from a named view (iso by default), auto-framed in a `size` x `size` PNG, "
                    "rendered at a grid resolution chosen for the size (the structure is built on first use and "
                    "cached). Transparent by default (RGBA, the alpha the pixel's coverage).",
        response_class=Response,
        responses={200: {"content": _PNG, "description": "the thumbnail as PNG",
                         "headers": header_docs(_COMMON_HEADERS)},
                   **_NOT_MODIFIED, **errors(401, 404, 413, 422, 503, 507)},
    )
    async def get_thumbnail(
        request: Request,
        record: Annotated[MeshRecord, Depends(mesh_record)],
        query: Annotated[ThumbnailQuery, Depends(thumbnail_query)],
        pipeline: Annotated[Pipeline, Depends(get_pipeline)],
        budget: Annotated[PixelBudget, Depends(get_budget)],
        settings: Annotated[Settings, Depends(get_settings)],
        gate: Annotated[RenderGate, Depends(get_gate)],
        if_none_match: Annotated[str | None, _if_none_match("thumbnails")] = None,
    ) -> Response:
        etag = frame_etag(record.sha256, query, "thumbnail", extra=_resolution_extra(query.size, settings))
        return await render_unless_matched(
            request, gate, settings, etag, if_none_match, "GET",
            lambda cached, counter: _thumbnail(pipeline, record, query, budget, settings, cached, counter))

    @router.get(
        "/meshes/{mesh_id}/turntable",
        summary="An animated turntable",
        description="`frames` square frames of one full turn of the camera about the mesh's +y axis through its "
                    "centre, starting from a named view (iso by default), at one distance that keeps the whole "
                    "mesh in every frame (`engine.Camera.orbit`), as one looping animated WebP, APNG or GIF. "
                    "Every frame is rendered through the one cached structure; the rays of the whole animation "
                    "(frames x size^2) are checked against VOXCAST_MAX_RAYS before anything is built (a 422).",
        response_class=Response,
        responses={200: {"content": _ANIMATED, "description": "the animation",
                         "headers": header_docs({**_COMMON_HEADERS,
                                                  "X-Frames": "frames rendered",
                                                  "X-Encode-Ms": "time spent encoding the animation (ms)",
                                                  "X-Total-Ms": "time of the whole request in the server (ms)"})},
                   **_NOT_MODIFIED, **errors(401, 404, 413, 422, 503, 507)},
    )
    async def get_turntable(
        request: Request,
        record: Annotated[MeshRecord, Depends(mesh_record)],
        query: Annotated[TurntableQuery, Depends(turntable_query)],
        pipeline: Annotated[Pipeline, Depends(get_pipeline)],
        budget: Annotated[PixelBudget, Depends(get_budget)],
        settings: Annotated[Settings, Depends(get_settings)],
        gate: Annotated[RenderGate, Depends(get_gate)],
        if_none_match: Annotated[str | None, _if_none_match("turntables")] = None,
    ) -> Response:
        # Pillow encodes every animation format (its version decides the bytes of each)
        etag = frame_etag(record.sha256, query, "turntable", extra=_resolution_extra(query.size, settings),
                          pillow=True)
        return await render_unless_matched(
            request, gate, settings, etag, if_none_match, "GET",
            lambda cached, counter: _turntable(pipeline, record, query, budget, settings, cached, counter))

    return router


# -- batches -------------------------------------------------------------------------------

MAX_BATCH_FRAMES = 64
#: a batch's image formats -> their files' extension in the ZIP
_IMAGE_EXT = {"png": "png", "jpeg": "jpg", "webp": "webp"}
#: the answer's media types by layout
_BATCH_MEDIA = {"zip": "application/zip", "sheet": "image/png"}


def batch_model(request_model: type[BatchFrame]) -> type[BaseModel]:
    """The body of ``POST /meshes/{id}/frames`` for an app whose frame body is ``request_model``."""
    return create_model(
        "FrameBatch", __config__=ConfigDict(extra="forbid", strict=True), __module__=__name__,
        frames=(list[request_model], Field(min_length=1, max_length=MAX_BATCH_FRAMES,
                                           description=f"1..{MAX_BATCH_FRAMES} frames, each a `POST /frame` body "
                                                       "(a view, a camera, a scene, a format)")),
        layout=(Literal["zip", "sheet"], Field(default="zip", description=(
            "`zip`: one file a frame, `000.png`, `001.npy`, `002.jpg`, ... in the order given; `sheet`: one "
            "opaque PNG contact sheet, the frames row by row in cells of the largest frame's size (every frame "
            "`format=png`; a transparent one is drawn on its background's white)"))),
        columns=(Int, Field(default=0, ge=0, le=MAX_BATCH_FRAMES,
                            description="cells a row of the sheet; 0 (the default): ceil(sqrt(frames))")),
    )


def batch_rays(frames: list[FrameRequest]) -> int:
    """Upper bound of the rays of a batch: the sum of its frames' (``ray_units``)."""
    return sum(ray_units(f, f, f.mode if f.format in _IMAGE_EXT else "depth")[0] for f in frames)


#: a ZIP entry's timestamp: fixed, so that the same batch is the same bytes (its ETag is strong)
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def _batch(pipeline: Pipeline, record: MeshRecord, batch, budget: PixelBudget, settings: Settings,
           cached: dict[str, str], counter: Counter) -> Response:
    frames = batch.frames
    if batch.layout == "sheet" and any(f.format != "png" for f in frames):
        raise ValueError("layout: a sheet is made of images: every frame must be format=png")
    if batch.layout == "sheet":
        _sheet_layout([(f.height, f.width) for f in frames], batch.columns)  # too big: refused before rendering
    rays = batch_rays(frames)
    if rays > settings.max_rays:  # the whole batch's rays, before anything is built
        raise FrameCostError(f"rays: the {len(frames)} frames are up to {rays} rays, over the limit of "
                             f"{settings.max_rays} (VOXCAST_MAX_RAYS) for the whole batch: fewer or smaller frames")
    rendered = []
    for f in frames:
        image = f.format in _IMAGE_EXT
        mode = f.mode if image else ("jumps" if f.mode == "jumps" else "depth")
        alpha = image and f.transparent and batch.layout == "zip"  # a sheet is opaque
        rendered.append((f, mode, render(pipeline, record, f, mode=mode, budget=budget, scene=f,
                                         max_rays=settings.max_rays, alpha=alpha).frame))
        counter.add()
    if batch.layout == "sheet":
        body = _sheet([fr.rgb for _, _, fr in rendered], batch.columns)
    else:
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:  # PNGs are compressed already
            for i, (f, mode, fr) in enumerate(rendered):
                if f.format in _IMAGE_EXT:
                    name, data = f"{i:03d}.{_IMAGE_EXT[f.format]}", fr.encode(f.format, f.quality)
                else:
                    raw = io.BytesIO()
                    np.save(raw, fr.jumps if mode == "jumps" else fr.depth, allow_pickle=False)
                    name, data = f"{i:03d}.npy", raw.getvalue()
                z.writestr(zipfile.ZipInfo(name, date_time=_ZIP_TIME), data)
        body = buf.getvalue()
    return Response(content=body, media_type=_BATCH_MEDIA[batch.layout],
                    headers={"X-Frames": str(len(rendered)), **cached,
                             **({"Content-Disposition": 'attachment; filename="frames.zip"'}
                                if batch.layout == "zip" else {})})


def _sheet(rgbs: list[np.ndarray], columns: int | None) -> bytes:
    """The frames row by row on a white sheet, each at the top-left of a cell of the largest size."""
    from PIL import Image

    cols, rows, ch, cw = _sheet_layout([f.shape[:2] for f in rgbs], columns)
    sheet = np.full((rows * ch, cols * cw, 3), 255, dtype=np.uint8)
    for i, f in enumerate(rgbs):
        r, c = divmod(i, cols)
        sheet[r * ch:r * ch + f.shape[0], c * cw:c * cw + f.shape[1]] = f
    buf = io.BytesIO()
    Image.fromarray(sheet, "RGB").save(buf, format="PNG")
    return buf.getvalue()


MAX_SHEET_PIXELS = 64 * 1024 * 1024


def _sheet_layout(shapes: list[tuple[int, int]], columns: int | None) -> tuple[int, int, int, int]:
    """(columns, rows, cell height, cell width) of a sheet of frames of (height, width) ``shapes``."""
    cols = columns or math.ceil(math.sqrt(len(shapes)))
    rows = math.ceil(len(shapes) / cols)
    ch, cw = max(h for h, _ in shapes), max(w for _, w in shapes)
    if rows * ch * cols * cw > MAX_SHEET_PIXELS:
        raise ValueError(f"layout: a sheet of {cols}x{rows} cells of {cw}x{ch} pixels is over {MAX_SHEET_PIXELS} "
                         "pixels: smaller frames, fewer columns or a zip")
    return cols, rows, ch, cw


def batch_router(schemas: FrameSchemas) -> APIRouter:
    router = APIRouter(tags=["views"], dependencies=[Depends(require_token)])
    Batch = batch_model(schemas.batch)

    @router.post(
        "/meshes/{mesh_id}/frames",
        summary="Render a batch of frames",
        description=f"Up to {MAX_BATCH_FRAMES} frames of one mesh in one request, each a `POST /frame` body (a named "
                    "view, a camera, a scene), answered as a ZIP of their files or one PNG contact sheet "
                    "(`layout=sheet`). The rays of the whole batch are checked against VOXCAST_MAX_RAYS before "
                    "anything is built (a 422); each frame's grid and structure are built once and cached.",
        response_class=Response,
        responses={200: {"content": {t: {"schema": {"type": "string", "format": "binary"}}
                                     for t in _BATCH_MEDIA.values()},
                         "description": "the frames as a ZIP, or the contact sheet as PNG",
                         "headers": header_docs({"X-Frames": "frames rendered", **_CACHING_HEADERS})},
                   **errors(400, 401, 404, 412, 413, 415, 422, 503, 507)},
    )
    async def post_frames(
        request: Request,
        record: Annotated[MeshRecord, Depends(mesh_record)],
        _json: Annotated[None, Depends(require_json)],
        body: Annotated[Batch, Body(description="the frames and the layout")],
        pipeline: Annotated[Pipeline, Depends(get_pipeline)],
        budget: Annotated[PixelBudget, Depends(get_budget)],
        settings: Annotated[Settings, Depends(get_settings)],
        gate: Annotated[RenderGate, Depends(get_gate)],
        if_none_match: Annotated[str | None, Header(
            description="entity tags of batches the client holds (or `*`): a match answers 412 unrendered "
                        "(a POST; RFC 9110)")] = None,
    ) -> Response:
        # the sheet is a PNG Pillow writes (its version decides the bytes); a ZIP's entries are the engine's
        # PNGs and .npy files, or Pillow's where one is jpeg or webp (frame_etag sees those)
        etag = frame_etag(record.sha256, body, "frames", pillow=body.layout == "sheet")
        return await render_unless_matched(
            request, gate, settings, etag, if_none_match, "POST",
            lambda cached, counter: _batch(pipeline, record, body, budget, settings, cached, counter), what="batch")

    return router
