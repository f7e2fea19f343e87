"""Experiment 3: voxelization accuracy vs time.

Methods, all on the same triangles in grid coordinates (the unit cell):
- ``engine (exact SAT)``: engine.voxelize, a cell iff its closed box meets a triangle;
- ``trimesh subdivide``: trimesh's ``Trimesh.voxelized(pitch=1)`` (subdivide the triangles
  until every edge is shorter than a cell, then mark the cells of the vertices), run in a
  child process with a time cap;
- ``point sampling d``: d random points per voxel^2 of triangle area (at least one per
  triangle), each marking its cell (bench kernel, parallel).

Per method: seconds (median of ``vox_repeats`` after a warm-up for ours; one timed run for
trimesh, whose cost is far above noise), cells missed and cells added relative to the exact
set; and what a user sees, on the thesis's camera rays (640x480 poses): pixels whose hit
(voxel or miss) differs from the exact voxelization's frame, and leak rays: rays the true
mesh stops (exact ray-triangle, Open3D or trimesh) that pass through the method's voxels
without a hit. The exact conservative set cannot leak: every point of the surface lies in
a set cell.
"""
from __future__ import annotations

import gc
import math
import os
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np
from numba import prange

import engine
from engine import grid_transform

from .common import ROOT, MeshRaycaster, Model, median, path_poses, pose_camera, progress

_OPTS = dict(cache=True, nogil=True, error_model="numpy")


