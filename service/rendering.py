"""Glue between a request's FrameParams and the engine: camera, structure, frame.

No numerics here: the camera comes from ``engine.Camera`` / ``engine.Camera.framing``
and every number in the answer is the engine's.
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numba

import engine

from . import costmodel
from .admission import GateLoad
from .pipeline import Pipeline, StructureInfo
from .schemas import MIN_RESOLUTION, FrameParams, FrameRequest, SceneParams
from .store import MeshRecord

log = logging.getLogger("voxcast.rendering")


def camera_for(record: MeshRecord, p: FrameParams) -> Any:
    """The request's camera; parts left out come from the default framing camera (of the named
    view when ``view`` is given: an explicit eye, target or up overrides the view's own)."""
    return engine.Camera.framing_with(record.bounds, p.eye, p.target, p.up, width=p.width, height=p.height,
                                      fov=p.fov, projection=p.projection, ortho_height=p.ortho_height,
                                      view=p.view)


def camera_info(cam: Any) -> dict[str, Any]:
    return {
        "eye": [float(v) for v in cam.eye],
        "target": [float(v) for v in cam.target],
        "up": [float(v) for v in cam.up],
        "fov": float(cam.fov),
        "width": int(cam.width),
        "height": int(cam.height),
    }


@dataclass
class Rendered:
    frame: Any
    camera: Any
    info: StructureInfo
    total_ms: float
    build_ms: float = 0.0  # part of total_ms: getting the structure (cached, built, voxelized)


class PixelBudget:
    """Bounds the pixels being rendered at once, so a burst of big frames cannot run out of memory.

    A frame takes its width*height from the budget while it renders (more when its scene
    casts AO or shadow rays: see :func:`ray_units`) and waits while the rest is in use;
    a frame larger than the whole budget renders alone.
    """

    def __init__(self, pixels: int):
        self.pixels = max(1, int(pixels))
        self.in_use = 0
        self._cond = threading.Condition()

    @contextmanager
    def hold(self, n: int):
        n = min(max(1, int(n)), self.pixels)
        with self._cond:
            self._cond.wait_for(lambda: self.in_use + n <= self.pixels)
            self.in_use += n
        try:
            yield
        finally:
            with self._cond:
                self.in_use -= n
                self._cond.notify_all()


class FrameCostError(ValueError):
    """A frame would cast more rays than the service allows (a 422)."""


def scene_for(sp: SceneParams | None) -> Any:
    """The engine scene of a request's scene (None: the engine's default scene).

    Every request parameter of ``engine.SCENE_PARAMS`` sets its Scene field; one left
    out (None) keeps the engine's default (no ``lights``: the headlight; no ``fog``: none).
    """
    if sp is None:
        return None
    fields = {}
    for param, field in engine.SCENE_PARAMS.items():
        value = getattr(sp, param)
        if param == "lights" and value is not None:
            value = tuple(engine.Light(**light.model_dump()) for light in value)
        if param == "background" and isinstance(value, str):  # transparent: the engine's colour behind it
            value = None
        if value is not None:
            fields[field] = value
    return engine.Scene(**fields)


def ray_units(p: FrameParams, sp: SceneParams | None, mode: str) -> tuple[int, int]:
    """(upper bound of the rays a frame casts, in pixels' worth; the bound of its AO rays).

    Only ``shaded`` casts secondary rays: at most ``Scene.rays_per_hit()`` of each kind per
    pixel. The budget holds that many, an upper bound of the rays in memory at once.
    """
    return _scene_rays(p.width * p.height, scene_for(sp), mode)


def _scene_rays(pixels: int, scene: Any, mode: str) -> tuple[int, int]:
    """ray_units of an engine scene (None: the default one, primary rays only)."""
    if scene is None or mode != "shaded":
        return pixels, 0
    per_hit = scene.rays_per_hit()
    primary = pixels * scene.samples  # every sample is a primary ray, with its own secondary rays
    return primary * (1 + sum(per_hit.values())), primary * per_hit["ao"]


def check_rays(p: FrameParams, escene: Any, mode: str, max_rays: int | None) -> int:
    """The frame's ray units (:func:`ray_units`), a FrameCostError over ``max_rays``."""
    units, ao_rays = _scene_rays(p.width * p.height, escene, mode)
    if max_rays is not None and units > max_rays:
        raise FrameCostError(
            f"rays: {p.width}x{p.height} pixels, their samples, shadow and AO rays are up to {units} rays "
            f"({ao_rays} of them AO), over the limit of {max_rays} (VOXCAST_MAX_RAYS): use fewer samples, "
            f"fewer AO samples or shadowed lights, or a smaller frame"
        )
    return units


