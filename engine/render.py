"""Frames: primary rays through a structure, then only the passes the mode and scene need.

``render`` casts one primary ray per pixel (the structure's parallel kernel), keeping a
small G-buffer (t, voxel, normal index, entry face, jumps). Each mode then colours it:
``depth`` (grey by distance), ``normals`` (normal as colour), ``jumps`` (heatmap of steps
per ray, the thesis's "subdivision texture") cast primary rays only, whatever the
scene says; ``shaded`` runs the scene's enabled effects, one pass each (Lambert per
light, shadow rays, ambient-occlusion rays, fog). A disabled effect's pass never runs,
so a frame without it costs what it would if the effect had never been written.

Secondary rays leave the hit voxel exactly on the face the primary ray entered it
through (that coordinate is set to the face plane, not computed), and start "just
after" their origin (``exclusive``), so they can neither hit their own voxel nor skip the
neighbour across the face: they are traversed by the same exact DDA as primary rays.
"""
from __future__ import annotations

import io
import time
from dataclasses import dataclass, field

import numpy as np
from numba import prange

from ._numba import parallel_kernel, parallel_section
from .camera import Camera
from .cast import cast_grid_rays
from .errors import CameraError, SceneError
from .scene import DEFAULT_SCENE, Scene
from .structures.base import Structure

MODES = ("shaded", "depth", "normals", "jumps")

# anchor colours of a perceptual dark-to-bright heat ramp (inferno-like)
_HEAT = np.array([[0, 0, 4], [40, 11, 84], [101, 21, 110], [159, 42, 99], [212, 72, 66],
                  [245, 125, 21], [250, 193, 39], [252, 255, 164]], dtype=np.float64)


@dataclass
class Frame:
    """A rendered frame: ``rgb`` (h, w, 3) uint8, ``depth`` (h, w) float32 (inf on a miss,
    world units along the unit view ray), ``jumps`` (h, w) int32, and ``stats``."""

    rgb: np.ndarray
    depth: np.ndarray
    jumps: np.ndarray
    stats: dict = field(default_factory=dict)

    def to_png(self, compress_level: int = 1) -> bytes:
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(self.rgb, "RGB").save(buf, format="PNG", compress_level=compress_level)
        return buf.getvalue()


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


def _launch_points(org, dirs, t, voxel, axis):
    """Hit points with the face coordinate set exactly to the entry face's plane."""
    p = org + t[:, None] * dirs
    rows = np.arange(len(t))
    neg = dirs[rows, axis] < 0
    p[rows, axis] = voxel[rows, axis] + neg  # lower face if entered moving +, upper if moving -
    return p


def _colormap(v):
    v = np.clip(v, 0.0, 1.0) * (len(_HEAT) - 1)
    i = np.minimum(v.astype(np.int64), len(_HEAT) - 2)
    f = (v - i)[..., None]
    return (_HEAT[i] * (1 - f) + _HEAT[i + 1] * f).round().astype(np.uint8)


def camera_grid_rays(s: Structure, cam: Camera):
    """The camera's primary rays in the structure's grid coordinates: one shared (1, 3)
    origin and (h*w, 3) directions (unit in world space, so t is a world distance)."""
    g = s.grid
    org = ((cam.eye - g.origin) / g.voxel_size).reshape(1, 3)
    return org, cam.directions(1.0 / g.voxel_size)


def _check(s, cam, mode, scene):
    if not isinstance(s, Structure):
        raise SceneError(f"render needs a structure from engine.build, got {type(s).__name__}")
    if not isinstance(cam, Camera):
        raise CameraError(f"render needs an engine.Camera, got {type(cam).__name__}")
    if mode not in MODES:
        raise SceneError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if scene is None:
        return DEFAULT_SCENE
    if not isinstance(scene, Scene):
        raise SceneError(f"scene must be an engine.Scene, got {type(scene).__name__}")
    return scene