@numba.njit(**_OPTS)
def _hash01(a, b):
    x = np.uint64(a) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(b) * np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(30)
    x *= np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(27)
    x *= np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(31)
    return (x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(parallel=True, **_OPTS)
def _sample_fill(tris, offsets, n, keys):
    for i in prange(tris.shape[0]):
        a = offsets[i]
        b = offsets[i + 1]
        for j in range(b - a):
            u = _hash01(i, 2 * j)
            v = _hash01(i, 2 * j + 1)
            if u + v > 1.0:
                u = 1.0 - u
                v = 1.0 - v
            px = tris[i, 0, 0] + u * (tris[i, 1, 0] - tris[i, 0, 0]) + v * (tris[i, 2, 0] - tris[i, 0, 0])
            py = tris[i, 0, 1] + u * (tris[i, 1, 1] - tris[i, 0, 1]) + v * (tris[i, 2, 1] - tris[i, 0, 1])
            pz = tris[i, 0, 2] + u * (tris[i, 1, 2] - tris[i, 0, 2]) + v * (tris[i, 2, 2] - tris[i, 0, 2])
            x = min(max(int(math.floor(px)), 0), n - 1)
            y = min(max(int(math.floor(py)), 0), n - 1)
            z = min(max(int(math.floor(pz)), 0), n - 1)
            keys[a + j] = (np.int64(x) * n + y) * n + z


def sample_voxelize(tris: np.ndarray, n: int, density: float) -> np.ndarray:
    """Cells (m,3) hit by ``density`` random surface points per voxel^2 of area."""
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    counts = np.maximum(1, np.ceil(area * density)).astype(np.int64)
    offsets = np.zeros(len(tris) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    keys = np.empty(int(offsets[-1]), np.int64)
    _sample_fill(np.ascontiguousarray(tris), offsets, n, keys)
    keys = np.unique(keys)
    return keys


def sample_points_needed(tris, density):
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    return int(np.maximum(1, np.ceil(area * density)).sum())


_TRIMESH_CHILD = r"""
import sys, time
import numpy as np
import trimesh
tris = np.load(sys.argv[1])
mesh = trimesh.Trimesh(tris.reshape(-1, 3) - 0.5, np.arange(tris.shape[0] * 3).reshape(-1, 3),
                       process=False)
t0 = time.perf_counter()
vg = mesh.voxelized(1.0)
pts = vg.points
sec = time.perf_counter() - t0
np.savez(sys.argv[2], cells=np.round(pts).astype(np.int64), seconds=sec)
"""


def trimesh_voxelize(tris: np.ndarray, n: int, timeout: float):
    """(seconds, keys) of trimesh's ``voxelized(pitch=1)`` (subdivide), run in a child
    process; (None, None) past ``timeout`` seconds (the child is killed) or on failure.
    The mesh is shifted by half a cell so trimesh's cell centres at integers are our cells."""
    with tempfile.TemporaryDirectory() as tmp:
        pin = os.path.join(tmp, "tris.npy")
        pout = os.path.join(tmp, "out.npz")
        np.save(pin, tris)
        try:
            subprocess.run([sys.executable, "-c", _TRIMESH_CHILD, pin, pout], timeout=timeout,
                           check=True, capture_output=True)
        except (subprocess.TimeoutExpired, subprocess.CalledProcessError):
            return None, None
        with np.load(pout) as z:
            cells = z["cells"]
            sec = float(z["seconds"])
        ok = np.all((cells >= 0) & (cells < n), axis=1)
        cells = cells[ok]
        keys = np.unique((cells[:, 0] * n + cells[:, 1]) * n + cells[:, 2])
        return sec, keys


def _keys_to_grid(keys, n, origin, vs):
    coords = np.empty((len(keys), 3), np.int32)
    coords[:, 2] = keys % n
    coords[:, 1] = (keys // n) % n
    coords[:, 0] = keys // (n * n)
    return engine.VoxelGrid(coords, n, origin, vs)


def cad_model() -> Model:
    m = engine.load_mesh(ROOT / "tests" / "data" / "octagonal_pocket.stl")
    return Model("cad-pocket", m, "orbital", "tests/data/octagonal_pocket.stl (closed CAD part)")


def run(cfg, models, log) -> dict:
    rows = []
    frames = {}
    backend = None
    mods = [m for m in models if m.name in cfg["vox_models"]]
    if "cad-pocket" in cfg["vox_models"]:
        mods.append(cad_model())
    cases = [(m, n) for m in mods for n in cfg["vox_grids"]]
    bar = progress(total=len(cases), desc="exp3 voxelize")
    for model, n in cases:
        bar.set_postfix_str(f"{model.name} {n}")
        mesh = model.mesh
        origin, vs = grid_transform(mesh.bounds, n)
        tris = np.ascontiguousarray((mesh.triangles - origin) / vs)
        # ours: warm-up, then median
        engine.voxelize(mesh, n)
        ts = []
        for _ in range(cfg["vox_repeats"]):
            g = engine.voxelize(mesh, n)
            ts.append(g.voxelize_seconds)
        exact = g.keys()
        methods = [("engine (exact SAT)", median(ts), exact)]
        if n <= cfg["trimesh_max_grid"].get(model.name, cfg["trimesh_max_grid"]["default"]):
            sec, keys = trimesh_voxelize(tris, n, cfg["trimesh_timeout"])
            methods.append(("trimesh subdivide", sec, keys))
        else:
            methods.append(("trimesh subdivide", None, None))
        for dens in cfg["sample_densities"]:
            name = f"point sampling {dens:g}/vox2"
            if sample_points_needed(tris, dens) > cfg["sample_max_points"]:
                methods.append((name, None, None))
                continue
            sample_voxelize(tris, n, dens)  # warm-up (compile)
            st = []
            for _ in range(cfg["vox_repeats"]):
                t0 = time.perf_counter()
                keys = sample_voxelize(tris, n, dens)
                st.append(time.perf_counter() - t0)
            methods.append((name, median(st), keys))
        # what a user sees: frames on the thesis's camera poses
        gt = MeshRaycaster(mesh.triangles)
        poses = path_poses(model.path_file, cfg["vox_poses"])
        w, h = cfg["vox_resolution"]
        rays = [pose_camera(g, p, w, h).rays() for p in poses]
        truth = [gt.cast(o, d) for o, d in rays]
        ref_hits = None
        for name, sec, keys in methods:
            row = {"model": model.name, "grid": n, "method": name, "seconds": sec,
                   "exact_cells": int(len(exact)), "timed_out_or_capped": keys is None}
            if keys is not None:
                row["cells"] = int(len(keys))
                missed = int(len(np.setdiff1d(exact, keys, assume_unique=True)))
                added = int(len(np.setdiff1d(keys, exact, assume_unique=True)))
                row["missed_cells"] = missed
                row["missed_pct"] = 100.0 * missed / len(exact)
                row["added_cells"] = added
                s = engine.build(_keys_to_grid(keys, n, origin, vs), "k3tree")
                hits = [engine.cast(s, o, d) for o, d in rays]
                if ref_hits is None:
                    ref_hits = hits
                diff = leak = truth_hits = total = 0
                for hh, rh, tt in zip(hits, ref_hits, truth):
                    diff += int(np.any(hh.voxel != rh.voxel, axis=1).sum())
                    th = np.isfinite(tt)
                    leak += int((th & ~np.isfinite(hh.t)).sum())
                    truth_hits += int(th.sum())
                    total += len(tt)
                row["pixels_differ_pct"] = 100.0 * diff / total
                row["leak_rays"] = leak
                row["leak_pct_of_mesh_hits"] = 100.0 * leak / max(1, truth_hits)
                row["frame_rays"] = total
                if model.name == cfg["vox_frame_model"] and n == cfg["vox_grids"][0]:
                    frames[name] = {"depth": np.where(np.isfinite(hits[0].t), hits[0].t, np.nan).reshape(h, w),
                                    "leak": (np.isfinite(truth[0]) & ~np.isfinite(hits[0].t)).reshape(h, w)}
                del s, hits
            rows.append(row)
        ours = rows[-len(methods)]["seconds"]
        for r in rows[-len(methods):]:
            r["time_vs_engine"] = (r["seconds"] / ours) if r["seconds"] else None
        backend = gt.backend
        log(f"exp3 {model.name} {n} done ({gt.backend})")
        gc.collect()
        bar.update(1)
    bar.close()
    return {"rows": rows, "frames": frames, "truth_backend": backend if cases else None}
