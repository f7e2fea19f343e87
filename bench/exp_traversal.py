"""Experiment 2: traversal accuracy vs time.

The exact answer is engine.cast on the dense array (identical in every structure). On the
same rays (the thesis's camera poses, 640x480) the approximate walks of
bench.approx_walks run over a dense byte occupancy built from grid.coords; each walk is
timed interleaved with the others (warm-up, then the median of the repeats), and compared
pixel by pixel with the exact answer: share of pixels with a wrong hit (walk hits, exact
misses) or a wrong miss (exact hits, walk misses), and over pixels where both hit the depth
error t_walk - t_exact in voxels (mean and max).
"""
from __future__ import annotations

import gc

import numpy as np

import engine

from .approx_walks import dense_occupancy, run_walk
from .common import interleaved, path_poses, pose_camera, progress

WALKS = [("exact DDA (bench)", "dda", 0.0), ("march 2 vox", "march", 2.0),
         ("march 1 vox", "march", 1.0), ("march 0.5 vox", "march", 0.5),
         ("march 0.25 vox", "march", 0.25), ("major-axis (Bresenham)", "major_axis", 0.0)]


def run(cfg, models, log) -> dict:
    rows = []
    cases = [(m, n) for m in models if m.name in cfg["traversal_models"] for n in cfg["traversal_grids"]]
    bar = progress(total=len(cases), desc="exp2 traversal")
    for model, n in cases:
        grid = engine.voxelize(model.mesh, n)
        occ = dense_occupancy(grid)
        arr = engine.build(grid, "array")
        k3 = engine.build(grid, "k3tree")
        w, h = cfg["peer_resolution"]
        poses = path_poses(model.path_file, cfg["poses"])
        acc = {name: {"t": [], "wrong_hit": 0, "wrong_miss": 0, "err_sum": 0.0, "err_max": 0.0,
                      "both": 0, "steps": 0, "rays": 0, "exact_hits": 0} for name, _, _ in WALKS}
        acc["engine array (exact)"] = dict(acc[WALKS[0][0]], t=[])
        acc["engine k3tree (exact)"] = dict(acc[WALKS[0][0]], t=[])
        for pose in poses:
            og, dg = engine.grid_rays(arr, *pose_camera(grid, pose, w, h).rays())
            # unit directions in grid units: t in voxels
            dn = np.ascontiguousarray(dg / np.linalg.norm(dg, axis=1)[:, None])
            cont = {name: (lambda kind=kind, hh=hh: run_walk(kind, occ, og, dn, hh)) for name, kind, hh in WALKS}
            cont["engine array (exact)"] = lambda: engine.cast_grid(arr, og, dn, validate=False)
            cont["engine k3tree (exact)"] = lambda: engine.cast_grid(k3, og, dn, validate=False)
            res = interleaved(cont, cfg["repeats"])
            exact = res["engine array (exact)"][1]
            te = exact.t
            for name in acc:
                out = res[name][1]
                if name.startswith("engine"):
                    t, steps = out.t, out.jumps
                else:
                    t, steps = out
                a = acc[name]
                a["t"].append(res[name][0])
                he, hw = np.isfinite(te), np.isfinite(t)
                a["wrong_hit"] += int((hw & ~he).sum())
                a["wrong_miss"] += int((he & ~hw).sum())
                both = he & hw
                if both.any():
                    err = np.abs(t[both] - te[both])
                    a["err_sum"] += float(err.sum())
                    a["err_max"] = max(a["err_max"], float(err.max()))
                a["both"] += int(both.sum())
                a["steps"] += int(steps.sum())
                a["rays"] += len(t)
                a["exact_hits"] += int(he.sum())
        base = float(np.mean(acc["engine array (exact)"]["t"]))
        for name, a in acc.items():
            ft = float(np.mean(a["t"]))
            rows.append({
                "model": model.name, "grid": n, "walk": name, "width": w, "height": h,
                "poses": len(poses), "frame_ms": 1e3 * ft, "mrays_s": w * h / ft / 1e6,
                "time_vs_engine_array": ft / base,
                "wrong_hit_pct": 100.0 * a["wrong_hit"] / a["rays"],
                "wrong_miss_pct": 100.0 * a["wrong_miss"] / a["rays"],
                "wrong_pct": 100.0 * (a["wrong_hit"] + a["wrong_miss"]) / a["rays"],
                "depth_err_mean_vox": a["err_sum"] / max(1, a["both"]),
                "depth_err_max_vox": a["err_max"],
                "steps_per_ray": a["steps"] / a["rays"],
                "exact_hit_pct": 100.0 * a["exact_hits"] / a["rays"],
            })
        log(f"exp2 {model.name} {n} done")
        del occ, arr, k3, grid
        gc.collect()
        bar.update(1)
    bar.close()
    return {"rows": rows}