def render(s: Structure, cam: Camera, mode: str = "shaded", scene: Scene | None = None) -> Frame:
    """Render a frame of structure ``s`` seen by ``cam``; see the module docstring."""
    scene = _check(s, cam, mode, scene)
    t0 = time.perf_counter()
    h, w = cam.height, cam.width
    org, dirs = camera_grid_rays(s, cam)
    hits = cast_grid_rays(s, org, dirs)
    org = np.broadcast_to(org, dirs.shape)
    t_primary = time.perf_counter() - t0
    hit = np.isfinite(hits.t)
    idx = np.flatnonzero(hit)
    rays = {"primary": int(len(hits)), "shadow": 0, "ao": 0}
    secondary_jumps = {"shadow": 0, "ao": 0}
    effects: list[str] = []
    bg = np.array(scene.background, dtype=np.uint8)
    rgb = np.empty((h * w, 3), dtype=np.uint8)
    rgb[:] = bg
    if mode == "depth":
        if idx.size:
            tt = hits.t[idx]
            lo, hi = tt.min(), tt.max()
            g = 40.0 + 180.0 * ((tt - lo) / (hi - lo) if hi > lo else np.zeros_like(tt))
            rgb[idx] = np.round(g).astype(np.uint8)[:, None]
    elif mode == "normals":
        if idx.size:
            n, _ = _normals(s, hits, dirs, idx, True)
            rgb[idx] = np.round((n * 0.5 + 0.5) * 255).astype(np.uint8)
    elif mode == "jumps":
        jmax = max(1, int(hits.jumps.max()) if len(hits) else 1)
        rgb[:] = _colormap(hits.jumps / jmax)
    elif idx.size:
        rgb[idx], effects = _shade(s, scene, cam, org[idx], dirs, hits, idx, rays,
                                   secondary_jumps)
    seconds = time.perf_counter() - t0
    jumps = hits.jumps
    stats = {
        "rays": rays,
        "aabb_rays": int(np.count_nonzero(jumps)),
        "hit_rays": int(idx.size),
        "jumps_mean": float(jumps.mean()) if len(jumps) else 0.0,
        "jumps_max": int(jumps.max()) if len(jumps) else 0,
        "jumps_shadow": int(secondary_jumps["shadow"]),
        "jumps_ao": int(secondary_jumps["ao"]),
        "effects": effects,
        "mode": mode,
        "structure": s.kind,
        "primary_seconds": t_primary,
        "seconds": seconds,
    }
    return Frame(rgb.reshape(h, w, 3), hits.t.astype(np.float32).reshape(h, w),
                 jumps.reshape(h, w).copy(), stats)


