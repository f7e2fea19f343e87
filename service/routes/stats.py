"""/meshes/{id}/stats: memory and jump statistics of the structures.

No ``from __future__ import annotations``: the route is defined inside :func:`router` and
names that app's query dependency, a local that FastAPI could not resolve from a string.
"""

from typing import Annotated

from fastapi import APIRouter, Depends, Request

import engine

from ..admission import RenderGate
from ..deps import get_budget, get_gate, get_pipeline, mesh_record, require_token
from ..params import query_dependency
from ..pipeline import Pipeline
from ..rendering import PixelBudget, camera_info, render
from ..responses import LevelStats, StatsResponse
from ..schemas import MIN_RESOLUTION, FrameParams, FrameSchemas, StatsQuery
from ..store import MeshRecord
from .errors import errors


def router(schemas: FrameSchemas) -> APIRouter:
    """The stats route of an app whose request models are ``schemas``."""
    router = APIRouter(tags=["stats"], dependencies=[Depends(require_token)])
    frame_params = query_dependency(schemas.params)
    stats_query = query_dependency(StatsQuery)

    @router.get(
        "/meshes/{mesh_id}/stats",
        response_model=StatsResponse,
        summary="Memory and traversal statistics",
        description=(
            "For each structure (all of them unless `?structure=` names one): the engine's `stats()` "
            "(memory_bytes, attribute_bytes, contour_bytes, internal_nodes, levels, dimensionality, "
            "bits_per_voxel, build_ms ...; attribute_bytes the normals as the thesis counts them, contour_bytes "
            "apart: the contours a grid voxelized here carries for contour frames, 2 bytes a voxel, 0 for a "
            "level, which has none) "
            "and `jumps` measured by casting the frame camera (the same query parameters and defaults as `/frame`; "
            "`mode` is ignored) through it. `jumps.p` is the share of rays that enter the grid's bounding box. "
            "With `levels=true`, the same for every level of that build (resolution / 2 down to the least "
            f"resolution, {MIN_RESOLUTION}), each "
            "coarsened from its grid, not voxelized again."
        ),
        responses=errors(401, 404, 413, 422, 503, 507),
    )
    async def get_stats(
        request: Request,
        record: Annotated[MeshRecord, Depends(mesh_record)],
        params: Annotated[FrameParams, Depends(frame_params)],
        query: Annotated[StatsQuery, Depends(stats_query)],
        pipeline: Annotated[Pipeline, Depends(get_pipeline)],
        budget: Annotated[PixelBudget, Depends(get_budget)],
        gate: Annotated[RenderGate, Depends(get_gate)],
    ) -> StatsResponse:
        # on the render gate's threads, as a frame: it renders one per structure
        return await gate.run(request, lambda: _stats(request, record, params, pipeline, budget, query.levels))

    return router


def _structure_stats(pipeline: Pipeline, record: MeshRecord, params: FrameParams, kinds: list[str],
                     budget: PixelBudget) -> tuple[dict, list]:
    """({kind: stats with jumps}, the renders) at ``params.resolution``."""
    structures, renders = {}, []
    for kind in kinds:
        r = render(pipeline, record, params.model_copy(update={"structure": kind}), mode="jumps", budget=budget,
                   coarse=False)  # every structure's own jumps, as the thesis counts them
        stats = dict(r.info.structure.stats())
        build_s = stats.get("build_seconds")
        stats["build_ms"] = None if build_s is None else float(build_s) * 1000.0
        stats["cached"] = r.info.cached
        stats["jumps"] = r.frame.jump_summary()  # JumpStats keeps mean, max, p, rays
        structures[kind] = stats
        renders.append(r)
    return structures, renders


def _stats(request: Request, record: MeshRecord, params: FrameParams, pipeline: Pipeline,
           budget: PixelBudget, levels: bool = False) -> StatsResponse:
    kinds = [params.structure] if "structure" in request.query_params else list(engine.KINDS)
    # Refuse up front what cannot be built, before spending time on the others.
    for kind in kinds:
        pipeline.precheck(params.resolution, kind)
    structures, renders = _structure_stats(pipeline, record, params, kinds, budget)
    # the first structure is where the grid was first needed
    first_render = renders[0]
    grid_source, voxelize_ms = first_render.info.grid.source, first_render.info.grid.voxelize_ms
    camera = camera_info(renders[-1].camera)
    first = structures[kinds[0]]
    table = None
    if levels:  # the build's grid is in memory now: each level is coarsened from it
        table = []
        r = params.resolution // 2
        while r >= MIN_RESOLUTION:
            at, got = _structure_stats(pipeline, record, params.model_copy(update={"resolution": r}), kinds, budget)
            table.append(LevelStats(resolution=r, voxels=int(at[kinds[0]]["voxels"]),
                                    grid_source=got[0].info.grid.source, structures=at))
            r //= 2
    return StatsResponse(
        mesh=record.id,
        resolution=params.resolution,
        voxels=int(first["voxels"]),
        voxelize_ms=voxelize_ms,
        grid_source=grid_source,
        camera=camera,
        structures=structures,
        levels=table,
    )
