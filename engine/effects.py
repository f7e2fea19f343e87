"""A shaded frame's effects as a table of passes.

Each :class:`Pass` says when it runs (a predicate on the scene), what it does (a function
of the frame's :class:`Shading` state), which ray counter it feeds, how many rays per hit
pixel it may cast at most (what a service budgets before rendering), and which scene
fields it reads under which request parameter names. ``engine.render`` runs the passes
of the table in order and nothing else; the service derives its parameter names, its
``X-Rays-*`` headers and its ray budget from the same table. A new effect is a scene
field, a pass function and a row here.

Secondary rays leave the hit voxel exactly on the face the primary ray entered it
through (that coordinate is set to the face plane, not computed), and start "just
after" their origin (``exclusive``), so they can neither hit their own voxel nor skip the
neighbour across the face: they are traversed by the same exact DDA as primary rays.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numba import prange

from ._numba import parallel_kernel, parallel_section
from .cast import cast_grid_rays


class Shading:
    """What the passes of one frame share: the hit pixels' G-buffer rows and the terms so far.

    Rows are the hit pixels only (``idx`` into the frame). Normals and launch points are
    computed on first use, so a frame whose passes never need them never computes them.
    Counters: ``rays[kind]`` and ``jumps[kind]`` per secondary ray kind.
    """

    def __init__(self, structure, scene, cam, org, dirs_all, hits, idx):
        self.structure = structure
        self.scene = scene
        self.cam = cam
        self.hits = hits
        self.idx = idx
        self.dirs_all = dirs_all
        self.org = org
        self.dirs = dirs_all[idx]
        self.t = hits.t[idx]
        self.voxel = hits.voxel[idx]
        self.face = hits.face[idx]
        self.has_face = self.face >= 0
        self.rays = {kind: 0 for kind in RAY_KINDS[1:]}
        self.jumps = {kind: 0 for kind in RAY_KINDS[1:]}
        self.light_terms: list[np.ndarray] = []   # one Lambert term per light, shadows applied
        self.to_light: list[np.ndarray] = []      # per light: unit (directional) or to-light vectors
        self.occlusion = None                     # share of AO rays blocked, per hit
        self.rgb = None                           # float colours once the light terms are composed
        self._normals = None
        self._axis = None
        self._points = None

    @property
    def grid(self):
        return self.structure.grid

    def normals(self):
        """(shading normal per hit, axis of the face the ray entered through); O(hits)."""
        if self._normals is None:
            self._normals, self._axis = _normals(self.structure, self.hits, self.dirs_all, self.idx,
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
            p = self.org + self.t[:, None] * self.dirs
            rows = np.arange(len(self.t))
            neg = self.dirs[rows, axis] < 0
            p[rows, axis] = self.voxel[rows, axis] + neg  # lower face if entered moving +, upper if -
            self._points = p
        return self._points

    def cast(self, kind, origins, directions, tmax):
        """Secondary rays of counter ``kind`` (exclusive, from the launch points)."""
        h = cast_grid_rays(self.structure, np.ascontiguousarray(origins), np.ascontiguousarray(directions),
                           exclusive=True, tmax=tmax)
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

def _lambert(sh: Shading) -> None:
    n, axis = sh.normals()
    grid = sh.grid
    for lt in sh.scene.lights:
        if lt.position is not None:
            lpos = (np.asarray(lt.position) - grid.origin) / grid.voxel_size
            to_light = lpos[None, :] - sh.points()
            dist = np.linalg.norm(to_light, axis=1)
            unit = to_light / np.maximum(dist, 1e-300)[:, None]
        else:
            toward = -np.asarray(lt.direction if lt.direction is not None else sh.cam.forward,
                                 dtype=np.float64)
            unit = np.broadcast_to(toward / np.linalg.norm(toward), (len(sh.t), 3))
            to_light = unit
        sh.to_light.append(to_light)
        sh.light_terms.append(np.clip(np.einsum("ij,ij->i", n, unit), 0.0, None) * lt.intensity)


def _shadows(sh: Shading) -> None:
    """A light's term is kept where it reaches the hit, 0 where a voxel blocks it (or the hit
    voxel's entry face looks away from it); a ray that started inside a voxel stays lit."""
    axis = sh.axis
    rows = np.arange(len(sh.t))
    points = sh.points()
    for i, lt in enumerate(sh.scene.lights):
        if not lt.shadows:
            continue
        to_light = sh.to_light[i]
        outward = to_light[rows, axis] * sh.dirs[rows, axis] < 0  # towards the side the ray came from
        vis = np.where(sh.has_face, 0.0, 1.0)
        cast_rows = np.flatnonzero(sh.has_face & outward)
        if cast_rows.size:
            h = sh.cast("shadow", points[cast_rows], to_light[cast_rows],
                        1.0 if lt.position is not None else None)
            vis[cast_rows] = ~np.isfinite(h.t)
        sh.light_terms[i] = sh.light_terms[i] * vis


def _ambient_occlusion(sh: Shading) -> None:
    """Share of cosine-weighted hemisphere rays (about the entry face) blocked within ao_radius."""
    scene = sh.scene
    occ = np.zeros(len(sh.t))
    rows = np.flatnonzero(sh.has_face)
    k = scene.ao_samples
    if rows.size:
        rng = np.random.default_rng([scene.seed, int(sh.idx[0]), len(sh.idx)])
        u1 = rng.random((rows.size, k))
        u2 = rng.random((rows.size, k))
        r = np.sqrt(u1)
        phi = 2.0 * np.pi * u2
        a = sh.axis[rows]
        sign = -np.sign(sh.dirs[rows, a])
        d = np.empty((rows.size, k, 3))
        sel = np.arange(rows.size)
        d[sel, :, a] = (sign[:, None] * np.sqrt(1.0 - u1))
        d[sel, :, (a + 1) % 3] = r * np.cos(phi)
        d[sel, :, (a + 2) % 3] = r * np.sin(phi)
        o = np.repeat(sh.points()[rows], k, axis=0)
        h = sh.cast("ao", o, d.reshape(-1, 3), float(scene.ao_radius))
        occ[rows] = np.isfinite(h.t).reshape(rows.size, k).mean(axis=1)
    sh.occlusion = occ