# -- deadlines: the glue between a request and service.costmodel ----------------------------

def frame_key(record: MeshRecord, p: FrameRequest, mode: str, escene: Any) -> tuple:
    """The cost model's key of a frame: what changes its cost per ray besides the resolution
    and the ray counts (the mesh, the structure, the mode, the format's encoder, the alpha,
    and in ``shaded`` mode the scene's passes and its shadow rays a hit)."""
    passes: tuple = ()
    if mode == "shaded" and escene is not None:
        passes = (tuple(sorted(pa.name for pa in engine.effects.enabled(escene))),
                  escene.rays_per_hit()["shadow"], escene.ao_blur)
    return (record.content_key, p.structure, mode, p.format, p.transparent, passes, surface_of(p))


def surface_of(p: FrameParams) -> str:
    """The surface a frame's rays hit (``engine.SURFACES``): its ``surface``, "voxel" for a
    request model without one (a thumbnail's, the stats')."""
    return getattr(p, "surface", "voxel")


def build_key(record: MeshRecord, p: FrameParams) -> tuple:
    """The cost model's key of a structure's builds: the mesh and the structure."""
    return (record.content_key, p.structure)


def frame_work(p: FrameParams, escene: Any, mode: str) -> costmodel.Work:
    """The rays a frame asks for, in the cost model's terms (pixels, samples, secondary rays a hit)."""
    if escene is None or mode != "shaded":
        return costmodel.Work(p.width * p.height, 1, 0)
    return costmodel.Work(p.width * p.height, escene.samples, sum(escene.rays_per_hit().values()))


def deadline_variants(p: FrameRequest) -> list[dict[str, int]]:
    """The effects a deadline frame may render with, the request's first: with
    ``deadline_effects`` then 1 sample and the AO rays halved down to 1 (never off), at most 6."""
    ao, samples = p.ao, p.samples
    out = [{"ao": ao, "samples": samples}]
    if p.deadline_effects:
        aos = sorted({ao, *(max(1, ao >> k) for k in (1, 2, 3)), 1}, reverse=True) if ao > 0 else [0]
        out += [{"ao": a, "samples": 1} for a in aos if (a, 1) != (ao, samples)]
    return out


@dataclass(frozen=True)
class DeadlinePlan:
    request: FrameRequest    # the frame to render: the chosen resolution and effects, no deadline
    choice: costmodel.Choice
    how: str                 # how its structure comes, as the pipeline holds it now (costmodel.HOWS)
    budget_ms: float = 0.0   # what the choice was held to (costmodel.queue_budget)
    concurrency: int = 1     # the renders in flight it was predicted under, itself included
    floor: tuple[int, str] = (MIN_RESOLUTION, "built")  # the coarsest level on offer, how it comes now


def plan_deadline(model: costmodel.CostModel, pipeline: Pipeline, record: MeshRecord, p: FrameRequest,
                  mode: str, remaining_ms: float, load: GateLoad | None = None) -> DeadlinePlan:
    """The frame a deadline request gets: ``model.choose`` over the levels ``p.resolution`` down
    to the coarsest and the request's effect variants, predicted under the concurrency the gate's
    ``load`` gives and held to ``costmodel.queue_budget`` of it (what is left of the deadline, less
    what the frames waiting behind it need: without ``load``, what is left). Cost: O(levels) probes
    of the pipeline, O(waiting)."""
    levels = []
    r = p.resolution
    while r >= MIN_RESOLUTION:
        levels.append(r)
        r //= 2
    how = pipeline.holdings(record, p.structure, levels, contours=surface_of(p) == "contour")
    variants = deadline_variants(p)
    requests = [p.model_copy(update={**v, "deadline_ms": None, "deadline_effects": False}) for v in variants]
    scenes = [scene_for(q) for q in requests]
    key = frame_key(record, p, mode, scenes[0])
    works = [frame_work(q, sc, mode) for q, sc in zip(requests, scenes)]
    queue = (1, 1, ()) if load is None else (load.slots, load.running, load.waiting)
    planned = costmodel.plan(model, key, build_key(record, p), [(r, how[r]) for r in levels], works,
                             remaining_ms, *queue)
    choice = planned.choice
    chosen = requests[choice.variant].model_copy(update={"resolution": choice.resolution})
    return DeadlinePlan(chosen, choice, how[choice.resolution], planned.budget_ms, planned.concurrency,
                        (levels[-1], how[levels[-1]]))


