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
from pathlib import Path

import numpy as np

import engine

from .approx_walks import dense_occupancy, run_walk
from .common import interleaved, path_poses, pose_camera, progress
from .report import f, pyplot, table

NAME = "traversal"
_QUICK = {"models": ["bunny"], "grids": [256], "resolution": (640, 480), "poses": 2, "repeats": 2}
CONFIG = {"quick": _QUICK, "full": dict(_QUICK, models=["bunny", "menger"], grids=[256, 512], poses=3, repeats=3)}

WALKS = [("exact DDA (bench)", "dda", 0.0), ("march 2 vox", "march", 2.0),
         ("march 1 vox", "march", 1.0), ("march 0.5 vox", "march", 0.5),
         ("march 0.25 vox", "march", 0.25), ("major-axis (Bresenham)", "major_axis", 0.0)]


def run(cfg, models, log, folders) -> dict:
    rows = []
    cases = [(m, n) for m in models if m.name in cfg["models"] for n in cfg["grids"]]
    bar = progress(total=len(cases), desc="exp2 traversal")
    for model, n in cases:
        grid = engine.voxelize(model.mesh, n)
        occ = dense_occupancy(grid)
        arr = engine.build(grid, "array")
        k3 = engine.build(grid, "k3tree")
        w, h = cfg["resolution"]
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


def report(page, saved) -> None:
    if not (saved and saved.get("rows")):
        return
    rows = saved["rows"]
    page.add("## 2. Traversal: accuracy vs time")
    page.add("Same rays (thesis camera poses, 640x480) over a dense byte occupancy; the exact answer "
             "is `engine.cast` (the same in every structure). Wrong pixels: the walk hits where the "
             "exact walk misses, or misses where it hits. Depth error over pixels both hit, in voxels. "
             "`time vs engine array` is the frame time over the engine's exact dense-array walk, "
             "measured interleaved. The approximate walks are `bench/approx_walks.py` (marked "
             "approximate; the engine keeps the exact DDA).")
    tab = []
    for r in rows:
        tab.append([r["model"], r["grid"], r["walk"], f(r["frame_ms"], 1), f(r["mrays_s"]), f(r["time_vs_engine_array"]),
                    f(r["wrong_hit_pct"], 3), f(r["wrong_miss_pct"], 3), f(r["depth_err_mean_vox"], 3),
                    f(r["depth_err_max_vox"], 2), f(r["steps_per_ray"], 1)])
    page.add(table(["model", "grid", "walk", "frame ms", "Mrays/s", "time vs engine array", "wrong hit %",
                    "wrong miss %", "depth err mean (vox)", "depth err max (vox)", "steps/ray"], tab))
    plot_pareto(rows, page.folders.img)
    page.add("![traversal pareto](img/traversal_pareto.png)")
    for (m, g) in dict.fromkeys((r["model"], r["grid"]) for r in rows):
        rr = {r["walk"]: r for r in rows if r["model"] == m and r["grid"] == g}
        ex = rr.get("exact DDA (bench)")
        cheaper = [r for k, r in rr.items() if not k.startswith(("exact", "engine")) and ex and r["frame_ms"] < ex["frame_ms"]]
        if ex:
            s = (f"{m} at {g}^3: the exact textbook DDA takes {ex['frame_ms']:.0f} ms a frame; ")
            if cheaper:
                s += "cheaper are " + ", ".join(f"{r['walk']} ({r['frame_ms']:.0f} ms, {r['wrong_pct']:.2f} % wrong pixels, "
                                         f"mean depth error {r['depth_err_mean_vox']:.2f} voxels)" for r in cheaper) + ", "
                s += "each paying for it in wrong pixels and depth."
            else:
                s += "no approximate walk is cheaper."
            fine = [r for k, r in rr.items() if not k.startswith(("exact", "engine")) and r["frame_ms"] >= ex["frame_ms"]]
            if fine:
                s += (" Costing more than the exact walk and still wrong: "
                      + ", ".join(f"{r['walk']} {r['frame_ms']:.0f} ms / {r['wrong_pct']:.2f} %" for r in fine) + ".")
            ea = rr.get("engine array (exact)")
            if ea:
                s += (f" The engine's own exact dense walk takes {ea['frame_ms']:.0f} ms "
                      f"({ea['frame_ms'] / ex['frame_ms']:.1f}x the textbook DDA on the same cells).")
            page.shows.append(s)


def plot_pareto(rows, img: Path):
    plt = pyplot()
    cases = list(dict.fromkeys((r["model"], r["grid"]) for r in rows))
    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 3.6), squeeze=False)
    for ax, (m, g) in zip(axes[0], cases):
        rr = [r for r in rows if r["model"] == m and r["grid"] == g]
        zero_rank = 0
        for r in sorted(rr, key=lambda r: r["frame_ms"]):
            err = r["wrong_pct"]
            ax.scatter(r["frame_ms"], max(err, 1e-3), s=30,
                       color="tab:green" if err == 0 else "tab:purple")
            dy = 3
            if err == 0:
                dy = 4 + 9 * zero_rank
                zero_rank += 1
            ax.annotate(r["walk"], (r["frame_ms"], max(err, 1e-3)), fontsize=6.5,
                        xytext=(3, dy), textcoords="offset points")
        from matplotlib.ticker import NullFormatter
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_ylim(5e-4, None)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("frame ms (640x480)")
        ax.set_ylabel("wrong pixels % (0 drawn at 1e-3)")
        ax.set_title(f"{m} {g}^3")
    fig.suptitle("Traversal: error vs time (green: exact)")
    fig.tight_layout()
    fig.savefig(img / "traversal_pareto.png")
    plt.close(fig)
