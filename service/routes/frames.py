"""/meshes/{id}/frame: a rendered PNG, from a query string (GET) or a JSON body (POST)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends, Response

from ..pipeline import Pipeline
from ..deps import (frame_params, get_budget, get_pipeline, get_settings, mesh_record, require_json,
                    require_token, scene_params)
from ..rendering import PixelBudget, Rendered, primary_rays, ray_counts, render
from ..schemas import FrameParams, FrameRequest, SceneParams
from ..settings import Settings
from ..store import MeshRecord
from . import errors

router = APIRouter(tags=["frames"], dependencies=[Depends(require_token)])

_HEADERS = {
    "X-Render-Ms": "time the engine spent casting and shading the frame (ms)",
    "X-Total-Ms": "time of the whole request in the server, voxelizing and building included (ms)",
    "X-Jumps-Mean": "mean traversal steps per camera ray",
    "X-Jumps-Max": "most traversal steps of one camera ray",
    "X-Hit-Ratio": "share of camera rays that hit a voxel (hit_rays / rays)",
    "X-Rays-Primary": "camera rays cast (one per pixel)",
    "X-Rays-Shadow": "shadow rays cast (0 unless mode=shaded and a light has shadows)",
    "X-Rays-AO": "ambient-occlusion rays cast (0 unless mode=shaded and ao > 0: ao per hit pixel)",
    "X-Effects": "comma-separated effects that ran (e.g. `lambert,smooth_normals,shadows,ao,fog`); "
                 "empty when none did (modes other than `shaded`)",
    "X-Cache": "`hit` when the structure was already built, `miss` when this request built it",
    "X-Grid-Source": "where the grid came from: `memory`, `disk` (persisted) or `voxelized`",
}

_RESPONSES = {
    200: {
        "content": {"image/png": {}},
        "description": "the frame as PNG",
        "headers": {k: {"description": v, "schema": {"type": "string"}} for k, v in _HEADERS.items()},
    },
    **errors(401, 404, 422),
}

_SCENE_DOC = (
    " In `shaded` mode the scene decides what is simulated: lights (directional or point, each with "
    "or without shadow rays), ambient occlusion, smooth or blocky normals and fog; an effect that is "
    "not asked for is not run. `depth`, `normals` and `jumps` cast camera rays only, whatever the scene "
    "says. Frames are not cached (the grid and the structure are); the `X-Rays-*` headers count the "
    "rays actually cast, by kind."
)


def _png(r: Rendered) -> Response:
    st = r.frame.stats
    rays = ray_counts(st)
    primary = primary_rays(st)
    headers = {
        "X-Render-Ms": f"{float(st['seconds']) * 1000.0:.3f}",
        "X-Total-Ms": f"{r.total_ms:.3f}",
        "X-Jumps-Mean": f"{float(st['jumps_mean']):.4f}",
        "X-Jumps-Max": str(int(st["jumps_max"])),
        "X-Hit-Ratio": f"{(int(st['hit_rays']) / primary if primary else 0.0):.6f}",
        "X-Rays-Primary": str(rays["primary"]),
        "X-Rays-Shadow": str(rays["shadow"]),
        "X-Rays-AO": str(rays["ao"]),
        "X-Effects": ",".join(str(e) for e in st.get("effects", ())),
        "X-Cache": "hit" if r.info.cached else "miss",
        "X-Grid-Source": r.info.grid.source,
    }
    return Response(content=r.frame.to_png(), media_type="image/png", headers=headers)


# Plain `def`s: FastAPI runs them in the threadpool, so rendering never blocks the event loop.
@router.get(
    "/meshes/{mesh_id}/frame",
    summary="Render a frame",
    description="Cast one ray per pixel through the chosen structure and return the frame as PNG. "
                "The grid and the structure are built on first use and cached." + _SCENE_DOC,
    response_class=Response,
    responses=_RESPONSES,
)
def get_frame(
    record: Annotated[MeshRecord, Depends(mesh_record)],
    params: Annotated[FrameParams, Depends(frame_params)],
    scene: Annotated[SceneParams, Depends(scene_params)],
    pipeline: Annotated[Pipeline, Depends(get_pipeline)],
    budget: Annotated[PixelBudget, Depends(get_budget)],
    settings: Annotated[Settings, Depends(get_settings)],
) -> Response:
    return _png(render(pipeline, record, params, budget=budget, scene=scene, max_ao_rays=settings.max_ao_rays))


@router.post(
    "/meshes/{mesh_id}/frame",
    summary="Render a frame (camera and scene as JSON)",
    description="The same frame as `GET /meshes/{mesh_id}/frame`, with its camera and scene given as one "
                "JSON object instead of a query string: vectors and colours are lists of three numbers and "
                "`lights` is a list of objects. Every field is optional (the GET defaults); an unknown "
                "field is a 422." + _SCENE_DOC,
    response_class=Response,
    responses={**_RESPONSES, **errors(415)},
)
def post_frame(
    record: Annotated[MeshRecord, Depends(mesh_record)],
    _json: Annotated[None, Depends(require_json)],
    body: Annotated[FrameRequest, Body(description="camera and scene of the frame")],
    pipeline: Annotated[Pipeline, Depends(get_pipeline)],
    budget: Annotated[PixelBudget, Depends(get_budget)],
    settings: Annotated[Settings, Depends(get_settings)],
) -> Response:
    return _png(render(pipeline, record, body.camera(), budget=budget, scene=body.scene(),
                       max_ao_rays=settings.max_ao_rays))