def prepare_floor(pipeline: Pipeline, record: MeshRecord, p: FrameRequest, resolution: int) -> None:
    """Build the deadline frames' coarsest level of ``p``'s mesh and structure (at ``resolution``),
    after a deadline frame that found it unbuilt has been answered: the frame that falls back to
    it when a queue forms then renders at once, and the planner's floor (``CostModel.floor``, the
    cheapest frame on offer, which decides which waiters can still be saved) is that render, not
    a coarsening and a build as well. In a load test's jump from 4 to 8 clients the level was
    first asked with five frames queued: its build (15 ms at 16^3 from the bunny's 256^3) made
    the floor look 3x costlier than its render, the planner took the waiters behind for lost and
    gave 256^3 to the frames ahead of them, and three of them missed. Cost: that one build, on
    the threadpool once the answer is sent (the response's background task), bounded as every
    build is; a refused or failed build is logged and left to the next frame's plan."""
    try:
        pipeline.structure(record, resolution, p.structure, contours=surface_of(p) == "contour")
    except Exception as e:  # no request waits for it: busy, over the memory bound, or failed
        log.info("deadline floor %s at %d not prepared: %s", p.structure, resolution, e)


#: the Numba threads a render may use: the process's (NUMBA_NUM_THREADS, the cores by default)
MAX_THREADS = numba.config.NUMBA_NUM_THREADS


def threads_for(concurrency: int) -> int:
    """Numba threads for one of ``concurrency`` renders sharing the cores: ``MAX_THREADS`` split
    between them, at least 1. With 2 slots of 2 threads each on 2 cores, 4 busy threads and the
    event loop shared 2 cores; the frames' own threads then waited for one another at every
    parallel loop's barrier."""
    return max(1, MAX_THREADS // max(1, int(concurrency)))


@contextmanager
def render_threads(n: int):
    """This thread's parallel kernels use ``n`` threads inside the block (Numba's setting is the
    calling thread's own), the previous count after. The pixels do not depend on it."""
    before = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(n), MAX_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(before)


def render(pipeline: Pipeline, record: MeshRecord, p: FrameParams, mode: str | None = None,
           budget: PixelBudget | None = None, scene: SceneParams | None = None,
           max_rays: int | None = None, coarse: bool = True, alpha: bool = False) -> Rendered:
    """A frame of the request; ``coarse=False`` skips the engine's coarse pass (same pixels,
    the thesis's jump counts: what the stats route reports); ``alpha`` gives the frame its
    coverage (``engine.render``'s)."""
    t0 = time.perf_counter()
    mode = mode or p.mode
    cam = camera_for(record, p)  # a bad camera fails before anything is built
    escene = scene_for(scene)
    units = check_rays(p, escene, mode, max_rays)
    t_build = time.perf_counter()
    surface = surface_of(p)
    info = pipeline.structure(record, p.resolution, p.structure, contours=surface == "contour")
    build_ms = (time.perf_counter() - t_build) * 1000.0
    if budget is None:
        frame = engine.render(info.structure, cam, mode=mode, scene=escene, coarse=coarse, alpha=alpha,
                              surface=surface)
    else:
        with budget.hold(units):
            frame = engine.render(info.structure, cam, mode=mode, scene=escene, coarse=coarse, alpha=alpha,
                                  surface=surface)
    return Rendered(frame, cam, info, (time.perf_counter() - t0) * 1000.0, build_ms)


def ray_counts(frame_stats: dict[str, Any]) -> dict[str, int]:
    """Rays cast by kind, one entry per ``engine.RAY_KINDS`` (primary, shadow, ao)."""
    return {kind: int(frame_stats["rays"][kind]) for kind in engine.RAY_KINDS}


def warm_up(log: logging.Logger) -> float:
    """Compile every kernel a request can need (``engine.warm_up``: a default frame's first,
    then every structure variant, mode and effect pass) on tiny inputs, so the first real
    request is fast, telling ``log`` of each step. Kernels are cached on disk by the engine,
    so this costs seconds only the first time on a machine. Returns the seconds it took.
    """
    return engine.warm_up(log=lambda step, seconds: log.info("engine warm-up: %s in %.1f s", step, seconds))
