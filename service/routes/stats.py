"""/meshes/{id}/stats: memory and jump statistics of the structures."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request

from ..pipeline import Pipeline
from ..deps import frame_params, get_budget, get_pipeline, mesh_record, require_token
from ..rendering import PixelBudget, camera_info, jump_stats, render
from ..schemas import STRUCTURES, FrameParams, StatsResponse
from ..store import MeshRecord
from . import errors

router = APIRouter(tags=["stats"], dependencies=[Depends(require_token)])


@router.get(
    "/meshes/{mesh_id}/stats",
    response_model=StatsResponse,
    summary="Memory and traversal statistics",
    description=(
        "For each structure (all three unless `?structure=` names one): the engine's `stats()` "
        "(memory_bytes, attribute_bytes, internal_nodes, levels, dimensionality, bits_per_voxel, build_ms ...) "
        "and `jumps` measured by casting the frame camera (the same query parameters and defaults as `/frame`; "
        "`mode` is ignored) through it. `jumps.p` is the share of rays that enter the grid's bounding box."
    ),
    responses=errors(401, 404, 422),
)
def get_stats(
    request: Request,
    record: Annotated[MeshRecord, Depends(mesh_record)],
    params: Annotated[FrameParams, Depends(frame_params)],
    pipeline: Annotated[Pipeline, Depends(get_pipeline)],
    budget: Annotated[PixelBudget, Depends(get_budget)],
) -> StatsResponse:
    kinds = [params.structure] if "structure" in request.query_params else list(STRUCTURES)
    # Refuse up front what cannot be built, before spending time on the others.
    for kind in kinds:
        pipeline.precheck(params.resolution, kind)
    structures = {}
    grid_source = voxelize_ms = camera = None
    for kind in kinds:
        r = render(pipeline, record, params.model_copy(update={"structure": kind}), mode="jumps", budget=budget)
        stats = dict(r.info.structure.stats())
        build_s = stats.get("build_seconds")
        stats["build_ms"] = None if build_s is None else float(build_s) * 1000.0
        stats["cached"] = r.info.cached
        stats["jumps"] = jump_stats(r.frame.stats)
        structures[kind] = stats
        if grid_source is None:  # the first structure is where the grid was first needed
            grid_source, voxelize_ms = r.info.grid.source, r.info.grid.voxelize_ms
        camera = camera_info(r.camera)
    first = structures[kinds[0]]
    return StatsResponse(
        mesh=record.id,
        resolution=params.resolution,
        voxels=int(first["voxels"]),
        voxelize_ms=voxelize_ms,
        grid_source=grid_source,
        camera=camera,
        structures=structures,
    )
