"""Experiment 3: voxelization accuracy vs time.

Methods, all on the same triangles in grid coordinates (the unit cell):
- ``engine (exact SAT)``: engine.voxelize, a cell iff its closed box meets a triangle;
- ``trimesh subdivide``: trimesh's ``Trimesh.voxelized(pitch=1)`` (subdivide the triangles
  until every edge is shorter than a cell, then mark the cells of the vertices), run in a
  child process with a time cap;
- ``point sampling d``: d random points per voxel^2 of triangle area (at least one per
  triangle), each marking its cell (bench kernel, parallel).

Per method: seconds (median of ``repeats`` after a warm-up for ours, and for ours with
contours, ``voxelize(contours=True)``, interleaved with it: the ratio is each repeat's own; one
timed run for trimesh, whose cost is far above noise), cells missed and cells added relative to the exact
set; and what a user sees, on the thesis's camera rays (``poses`` at ``resolution``): pixels whose hit
(voxel or miss) differs from the exact voxelization's frame, and leak rays: rays the true
mesh stops (exact ray-triangle, Open3D or trimesh) that pass through the method's voxels
without a hit. The exact conservative set cannot leak: every point of the surface lies in
a set cell. The frames of ``frame_model``'s first pose are saved (voxelize_frames.npz) for
the report's picture of the leaks.
"""
from __future__ import annotations

import gc
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
from numba import prange

import engine
from engine import grid_transform

from .common import ROOT, MeshRaycaster, Model, median, path_poses, pose_camera, progress
from .report import f, pyplot, table

NAME = "voxelize"
_QUICK = {
    "models": ["bunny", "cad-pocket"],
    "grids": [256],
    "repeats": 2,
    "poses": 2,
    "resolution": (320, 240),
    "frame_model": "bunny",
    "trimesh_max_grid": {"default": 256, "cad-pocket": 0},   # grids above this: trimesh not run
    "trimesh_timeout": 60,
    "sample_densities": [1, 4, 16],
    "sample_max_points": 60_000_000,
}
CONFIG = {"quick": _QUICK,
          "full": dict(_QUICK, models=["bunny", "menger", "cad-pocket"], grids=[256, 1024], repeats=3, poses=3,
                       trimesh_max_grid={"default": 256, "bunny": 1024, "cad-pocket": 1024}, trimesh_timeout=420)}
CONTOURS_RATIO = 1.5  # issue 28's target: a voxelization with contours against one without
FRAMES = "voxelize_frames.npz"   # in the results folder: depth and leaks, method by method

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


def _trimesh_runs(cfg, model: str, n: int) -> bool:
    """trimesh runs only up to a grid cap per model: it takes minutes where ours takes seconds."""
    cap = cfg["trimesh_max_grid"]
    return n <= cap.get(model, cap["default"])


def cad_model() -> Model:
    m = engine.load_mesh(ROOT / "tests" / "data" / "octagonal_pocket.stl")
    return Model("cad-pocket", m, "orbital", "tests/data/octagonal_pocket.stl (closed CAD part)")


def run(cfg, models, log, folders) -> dict:
    rows = []
    frames = {}
    backend = None
    mods = [m for m in models if m.name in cfg["models"]]
    if "cad-pocket" in cfg["models"]:
        mods.append(cad_model())
    cases = [(m, n) for m in mods for n in cfg["grids"]]
    bar = progress(total=len(cases), desc="exp3 voxelize")
    for model, n in cases:
        bar.set_postfix_str(f"{model.name} {n}")
        mesh = model.mesh
        origin, vs = grid_transform(mesh.bounds, n)
        tris = np.ascontiguousarray((mesh.triangles - origin) / vs)
        # ours: warm-up, then median; with contours (issue 28) interleaved, each repeat's ratio
        # taken within the repeat
        engine.voxelize(mesh, n)
        engine.voxelize(mesh, n, contours=True)
        ts, tc = [], []
        for _ in range(cfg["repeats"]):
            g = engine.voxelize(mesh, n)
            ts.append(g.voxelize_seconds)
            tc.append(engine.voxelize(mesh, n, contours=True).voxelize_seconds)
        exact = g.keys()
        methods = [("engine (exact SAT)", median(ts), exact)]
        with_contours = {"seconds_contours": median(tc), "contours_ratio": median([c / s for c, s in zip(tc, ts)])}
        if _trimesh_runs(cfg, model.name, n):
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
            for _ in range(cfg["repeats"]):
                t0 = time.perf_counter()
                keys = sample_voxelize(tris, n, dens)
                st.append(time.perf_counter() - t0)
            methods.append((name, median(st), keys))
        # what a user sees: frames on the thesis's camera poses
        gt = MeshRaycaster(mesh.triangles)
        poses = path_poses(model.path_file, cfg["poses"])
        w, h = cfg["resolution"]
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
                if model.name == cfg["frame_model"] and n == cfg["grids"][0]:
                    depth = np.where(np.isfinite(hits[0].t), hits[0].t, np.nan)
                    leaks = np.isfinite(truth[0]) & ~np.isfinite(hits[0].t)
                    frames[name.replace("/", "_")] = np.stack([depth, leaks.astype(float)]).reshape(2, h, w)
                del s, hits
            if name.startswith("engine"):
                row.update(with_contours)
            rows.append(row)
        ours = rows[-len(methods)]["seconds"]
        for r in rows[-len(methods):]:
            r["time_vs_engine"] = (r["seconds"] / ours) if r["seconds"] else None
        backend = gt.backend
        log(f"exp3 {model.name} {n} done ({gt.backend})")
        gc.collect()
        bar.update(1)
    bar.close()
    if frames:
        folders.results.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(folders.results / FRAMES, **frames)
    return {"rows": rows, "truth_backend": backend if cases else None}


