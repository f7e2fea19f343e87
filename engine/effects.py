"""A shaded frame's effects as a table of passes.

Each :class:`Pass` says when it runs (a predicate on the scene), what it does (a function
of the frame's :class:`Shading` state), which ray counter it feeds, how many rays per hit
pixel it may cast at most (what a service budgets before rendering), and which scene
fields it reads under which request parameter names. ``engine.render`` runs the passes
of the table in order and nothing else; the service derives its parameter names, its
``X-Rays-*`` headers and its ray budget from the same table. A new effect is a scene
field, a pass function and a row here.

Where secondary rays start (``Scene.secondary_origin``):

- ``"face"``, the exact answer for the voxel geometry: on the face the primary ray entered
  the hit voxel through (that coordinate set to the face plane, not computed), "just after"
  it (``exclusive``), so a ray can neither hit its own voxel nor skip the neighbour across
  the face; shadow rays only where that face looks at the light, AO rays over the face's
  hemisphere. On a curved surface the voxel staircase really blocks many of them: dots of
  shadow acne on lit surfaces and concentric AO bands, true of the voxels, not of the
  surface they stand for.
- ``"offset"`` (the default), a picture of that surface: rays start ``LIFT`` = 1 voxel off the
  entry face along the bisector of the smooth normal and the face's normal (the bisector
  always points out of the face; along the smooth normal alone, a lift around a sharp edge
  wraps under the edge's own shadow), shadow rays wherever the Lambert term is lit, AO
  rays over the smooth normal's hemisphere. That point is reached by a probe, an exact
  walk of that 1 voxel from the face (the ``offset_origins`` pass, counter ``origin``);
  where the probe hits a voxel the rays start on the face as in ``"face"`` instead. So the
  light reaching a hit is checked along a polyline of exact walks, face -> lifted point
  -> light, and a closed wall of voxels, one voxel thin or more, still blocks it: lifting
  removes self-shadowing but cannot leak light.

Both are deterministic and the same in every structure (they read only the hits, the
normals and exact casts).

On the contour surface (``render(..., surface="contour")``) every secondary ray (probe, shadow,
AO) is traced against the contours, and a hit on its voxel's slab plane (a *plane row*: the ray
entered the slab after the box) launches from the contour hit P = o + t d itself, inside the
box, its face normal the plane's outward normal (the slab's n turned to the eye: the smooth
normal, bit for bit), so ``"offset"`` lifts it 1 voxel along that normal and ``"face"`` takes
that hemisphere and casts every lit shadow ray (no face to test against the light). A hit at
its box's face (the ray already in the slab) launches from the face as a voxel hit does.
Why that is exact: box ∩ slab is convex and P lies on its supporting plane, so a ray from P
that points out of the plane meets its own piece at t = 0 only, where a rounding of o + t d
may or may not report a hit; so such a ray (``Shading._leave_own_piece``) starts where it
leaves its box instead (the exit plane's coordinate set exactly, the others clamped into the
box), exclusive, its tmax shortened by the part skipped. Inside the box it skips nothing: any
other voxel's piece lies in that voxel's box, met at the exit at most, where the cast tests it
from t = 0. A ray that points into its slab (only with smooth normals off) keeps P and its own
piece, a level wide at least, stops it. So a light's path is still an exact walk against the
contours end to end, and since every point of the mesh lies in some voxel's box ∩ slab, a
closed wall lets no light through. What is left: the contours' own bumps (a neighbour's slab
standing above the hit's plane, a probe stopped by it leaves the rays on the surface, where
they may graze it): 0.12 % of the lit pixels on the test sphere at 128; the study measures
the acne and AO against the mesh.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numba import prange

from ._numba import (SHARE_PART, inline, kernel, local_buffer, local_floats, parallel_kernel, parallel_section,
                     run_lanes, take_run)
from .cast import cast_grid_rays
from .coarse import LightView, light_end, light_view
from .normals import NONE, decode as decode_normal
from .aosample import ao_basis, ao_direction
from .window import ao_occlusion, cast_window_rays

#: values of Scene.secondary_origin (see the module docstring), the default first
SECONDARY_ORIGINS = ("offset", "face")
#: how far the "offset" origins are lifted off the entry face, in voxels
LIFT = 1.0
#: largest AO blur radius (pixels): a (2r + 1)^2 window per hit pixel
MAX_AO_BLUR = 8
#: the secondary rays' speed-ups, each a switch that changes no answer, only the work (the
#: tests and the study's ablation turn them off): ``light_view``, a directional light's
#: shadow rays end past the nearest block of their tile of the light's view (``LightView``);
#: ``fused_launch``, the offset origins' launch points, face normals and lift directions in
#: one parallel pass (``_launch_rows``) instead of NumPy's temporaries, the same bits;
#: ``view_cache``, that light view kept on the structure across frames (``coarse.light_view``)
#: instead of projecting its blocks again every frame; ``fused_rays``, the hits' G-buffer
#: rows, the probe, shadow and AO rays' origins, directions and ends, and what their hits
#: say, gathered and scattered by kernels that index the rows themselves (``_gather_hits``,
#: ``_probe_rays``, ``_lift_rows``, ``_shadow_rays``, ``_ao_rays``, ``_ao_share``) instead of
#: NumPy's fancy indexing of (rows, 3) arrays and a copy a launch group; ``fused_compose``, a
#: one-sample frame's ambient, occlusion and light terms composed and rounded straight into
#: the frame's bytes, misses' background included (``_compose_frame``), instead of NumPy's
#: temporaries, a fill of the frame and a scatter of the rounded hits; ``ao_window``, the AO
#: rays walked through dense occupancy windows of their origins' blocks of cells
#: (``engine.window``) instead of the structure, the structure casting only the rays that
#: leave their window (a voxel frame's), or also those that reach an occupied cell, whose
#: slab decides (a contour frame's lifted rows; its rays from a face stay with the structure)
SECONDARY_SPEEDUPS = {"light_view": True, "fused_launch": True, "view_cache": True, "fused_rays": True,
                      "fused_compose": True, "ao_window": True}

# Measured and not taken (issue 27; one thread, CPU time, median of 5, bunny 512^3, 640x480,
# Camera.framing, octree and k3tree; a host at load 2-11): an any-hit trace pays only at hits,
# and 0.7 % of the AO rays (637,456) and 1.3 % of the sun's shadow rays (39,339) hit: at most
# about 1 % of those casts. Starting a pixel's AO rays from the deepest node holding all its
# segments is what the path resume already gives (a ray that never leaves that box never
# climbs above it); keeping the whole entry path across the pixel's rays (a copy on the
# chunk's stack, restored at each start) took the AO casts 160 -> 182 ms (octree), 166 -> 168
# (k3tree). Casting the AO pass's pixels in 8x8 tiles: AO frames 0.91-1.05x, worse in 3 of 4
# (both cameras); one origin row a pixel read by its k rays instead of k copies: 0.99-1.00x.
# The AO cast is 160-180 ms of a 207-230 ms frame, 4.8 steps and 250-370 ns a ray, and the
# dense array's unit walk takes 203 ns on the same rays: the walk's steps, not the trees'
# descents, are the cost. What paid (``ao_window``, ``engine.window``): the same unit walk in
# a window of the origins' block that fits the L1 cache, its rays' reachable boxes tested
# before any step (68 % of them settled so) and the rays made in its kernel (none written
# out): 13 cells at about 8 ns a step and 65 ns a ray to start (its directions' cos, sin and
# sqrt included), against 4.8 node steps at about 50 ns.


class Shading:
    """What the passes of one frame share: the hit pixels' G-buffer rows and the terms so far.

    Rows are the hit primary rays only (``idx`` into the frame's rays). Normals and launch
    points are computed on first use, so a frame whose passes never need them never
    computes them. Counters: ``rays[kind]`` and ``jumps[kind]`` per secondary ray kind.
    """

    def __init__(self, structure, scene, cam, org, dirs_all, hits, idx, gather=True, surface="voxel",
                 plane=None):
        self.structure = structure
        self.surface = surface  # what the secondary rays hit: the frame's surface
        # per frame ray: its contour hit lies on its voxel's slab plane, not on its box's face
        # (``contour_plane``); None in a voxel frame
        self._plane_all = plane
        self._plane_rows = self._plane_normals = self._launch_points = None
        self.scene = scene
        self.cam = cam
        self.hits = hits
        self.idx = idx
        self.dirs_all = dirs_all
        self.org = org  # (1, 3): the camera's eye; (rays, 3): each ray's own (orthographic)
        if gather:
            self.gather()
        self.rays = {kind: 0 for kind in RAY_KINDS[1:]}
        self.jumps = {kind: 0 for kind in RAY_KINDS[1:]}
        self.light_terms: list[np.ndarray] = []   # one Lambert term per light, shadows applied
        self.to_light: list[np.ndarray] = []      # per light: unit (directional) or to-light vectors
        self.occlusion = None                     # share of AO rays blocked, per hit
        self.rgb = None                           # float colours once the light terms are composed
        self.lifted = None                        # per hit: its rays start at lifted_origins
        self.lifted_origins = None                # set by the offset_origins pass
        self._normals = None
        self._axis = None
        self._points = None
        self._face_normals = None

    def gather(self):
        """The hit rows of the G-buffer as arrays of their own (the passes index them); with
        ``fused_rays`` in one parallel pass (``_gather_hits``), the same values. O(hits)."""
        if SECONDARY_SPEEDUPS["fused_rays"]:
            m = self.idx.size
            shared = self.org.shape[0] == 1
            self.dirs = np.empty((m, 3))
            self.origins = self.org if shared else np.empty((m, 3))
            self.t = np.empty(m)
            self.voxel = np.empty((m, 3), self.hits.voxel.dtype)
            self.face = np.empty(m, self.hits.face.dtype)
            _gather_hits(self.idx, np.ascontiguousarray(self.dirs_all), np.ascontiguousarray(self.org),
                         self.hits.t, self.hits.voxel, self.hits.face, self.dirs,
                         _NO_FLOATS if shared else self.origins, self.t, self.voxel, self.face)
            self.has_face = self.face >= 0
            return
        self.dirs = self.dirs_all[self.idx]
        self.origins = self.org if self.org.shape[0] == 1 else self.org[self.idx]  # the hits' ray origins
        self.t = self.hits.t[self.idx]
        self.voxel = self.hits.voxel[self.idx]
        self.face = self.hits.face[self.idx]
        self.has_face = self.face >= 0

    @property
    def grid(self):
        return self.structure.grid

    @property
    def offset(self) -> bool:
        return self.scene.secondary_origin == "offset"

    def normals(self):
        """(shading normal per hit, axis of the face the ray entered through); O(hits)."""
        if self._normals is None:
            self._normals, self._axis = hit_normals(self.structure, self.hits, self.dirs_all, self.idx,
                                                    self.scene.smooth_normals)
        return self._normals, self._axis

    @property
    def axis(self):
        if self._axis is None:  # without lights no normal is needed: the entry face's axis will do
            self._axis = np.maximum(self.face, 0).astype(np.int64)
        return self._axis

    def points(self):
        """Hit points with the face coordinate set exactly to the entry face's plane."""
        if self._points is None:
            axis = self.axis
            p = self.origins + self.t[:, None] * self.dirs
            rows = np.arange(len(self.t))
            neg = self.dirs[rows, axis] < 0
            p[rows, axis] = self.voxel[rows, axis] + neg  # lower face if entered moving +, upper if -
            self._points = p
        return self._points

    def face_normals(self):
        """Unit normal of each hit's entry face, towards the side the primary ray came from
        (a contour hit on its slab's plane: that plane's, ``plane_normals``)."""
        if self._face_normals is None:
            rows = np.arange(len(self.t))
            f = np.zeros((len(self.t), 3))
            f[rows, self.axis] = np.where(self.dirs[rows, self.axis] > 0, -1.0, 1.0)
            if self.plane_rows is not None:
                f[self.plane_rows] = self.plane_normals()
            self._face_normals = f
        return self._face_normals

    # -- contour hits on a slab's plane (``surface="contour"``; see the module docstring) --------

    @property
    def plane_rows(self):
        """Hit rows whose contour hit lies on its voxel's slab plane (inside the box, entered
        after it), or None when there are none (every voxel frame). O(hits) once."""
        if self._plane_all is not None:
            rows = np.flatnonzero(self._plane_all[self.idx])
            self._plane_all = None
            self._plane_rows = rows if rows.size else None
        return self._plane_rows

    def plane_normals(self):
        """(plane rows, 3): the slab's n of each plane row's voxel (the stored normal as
        decoded, the very bits the smooth shading normal has), turned against the primary ray:
        the outward normal of the slab plane the ray hit. O(plane rows)."""
        if self._plane_normals is None:
            rows = self.plane_rows
            out = np.empty((rows.size, 3))
            _plane_normals(self.structure.normal_codes, self.hits.attribute, self.idx, rows, self.dirs, out)
            self._plane_normals = out
        return self._plane_normals

    def launch_points(self):
        """Where this frame's secondary rays leave the surface: ``points`` (the entry face's
        plane) but for a plane row, its contour hit o + t d itself (inside its voxel's box)."""
        if self._launch_points is None:
            p = self.points()
            rows = self.plane_rows
            if rows is not None:
                p = p.copy()
                o = self.origins if self.origins.shape[0] == 1 else self.origins[rows]
                p[rows] = o + self.t[rows, None] * self.dirs[rows]
            self._launch_points = p
        return self._launch_points

    def _leave_own_piece(self, origins, directions, tmax, rows):
        """Rays from plane rows' contour hits (exclusive ones, from ``launch_points``) that
        point out of their slab plane start instead where they leave their voxel's box, that
        coordinate set to the box's plane (the others clamped into the box), and end as far
        along as before (tmax less the part skipped): box ∩ slab is convex and the ray leaves
        it at t = 0 through its supporting plane, so inside the box it meets nothing (another
        voxel's piece lies in its own box, met at the exit at most, which the cast from there
        tests at t = 0), while its own piece, met at t = 0 only, is a hit a rounding of o + t d
        may or may not report. A ray into its own slab keeps its origin: its own piece blocks
        it, as it should. (origins, tmax); O(rays)."""
        where = np.flatnonzero(self._is_plane()[rows])
        if not where.size:
            return origins, tmax
        pr = np.searchsorted(self.plane_rows, rows[where])
        d = directions[where]
        out = np.einsum("ij,ij->i", self.plane_normals()[pr], d) > 0
        where, pr, d = where[out], pr[out], d[out]
        if not where.size:
            return origins, tmax
        o = origins[where]
        v = self.voxel[rows[where]].astype(np.float64)
        plane = v + (d > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = np.where(d != 0, (plane - o) / d, np.inf)
        axis = np.argmin(ts, axis=1)
        k = np.arange(where.size)
        s = np.maximum(ts[k, axis], 0.0)
        q = np.clip(o + s[:, None] * d, v, v + 1.0)
        q[k, axis] = plane[k, axis]
        origins = np.array(origins, dtype=np.float64, copy=True)
        origins[where] = q
        m = directions.shape[0]
        tm = np.full(m, np.inf) if tmax is None else np.array(np.broadcast_to(tmax, (m,)), dtype=np.float64)
        tm[where] = tm[where] - s
        return origins, tm

    def _is_plane(self):
        mask = np.zeros(len(self.t), bool)
        mask[self.plane_rows] = True
        return mask

    def launches(self, rows):
        """The hit rows ``rows`` as groups (rows, origins, exclusive) that start their rays alike:
        the lifted ones at their lifted origins (from inside an empty cell: inclusive), the
        others on their entry face (exclusive; a plane row from its contour hit). Empty groups
        are left out."""
        if self.lifted is None:
            groups = [(rows, self.launch_points()[rows], True)]
        else:
            up = self.lifted[rows]
            groups = [(rows[up], self.lifted_origins[rows[up]], False),
                      (rows[~up], self.launch_points()[rows[~up]], True)]
        return [g for g in groups if g[0].size]

    def launch_rows(self, mask):
        """``launches`` of the hit rows where ``mask`` is set, for the kernels that index their
        rows themselves (``fused_rays``): groups (rows, origins of every hit, exclusive), the
        same rows in the same order."""
        if self.lifted is None:
            groups = [(np.flatnonzero(mask), self.launch_points(), True)]
        else:
            groups = [(np.flatnonzero(mask & self.lifted), self.lifted_origins, False),
                      (np.flatnonzero(mask & ~self.lifted), self.launch_points(), True)]
        return [g for g in groups if g[0].size]

    def cast(self, kind, origins, directions, tmax, exclusive=True, rows=None):
        """Secondary rays of counter ``kind``; ``exclusive`` for rays leaving a face (``rows``:
        each ray's hit row, for the rays of plane rows: ``_leave_own_piece``)."""
        if exclusive and rows is not None and self.plane_rows is not None:
            origins, tmax = self._leave_own_piece(origins, directions, tmax, rows)
        return self.trace(kind, origins, directions, tmax, exclusive)

    def trace(self, kind, origins, directions, tmax, exclusive):
        """``cast``'s rays as they are traced (origins and tmax final): what the bench records."""
        origins = np.ascontiguousarray(origins)
        directions = np.ascontiguousarray(directions)
        h = None
        if kind == "ao" and SECONDARY_SPEEDUPS["ao_window"] and self.surface == "voxel":
            h = cast_window_rays(self.structure, origins, directions, exclusive, tmax)
        if h is None:
            h = cast_grid_rays(self.structure, origins, directions, exclusive=exclusive, tmax=tmax,
                               surface=self.surface)
        self.rays[kind] += int(len(h))
        self.jumps[kind] += int(h.jumps.sum())
        return h


@dataclass(frozen=True)
class Pass:
    """One effect of a shaded frame (see the module docstring)."""

    name: str                                   # as in Frame.stats["effects"] and X-Effects
    runs: Callable[[object], bool]              # the scene asks for it
    run: Callable[[Shading], None] | None       # None: a switch another pass reads (smooth normals)
    params: dict = field(default_factory=dict)  # request parameter -> Scene field it sets
    rays: str | None = None                     # the ray counter it feeds, if it casts rays
    ray_title: str | None = None                # that counter as a header shows it (X-Rays-AO)
    rays_per_hit: Callable[[object], int] = lambda scene: 0  # upper bound, for budgets
    doc: str = ""
    stage: str = "light"                        # "light": before the terms are composed; "post": after


# -- the passes ----------------------------------------------------------------------------

def _light_in_grid(lt, sh: Shading) -> tuple[bool, np.ndarray]:
    """(is a point light, its position in grid coordinates or the unit vector towards it)."""
    if lt.position is not None:
        return True, (np.asarray(lt.position) - sh.grid.origin) / sh.grid.voxel_size
    toward = -np.asarray(lt.direction if lt.direction is not None else sh.cam.forward, dtype=np.float64)
    return False, toward / np.linalg.norm(toward)


def _lambert(sh: Shading) -> None:
    n, axis = sh.normals()
    for lt in sh.scene.lights:
        point, v = _light_in_grid(lt, sh)
        if point:
            to_light = v[None, :] - sh.points()
            dist = np.linalg.norm(to_light, axis=1)
            unit = to_light / np.maximum(dist, 1e-300)[:, None]
        else:
            unit = np.broadcast_to(v, (len(sh.t), 3))
            to_light = unit
        sh.to_light.append(to_light)
        sh.light_terms.append(np.clip(np.einsum("ij,ij->i", n, unit), 0.0, None) * lt.intensity)


def _shadowed_lights(scene):
    return [i for i, lt in enumerate(scene.lights) if lt.shadows]


def _ao_runs(scene) -> bool:
    return scene.ao_samples > 0 and scene.ambient > 0


def _offset_runs(scene) -> bool:
    return scene.secondary_origin == "offset" and (bool(_shadowed_lights(scene)) or _ao_runs(scene))


def _offset_origins(sh: Shading) -> None:
    """Lift the launch point of every hit that will cast secondary rays LIFT voxels off its
    entry face along the bisector of the smooth and face normals, where a probe (an exact
    walk of that segment, from the face) finds it free; see the module docstring."""
    n, _ = sh.normals()
    if SECONDARY_SPEEDUPS["fused_launch"] and sh._points is None and sh._face_normals is None:
        b = _launch(sh, n)
    else:
        b = _bisectors(n, sh.face_normals())
    need = sh.has_face.copy()
    if not _ao_runs(sh.scene):  # shadows only: where some shadowed light's term is lit
        lit = np.zeros(len(sh.t), bool)
        for i in _shadowed_lights(sh.scene):
            lit |= sh.light_terms[i] > 0
        need &= lit
    rows = np.flatnonzero(need)
    sh.lifted = np.zeros(len(sh.t), bool)
    if SECONDARY_SPEEDUPS["fused_rays"]:
        points = sh.launch_points()
        o = np.empty((rows.size, 3))
        d = np.empty((rows.size, 3))
        t = np.zeros(0)
        if rows.size:
            _probe_rays(rows, points, b, o, d)
            t = sh.cast("origin", o, d, LIFT, rows=rows).t
        sh.lifted_origins = np.empty_like(points)
        _lift_rows(rows, t, points, b, LIFT, sh.lifted, sh.lifted_origins)
        return
    sh.lifted_origins = sh.launch_points().copy()
    if rows.size:
        h = sh.cast("origin", sh.launch_points()[rows], b[rows], LIFT, rows=rows)
        up = rows[~np.isfinite(h.t)]
        sh.lifted[up] = True
        sh.lifted_origins[up] += LIFT * b[up]


def _bisectors(n, f):
    """Unit bisectors of the smooth normals n and the face normals f (f where n = -f)."""
    b = n + f
    length = np.linalg.norm(b, axis=1)
    return np.where(length[:, None] > 0, b / np.maximum(length, 1e-300)[:, None], f)  # n = -f: the face's


def _launch(sh: Shading, n) -> np.ndarray:
    """The hits' launch points and face normals (``Shading.points``, ``face_normals``, set on
    ``sh``) and their lift bisectors (returned), by ``_launch_rows``: the same float64
    operations as those methods and ``_bisectors``, one pass, no temporaries. O(hits)."""
    m = len(sh.t)
    points = np.empty((m, 3))
    faces = np.empty((m, 3))
    b = np.empty((m, 3))
    with parallel_section():
        _launch_rows(np.ascontiguousarray(sh.origins), sh.t, sh.dirs, sh.voxel, sh.axis, n, points, faces, b)
    sh._points = points
    rows = sh.plane_rows
    if rows is not None:  # their plane's normal, and its bisector as ``_bisectors`` makes it
        faces[rows] = sh.plane_normals()
        b[rows] = _bisectors(n[rows], faces[rows])
    sh._face_normals = faces
    return b


@parallel_kernel
def _launch_rows(origins, t, dirs, voxel, axis, n, points, faces, b):
    """Per hit i: points[i] = origin + t d with the entry axis's coordinate set to its face
    plane (``Shading.points``), faces[i] its face normal against the ray
    (``Shading.face_normals``), b[i] the unit bisector of n[i] and that normal
    (``_bisectors``): NumPy's operations in NumPy's order (n + f, the norm's squares summed
    left to right, the division by max(norm, 1e-300); the face normal where the norm is 0).
    ``origins`` one (1, 3) shared origin or one a hit."""
    shared = origins.shape[0] == 1
    for i in prange(t.shape[0]):
        q = np.int64(0) if shared else np.int64(i)  # (an int literal and the loop's index unify to float)
        a = axis[i]
        ti = t[i]
        d0 = dirs[i, 0]; d1 = dirs[i, 1]; d2 = dirs[i, 2]
        p0 = origins[q, 0] + ti * d0
        p1 = origins[q, 1] + ti * d1
        p2 = origins[q, 2] + ti * d2
        da = d0 if a == 0 else (d1 if a == 1 else d2)
        plane = np.float64(np.int64(voxel[i, a]) + (1 if da < 0 else 0))  # lower face if entered moving +
        fa = -1.0 if da > 0 else 1.0
        f0 = fa if a == 0 else 0.0
        f1 = fa if a == 1 else 0.0
        f2 = fa if a == 2 else 0.0
        points[i, 0] = plane if a == 0 else p0
        points[i, 1] = plane if a == 1 else p1
        points[i, 2] = plane if a == 2 else p2
        faces[i, 0] = f0; faces[i, 1] = f1; faces[i, 2] = f2
        b0 = n[i, 0] + f0; b1 = n[i, 1] + f1; b2 = n[i, 2] + f2
        length = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        if length > 0:
            den = max(length, 1e-300)
            b[i, 0] = b0 / den; b[i, 1] = b1 / den; b[i, 2] = b2 / den
        else:
            b[i, 0] = f0; b[i, 1] = f1; b[i, 2] = f2


def _shadows(sh: Shading) -> None:
    """A light's term is kept where it reaches the hit, 0 where a voxel blocks it; a ray that
    started inside a voxel stays lit. Rays are cast only where the term is lit (elsewhere
    the answer is 0 either way) and, from the exact faces, only where the entry face looks
    at the light (a face turned away is in its own voxel's shadow)."""
    grid = sh.grid
    rows_all = np.arange(len(sh.t))
    for i in _shadowed_lights(sh.scene):
        lt = sh.scene.lights[i]
        to_light = sh.to_light[i]
        cast = sh.has_face & (sh.light_terms[i] > 0)
        if not sh.offset:
            axis = sh.axis
            towards = to_light[rows_all, axis] * sh.dirs[rows_all, axis] < 0  # towards the ray's side
            if sh.plane_rows is not None:  # on a slab's plane, not a face: the cast itself says
                towards[sh.plane_rows] = True
            cast &= towards
        vis = np.where(sh.has_face, 0.0, 1.0)
        view = None
        if (lt.position is None and SECONDARY_SPEEDUPS["light_view"] and sh.structure.skips_empty_space
                and cast.any()):
            toward = _light_in_grid(lt, sh)[1]
            view = (light_view(sh.structure, toward) if SECONDARY_SPEEDUPS["view_cache"]
                    else LightView(sh.structure, toward))
        if SECONDARY_SPEEDUPS["fused_rays"]:
            point, vec = _light_in_grid(lt, sh)
            for rows, src, exclusive in sh.launch_rows(cast):
                o = np.empty((rows.size, 3))
                d = np.empty((rows.size, 3))
                ends = np.empty(rows.size if view is not None else 0)
                v = view if view is not None else _NO_VIEW
                _shadow_rays(rows, src, point, vec, view is not None, v.origin, v.f, v.r, v.u, v.lens, v.w, v.h,
                             v.tiles_x, v.near, v.margin, o, d, ends)
                tmax = 1.0 if point else (ends if view is not None else None)
                vis[rows] = ~np.isfinite(sh.cast("shadow", o, d, tmax, exclusive, rows=rows).t)
            sh.light_terms[i] = sh.light_terms[i] * vis
            continue
        for rows, origins, exclusive in sh.launches(np.flatnonzero(cast)):
            if lt.position is not None:  # towards the light from where the ray starts, up to it
                lpos = (np.asarray(lt.position) - grid.origin) / grid.voxel_size
                h = sh.cast("shadow", origins, lpos[None, :] - origins, 1.0, exclusive, rows=rows)
            else:  # to the grid's edge, or past the nearest block of the ray's tile of the light's view
                h = sh.cast("shadow", origins, to_light[rows], None if view is None else view.ends(origins),
                            exclusive, rows=rows)
            vis[rows] = ~np.isfinite(h.t)
        sh.light_terms[i] = sh.light_terms[i] * vis


def _ambient_occlusion(sh: Shading) -> None:
    """Share of ao_samples cosine-weighted hemisphere rays blocked within ao_radius.

    The hemisphere is the smooth normal's (offset origins) or the entry face's (exact
    faces). Directions are a rank-1 lattice of the unit square (stratified in both
    coordinates for any count) shifted per pixel by a hash of the ray's index and the
    scene's seed (Cranley-Patterson rotation): converges faster than independent samples,
    with no pattern repeated across the image, and the same in every structure and run.
    """
    scene = sh.scene
    occ = np.zeros(len(sh.t))
    k = scene.ao_samples
    normals = sh.normals()[0] if sh.offset else sh.face_normals()
    if SECONDARY_SPEEDUPS["fused_rays"]:
        for rows, src, exclusive in sh.launch_rows(sh.has_face):
            # contour frames: the lifted rows only (a ray from a face leaves its own piece of
            # slab first, ``Shading.cast``); a ray that reaches an occupied cell is the structure's
            if SECONDARY_SPEEDUPS["ao_window"] and (sh.surface == "voxel" or not exclusive):
                with parallel_section():
                    done = ao_occlusion(sh.structure, src, normals, rows, sh.idx, k, np.uint64(scene.seed),
                                        exclusive, float(scene.ao_radius), occ, contour=sh.surface != "voxel")
                if done is not None:
                    back, ask, confirmed, window_jumps = done
                    sh.rays["ao"] += int(rows.size * k - np.count_nonzero(ask))
                    sh.jumps["ao"] += window_jumps
                    if back.size:
                        _ao_cast(sh, src, normals, rows[back], exclusive, occ, ask, confirmed)
                    continue
            _ao_cast(sh, src, normals, rows, exclusive, occ)
        sh.occlusion = occ
        return
    for rows, origins, exclusive in sh.launches(np.flatnonzero(sh.has_face)):
        o = np.empty((rows.size * k, 3))
        d = np.empty((rows.size * k, 3))
        keys = sh.idx[rows]
        with parallel_section():
            _ao_rays(origins, np.ascontiguousarray(normals[rows]), np.arange(rows.size), keys, k,
                     np.uint64(scene.seed), o, d)
        h = sh.cast("ao", o, d, float(scene.ao_radius), exclusive, rows=np.repeat(rows, k))
        occ[rows] = np.isfinite(h.t).reshape(rows.size, k).mean(axis=1)
    sh.occlusion = occ


def _ao_blur(sh: Shading) -> None:
    """Occlusion averaged over the pixel's neighbours on the same surface (see _blur_occlusion)."""
    n, _ = sh.normals()
    h, w = sh.cam.height, sh.cam.width
    layer = np.full(len(sh.dirs_all), -1, np.int64)  # frame ray -> its hit row
    layer[sh.idx] = np.arange(len(sh.idx))
    out = np.empty(len(sh.t))
    with parallel_section():
        _blur_occlusion(sh.occlusion, sh.idx, layer, h, w, sh.points(), n, int(sh.scene.ao_blur), out)
    sh.occlusion = out


def _fog(sh: Shading) -> None:
    density, fog_rgb = sh.scene.fog
    grid = sh.grid
    f = np.exp(-density * sh.t / (grid.resolution * grid.voxel_size))[:, None]
    sh.rgb = sh.rgb * f + np.asarray(fog_rgb, dtype=np.float64)[None, :] * (1.0 - f)


PASSES: tuple[Pass, ...] = (
    Pass("lambert", lambda sc: bool(sc.lights), _lambert,
         doc="Lambert term of every light (directional, point or the headlight)"),
    Pass("smooth_normals",
         lambda sc: sc.smooth_normals and (bool(sc.lights) or (_ao_runs(sc) and sc.secondary_origin == "offset")),
         None, params={"smooth": "smooth_normals"},
         doc="the lights (and the AO hemisphere of offset origins) read the stored per-voxel normals "
             "instead of the entry face's"),
    Pass("offset_origins", _offset_runs, _offset_origins,
         params={"secondary_origin": "secondary_origin"}, rays="origin", ray_title="Origin",
         rays_per_hit=lambda sc: 1,
         doc="one probe ray per hit pixel that casts secondary rays: lifts their origin 1 voxel "
             "off the surface (secondary_origin=offset, the default)"),
    Pass("shadows", lambda sc: bool(_shadowed_lights(sc)), _shadows,
         params={"secondary_origin": "secondary_origin"}, rays="shadow", ray_title="Shadow",
         rays_per_hit=lambda sc: len(_shadowed_lights(sc)),
         doc="one shadow ray per lit hit pixel and light with shadows"),
    Pass("ao", _ao_runs, _ambient_occlusion,
         params={"ao": "ao_samples", "ao_radius": "ao_radius", "secondary_origin": "secondary_origin"},
         rays="ao", ray_title="AO",
         rays_per_hit=lambda sc: sc.ao_samples if sc.ambient > 0 else 0,
         doc="ambient-occlusion rays: ao per hit pixel"),
    Pass("ao_blur", lambda sc: _ao_runs(sc) and sc.ao_blur > 0, _ao_blur, params={"ao_blur": "ao_blur"},
         doc="occlusion averaged over the neighbouring pixels of the same surface (depth and normal aware)"),
    Pass("fog", lambda sc: sc.fog is not None and sc.fog[0] > 0, _fog, params={"fog": "fog"},
         stage="post", doc="exponential fog towards the fog colour"),
)

#: ray counters of a frame: the camera's, then each pass's, in table order
RAY_KINDS: tuple[str, ...] = ("primary",) + tuple(p.rays for p in PASSES if p.rays)
#: the same counters as headers title them (X-Rays-Primary, X-Rays-Origin, X-Rays-Shadow, X-Rays-AO)
RAY_TITLES: dict[str, str] = {"primary": "Primary", **{p.rays: p.ray_title for p in PASSES if p.rays}}


def enabled(scene) -> tuple[Pass, ...]:
    """The passes a shaded frame of ``scene`` runs, in order."""
    return tuple(p for p in PASSES if p.runs(scene))


def rays_per_hit(scene) -> dict[str, int]:
    """Upper bound of the secondary rays per hit primary ray, by counter, of a shaded frame."""
    out = {kind: 0 for kind in RAY_KINDS[1:]}
    for p in enabled(scene):
        if p.rays:
            out[p.rays] += int(p.rays_per_hit(scene))
    return out


#: the passes the fused kernel below computes in one go (lights without shadows)
FUSED_PASSES = frozenset({"lambert", "smooth_normals"})


def composes_frame(scene) -> bool:
    """Whether ``shade`` writes a one-sample frame of ``scene`` itself when given the frame
    (``fused_compose``): scenes with secondary passes (the fused Lambert kernel writes the
    others, ``shade_frame``) and no post pass (fog)."""
    names = {p.name for p in enabled(scene)}
    return (SECONDARY_SPEEDUPS["fused_compose"] and not names <= FUSED_PASSES
            and not any(p.stage == "post" for p in enabled(scene)))


def shade(structure, scene, cam, org, dirs, hits, idx, frame=None,
          fused: bool = True, surface: str = "voxel", plane=None) -> tuple[np.ndarray | None, Shading]:
    """Float colours (hits, 3), unrounded, of the hit rays under the scene's enabled passes.

    ``frame`` = (background, rgb), for a one-sample frame whose scene ``composes_frame``:
    the colours are then rounded straight into ``rgb`` ((rays, 3) uint8, every pixel: the
    background for a miss) as ``render`` rounds them, and None is returned for them.

    A scene whose passes are only the lights' Lambert terms (the default headlight, any
    lights without shadows) is shaded by one fused parallel kernel doing the same float64
    operations in the same order as the passes, so the colours are bit-identical (the
    tests compare both, ``fused=False``): no per-pass NumPy temporaries for the common frame.
    """
    sh = Shading(structure, scene, cam, org, dirs, hits, idx, gather=not fused, surface=surface, plane=plane)
    passes = enabled(scene)
    if fused and {p.name for p in passes} <= FUSED_PASSES:
        return _fused_lambert(sh), sh
    if fused:
        sh.gather()
    for p in passes:
        if p.stage == "light" and p.run is not None:
            p.run(sh)
    if frame is not None and composes_frame(scene):
        background, rgb = frame
        terms = np.stack(sh.light_terms) if sh.light_terms else np.zeros((0, len(sh.t)))
        _compose_frame(sh.idx, terms, _NO_SHARE if sh.occlusion is None else sh.occlusion,
                       float(scene.ambient), np.asarray(scene.color, dtype=np.float64),
                       np.asarray(background, dtype=np.uint8), rgb)
        return None, sh
    ambient = np.full(len(sh.t), float(scene.ambient))
    if sh.occlusion is not None:
        ambient *= 1.0 - sh.occlusion
    light = np.zeros(len(sh.t))
    for term in sh.light_terms:  # in light order, as a sum written by hand would add them
        light += term
    shade_ = np.clip(ambient + (1.0 - scene.ambient) * light, 0.0, 1.0)
    sh.rgb = np.asarray(scene.color, dtype=np.float64)[None, :] * shade_[:, None]
    for p in passes:
        if p.stage == "post" and p.run is not None:
            p.run(sh)
    return sh.rgb, sh


# -- the glue's kernels (``fused_rays``, ``fused_compose``) -----------------------------------
#
# Each does what the NumPy lines of the switched-off path do, the same float64 operations in
# the same order, in one pass over the rows it is given, reading the full arrays through the
# rows itself: no (rows, 3) temporary a fancy index makes, no copy a launch group. They are
# serial kernels: a few hundred microseconds a frame of memory-bound work each (bunny, 640x480,
# one thread: 0.2-0.8 ms), while their parallel versions cost 4.5 s more of cold compile
# (6.9 s against 2.4 s of CPU for the six, measured) and a thread launch each.

_NO_SHARE = np.zeros(0)


class _NoView:
    """What ``_shadow_rays`` reads of a light view when there is none (never read)."""
    origin = f = r = u = np.zeros(3)
    lens = np.zeros(4)
    w = h = tiles_x = 0
    near = np.zeros(0)
    margin = 0.0


_NO_VIEW = _NoView()


@kernel
def _gather_hits(idx, dirs_all, org_all, t_all, voxel_all, face_all, dirs, origins, t, voxel, face):
    """The rows idx of the frame's G-buffer (``Shading.gather``): dirs, t, voxel, face and, when
    ``origins`` has rows (an orthographic frame's), the origins. O(hits)."""
    per_ray = origins.shape[0] > 0
    for i in range(idx.shape[0]):
        r = idx[i]
        dirs[i, 0] = dirs_all[r, 0]; dirs[i, 1] = dirs_all[r, 1]; dirs[i, 2] = dirs_all[r, 2]
        t[i] = t_all[r]
        voxel[i, 0] = voxel_all[r, 0]; voxel[i, 1] = voxel_all[r, 1]; voxel[i, 2] = voxel_all[r, 2]
        face[i] = face_all[r]
        if per_ray:
            origins[i, 0] = org_all[r, 0]; origins[i, 1] = org_all[r, 1]; origins[i, 2] = org_all[r, 2]


@kernel
def _plane_normals(codes, attr, idx, rows, dirs, out):
    """out[j] = the decoded normal of hit row rows[j]'s voxel (frame ray idx[rows[j]]), negated
    where it points along the ray's direction dirs[rows[j]] (as ``_shading_normal_of`` turns
    it). O(rows)."""
    for j in range(rows.shape[0]):
        i = rows[j]
        nx, ny, nz = decode_normal(codes[attr[idx[i]]])
        flip = nx * dirs[i, 0] + ny * dirs[i, 1] + nz * dirs[i, 2] > 0.0
        out[j, 0] = -nx if flip else nx
        out[j, 1] = -ny if flip else ny
        out[j, 2] = -nz if flip else nz


@kernel
def _probe_rays(rows, points, b, o, d):
    """The probes of hits ``rows``: from their launch points along their bisectors. O(rows)."""
    for j in range(rows.shape[0]):
        r = rows[j]
        for c in range(3):
            o[j, c] = points[r, c]
            d[j, c] = b[r, c]


@kernel
def _lift_rows(rows, t, points, b, lift, lifted, out):
    """out = the launch points, each probe of ``rows`` that hit nothing (t[j] = inf) lifted by
    ``lift`` along its bisector (out[r] = points[r] + lift b[r], lifted[r] set). O(hits)."""
    for i in range(points.shape[0]):
        out[i, 0] = points[i, 0]; out[i, 1] = points[i, 1]; out[i, 2] = points[i, 2]
    for j in range(rows.shape[0]):
        if not np.isfinite(t[j]):
            r = rows[j]
            lifted[r] = True
            for c in range(3):
                out[r, c] = points[r, c] + lift * b[r, c]


@kernel
def _shadow_rays(rows, src, point, vec, has_view, origin, f, r, u, lens, w, h, tiles_x, near, margin, o, d, ends):
    """The shadow rays of hits ``rows`` from src[row]: towards the light position ``vec`` (up
    to it: d = vec - o) for a point light, else along the unit ``vec``, with their ends in the
    light's view (``coarse.light_end``) when ``has_view``. O(rows)."""
    for j in range(rows.shape[0]):
        q = rows[j]
        o0 = src[q, 0]; o1 = src[q, 1]; o2 = src[q, 2]
        o[j, 0] = o0; o[j, 1] = o1; o[j, 2] = o2
        if point:
            d[j, 0] = vec[0] - o0; d[j, 1] = vec[1] - o1; d[j, 2] = vec[2] - o2
        else:
            d[j, 0] = vec[0]; d[j, 1] = vec[1]; d[j, 2] = vec[2]
            if has_view:
                ends[j] = light_end(o0, o1, o2, origin, f, r, u, lens, w, h, tiles_x, near, margin)


def _ao_cast(sh: Shading, src, normals, rows, exclusive, occ, ask=None, confirmed=None) -> None:
    """occ[row] for hit rows ``rows``: their k AO rays each (``_ao_rays``) cast by the structure,
    the share that hit (``_ao_share``). With ``ask`` ((rows, k), from
    ``engine.window.ao_occlusion``) only the rays it marks, those their windows could not
    answer, are cast, and the share is (the hits the window confirmed + theirs) / k: the same
    count, so the same share, as the casts of every ray. O(rows k) to make the rows' rays, then
    their casts."""
    scene = sh.scene
    k = scene.ao_samples
    o = np.empty((rows.size * k, 3))
    d = np.empty((rows.size * k, 3))
    with parallel_section():
        _ao_rays(src, normals, rows, sh.idx, k, np.uint64(scene.seed), o, d)
    if ask is None:
        h = sh.cast("ao", o, d, float(scene.ao_radius), exclusive, rows=np.repeat(rows, k))
        _ao_share(h.t, rows, k, occ)
        return
    pick = np.flatnonzero(ask.reshape(-1))
    h = sh.cast("ao", o[pick], d[pick], float(scene.ao_radius), exclusive, rows=np.repeat(rows, k)[pick])
    hits = confirmed + np.bincount(pick[np.isfinite(h.t)] // k, minlength=rows.size)
    occ[rows] = hits.astype(np.float64) / k


@kernel
def _ao_share(t, rows, k, occ):
    """occ[rows[i]] = the share of AO rays i k .. i k + k - 1 that hit (t finite). O(rays)."""
    for i in range(rows.shape[0]):
        hit = 0
        for j in range(i * k, i * k + k):
            hit += 1 if np.isfinite(t[j]) else 0
        occ[rows[i]] = np.float64(hit) / k


@kernel
def _compose_frame(idx, terms, occ, ambient, color, background, rgb):
    """A one-sample frame's bytes: the background, then each hit idx[i]'s colour, ``shade``'s
    composition (ambient times 1 - occlusion, plus 1 - ambient times the lights' terms summed
    in light order, clipped to [0, 1], times the colour) rounded as ``render`` rounds (half
    to even, clipped to 0..255). O(rays)."""
    for p in range(rgb.shape[0]):
        rgb[p, 0] = background[0]; rgb[p, 1] = background[1]; rgb[p, 2] = background[2]
    occluded = occ.shape[0] > 0
    for i in range(idx.shape[0]):
        a = ambient * (1.0 - occ[i]) if occluded else ambient
        light = 0.0
        for j in range(terms.shape[0]):
            light += terms[j, i]
        v = min(max(a + (1.0 - ambient) * light, 0.0), 1.0)
        for c in range(3):
            # x + 2**52 rounds x to an integer, half to even: np.round's result for 0 <= x < 2**52
            x = (color[c] * v + 4503599627370496.0) - 4503599627370496.0
            rgb[idx[i], c] = np.uint8(min(max(x, 0.0), 255.0))


# -- AO directions and blur ------------------------------------------------------------------

@parallel_kernel
def _ao_rays(origins, normals, rows, keys, k, seed, out_o, out_d):
    """k cosine-weighted directions about normals[r] for each r = rows[i], from origins[r],
    as rays i k .. i k + k - 1.

    Sample j of a row is the lattice point ((j + 1/2)/k, j * golden) shifted by the row's
    two hashed offsets (of keys[i], its ray index, and the seed), wrapped to [0, 1)^2 and
    mapped to the hemisphere by Malley's method (uniform disc, lifted): the density is
    cos(theta)/pi. The tangent frame is Duff et al.'s (2017) orthonormal basis (no
    normalisation, no special case but the sign of n_z).
    """
    for i in prange(rows.shape[0]):
        row = rows[i]
        nx = normals[row, 0]; ny = normals[row, 1]; nz = normals[row, 2]
        a, b, t1x, t1y, t1z, t2x, t2y, t2z = ao_basis(keys[row], seed, nx, ny, nz)
        for j in range(k):
            q = i * k + j
            dx, dy, dz = ao_direction(j, k, a, b, t1x, t1y, t1z, t2x, t2y, t2z, nx, ny, nz)
            out_d[q, 0] = dx; out_d[q, 1] = dy; out_d[q, 2] = dz
            out_o[q, 0] = origins[row, 0]; out_o[q, 1] = origins[row, 1]; out_o[q, 2] = origins[row, 2]


@parallel_kernel
def _blur_occlusion(occ, idx, row_of, h, w, points, normals, radius, out):
    """Joint bilateral filter of the occlusion over each hit's (2r+1)^2 pixel window.

    A neighbour of the same frame layer (anti-aliased frames keep one layer per sample)
    weighs by a Gaussian of its pixel distance (sigma = r/2), by how far it lies off the
    hit's tangent plane (Gaussian, sigma = 1 voxel: across a depth step it vanishes) and
    by the agreement of normals (cos^8, 0 when they face apart), so occlusion is shared
    along a surface but not across its silhouettes and creases.
    """
    m = h * w
    inv2s2 = 2.0 / (radius * radius)  # 1 / (2 sigma^2), sigma = r/2
    for i in prange(idx.shape[0]):
        r0 = idx[i]
        base = (r0 // m) * m
        y0 = (r0 - base) // w
        x0 = (r0 - base) - y0 * w
        px = points[i, 0]; py = points[i, 1]; pz = points[i, 2]
        nx = normals[i, 0]; ny = normals[i, 1]; nz = normals[i, 2]
        acc = 0.0
        wsum = 0.0
        for y in range(max(0, y0 - radius), min(h, y0 + radius + 1)):
            for x in range(max(0, x0 - radius), min(w, x0 + radius + 1)):
                j = row_of[base + y * w + x]
                if j < 0:
                    continue
                c = nx * normals[j, 0] + ny * normals[j, 1] + nz * normals[j, 2]
                if c <= 0.0:
                    continue
                c2 = c * c
                c4 = c2 * c2
                off = ((points[j, 0] - px) * nx + (points[j, 1] - py) * ny + (points[j, 2] - pz) * nz)
                d2 = (y - y0) * (y - y0) + (x - x0) * (x - x0)
                wt = math.exp(-d2 * inv2s2 - off * off * 0.5) * c4 * c4
                acc += wt * occ[j]
                wsum += wt
        out[i] = acc / wsum  # the hit itself weighs exp(0) * 1 = 1: never empty


# -- the fused Lambert-only pass ------------------------------------------------------------

def _fused_lights(sh: Shading):
    """(kinds, vectors, powers, ambient, colour) of the scene, its lights in grid space, as
    ``_shade`` takes them: kind 0 is a unit direction towards the light, 1 a position."""
    lights = sh.scene.lights
    kinds = np.zeros(len(lights), np.int64)
    vec = np.zeros((len(lights), 3))
    power = np.zeros(len(lights))
    for i, lt in enumerate(lights):
        point, vec[i] = _light_in_grid(lt, sh)
        kinds[i] = int(point)
        power[i] = lt.intensity
    return kinds, vec, power, float(sh.scene.ambient), np.asarray(sh.scene.color, dtype=np.float64)


def _fused_lambert(sh: Shading) -> np.ndarray:
    """_lambert then the composition of ``shade``, for lights without shadows, in one kernel."""
    out = np.empty((sh.idx.size, 3))
    _shade(LAMBERT_HITS, sh.structure, sh.hits, sh.dirs_all, sh.org, sh.idx, sh.scene.smooth_normals,
           _fused_lights(sh), colours=out)
    return out


def shade_frame(structure, scene, cam, org, dirs, hits, background, rgb, rays=None) -> bool:
    """Shade a one-sample frame straight into ``rgb`` ((rays, 3) uint8): the background for a
    miss, the rounded colour for a hit, when the scene's passes are the fused kernel's
    (lights without shadows); else write nothing and return False.

    The same bytes as ``shade`` followed by ``render``'s rounding and clipping (tests), with
    no per-hit gather and no temporaries: one pass over the frame's rays. ``rays`` (int64):
    the only rays that can hit (a frame's kept tiles'), each listed once: the pass visits
    those, after the background is written by contiguous copies (``fill_pixels``).
    """
    if not {p.name for p in enabled(scene)} <= FUSED_PASSES:
        return False
    sh = Shading(structure, scene, cam, org, dirs, hits, np.zeros(0, np.int64), gather=False)
    _shade(LAMBERT_FRAME, structure, hits, dirs, org, _NO_ROWS, scene.smooth_normals, _fused_lights(sh),
           background=background, rgb=rgb, rays=rays)
    return True


def normals_frame(s, hits, dirs, background, out, rays=None) -> None:
    """The ``normals`` mode's pixels of a frame's rays into ``out`` (rays, 3) uint8: each hit's
    smooth normal as a colour, the background elsewhere. O(rays), one parallel pass; ``rays``
    as for ``shade_frame``."""
    _shade(NORMALS_FRAME, s, hits, dirs, _NO_ORIGIN, _NO_ROWS, True, _NO_LIGHTS, background=background, rgb=out,
           rays=rays)


def fill_pixels(out, colour) -> None:
    """out[:] = colour for a C-contiguous (pixels, 3) ``out`` (the frame's uint8 pixels, or an
    anti-aliased frame's float colours), by contiguous copies that double the part written
    (numpy's broadcast of a 3-byte pixel into every row took 2.1 ms a 640x480 frame, this
    0.05 ms; into 4 samples' float colours 6.4 ms, this 2.8 ms). O(pixels)."""
    if not out.flags.c_contiguous:  # (a reshape would copy: the fill would be lost)
        out[:] = colour
        return
    flat = out.reshape(-1)
    if flat.size == 0:
        return
    flat[:3] = np.asarray(colour).reshape(3)  # converted as ``out[:] = colour`` converts it
    done = 3
    while done < flat.size:
        k = min(done, flat.size - done)
        flat[done:done + k] = flat[:k]
        done += k


def hit_normals(s, hits, dirs, idx, smooth=True):
    """(normals, entry axes) of hit pixels ``idx``: the shading passes (the ``normals`` mode writes
    its pixels from the same normals directly: ``normals_frame``)."""
    n = np.empty((idx.size, 3))
    axis = np.empty(idx.size, np.int64)
    _shade(NORMALS_HITS, s, hits, dirs, _NO_ORIGIN, idx, smooth, _NO_LIGHTS, normals=n, axes=axis)
    return n, axis


#: what a call of ``_shade_blocks`` computes: the colours of a whole frame's pixels (``rgb``,
#: the background for a miss) by the Lambert terms or as the normals mode's colours, or for
#: the hit rays ``idx`` their unrounded Lambert colours (``colours``) or their shading
#: normals and entry axes (``normals``, ``axes``)
LAMBERT_FRAME, NORMALS_FRAME, LAMBERT_HITS, NORMALS_HITS = 0, 1, 2, 3

# what a call leaves empty
_NO_CODES = np.full(1, NONE, np.uint32)
_NO_ROWS = np.zeros(0, np.int64)
_NO_ORIGIN = np.zeros((1, 3))
_NO_LIGHTS = (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), 0.0, np.zeros(3))
_NO_BYTES = np.zeros((0, 3), np.uint8)
_NO_FLOATS = np.zeros((0, 3))
_NO_AXES = np.zeros(0, np.int64)


def _shade(what, structure, hits, dirs, org, idx, smooth, lights, background=(0, 0, 0), rgb=_NO_BYTES,
           colours=_NO_FLOATS, normals=_NO_FLOATS, axes=_NO_AXES, rays=None):
    """Run ``_shade_blocks`` (its outputs as keywords, the others left empty). ``lights``:
    (kinds, vectors, powers, ambient, colour), from ``_fused_lights``. The
    kernel reads a normal code for every ray of a block, misses too (then drops it): a
    structure without voxels lends it one NONE code. ``rays`` (a frame kind): the rays the
    kernel visits, the background written first here (``shade_frame``)."""
    codes = structure.normal_codes if structure.normal_codes.size else _NO_CODES
    kinds, vec, power, ambient, color = lights
    listed = rays is not None
    if listed:
        fill_pixels(rgb, background)
        idx = np.ascontiguousarray(rays, dtype=np.int64)
    run_lanes(_shade_blocks, what, codes, hits.attribute, hits.face, hits.t, hits.voxel, dirs,
              np.ascontiguousarray(org, dtype=np.float64).reshape(-1, 3),
              idx, listed, bool(smooth), kinds, vec, power, ambient, color,
              np.asarray(background, dtype=np.float64), rgb, colours, normals, axes)


# -- the shading kernel ----------------------------------------------------------------------
#
# ``_shade_blocks`` works through its rays in blocks of SHADE_BLOCK: first a loop that gathers
# the block's rows and normal codes (``_block_rows``; with that gather inside it, the loop
# after it stays scalar), then loops with no branches over the block (``_block_normals``,
# ``_block_lights``) that LLVM vectorises (AVX-512 here: 8 rays an instruction), their scratch
# on the stack (``local_floats``: LLVM knows it aliases no argument). Measured against the
# scalar loop per ray it replaced, the same bytes (bunny 512^3, k3tree, two threads, a thesis
# pose with 78 % of the pixels hits, and the framing camera with 13 %):
# - the Lambert frame, 640x480: 1.78 -> 0.88 ms, framing 0.44 -> 0.31 ms; 1920x1080 (out of
#   the 32 MiB cache): 11.9 -> 8.3 ms (one run of four 10.9), framing 2.5 -> 2.3 ms;
# - the normals mode, 640x480: 1.34 -> 0.73 ms, framing the same; 1920x1080: 8.9 -> 7.2 ms
#   (one run of four 9.6), framing 1.9 -> 2.0 ms;
# - the Lambert colours of the hits (anti-aliased frames): 1.16 -> 0.80 ms; with 4 samples a
#   pixel (1.2 M rays, out of the cache) 4.7 -> 5.0-5.1 ms; the hits' normals of the passes
#   (shadows, AO): 0.72 -> 0.78 ms, with 4 samples 3.0 -> 5.2-5.5 ms: the scalar loop's loads
#   overlap its arithmetic, the blocks' loops do one and then the other. Whole frames with 4
#   samples, Lambert or shadowed: 0.98-1.00x; shadowed with 1 sample 0.92-1.07x over four
#   runs (the contenders' order swapped: 0.92, 0.91, 1.07, 1.03);
# - shading the misses too, not compacted: 1.10-1.17 ms whatever the share of hits
#   (framing 1.1 ms); blocks of 64 or 1024 rays: 0.98-1.0x and 0.8-1.0x of 256; software
#   prefetch of the next block: 0.85-0.98x at 1920x1080; the four kinds in four kernels of
#   their own instead of ``what`` tested per block: the same, but the hits' normals 1.1-1.2x
#   faster.
#
# The threads share the blocks out (``take_run``): a hit costs several times a miss, and a
# prange's static halves kept one thread waiting while the other shaded the half with more
# of the model. Measured (same frames, the framing camera and 3 thesis poses, the scalar
# loop): a frame's time beyond its cast was 1.46-1.84x shorter on two threads than on one
# with the halves, 1.62-1.93x with the shared blocks.

#: rays a block of the shading kernels (the length of their vectorised loops); a lane takes
#: runs of at least 4 blocks
SHADE_BLOCK = 256


@inline
def _block_rows(codes, attr, t, idx, indexed, compact, lo, hi, row, code):
    """The block's rays into ``row`` and their voxels' normal codes into ``code``; returns
    their count. ``indexed``: the rays idx[lo:hi], else the frame's rays lo..hi; ``compact``:
    their hits only (compacted: a miss is written, then overwritten), else all (hits)."""
    count = 0
    for k in range(lo, hi):
        r = idx[k] if indexed else k
        ai = attr[r]
        row[count] = r
        code[count] = np.int64(codes[ai if ai >= 0 else 0])  # a miss's attribute is -1
        count += 1 if not compact else (1 if np.isfinite(t[r]) else 0)
    return count


@inline
def _block_normals(dirs, face, row, code, count, smooth, nx, ny, nz, axis):
    """Shading normal and entry axis of the block's rays (``_shading_normal_of``)."""
    for i in range(count):
        r = row[i]
        x, y, z, a = _shading_normal_of(dirs[r, 0], dirs[r, 1], dirs[r, 2], face[r], code[i], smooth)
        nx[i] = x; ny[i] = y; nz[i] = z; axis[i] = a


@inline
def _block_lights(t, voxel, dirs, org, kinds, vec, power, row, count, nx, ny, nz, axis, light):
    """light[i] = the sum of the lights' Lambert terms of the block's ray i, in light order;
    ``org`` the rays' one shared origin (1, 3) or one a ray (an orthographic frame's)."""
    for i in range(count):
        light[i] = 0.0
    per_ray = org.shape[0] > 1
    for j in range(kinds.shape[0]):
        pw = power[j]
        if kinds[j] == 1:  # two loops, each with a constant ``point``
            for i in range(count):
                r = row[i]
                q = r if per_ray else 0
                light[i] += _light_term(nx[i], ny[i], nz[i], axis[i], t[r], dirs[r, 0], dirs[r, 1], dirs[r, 2],
                                        voxel[r, 0], voxel[r, 1], voxel[r, 2], org[q, 0], org[q, 1], org[q, 2],
                                        vec, j, True, pw)
        else:
            for i in range(count):
                light[i] += _light_term(nx[i], ny[i], nz[i], 0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0, vec, j,
                                        False, pw)


@inline
def _light_term(nx, ny, nz, a, t, d0, d1, d2, v0, v1, v2, o0, o1, o2, vec, j, point, power):
    """Lambert term of light j (``point``: a position, else a unit direction towards it) at the
    hit of a ray (origin o, direction d, distance t, voxel v, entry axis a) with shading
    normal n: the float64 operations of the Lambert pass, in its order. Selects, no branches
    but ``point``."""
    if point:
        # the launch point: the hit with the entry face's coordinate set to its plane
        p0 = o0 + t * d0
        p1 = o1 + t * d1
        p2 = o2 + t * d2
        da = d0 if a == 0 else (d1 if a == 1 else d2)
        va = v0 if a == 0 else (v1 if a == 1 else v2)
        fp = va + (1.0 if da < 0 else 0.0)
        p0 = fp if a == 0 else p0
        p1 = fp if a == 1 else p1
        p2 = fp if a == 2 else p2
        ux = vec[j, 0] - p0; uy = vec[j, 1] - p1; uz = vec[j, 2] - p2
        dist = max(math.sqrt(ux * ux + uy * uy + uz * uz), 1e-300)
        ux = ux / dist; uy = uy / dist; uz = uz / dist
    else:
        ux = vec[j, 0]; uy = vec[j, 1]; uz = vec[j, 2]
    lam = nx * ux + ny * uy + nz * uz
    return (lam if lam > 0.0 else 0.0) * power


@inline
def _clipped_shade(ambient, light):
    """``shade``'s composition of the ambient term and the lights' sum, clipped to [0, 1]."""
    v = ambient + (1.0 - ambient) * light
    return min(max(v, 0.0), 1.0)


@kernel
def _shade_blocks(what, codes, attr, face, t, voxel, dirs, org, idx, listed, smooth, kinds, vec, power, ambient,
                  color, background, rgb, colours, normals, axes, taken):
    """What ``what`` says (``LAMBERT_FRAME``...), by blocks of rays: the frame's rays for the
    frame kinds (``listed``: only those of ``idx``, the background already written), those of
    ``idx`` for the hit kinds. Frame bytes are rounded as ``render`` rounds. One lane of
    ``run_lanes``: the blocks taken from ``taken`` (serial, like the casts: a prange here cost
    its parallel lowering's compile). O(rays) or O(len(idx)); stack scratch only."""
    hit_kind = what == LAMBERT_HITS or what == NORMALS_HITS
    indexed = hit_kind or listed
    lit = what == LAMBERT_FRAME or what == LAMBERT_HITS
    m = idx.shape[0] if indexed else t.shape[0]
    blocks = (m + SHADE_BLOCK - 1) // SHADE_BLOCK
    row = local_buffer(SHADE_BLOCK); code = local_buffer(SHADE_BLOCK); axis = local_buffer(SHADE_BLOCK)
    nx = local_floats(SHADE_BLOCK); ny = local_floats(SHADE_BLOCK); nz = local_floats(SHADE_BLOCK)
    light = local_floats(SHADE_BLOCK)
    end = 0  # where this lane's last run ended
    while True:
        first, end = take_run(taken, blocks, 4, SHARE_PART, end)
        if first >= end:  # none left
            break
        for b in range(first, end):
            lo = b * SHADE_BLOCK
            hi = min(m, lo + SHADE_BLOCK)
            count = _block_rows(codes, attr, t, idx, indexed, not hit_kind, lo, hi, row, code)
            _block_normals(dirs, face, row, code, count, smooth, nx, ny, nz, axis)
            if lit:
                _block_lights(t, voxel, dirs, org, kinds, vec, power, row, count, nx, ny, nz, axis, light)
            if not indexed:  # (listed: the caller wrote the background)
                for r in range(lo, hi):
                    for c in range(3):
                        rgb[r, c] = np.uint8(background[c])
            if what == LAMBERT_FRAME:
                for i in range(count):
                    v = _clipped_shade(ambient, light[i])
                    for c in range(3):  # np.round (half to even), np.clip(0, 255), then uint8, as render does
                        x = min(max(color[c] * v, 0.0), 255.0)
                        # x + 2**52 rounds x to an integer, half to even (IEEE round to nearest):
                        # np.round's result for 0 <= x < 2**52, without a library call
                        rgb[row[i], c] = np.uint8(np.int64((x + 4503599627370496.0) - 4503599627370496.0))
            elif what == NORMALS_FRAME:
                for i in range(count):
                    r = row[i]
                    rgb[r, 0] = np.uint8(np.rint((nx[i] * 0.5 + 0.5) * 255))
                    rgb[r, 1] = np.uint8(np.rint((ny[i] * 0.5 + 0.5) * 255))
                    rgb[r, 2] = np.uint8(np.rint((nz[i] * 0.5 + 0.5) * 255))
            elif what == LAMBERT_HITS:
                for i in range(count):
                    v = _clipped_shade(ambient, light[i])
                    for c in range(3):
                        colours[lo + i, c] = color[c] * v
            else:
                for i in range(count):
                    normals[lo + i, 0] = nx[i]; normals[lo + i, 1] = ny[i]; normals[lo + i, 2] = nz[i]
                    axes[lo + i] = axis[i]


@inline
def _shading_normal_of(d0, d1, d2, face, code, smooth):
    """(nx, ny, nz, entry axis) of a hit of a ray of direction d that entered its voxel
    through the face of axis ``face`` (-1: it started inside), facing the viewer (two-sided
    lighting).

    The voxel's normal (decoded from its 32-bit ``code``) when ``smooth`` and it does not
    vanish; else the normal of the face the ray entered through (the dominant axis if it
    started inside). Selects only, no branches, so that the loops over a block vectorise.
    """
    a = np.int64(face)
    dom = np.int64(1) if abs(d1) > abs(d0) else np.int64(0)
    dom = np.int64(2) if abs(d2) > abs(d1 if dom == 1 else d0) else dom
    a = dom if a < 0 else a
    # the entry face's normal, against the ray
    f = -1.0 if (d0 if a == 0 else (d1 if a == 1 else d2)) > 0.0 else 1.0
    nx, ny, nz = decode_normal(code)
    stored = smooth & ((nx != 0.0) | (ny != 0.0) | (nz != 0.0))  # & and |, not and/or: no branches
    nx = nx if stored else (f if a == 0 else 0.0)
    ny = ny if stored else (f if a == 1 else 0.0)
    nz = nz if stored else (f if a == 2 else 0.0)
    flip = nx * d0 + ny * d1 + nz * d2 > 0.0
    return (-nx if flip else nx), (-ny if flip else ny), (-nz if flip else nz), a