def _fog(sh: Shading) -> None:
    density, fog_rgb = sh.scene.fog
    grid = sh.grid
    f = np.exp(-density * sh.t / (grid.resolution * grid.voxel_size))[:, None]
    sh.rgb = sh.rgb * f + np.asarray(fog_rgb, dtype=np.float64)[None, :] * (1.0 - f)


PASSES: tuple[Pass, ...] = (
    Pass("lambert", lambda sc: bool(sc.lights), _lambert,
         doc="Lambert term of every light (directional, point or the headlight)"),
    Pass("smooth_normals", lambda sc: bool(sc.lights) and sc.smooth_normals, None,
         params={"smooth": "smooth_normals"},
         doc="the lights read the stored per-voxel normals instead of the entry face's"),
    Pass("shadows", lambda sc: any(l.shadows for l in sc.lights), _shadows,
         rays="shadow", ray_title="Shadow",
         rays_per_hit=lambda sc: sum(1 for l in sc.lights if l.shadows),
         doc="one shadow ray per lit hit pixel and light with shadows"),
    Pass("ao", lambda sc: sc.ao_samples > 0 and sc.ambient > 0, _ambient_occlusion,
         params={"ao": "ao_samples", "ao_radius": "ao_radius"}, rays="ao", ray_title="AO",
         rays_per_hit=lambda sc: sc.ao_samples if sc.ambient > 0 else 0,
         doc="ambient-occlusion rays: ao per hit pixel"),
    Pass("fog", lambda sc: sc.fog is not None and sc.fog[0] > 0, _fog, params={"fog": "fog"},
         stage="post", doc="exponential fog towards the fog colour"),
)

#: ray counters of a frame: the camera's, then each pass's, in table order
RAY_KINDS: tuple[str, ...] = ("primary",) + tuple(p.rays for p in PASSES if p.rays)
#: the same counters as headers title them (X-Rays-Primary, X-Rays-Shadow, X-Rays-AO)
RAY_TITLES: dict[str, str] = {"primary": "Primary", **{p.rays: p.ray_title for p in PASSES if p.rays}}


def enabled(scene) -> tuple[Pass, ...]:
    """The passes a shaded frame of ``scene`` runs, in order."""
    return tuple(p for p in PASSES if p.runs(scene))


def rays_per_hit(scene) -> dict[str, int]:
    """Upper bound of the secondary rays per hit pixel, by counter, of a shaded frame."""
    out = {kind: 0 for kind in RAY_KINDS[1:]}
    for p in enabled(scene):
        if p.rays:
            out[p.rays] += int(p.rays_per_hit(scene))
    return out


def shade(structure, scene, cam, org, dirs, hits, idx) -> tuple[np.ndarray, Shading]:
    """Colours (hits, 3) uint8 of the hit pixels under the scene's enabled passes."""
    sh = Shading(structure, scene, cam, org, dirs, hits, idx)
    passes = enabled(scene)
    for p in passes:
        if p.stage == "light" and p.run is not None:
            p.run(sh)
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
    return np.clip(np.round(sh.rgb), 0, 255).astype(np.uint8), sh


# -- shading normals -------------------------------------------------------------------------

@parallel_kernel
def _hit_normals(normals, attr, face, dirs, idx, smooth, out_n, out_axis):
    """Shading normal of each hit pixel idx[i], facing the viewer (two-sided lighting).

    The stored per-voxel normal when ``smooth`` and it does not vanish; else the normal
    of the face the ray entered through (the dominant axis if it started inside).
    """
    for i in prange(idx.shape[0]):
        r = idx[i]
        a = np.int64(face[r])
        if a < 0:
            a = 0
            if abs(dirs[r, 1]) > abs(dirs[r, a]):
                a = 1
            if abs(dirs[r, 2]) > abs(dirs[r, a]):
                a = 2
        out_axis[i] = a
        nx = 0.0; ny = 0.0; nz = 0.0
        k = attr[r]
        if smooth:
            nx = np.float64(normals[k, 0]); ny = np.float64(normals[k, 1]); nz = np.float64(normals[k, 2])
        if nx == 0.0 and ny == 0.0 and nz == 0.0:
            v = -1.0 if dirs[r, a] > 0.0 else 1.0
            if a == 0:
                nx = v
            elif a == 1:
                ny = v
            else:
                nz = v
        if nx * dirs[r, 0] + ny * dirs[r, 1] + nz * dirs[r, 2] > 0.0:
            nx = -nx; ny = -ny; nz = -nz
        out_n[i, 0] = nx; out_n[i, 1] = ny; out_n[i, 2] = nz


def _normals(s, hits, dirs, idx, smooth):
    n = np.empty((idx.size, 3))
    axis = np.empty(idx.size, np.int64)
    with parallel_section():
        _hit_normals(s.normals, hits.attribute, hits.face, dirs, idx, bool(smooth), n, axis)
    return n, axis


def hit_normals(s, hits, dirs, idx, smooth=True):
    """(normals, entry axes) of hit pixels ``idx`` (the ``normals`` mode uses it)."""
    return _normals(s, hits, dirs, idx, smooth)