# ---------------------------------------------------------------- the report

def report(page, saved) -> None:
    """Section 3, and the trimesh paragraph of the peers section."""
    if not (saved and saved.get("rows")):
        return
    rows = saved["rows"]
    cfg = saved["config"]
    page.add("## 3. Voxelization: accuracy vs time")
    page.add(f"Cells missed / added are relative to the exact conservative set (`engine.voxelize`). "
             f"Frames: the thesis's camera poses at {tuple(cfg['resolution'])} "
             f"through a k3tree of each method's cells; 'pixels differ' = hit cell (or miss) differs from "
             f"the exact set's frame; 'leak rays' = rays the true mesh stops (exact ray-triangle, "
             f"{saved.get('truth_backend')}) that pass through the method's voxels without a hit. "
             f"trimesh runs in a child process with a time cap "
             f"({cfg['trimesh_timeout']} s); '-' = not run (capped or timed out).")
    tab = []
    for r in rows:
        tab.append([r["model"], r["grid"], r["method"], _seconds(r, cfg), f(r.get("time_vs_engine")),
                    f(r.get("seconds_contours"), 3)
                    + (f" ({r['contours_ratio']:.2f}x)" if r.get("contours_ratio") else ""),
                    f(r.get("exact_cells")), f(r.get("cells")), f(r.get("missed_cells")), f(r.get("missed_pct"), 3),
                    f(r.get("added_cells")), f(r.get("pixels_differ_pct"), 3), f(r.get("leak_rays")),
                    f(r.get("leak_pct_of_mesh_hits"), 3)])
    page.add(table(["model", "grid", "method", "seconds", "time vs ours", "with contours s (x)", "exact cells",
                    "cells", "missed", "missed %", "added", "pixels differ %", "leak rays", "leak % of mesh hits"], tab))
    plot_voxelize(rows, page.folders.img)
    page.add("![voxelize tradeoff](img/voxelize_tradeoff.png)")
    if plot_leak_frames(page.folders):
        page.add("First camera pose of the bunny at the smallest grid, depth through each method's voxels; "
                 "red: rays the mesh stops that leak through the voxels.")
        page.add("![voxelize frames](img/voxelize_frames.png)")
    _contour_target(page, rows)
    v256 = [r for r in rows if r["grid"] == 256]
    for m in dict.fromkeys(r["model"] for r in v256):
        ours = next(r for r in v256 if r["model"] == m and r["method"].startswith("engine"))
        tm = next((r for r in v256 if r["model"] == m and r["method"].startswith("trimesh")), None)
        if tm and tm.get("seconds"):
            sp = tm["seconds"] / ours["seconds"]
            page.targets.append((f"voxelize at 256 at least 10x faster than trimesh, zero missed cells ({m})",
                                 sp >= 10 and ours["missed_cells"] == 0,
                                 f"ours {ours['seconds']:.3f} s, trimesh {tm['seconds']:.2f} s ({sp:.1f}x); "
                                 f"ours missed {ours['missed_cells']} cells, trimesh missed {tm['missed_cells']:,} "
                                 f"({tm['missed_pct']:.2f} %), leak rays {tm['leak_rays']}"))
        elif tm and not _seconds(tm, cfg).startswith("not run"):
            page.targets.append((f"voxelize at 256 at least 10x faster than trimesh ({m})", None,
                                 f"trimesh {_seconds(tm, cfg)}"))
    for r in rows:
        if r["method"].startswith("point") and r.get("leak_rays"):
            page.shows.append(f"Point sampling at {r['method'].split()[-1]} leaks {r['leak_rays']} rays through "
                              f"{r['model']} at {r['grid']}^3 ({r['missed_pct']:.1f} % cells missed); the exact "
                              f"voxelizer leaks none.")
            break
    tms = [r for r in rows if r["method"].startswith("trimesh") and r.get("seconds")]
    if tms:
        page.shows.append("trimesh's subdivide voxelizer misses " + ", ".join(
            f"{r['missed_pct']:.1f} % of the cells of {r['model']} at {r['grid']}^3 "
            f"({r['time_vs_engine']:.0f}x our time)" for r in tms) + ".")
    _trimesh_peer(page, rows)