def _shade(s, scene, cam, org, dirs, hits, idx, rays, secondary_jumps):
    """Colour of the hit pixels under the scene's enabled effects (one pass per effect)."""
    effects = scene.effects()
    if not effects:  # primary only: flat albedo times the ambient term, nothing else to compute
        flat = np.asarray(scene.color, dtype=np.float64) * float(scene.ambient)
        return np.broadcast_to(np.round(flat).astype(np.uint8), (len(idx), 3)), effects
    t = hits.t[idx]
    voxel = hits.voxel[idx]
    face = hits.face[idx]
    if scene.lights:
        n, axis = _normals(s, hits, dirs, idx, scene.smooth_normals)
    else:  # AO or fog alone need no shading normal; AO only uses the entry face's axis
        n, axis = None, np.maximum(face, 0).astype(np.int64)
    dirs = dirs[idx]
    light = np.zeros(len(idx))
    grid = s.grid
    points = None
    has_face = face >= 0
    if scene.lights:
        for lt in scene.lights:
            if lt.position is not None:
                if points is None:
                    points = _launch_points(org, dirs, t, voxel, axis)
                lpos = (np.asarray(lt.position) - grid.origin) / grid.voxel_size
                to_light = lpos[None, :] - points
                dist = np.linalg.norm(to_light, axis=1)
                unit = to_light / np.maximum(dist, 1e-300)[:, None]
            else:
                toward = -np.asarray(lt.direction if lt.direction is not None else cam.forward,
                                     dtype=np.float64)
                unit = np.broadcast_to(toward / np.linalg.norm(toward), (len(idx), 3))
                to_light = unit
            lam = np.clip(np.einsum("ij,ij->i", n, unit), 0.0, None) * lt.intensity
            if lt.shadows:
                if points is None:
                    points = _launch_points(org, dirs, t, voxel, axis)
                lam *= _visibility(s, points, to_light, dirs, axis, has_face,
                                   lt.position is not None, rays, secondary_jumps)
            light += lam
    ambient = np.full(len(idx), float(scene.ambient))
    if "ao" in effects:
        if points is None:
            points = _launch_points(org, dirs, t, voxel, axis)
        ambient *= 1.0 - _occlusion(s, scene, points, dirs, axis, has_face, idx, rays,
                                    secondary_jumps)
    shade = np.clip(ambient + (1.0 - scene.ambient) * light, 0.0, 1.0)
    rgb = np.asarray(scene.color, dtype=np.float64)[None, :] * shade[:, None]
    if "fog" in effects:
        density, fog_rgb = scene.fog
        size = grid.resolution * grid.voxel_size
        f = np.exp(-density * t / size)[:, None]
        rgb = rgb * f + np.asarray(fog_rgb, dtype=np.float64)[None, :] * (1.0 - f)
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8), effects


def _visibility(s, points, to_light, dirs, axis, has_face, point_light, rays, secondary_jumps):
    """1 where the light reaches the hit, 0 where a voxel blocks it (or the hit voxel faces away)."""
    rows = np.arange(len(points))
    outward = to_light[rows, axis] * dirs[rows, axis] < 0  # towards the side the ray came from
    vis = np.where(has_face, 0.0, 1.0)  # a ray that started inside a voxel is left lit
    cast_rows = np.flatnonzero(has_face & outward)
    if cast_rows.size:
        o = np.ascontiguousarray(points[cast_rows])
        d = np.ascontiguousarray(to_light[cast_rows])
        sh = cast_grid_rays(s, o, d, exclusive=True, tmax=1.0 if point_light else None)
        vis[cast_rows] = ~np.isfinite(sh.t)
        rays["shadow"] += int(cast_rows.size)
        secondary_jumps["shadow"] += int(sh.jumps.sum())
    return vis


def _occlusion(s, scene, points, dirs, axis, has_face, idx, rays, secondary_jumps):
    """Share of cosine-weighted hemisphere rays (about the entry face) blocked within ao_radius."""
    occ = np.zeros(len(points))
    rows = np.flatnonzero(has_face)
    k = scene.ao_samples
    if not rows.size:
        return occ
    rng = np.random.default_rng([scene.seed, int(idx[0]), len(idx)])
    u1 = rng.random((rows.size, k))
    u2 = rng.random((rows.size, k))
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    a = axis[rows]
    sign = -np.sign(dirs[rows, a])
    d = np.empty((rows.size, k, 3))
    sel = np.arange(rows.size)
    d[sel, :, a] = (sign[:, None] * np.sqrt(1.0 - u1))
    d[sel, :, (a + 1) % 3] = r * np.cos(phi)
    d[sel, :, (a + 2) % 3] = r * np.sin(phi)
    o = np.repeat(points[rows], k, axis=0)
    hits = cast_grid_rays(s, np.ascontiguousarray(o), np.ascontiguousarray(d.reshape(-1, 3)),
                          exclusive=True, tmax=float(scene.ao_radius))
    blocked = np.isfinite(hits.t).reshape(rows.size, k)
    occ[rows] = blocked.mean(axis=1)
    rays["ao"] += int(rows.size * k)
    secondary_jumps["ao"] += int(hits.jumps.sum())
    return occ
