"""/meshes/{id}/frame: a rendered PNG."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Response

from ..cache import Pipeline
from ..deps import frame_params, get_budget, get_pipeline, mesh_record, require_token
from ..rendering import PixelBudget, primary_rays, render
from ..schemas import FrameParams
from ..store import MeshRecord
from . import errors

router = APIRouter(tags=["frames"], dependencies=[Depends(require_token)])

_HEADERS = {
    "X-Render-Ms": "time the engine spent casting and shading the frame (ms)",
    "X-Total-Ms": "time of the whole request in the server, voxelizing and building included (ms)",
    "X-Jumps-Mean": "mean traversal steps per ray",
    "X-Jumps-Max": "most traversal steps of one ray",
    "X-Hit-Ratio": "share of rays that hit a voxel (hit_rays / rays)",
    "X-Cache": "`hit` when the structure was already built, `miss` when this request built it",
    "X-Grid-Source": "where the grid came from: `memory`, `disk` (persisted) or `voxelized`",
}


# A plain `def`: FastAPI runs it in the threadpool, so rendering never blocks the event loop.
@router.get(
    "/meshes/{mesh_id}/frame",
    summary="Render a frame",
    description="Cast one ray per pixel through the chosen structure and return the frame as PNG. "
                "The grid and the structure are built on first use and cached.",
    response_class=Response,
    responses={
        200: {
            "content": {"image/png": {}},
            "description": "the frame as PNG",
            "headers": {k: {"description": v, "schema": {"type": "string"}} for k, v in _HEADERS.items()},
        },
        **errors(401, 404, 422),
    },
)
def get_frame(
    record: Annotated[MeshRecord, Depends(mesh_record)],
    params: Annotated[FrameParams, Depends(frame_params)],
    pipeline: Annotated[Pipeline, Depends(get_pipeline)],
    budget: Annotated[PixelBudget, Depends(get_budget)],
) -> Response:
    r = render(pipeline, record, params, budget=budget)
    st = r.frame.stats
    rays = primary_rays(st)
    headers = {
        "X-Render-Ms": f"{float(st['seconds']) * 1000.0:.3f}",
        "X-Total-Ms": f"{r.total_ms:.3f}",
        "X-Jumps-Mean": f"{float(st['jumps_mean']):.4f}",
        "X-Jumps-Max": str(int(st["jumps_max"])),
        "X-Hit-Ratio": f"{(int(st['hit_rays']) / rays if rays else 0.0):.6f}",
        "X-Cache": "hit" if r.info.cached else "miss",
        "X-Grid-Source": r.info.grid.source,
    }
    return Response(content=r.frame.to_png(), media_type="image/png", headers=headers)