def _contour_target(page, rows) -> None:
    """Issue 28: a voxelization with contours takes at most 1.5x the time of one without, in
    every case measured (the ratio of each repeat's two interleaved runs, median over repeats)."""
    ours = [r for r in rows if r["method"].startswith("engine") and r.get("contours_ratio") is not None]
    if not ours:
        return  # results saved before the contours were timed
    worst = max(ours, key=lambda r: r["contours_ratio"])
    page.targets.append((f"voxelization with contours <= {CONTOURS_RATIO}x the time without (every model and grid)",
                         worst["contours_ratio"] <= CONTOURS_RATIO,
                         ", ".join(f"{r['model']} {r['grid']}^3 {r['contours_ratio']:.2f}x ({r['seconds_contours']:.3f} "
                                   f"vs {r['seconds']:.3f} s)" for r in ours)))


def _seconds(r, cfg) -> str:
    """A method's seconds, or why it has none."""
    if r.get("seconds") is not None:
        return f(r.get("seconds"), 3)
    if r["method"].startswith("trimesh"):
        if not _trimesh_runs(cfg, r["model"], r["grid"]):
            return "not run (grid cap)"
        return f"timed out (> {cfg['trimesh_timeout']} s)"
    return f"not run (> {cfg['sample_max_points'] / 1e6:.0f}M points)"


def _trimesh_peer(page, rows) -> None:
    """trimesh's voxelizer against ours, for the peers section."""
    tms = [r for r in rows if r["method"].startswith("trimesh")]
    ours = {(r["model"], r["grid"]): r for r in rows if r["method"].startswith("engine")}
    tab = [[r["model"], r["grid"], f(ours[(r["model"], r["grid"])]["seconds"], 3), f(r.get("seconds"), 2),
            f(r.get("time_vs_engine"), 1) if r.get("seconds") else "not run / timed out",
            f(r.get("missed_pct"), 2)] for r in tms]
    page.peers.append("trimesh `voxelized` (subdivide) vs `engine.voxelize` on the same triangles:")
    page.peers.append("")
    page.peers.append(table(["model", "grid", "ours s", "trimesh s", "trimesh / ours", "trimesh missed %"], tab))
    page.peers.append("")


# ---------------------------------------------------------------- plots

def plot_voxelize(rows, img: Path):
    plt = pyplot()
    cases = list(dict.fromkeys((r["model"], r["grid"]) for r in rows))
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    marks = dict(zip(cases, "os^vD<>p*h"))
    meths = list(dict.fromkeys(r["method"] for r in rows))
    cmap = plt.get_cmap("tab10")
    for r in rows:
        if r.get("seconds") is None or r.get("missed_pct") is None:
            continue
        c = cmap(meths.index(r["method"]) % 10)
        ax.scatter(r["seconds"], max(r["missed_pct"], 1e-3), marker=marks[(r["model"], r["grid"])],
                   color=c, s=28)
    for i, m in enumerate(meths):
        ax.scatter([], [], color=cmap(i % 10), label=m)
    for k, mk in marks.items():
        ax.scatter([], [], marker=mk, color="k", label=f"{k[0]} {k[1]}^3")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("seconds")
    ax.set_ylabel("cells missed % (0 drawn at 1e-3)")
    ax.set_title("Voxelization: missed cells vs time")
    ax.legend(fontsize=6.5, ncol=2)
    fig.tight_layout()
    fig.savefig(img / "voxelize_tradeoff.png")
    plt.close(fig)


def plot_leak_frames(folders) -> bool:
    """The saved frames of the first pose, leaks in red (docs/img/voxelize_frames.png)."""
    p = folders.results / FRAMES
    img = folders.img
    if not p.exists():
        return False
    plt = pyplot()
    z = np.load(p)
    names = list(z.files)
    fig, axes = plt.subplots(1, len(names), figsize=(2.6 * len(names), 2.4), squeeze=False)
    for ax, name in zip(axes[0], names):
        depth, leak = z[name]
        ax.imshow(depth, cmap="Greys_r")
        ys, xs = np.nonzero(leak > 0)
        ax.scatter(xs, ys, s=1.5, color="red")
        ax.set_title(f"{name.replace('_vox2', '/vox2')}\n{int((leak > 0).sum())} leak px", fontsize=7)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(img / "voxelize_frames.png")
    plt.close(fig)
    return True
