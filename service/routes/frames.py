"""/meshes/{id}/frame: a rendered PNG, from a query string (GET) or a JSON body (POST).

No ``from __future__ import annotations`` here: the routes are defined inside
:func:`router` and name that app's body model, a local that FastAPI could not resolve
from a string annotation.
"""

from typing import Annotated

from fastapi import APIRouter, Body, Depends, Response

import engine

from ..deps import get_budget, get_pipeline, get_settings, mesh_record, require_json, require_token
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
    "X-Total-Ms": "time of the whole request in the server, voxelizing and building included (ms)",
    "X-Jumps-Mean": "mean traversal steps per camera ray",
    "X-Jumps-Max": "most traversal steps of one camera ray",
    "X-Hit-Ratio": "share of camera rays that hit a voxel (hit_rays / rays)",
    **{_ray_header(kind): _RAY_DOCS[kind] for kind in engine.RAY_KINDS},
    "X-Effects": "comma-separated effects that ran, in order, of "
                 f"{', '.join(f'`{p.name}`' for p in engine.PASSES)}; empty when none did (modes other than "
                 "`shaded`)",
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


def _headers(r: Rendered) -> dict[str, str]:
    st = r.frame.stats
    rays = ray_counts(st)
    return {
        "X-Render-Ms": f"{float(st['seconds']) * 1000.0:.3f}",
        "X-Total-Ms": f"{r.total_ms:.3f}",
        "X-Jumps-Mean": f"{float(st['jumps_mean']):.4f}",
        "X-Jumps-Max": str(int(st["jumps_max"])),
        "X-Hit-Ratio": f"{(int(st['hit_rays']) / rays['primary'] if rays['primary'] else 0.0):.6f}",
        **{_ray_header(kind): str(n) for kind, n in rays.items()},
        "X-Effects": ",".join(str(e) for e in st["effects"]),
        "X-Cache": "hit" if r.info.cached else "miss",
        "X-Grid-Source": r.info.grid.source,
    }


def _frame(pipeline: Pipeline, record: MeshRecord, request: FrameRequest, budget: PixelBudget,
           settings: Settings) -> Response:
    r = render(pipeline, record, request, budget=budget, scene=request, max_ao_rays=settings.max_ao_rays)
    return Response(content=r.frame.to_png(), media_type="image/png", headers=_headers(r))


def router(schemas: FrameSchemas) -> APIRouter:
    """The frame routes of an app whose request models are ``schemas``."""
    router = APIRouter(tags=["frames"], dependencies=[Depends(require_token)])
    frame_query = query_dependency(schemas.query)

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
        query: Annotated[FrameQuery, Depends(frame_query)],
        pipeline: Annotated[Pipeline, Depends(get_pipeline)],
        budget: Annotated[PixelBudget, Depends(get_budget)],
        settings: Annotated[Settings, Depends(get_settings)],
    ) -> Response:
        return _frame(pipeline, record, query.request(), budget, settings)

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
        body: Annotated[schemas.request, Body(description="camera and scene of the frame")],
        pipeline: Annotated[Pipeline, Depends(get_pipeline)],
        budget: Annotated[PixelBudget, Depends(get_budget)],
        settings: Annotated[Settings, Depends(get_settings)],
    ) -> Response:
        return _frame(pipeline, record, body, budget, settings)

    return router
