"""Frames: primary rays through a structure, then only the passes the mode and scene need.

``render`` casts one primary ray per pixel (the structure's parallel kernel), or in a
shaded frame ``scene.samples`` rays a pixel on a fixed sub-pixel pattern (anti-aliasing),
keeping a small G-buffer (t, voxel, normal index, entry face, jumps). Each mode then colours it:
``depth`` (grey by distance), ``normals`` (normal as colour), ``jumps`` (heatmap of steps
per ray, the thesis's "subdivision texture") cast primary rays only, whatever the
scene says; ``shaded`` runs the scene's enabled passes (``engine.effects.PASSES``: Lambert
per light, shadow rays, ambient-occlusion rays, fog). A disabled effect's pass never
runs, so a frame without it costs what it would if the effect had never been written.

``surface`` picks what a primary ray hits (``engine.SURFACES``): "voxel", the first occupied
cell's box, or "contour", the first entry into an occupied cell's box ∩ slab
(``engine.contour``; the structure needs a grid voxelized with ``contours=True``). The depth
(``Frame.depth``, ``mode="depth"``) is the surface's t. The passes after the primary rays
follow the contour hit: its shading normal is the voxel's smooth normal, which is the slab's n
itself (the same decoded bits, turned to the eye; with ``smooth_normals=False`` the box's entry
face, as a voxel hit's), and its shadow, AO and probe rays are traced against the contours,
leaving from the contour hit itself where it lies on the slab's plane (o + t d, inside the box,
the plane's normal the face normal; ``engine.effects``, "On the contour surface"), and from the
box's face where the ray was in the slab as it entered the box (the voxel answer's point).
The Lambert term of a point light and the AO blur's tangent planes still read the hit set onto
its box's entry face, as in a voxel frame (the fused Lambert kernel's point).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ._numba import fetch_add, kernel, parallel_section, run_lanes
from .camera import Camera
from .cast import Hits, cast_grid_rays, missed_hits
from .coarse import camera_tiles
from .contour import CONTOUR_FACE, check_surface
from .effects import (FUSED_PASSES, RAY_KINDS, composes_frame, enabled, fill_pixels, normals_frame, shade,
                      shade_frame)
from .errors import CameraError, SceneError
from .png import DEFAULT_QUALITY, encode_lossy, encode_png
from .scene import DEFAULT_SCENE, Scene
from .structures.base import GROUP, NO_TILES, Structure

MODES = ("shaded", "depth", "normals", "jumps")

# anchor colours of a perceptual dark-to-bright heat ramp (inferno-like)
_HEAT = np.array([[0, 0, 4], [40, 11, 84], [101, 21, 110], [159, 42, 99], [212, 72, 66],
                  [245, 125, 21], [250, 193, 39], [252, 255, 164]], dtype=np.float64)


@dataclass
class Frame:
    """A rendered frame: ``rgb`` (h, w, 3) uint8, ``depth`` (h, w) float32 (inf on a miss,
    world units along the unit view ray from its origin: the eye, or for an orthographic
    camera the pixel's point of the image plane), ``jumps`` (h, w) int32, and ``stats``."""

    rgb: np.ndarray
    depth: np.ndarray
    jumps: np.ndarray
    stats: dict = field(default_factory=dict)
    #: (h, w) uint8 coverage when rendered with ``alpha=True``: 255 * (samples that hit) /
    #: samples, rounded to nearest; None otherwise
    alpha: np.ndarray | None = None

    def jump_summary(self) -> dict:
        """Traversal steps per camera ray: mean, max, ``p`` (share of the rays that took a step:
        entered the grid, and with the coarse pass lay in a tile it kept), ``hit_ratio`` and
        ``rays`` (the camera rays), from ``stats``."""
        st = self.stats
        rays = int(st["rays"]["primary"])
        return {"mean": float(st["jumps_mean"]), "max": int(st["jumps_max"]),
                "p": int(st["aabb_rays"]) / rays if rays else 0.0,
                "hit_ratio": int(st["hit_rays"]) / rays if rays else 0.0, "rays": rays}

    def to_png(self, compress_level: int = 1) -> bytes:
        """The frame's pixels as a PNG at this zlib level (``engine.png.encode_png``: at the
        default level, 0.4 ms of CPU a 640x480 frame of the bunny through ISA-L, 17x less than
        Pillow's encoder)."""
        return encode_png(self.rgba() if self.alpha is not None else self.rgb, compress_level)

    def rgba(self) -> np.ndarray:
        """(h, w, 4) uint8: the colours and the coverage as straight (not premultiplied) alpha;
        without ``alpha`` every pixel is opaque. O(pixels)."""
        h, w, _ = self.rgb.shape
        out = np.empty((h, w, 4), np.uint8)
        out[..., :3] = self.rgb
        out[..., 3] = 255 if self.alpha is None else self.alpha
        return out

    def encode(self, fmt: str = "png", quality: int = DEFAULT_QUALITY, compress_level: int = 1) -> bytes:
        """The frame as ``png`` (:meth:`to_png`), ``jpeg`` or ``webp`` (``engine.png.encode_lossy``,
        through Pillow, at ``quality`` 1..100); with ``alpha`` PNG and WebP carry it, JPEG cannot
        (a :class:`SceneError`)."""
        if fmt == "png":
            return self.to_png(compress_level)
        return encode_lossy(self.rgba() if self.alpha is not None else self.rgb, fmt, quality)


def _hit_indices(hits) -> np.ndarray:
    """Indices of the rays that hit, for the modes and passes that work on hits only."""
    return np.flatnonzero(np.isfinite(hits.t))


#: pixels a lane of the one-pass frame kernels takes at a time (``fetch_add``): 75 runs a 640x480 frame
_PIXEL_RUN = 4096

# The one-pass frame kernels are serial kernels that ``engine._numba.run_lanes`` runs on every
# thread, each lane taking the next _PIXEL_RUN pixels until none are left: as prange loops each
# cost 0.5-0.8 s of cold compile against 0.1-0.2 s, for the same pass (one launch measured
# 9 us either way, 2 threads) and the same bytes. The Python functions keep their signatures.


def _flat_frame(t, colour, background, out):
    """out[ray] = colour where the ray hit, else the background (a frame without effects)."""
    run_lanes(_flat_lanes, t, colour, background, out)


@kernel
def _flat_lanes(t, colour, background, out, taken):
    m = t.shape[0]
    while True:
        r0 = fetch_add(taken, np.int64(1)) * _PIXEL_RUN
        if r0 >= m:
            break
        for r in range(r0, min(m, r0 + _PIXEL_RUN)):
            c = colour if np.isfinite(t[r]) else background
            out[r, 0] = c[0]; out[r, 1] = c[1]; out[r, 2] = c[2]


def _depth_frame(t, lo, hi, background, rays, listed, out):
    """out[ray] = the depth mode's grey of the ray's t (40 at the nearest hit ``lo``, 220 at
    the farthest ``hi``, rounded half to even as ``np.round``), else the background: the
    depth image in one parallel pass, O(rays), no temporary arrays. The same formula as
    the arrays' version it replaced, in the same order, so the same bytes. ``listed``: only
    the rays ``rays`` (every other one a miss whose background is written already)."""
    run_lanes(_depth_lanes, t, lo, hi, background, rays, listed, out)


@kernel
def _depth_lanes(t, lo, hi, background, rays, listed, out, taken):
    span = hi - lo
    m = rays.shape[0] if listed else t.shape[0]
    while True:
        r0 = fetch_add(taken, np.int64(1)) * _PIXEL_RUN
        if r0 >= m:
            break
        for k in range(r0, min(m, r0 + _PIXEL_RUN)):
            r = rays[k] if listed else k
            x = t[r]
            if np.isfinite(x):
                g = 40.0 + 180.0 * ((x - lo) / span) if span > 0.0 else 40.0
                v = np.uint8(np.rint(g))
                out[r, 0] = v; out[r, 1] = v; out[r, 2] = v
            else:
                out[r, 0] = background[0]; out[r, 1] = background[1]; out[r, 2] = background[2]


def _heat_frame(jumps, most, heat, out):
    """out[ray] = the jumps mode's colour of the ray's jumps / most on the ``heat`` ramp,
    linearly between its anchors, rounded half to even, in one parallel pass with no
    temporary arrays (the arrays' version it replaced did the same operations in the same
    order: the same bytes). O(rays)."""
    run_lanes(_heat_lanes, jumps, most, heat, out)


@kernel
def _heat_lanes(jumps, most, heat, out, taken):
    top = heat.shape[0] - 1
    m = jumps.shape[0]
    while True:
        r0 = fetch_add(taken, np.int64(1)) * _PIXEL_RUN
        if r0 >= m:
            break
        for r in range(r0, min(m, r0 + _PIXEL_RUN)):
            v = min(max(jumps[r] / most, 0.0), 1.0) * top
            i = min(np.int64(v), top - 1)
            f = v - i
            g = 1.0 - f
            for c in range(3):
                out[r, c] = np.uint8(np.rint(heat[i, c] * g + heat[i + 1, c] * f))


_SUMMARY_CHUNK = 16384
_NO_RAYS = np.zeros(0, np.int64)


def _summary(t, jumps, depth, rays, listed):
    """(hit rays, rays that took a step, total jumps, most jumps, nearest hit t, farthest hit
    t) of a frame's rays (inf and -inf without a hit), and ``depth`` = t as float32 when it
    has a slot a ray (one sample a pixel): one pass on every thread (``_summary_lanes``),
    O(rays), then the chunks' totals in chunk order (the same figures on any split).
    ``listed``: of the rays ``rays`` only, every other one a miss without a step whose depth
    is inf already (a frame's culled rays: the same figures, integer sums and extremes in any
    order)."""
    m = rays.shape[0] if listed else t.shape[0]
    chunks = (m + _SUMMARY_CHUNK - 1) // _SUMMARY_CHUNK
    part = np.zeros((chunks, 4), np.int64)
    span = np.empty((chunks, 2))
    run_lanes(_summary_lanes, t, jumps, depth, rays, listed, part, span)
    return _summary_total(part, span)


@kernel
def _summary_lanes(t, jumps, depth, rays, listed, part, span, taken):
    """The chunks of ``_summary`` a lane takes from the counter ``taken`` (``run_lanes``): per
    chunk of _SUMMARY_CHUNK rays its counts into ``part`` and its nearest and farthest hit
    into ``span``. A serial kernel on Python threads where it was a prange: the same pass,
    for 1.5 s less cold compile (``engine.warmup``)."""
    m = rays.shape[0] if listed else t.shape[0]
    chunks = part.shape[0]
    write_depth = depth.shape[0] == t.shape[0]
    while True:
        c = fetch_add(taken, np.int64(1))
        if c >= chunks:
            break
        hit = 0
        stepped = 0
        total = 0
        most = 0
        near = np.inf
        far = -np.inf
        for k in range(c * _SUMMARY_CHUNK, min(m, (c + 1) * _SUMMARY_CHUNK)):
            r = rays[k] if listed else k
            x = t[r]
            if np.isfinite(x):
                hit += 1
                near = min(near, x)
                far = max(far, x)
            j = jumps[r]
            if j != 0:
                stepped += 1
            total += j
            most = max(most, j)
            if write_depth:
                depth[r] = x
        part[c, 0] = hit; part[c, 1] = stepped; part[c, 2] = total; part[c, 3] = most
        span[c, 0] = near; span[c, 1] = far


@kernel
def _summary_total(part, span):
    """``_summary``'s figures from its chunks' (``_summary_lanes``), in chunk order. O(chunks)."""
    hit = 0
    stepped = 0
    total = 0
    most = 0
    near = np.inf
    far = -np.inf
    for c in range(part.shape[0]):
        hit += part[c, 0]; stepped += part[c, 1]; total += part[c, 2]; most = max(most, part[c, 3])
        near = min(near, span[c, 0]); far = max(far, span[c, 1])
    return hit, stepped, total, most, near, far


def camera_grid_rays(s: Structure, cam: Camera, samples: int = 1, rays: np.ndarray | None = None):
    """The camera's primary rays in the structure's grid coordinates: origins and
    (samples*h*w, 3) directions (unit in world space, so t is a world distance), one frame
    of rays per sub-pixel position (``Camera.directions``). A perspective camera's origins
    are one shared (1, 3) row, its eye; an orthographic camera's one row a ray (its point
    on the image plane) and its directions ``forward / voxel_size`` in every row, both
    exactly what ``engine.cast`` makes of ``cam.rays()``.

    ``rays`` (int64 ray indices): only those rows are written, bit for bit the same, the others
    left unwritten (``Camera.listed_rays``), for a caller that reads no other row."""
    g = s.grid
    if rays is not None:
        return cam.listed_rays(rays, g.origin, g.voxel_size, samples)
    if cam.orthographic:
        dirs = np.empty((samples * cam.height * cam.width, 3))
        dirs[:] = cam.forward / g.voxel_size
        return cam.origins(g.origin, g.voxel_size, samples), dirs
    org = ((cam.eye - g.origin) / g.voxel_size).reshape(1, 3)
    return org, cam.directions(1.0 / g.voxel_size, samples)


#: the frame's speed-ups of the primary rays, each a switch (tests and the bench turn one off
#: to compare: the same frames, bit for bit). ``kept_tiles``: with a coarse pass, only the rays
#: of the tiles it keeps are made and listed to the cast (``kept_tiles``); the others are
#: written as misses by contiguous fills, and their rays never made.
FRAME_SPEEDUPS = {"kept_tiles": True}


@kernel
def _kept_tiles(order, bounds, tmin, tfar, group, out_order, out_bounds, out_tmin, out_tfar):
    """The tiles of a coarse pass (``camera_tiles``: tile g is rays order[bounds[g]:bounds[g + 1]])
    less those it culled (tmin inf), into the out arrays: each chunk of ``group`` consecutive
    tiles with a tile kept becomes its kept tiles, in order, then empty tiles up to ``group``
    (tmin inf, no rays), so that the cast's chunks (``cast_chunks``: ``group`` tiles a traversal
    stack) hold the same rays in the same order as before, the same answers and jumps.
    Returns (tiles, rays) written. O(tiles + kept rays), one pass."""
    ntiles = bounds.shape[0] - 1
    k = 0
    s = 0
    out_bounds[0] = 0
    for c0 in range(0, ntiles, group):
        c1 = min(ntiles, c0 + group)
        kept = False
        for g in range(c0, c1):
            kept = kept or tmin[g] != np.inf  # the cast's test of a culled tile, negated
        if not kept:
            continue
        for g in range(c0, c1):
            if tmin[g] != np.inf:
                for j in range(bounds[g], bounds[g + 1]):
                    out_order[k] = order[j]
                    k += 1
                out_tmin[s] = tmin[g]
                out_tfar[s] = tfar[g]
                s += 1
                out_bounds[s] = k
        while s % group != 0:
            out_tmin[s] = np.inf
            out_tfar[s] = np.inf
            s += 1
            out_bounds[s] = k
    return s, k


def kept_tiles(tiles):
    """``tiles`` (``camera_tiles``'s) without the tiles the coarse pass culled, as
    ``_kept_tiles`` lists them: the same cast for every ray it lists, the others untouched.
    O(tiles + kept rays); 8 bytes a kept ray, 24 a tile."""
    order, bounds, tmin, tfar = tiles[:4]
    slots = -(-(len(bounds) - 1) // GROUP) * GROUP
    out_order = np.empty(len(order), np.int64)
    out_bounds = np.empty(slots + 1, np.int64)
    out_tmin = np.empty(slots)
    out_tfar = np.empty(slots)
    count, rays = _kept_tiles(order, bounds, tmin, tfar, GROUP, out_order, out_bounds, out_tmin, out_tfar)
    return (out_order[:rays], out_bounds[:count + 1], out_tmin[:count], out_tfar[:count]) + tuple(tiles[4:])


def _camera_hits(s: Structure, cam: Camera, coarse: bool, samples: int = 1, surface: str = "voxel"):
    """(hits, grid origins, grid directions, whether the coarse pass ran) of the primary rays.

    With the coarse pass and ``FRAME_SPEEDUPS["kept_tiles"]``, the rows of the origins and
    directions of rays in culled tiles are left unwritten: every pass after the cast reads
    the rays of hits only (and a hit lies in a kept tile)."""
    return _primary(s, cam, coarse, samples, surface)[:4]


def _primary(s: Structure, cam: Camera, coarse: bool, samples: int = 1, surface: str = "voxel"):
    """``_camera_hits`` and the rays that were cast, each once (None: every ray): the only
    rays of the frame that can hit, which the passes that write every pixel visit alone
    (the others' pixels get the background by contiguous copies)."""
    g = s.grid
    eye = (cam.eye - g.origin) / g.voxel_size
    tiles = camera_tiles(s, cam, eye, g.voxel_size, samples) if coarse and s.skips_empty_space else None
    if tiles is None or not FRAME_SPEEDUPS["kept_tiles"]:
        org, dirs = camera_grid_rays(s, cam, samples)
        hits = cast_grid_rays(s, org, dirs, tiles=tiles or NO_TILES, surface=surface)
        return hits, org, dirs, tiles is not None, None
    kept = kept_tiles(tiles)
    org, dirs = camera_grid_rays(s, cam, samples, rays=kept[0])
    hits = cast_grid_rays(s, org, dirs, tiles=kept, surface=surface, hits=missed_hits(dirs.shape[0]))
    return hits, org, dirs, True, kept[0]


def box_faces(hits: Hits) -> Hits:
    """``hits`` with each contour-plane face (``CONTOUR_FACE`` + the box's face, see ``Hits``)
    replaced by the box's face, the other arrays shared: the voxel answer's faces, which the
    passes after the primary rays (shading normals, launch points) read. ``hits`` itself when
    no face is a contour plane's. O(rays)."""
    plane = hits.face >= CONTOUR_FACE - 1
    if not plane.any():
        return hits
    face = np.where(plane, hits.face - CONTOUR_FACE, hits.face).astype(np.int8)
    return Hits(hits.t, hits.voxel, hits.jumps, hits.attribute, face)


def cast_camera(s: Structure, cam: Camera, coarse: bool = True, surface: str = "voxel") -> Hits:
    """First hits of the camera's primary rays (row-major from the top-left pixel, t in world
    units), as ``cast(s, *cam.rays(), surface=surface)`` gives them, bit for bit.

    ``coarse`` runs the frame's coarse pass first (``engine.coarse``): the same t, voxel,
    attribute and face for every ray, in fewer jumps, so ``jumps`` counts differ (the
    thesis's jump counts need ``coarse=False``). Structures that do not skip empty space
    (the dense array, the thesis's baseline) never use it. ``surface`` as for ``render``.
    """
    _check_pair("cast_camera", s, cam)
    check_surface(surface)
    return _camera_hits(s, cam, coarse, surface=surface)[0]


def _check_pair(what, s, cam):
    if not isinstance(s, Structure):
        raise SceneError(f"{what} needs a structure from engine.build, got {type(s).__name__}")
    if not isinstance(cam, Camera):
        raise CameraError(f"{what} needs an engine.Camera, got {type(cam).__name__}")


def _check(s, cam, mode, scene):
    _check_pair("render", s, cam)
    if mode not in MODES:
        raise SceneError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if scene is None:
        return DEFAULT_SCENE
    if not isinstance(scene, Scene):
        raise SceneError(f"scene must be an engine.Scene, got {type(scene).__name__}")
    return scene


def render(s: Structure, cam: Camera, mode: str = "shaded", scene: Scene | None = None,
           coarse: bool = True, alpha: bool = False, surface: str = "voxel") -> Frame:
    """Render a frame of structure ``s`` seen by ``cam``; see the module docstring.

    ``coarse`` as for :func:`cast_camera` (the same pixels either way; ``stats["coarse"]``
    says whether it ran, and the jumps it saved show in ``jumps_mean``).

    With ``scene.samples`` > 1 (shaded frames only) a pixel's colour is the mean of its
    samples' colours (a missed sample adds the background), its depth the nearest of its
    samples' and its jumps their sum (the traversal work spent on the pixel); the ray
    counts and jump statistics count every primary ray.

    ``alpha=True`` also gives ``Frame.alpha``, the pixel's coverage (the share of its samples
    that hit, 0 or 255 with one sample), and a partly covered pixel's colour is then the mean
    of the samples that hit only (straight alpha, for compositing; a fully covered or missed
    pixel keeps the same bytes as without it). Cost: O(rays) more.

    ``surface`` "voxel" (the default) or "contour" (see the module docstring; a structure
    without contours refuses it with a ``SurfaceError``); ``stats["surface"]`` says which.
    """
    scene = _check(s, cam, mode, scene)
    check_surface(surface)
    t0 = time.perf_counter()
    h, w = cam.height, cam.width
    samples = scene.samples if mode == "shaded" else 1
    hits, org, dirs, used_coarse, cast_rays = _primary(s, cam, coarse, samples, surface)
    t_primary = time.perf_counter() - t0
    plane = None
    if surface != "voxel":  # the shading kernels read the box's faces; the hits on a slab plane
        plane = hits.face >= CONTOUR_FACE  # launch their secondary rays from the contour hit
        hits = box_faces(hits)
    # one sample a pixel: the depth image is the rays' t as float32, written by the same pass
    depth = np.empty(len(hits) if samples == 1 else 0, np.float32)
    listed = cast_rays is not None
    if listed:
        depth.fill(np.inf)  # (the culled rays' depth: the listed rays' is written below)
    with parallel_section():
        hit_rays, stepped, jump_sum, jump_max, t_near, t_far = _summary(
            hits.t, hits.jumps, depth, cast_rays if listed else _NO_RAYS, listed)
    rays = dict.fromkeys(RAY_KINDS, 0)
    rays["primary"] = int(len(hits))
    secondary_jumps = dict.fromkeys(RAY_KINDS[1:], 0)
    effects: list[str] = []
    bg = np.array(scene.background, dtype=np.uint8)
    rgb = np.empty((h * w, 3), dtype=np.uint8)
    passes = [p.name for p in enabled(scene)] if mode == "shaded" else []
    # a depth, normals or jumps frame, and a one-sample frame of no effect or of the fused
    # Lambert kernel's passes only, is written whole by one kernel; the other paths start
    # from the background (a broadcast fill of 3-byte pixels costs ~1.5 ms a 640x480 frame)
    # (a one-sample frame of secondary passes is written whole by ``shade``: composes_frame)
    composed = mode == "shaded" and samples == 1 and bool(hit_rays) and composes_frame(scene)
    one_pass = (mode == "shaded" and samples == 1 and bool(hit_rays) and set(passes) <= FUSED_PASSES
                or mode in ("depth", "normals", "jumps") or composed)
    if not one_pass:
        fill_pixels(rgb, bg)
    jumps = hits.jumps  # per pixel: one ray a pixel, or its samples' (below)
    if mode == "depth":
        if listed:
            fill_pixels(rgb, bg)
        with parallel_section():
            _depth_frame(hits.t, t_near, t_far, bg, cast_rays if listed else _NO_RAYS, listed, rgb)
    elif mode == "normals":
        normals_frame(s, hits, dirs, bg, rgb, rays=cast_rays)
    elif mode == "jumps":
        with parallel_section():
            _heat_frame(hits.jumps, float(max(1, jump_max)), _HEAT, rgb)
    elif hit_rays:
        effects = passes
        if one_pass and not effects:
            flat = np.clip(np.round(np.asarray(scene.color, dtype=np.float64) * float(scene.ambient)), 0, 255)
            with parallel_section():
                _flat_frame(hits.t, flat.astype(np.uint8), bg, rgb)
        elif not (one_pass and shade_frame(s, scene, cam, org, dirs, hits, bg, rgb, cast_rays)):
            if one_pass and not composed:  # the fused kernel declined after all: start from the background
                fill_pixels(rgb, bg)
            idx = _hit_indices(hits)
            if effects:
                lit, sh = shade(s, scene, cam, org, dirs, hits, idx, (bg, rgb) if composed else None,
                                surface=surface, plane=plane)
                rays.update(sh.rays)
                secondary_jumps.update(sh.jumps)
            else:  # primary only: flat albedo times the ambient term, nothing else to compute
                lit = np.broadcast_to(np.asarray(scene.color, dtype=np.float64) * float(scene.ambient),
                                      (idx.size, 3))
            if samples > 1:  # a pixel is the mean of its samples' colours, the background for a miss
                colours = np.empty((len(hits), 3))
                fill_pixels(colours, bg)
                colours[idx] = lit
                rgb[:] = np.clip(np.round(colours.reshape(samples, h * w, 3).mean(axis=0)), 0, 255).astype(np.uint8)
                if alpha:
                    _straight_colours(hits.t, colours, samples, rgb)
            elif lit is not None:  # (None: shade wrote the frame)
                rgb[idx] = np.clip(np.round(lit), 0, 255).astype(np.uint8)
    if samples > 1:
        depth = hits.t.reshape(samples, h * w).min(axis=0).astype(np.float32)
        jumps = hits.jumps.reshape(samples, h * w).sum(axis=0, dtype=np.int32)
    coverage = _coverage(hits.t, samples, h * w).reshape(h, w) if alpha else None
    seconds = time.perf_counter() - t0
    stats = {
        "rays": rays,
        "aabb_rays": int(stepped),  # rays that entered the grid (and, with the coarse pass,
        # lay in a tile it did not cull): those that took a step
        "hit_rays": int(hit_rays),
        "jumps_mean": float(jump_sum / len(hits)) if len(hits) else 0.0,
        "jumps_max": int(jump_max),
        **{f"jumps_{kind}": int(v) for kind, v in secondary_jumps.items()},
        "effects": effects,
        "samples": samples,
        "mode": mode,
        "structure": s.kind,
        "surface": surface,
        "coarse": used_coarse,
        "primary_seconds": t_primary,
        "seconds": seconds,
    }
    return Frame(rgb.reshape(h, w, 3), depth.reshape(h, w), jumps.reshape(h, w), stats, coverage)


def _coverage(t: np.ndarray, samples: int, pixels: int) -> np.ndarray:
    """(pixels,) uint8: 255 * (the pixel's samples that hit) / samples, rounded half up."""
    hit = np.isfinite(t).reshape(samples, pixels).sum(axis=0, dtype=np.int64)
    return ((510 * hit + samples) // (2 * samples)).astype(np.uint8)


def _straight_colours(t: np.ndarray, colours: np.ndarray, samples: int, rgb: np.ndarray) -> None:
    """rgb of each partly covered pixel = the mean of its hit samples' colours only, rounded
    as the full mean is (the background a missed sample adds would halo a composited edge)."""
    pixels = rgb.shape[0]
    hit = np.isfinite(t).reshape(samples, pixels)
    k = hit.sum(axis=0)
    part = np.flatnonzero((k > 0) & (k < samples))
    if part.size:
        c = colours.reshape(samples, pixels, 3)[:, part]
        sums = np.where(hit[:, part, None], c, 0.0).sum(axis=0)
        rgb[part] = np.clip(np.round(sums / k[part, None]), 0, 255).astype(np.uint8)
