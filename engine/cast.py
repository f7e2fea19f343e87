"""engine.cast: exact first-hit ray casting through any structure."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from numba import prange

from ._numba import kernel, parallel_kernel, parallel_section
from .contour import check_surface
from .errors import RayError, SurfaceError
from .structures.base import NO_TILES, Structure


@dataclass
class Hits:
    """Per ray: ``t`` (inf on a miss), ``voxel`` (-1,-1,-1 on a miss), ``jumps`` (steps taken).

    ``attribute`` is the hit voxel's index in the structure's normal array (-1 on a miss)
    and ``face`` the axis of the face the ray entered the voxel through (-1 when the ray
    started inside it). With ``surface="contour"`` a hit whose t is its entry into the voxel's
    slab, after the box's, has face ``engine.contour.CONTOUR_FACE`` + that box face (3..6);
    a hit at the box's entry (the ray already in the slab) keeps the box's face (-1..2).
    """

    t: np.ndarray
    voxel: np.ndarray
    jumps: np.ndarray
    attribute: np.ndarray
    face: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])


def _as_rays(a, what: str) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise RayError(f"{what} must be numbers") from None
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise RayError(f"{what} must have shape (n, 3), got {arr.shape}")
    return np.ascontiguousarray(arr)


@kernel
def _first_bad_ray(o, d):
    """(index, reason) of the first bad ray: 1 non-finite origin, 2 non-finite direction,
    3 all-zero direction, 4 every component subnormal; (-1, 0) when every ray is fine.
    One pass, no temporaries."""
    shared = o.shape[0] == 1
    for r in range(d.shape[0]):
        q = 0 if shared else r
        if not (np.isfinite(o[q, 0]) and np.isfinite(o[q, 1]) and np.isfinite(o[q, 2])):
            return r, 1
        dx = d[r, 0]; dy = d[r, 1]; dz = d[r, 2]
        if not (np.isfinite(dx) and np.isfinite(dy) and np.isfinite(dz)):
            return r, 2
        if dx == 0.0 and dy == 0.0 and dz == 0.0:
            return r, 3
        if max(abs(dx), abs(dy), abs(dz)) < _TINY:
            return r, 4
    return -1, 0


# below the smallest normal double the power-of-two scale of engine.dda would overflow
_TINY = 2.0 ** -1022
_BAD_RAY = {1: "a NaN or infinite origin", 2: "a NaN or infinite direction",
            3: "an all-zero direction",
            4: "a direction too small to trace (no component of magnitude 2**-1022 or more)"}


def check_rays(origins, directions) -> tuple[np.ndarray, np.ndarray]:
    """Validated float64 (n, 3) rays; origins may be one (1, 3) origin shared by all."""
    o = _as_rays(origins, "origins")
    d = _as_rays(directions, "directions")
    if o.shape != d.shape and o.shape[0] != 1:
        raise RayError(f"origins {o.shape} and directions {d.shape} differ in shape")
    index, reason = _first_bad_ray(o, d)
    if index >= 0:
        raise RayError(f"ray {index} has {_BAD_RAY[reason]}")
    return o, d


def check_contours_for(s: Structure, surface) -> bool:
    """Whether ``surface`` (a name of ``engine.SURFACES``) is the contour surface; a
    SurfaceError for an unknown name or the contour surface of a structure without contours."""
    if check_surface(surface) == "voxel":
        return False
    if s.contours is None:
        raise SurfaceError(f"surface='contour' needs a structure built from a grid with contours "
                           f"(engine.voxelize(mesh, n, contours=True)); this {s.kind} has none")
    return True


def missed_hits(m: int) -> Hits:
    """``Hits`` of m rays that all miss (t inf, voxel and attribute and face -1, no jumps): what
    a cast writes for a ray of a tile its coarse pass culled, for a caller that casts only the
    other rays into it (``cast_grid_rays``'s ``hits``). O(m): contiguous fills, 33 bytes a ray."""
    hits = Hits(np.empty(m), np.empty((m, 3), np.int32), np.zeros(m, np.int32), np.empty(m, np.int64),
                np.empty(m, np.int8))
    hits.t.fill(np.inf)
    hits.voxel.fill(-1)
    hits.attribute.fill(-1)
    hits.face.fill(-1)
    return hits


def cast_grid_rays(s: Structure, org: np.ndarray, dirs: np.ndarray, exclusive: bool = False,
                   tmax=None, tiles=NO_TILES, surface: str = "voxel", hits: Hits | None = None) -> Hits:
    """Cast rays already in grid coordinates (no validation of the rays: the engine's own
    callers made them).

    ``exclusive`` starts each ray just after its origin (secondary rays leaving a face);
    ``tmax`` (scalar or per ray) reports only hits with t < tmax. ``org`` may be a single
    (1, 3) origin shared by every ray; ``tiles`` is a frame's coarse pass (``engine.coarse``).
    ``surface`` "voxel" (the first occupied cell) or "contour" (the first entry into an
    occupied cell's box ∩ slab, ``engine.contour``: the structure needs contours, else a
    SurfaceError). ``hits``: the ``Hits`` of dirs.shape[0] rays to write into (else new ones);
    the rays ``tiles`` does not list keep what it holds (``missed_hits``: a frame that casts
    only its kept tiles' rays). Cost: O(jumps) per ray (with contours, O(1) more an
    occupied cell met), 33 bytes of output a ray.
    """
    contour = check_contours_for(s, surface)
    m = dirs.shape[0]
    tmax = np.atleast_1d(np.asarray(np.inf if tmax is None else tmax, dtype=np.float64))
    # the cast kernels are compiled for writeable rays (engine.warmup): a read-only array (a
    # broadcast view, a buffer) would compile each kernel again for its flag, 10 s or more of
    # a cold compile, where a copy costs 24 bytes a ray
    org, dirs, tmax = (a if a.flags.writeable else a.copy() for a in (org, dirs, tmax))
    if hits is None:
        hits = Hits(np.empty(m), np.empty((m, 3), np.int32), np.empty(m, np.int32),
                    np.empty(m, np.int64), np.empty(m, np.int8))
    with parallel_section():  # the kernel shares out its work itself (``cast_chunks``)
        if contour:
            s.trace(org, dirs, bool(exclusive), tmax, hits, tiles, contour=True)
        else:  # a structure written before contours (the tests' toy) takes no contour argument
            s.trace(org, dirs, bool(exclusive), tmax, hits, tiles)
    return hits


@parallel_kernel
def _world_to_grid(o, d, origin, size, out_o, out_d):
    for r in prange(d.shape[0]):
        for a in range(3):
            out_d[r, a] = d[r, a] / size
    for r in prange(o.shape[0]):
        for a in range(3):
            out_o[r, a] = (o[r, a] - origin[a]) / size


def to_grid(s: Structure, origins: np.ndarray, directions: np.ndarray):
    """Rays in the structure's grid coordinates (same t: o + t d maps linearly)."""
    g = s.grid
    if g.voxel_size == 1.0 and not g.origin.any():
        return origins, directions
    org = np.empty_like(origins)
    dirs = np.empty_like(directions)
    with parallel_section():
        _world_to_grid(origins, directions, g.origin, g.voxel_size, org, dirs)
    index, _ = _first_bad_ray(org, dirs)
    if index >= 0:
        raise RayError(f"ray {index} does not fit the grid's coordinates (overflow or underflow)")
    return org, dirs


def _check_structure(s) -> None:
    if not isinstance(s, Structure):
        raise RayError(f"cast needs a structure from engine.build, got {type(s).__name__}")


def grid_rays(s: Structure, origins, directions) -> tuple[np.ndarray, np.ndarray]:
    """World rays, validated, in the structure's grid coordinates (the same t along them).

    The result can be cast many times with :func:`cast_grid` (a benchmark times the
    traversal alone this way). ``origins`` may be one origin shared by every ray.
    """
    _check_structure(s)
    o, d = check_rays(origins, directions)
    return to_grid(s, o, d)


def cast_grid(s: Structure, origins, directions, exclusive: bool = False, tmax=None,
              validate: bool = True, surface: str = "voxel") -> Hits:
    """First hits of rays given in grid coordinates (cell (i, j, k) is [i, i+1) x ...).

    What :func:`cast` does after its world-to-grid transform; ``exclusive`` and ``tmax`` as
    for secondary rays (see ``cast_grid_rays``). ``validate=False`` skips the one-pass ray
    check for rays that came from :func:`grid_rays`. ``surface`` as for :func:`cast`.
    """
    _check_structure(s)
    if validate:
        origins, directions = check_rays(origins, directions)
    return cast_grid_rays(s, origins, directions, exclusive, tmax, surface=surface)


def cast(s: Structure, origins, directions, surface: str = "voxel") -> Hits:
    """First occupied cell along each ray ``o + t*d`` (world coordinates, t >= 0).

    ``t`` is in units of the given direction (which need not be unit length); t = 0 when
    the origin lies in an occupied cell. Every structure returns the same t and voxel.
    Raises :class:`RayError` naming the first ray with a NaN or infinite component or a
    direction that is zero (or so small that every component is subnormal).

    ``surface="contour"`` (a structure built from a grid with contours, else a SurfaceError):
    the first point where a ray enters an occupied voxel's box ∩ slab (``engine.contour``),
    a ray that crosses a box but misses its slab going on to the next cell; t is then never
    later than the mesh's own first hit along the ray, nor before the voxel answer's.
    """
    _check_structure(s)
    check_surface(surface)
    org, dirs = grid_rays(s, origins, directions)
    return cast_grid_rays(s, org, dirs, surface=surface)
