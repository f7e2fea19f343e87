"""docs/study.md and its plots, written from the saved results (docs/results/*.json).

Every figure in the report comes from the data; the prose of "What this shows" is put
together from the same numbers. ``python -m bench --report-only`` rebuilds it.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

import engine

from .common import thesis_rows

# How the page names a structure variant (engine.variants(), in its order); any other
# variant is shown by its name.
LABEL = {"array": "array (1 bit/cell)", "k3tree": "k3tree k=2", "k3tree-k4": "k3tree k=4"}
STRUCTURES = [v.name for v in engine.variants()]
STRUCT_LABEL = {name: LABEL.get(name, name) for name in STRUCTURES}
THESIS_DATASET = {"bunny": "bunny", "teapot": "teapot", "menger": "cube", "city": "city",
                  "city-thesis": "city"}
THESIS_TYPE = {"array": "matrix", "octree": "octree", "k3tree": "k3-tree"}


# ---------------------------------------------------------------- formatting

def f(x, nd=2):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return f"{int(x):,}"
    x = float(x)
    if x == 0:
        return "0"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    if abs(x) >= 100:
        return f"{x:.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    if abs(x) < 10 ** (-nd):
        return f"{x:.1e}"
    return f"{x:.{nd}f}"


def mib(b):
    return "-" if b is None else f(b / 2 ** 20, 3)


def table(headers, rows) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        out.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(out)


def load(results_dir: Path, name: str):
    p = results_dir / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


# ---------------------------------------------------------------- thesis reference

def thesis_reference():
    rows = thesis_rows()
    by = {(r["dataset"], r["data_type"], int(r["size"])): r for r in rows}
    grids = sorted({int(r["size"]) for r in rows})
    ratio = {}
    for g in grids:
        fk, fo, mem = [], [], []
        for ds in sorted({r["dataset"] for r in rows}):
            a, b = by.get((ds, "k3-tree", g)), by.get((ds, "octree", g))
            if a and b:
                fk.append(float(a["average_fps"]))
                fo.append(float(b["average_fps"]))
                mem.append(float(a["memory_usage"]) / float(b["memory_usage"]))
        # the digest's conventions: speed = ratio of the mean FPS, memory = mean of the ratios
        ratio[g] = (float(np.mean(fk) / np.mean(fo)), float(np.mean(mem)))
    allfps = [v[0] for v in ratio.values()]
    allmem = [v[1] for v in ratio.values()]
    return by, ratio, float(np.mean(allfps)), float(np.mean(allmem))


# ---------------------------------------------------------------- plots

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"figure.dpi": 110, "font.size": 9, "axes.grid": True, "grid.alpha": 0.3})
    return plt


COLORS = {"array": "tab:gray", "octree": "tab:blue", "k3tree": "tab:red", "k3tree-k4": "tab:orange"}


def plot_thesis(rows, thesis_by, img: Path, res=(256, 144)):
    plt = _plt()
    models = list(dict.fromkeys(r["model"] for r in rows))
    fig, axes = plt.subplots(1, len(models), figsize=(3.4 * len(models), 3.2), squeeze=False)
    for ax, m in zip(axes[0], models):
        for key in STRUCT_LABEL:
            rr = sorted([r for r in rows if r["model"] == m and r["structure"] == key
                         and (r["width"], r["height"]) == tuple(res)], key=lambda r: r["grid"])
            if rr:
                ax.plot([r["grid"] for r in rr], [r["mrays_s"] for r in rr], "o-", color=COLORS.get(key),
                        label=f"ours {STRUCT_LABEL[key]}")
            tk = THESIS_TYPE.get(key)
            if tk:
                tr = [(g, thesis_by.get((THESIS_DATASET.get(m, m), tk, g))) for g in (64, 128, 256, 512, 1024)]
                tr = [(g, float(t["Mrps"])) for g, t in tr if t]
                if tr:
                    ax.plot(*zip(*tr), "s--", color=COLORS.get(key), alpha=0.55, label=f"thesis {tk}")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_title(m)
        ax.set_xlabel("grid N")
    axes[0][0].set_ylabel(f"Mrays/s ({res[0]}x{res[1]} rays)")
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.suptitle("Mrays/s vs grid per structure (ours: 2 threads; thesis: 1 thread, i3-10105)")
    fig.tight_layout()
    fig.savefig(img / "thesis_mrays_vs_grid.png")
    plt.close(fig)


def plot_memory(rows, thesis_by, img: Path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    seen = set()
    for key in STRUCT_LABEL:
        rr = [r for r in rows if r["structure"] == key and (r["width"], r["height"]) == (256, 144)]
        if rr:
            ax.scatter([r["voxels"] for r in rr], [r["memory_bytes"] for r in rr], color=COLORS.get(key),
                       label=f"ours {STRUCT_LABEL[key]}", s=18)
    for (ds, tk, g), t in thesis_by.items():
        key = {v: k for k, v in THESIS_TYPE.items()}[tk]
        lab = f"thesis {tk}" if tk not in seen else None
        seen.add(tk)
        ax.scatter(float(t["voxel_count"]), float(t["memory_usage"]), marker="x", color=COLORS.get(key),
                   alpha=0.45, label=lab, s=14)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("voxels")
    ax.set_ylabel("memory bytes (occupancy + navigation)")
    ax.set_title("Memory vs voxels (thesis k3-tree: its x32 figures)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(img / "memory_vs_voxels.png")
    plt.close(fig)


def plot_space_time(rows, img: Path, res=(640, 480)):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for key in STRUCT_LABEL:
        rr = [r for r in rows if r["structure"] == key and (r["width"], r["height"]) == tuple(res)]
        if not rr:
            continue
        for m in dict.fromkeys(r["model"] for r in rr):
            q = sorted([r for r in rr if r["model"] == m], key=lambda r: r["grid"])
            ax.plot([r["memory_bytes"] for r in q], [r["frame_ms"] for r in q], "o-", color=COLORS.get(key),
                    alpha=0.7, ms=3, label=STRUCT_LABEL[key] if m == rr[0]["model"] else None)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("memory bytes")
    ax.set_ylabel(f"frame ms ({res[0]}x{res[1]}, traversal)")
    ax.set_title("Space-time trade-off (one line per model, grids 64..1024)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(img / "space_time.png")
    plt.close(fig)


def plot_pareto(rows, img: Path):
    plt = _plt()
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


def plot_voxelize(rows, img: Path):
    plt = _plt()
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


def plot_fidelity(rows, img: Path):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for m in dict.fromkeys(r["model"] for r in rows):
        q = sorted([r for r in rows if r["model"] == m], key=lambda r: r["grid"])
        e = [r["depth_err_mean_pct_extent"] for r in q]
        p95 = [100 * r["depth_err_p95"] / r["extent"] for r in q]
        axes[0].plot([r["k3_frame_ms"] for r in q], e, "o-", label=f"{m} mean")
        axes[0].plot([r["k3_frame_ms"] for r in q], p95, "x--", label=f"{m} p95")
        axes[1].plot([r["k3_memory_bytes"] for r in q], e, "o-", label=f"{m} k3tree")
        axes[1].plot([r["octree_memory_bytes"] for r in q], e, "s:", label=f"{m} octree")
        for r in q:
            axes[0].annotate(str(r["grid"]), (r["k3_frame_ms"], r["depth_err_mean_pct_extent"]), fontsize=6.5)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylabel("depth error, % of model size")
        ax.legend(fontsize=7)
    axes[0].set_xlabel("k3tree frame ms (640x480)")
    axes[1].set_xlabel("memory bytes")
    fig.suptitle("Grid resolution vs fidelity (against exact ray-triangle hits)")
    fig.tight_layout()
    fig.savefig(img / "fidelity.png")
    plt.close(fig)


def plot_leak_frames(results_dir: Path, img: Path):
    p = results_dir / "voxelize_frames.npz"
    if not p.exists():
        return False
    plt = _plt()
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


# ---------------------------------------------------------------- the report

def write(out: Path, results_dir: Path, img: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    img.mkdir(parents=True, exist_ok=True)
    meta = load(results_dir, "meta") or {}
    th = load(results_dir, "thesis")
    tr = load(results_dir, "traversal")
    vx = load(results_dir, "voxelize")
    fi = load(results_dir, "fidelity")
    ef = load(results_dir, "effects")
    hl = load(results_dir, "headline")
    thesis_by, thesis_ratio, thesis_fps_all, thesis_mem_all = thesis_reference()
    mach = meta.get("machine", {})
    L = []
    L.append("# The study: what accuracy costs in time, and the thesis redone")
    L.append("")
    L.append("*Written by `python -m bench` from the data in [`docs/results/`](results/); "
             "do not edit by hand (rerun `make study`).*")
    L.append("")
    L.append(f"- **Command**: `{meta.get('command', '?')}` ({meta.get('mode', '?')} run), "
             f"started {meta.get('started', '?')}, {f(meta.get('total_seconds', 0) / 60, 1)} minutes in all "
             f"({', '.join(f'{k} {v / 60:.1f} min' for k, v in meta.get('seconds', {}).items())}).")
    for extra in meta.get("extra_commands", []):
        L.append(f"- **Also run, adding to the results above**: `{extra}`.")
    L.append(f"- **Machine**: {mach.get('nproc')} CPUs ({mach.get('cpu')}), Numba threads "
             f"{mach.get('numba_threads')}, Python {mach.get('python')}, NumPy {mach.get('numpy')}, "
             f"Numba {mach.get('numba')}, trimesh {mach.get('trimesh')}, Open3D {mach.get('open3d')}; "
             f"{mach.get('platform')}; git {mach.get('git')}.")
    if meta.get("loadavg"):
        L.append("- **Load** (1-minute load average before -> after each experiment; 2 means both cores "
                 "busy; other sessions share this machine): "
                 + ", ".join(f"{k} {a:.1f} -> {b:.1f}" for k, (a, b) in meta["loadavg"].items()) + ".")
    L.append("- **Method**: each timing is the median of the repeats after one warm-up call (JIT "
             "compiled, caches warm); contenders of one comparison run interleaved in the same loop "
             "on the same rays, so every ratio is measured side by side. A frame's time is the mean "
             "over the camera poses of those medians; Mrays/s counts every ray of the frame. "
             "Cameras: the thesis's own paths (`bench/thesis/camera_path_*.txt`, waypoints and points "
             "interpolated between them), vertical field of view 60 degrees. Other work on this "
             "shared 2-core machine adds noise; the ratios, measured interleaved, are the robust figures.")
    models = meta.get("models", [])
    if models:
        L.append("- **Models**: " + "; ".join(f"{m['name']} ({m['triangles']:,} triangles, {m['source']}, "
                                               f"camera `{m['camera_path']}`)" for m in models) + ".")
    L.append("")

    targets = []
    shows = []
    body = []

    # ------------------------------------------------ experiment 1
    if th and th.get("rows"):
        rows = th["rows"]
        body.append("## 1. The thesis's benchmark, redone")
        body.append("")
        body.append("Our frames run the same camera paths over the same kind of models, with 2 threads "
                    "(the thesis: 1 thread, C++, i3-10105 at 3.8 GHz). `trav` is the traversal alone "
                    "(rays already in grid coordinates: the thesis's work per frame); `engine.cast` adds the "
                    "public call's validation and world-to-grid transform. Our memory is the exact bytes "
                    "of occupancy + navigation (`memory_bytes`): 1 bit a cell for the array, 32 bytes an "
                    "internal node for the octree, T + rank directory + L for the k3tree (normals are "
                    "separate, `attribute_bytes`). The thesis's k3-tree memory is its x32 figure.")
        body.append("")
        if th.get("disagreements"):
            body.append(f"**Structures disagreed** on {len(th['disagreements'])} cases: {th['disagreements'][:5]}")
        else:
            body.append("All structures returned identical `t` and `voxel` for every ray of every frame "
                        "(checked in the run).")
        body.append("")
        # ratios per grid
        res_list = list(dict.fromkeys((r["width"], r["height"]) for r in rows))
        grids = sorted({r["grid"] for r in rows})
        idx = {(r["model"], r["grid"], r["structure"], r["width"], r["height"]): r for r in rows}
        mods = list(dict.fromkeys(r["model"] for r in rows))
        ratio_rows = []
        ratio_data = {}
        for (w, h) in res_list:
            for g in grids:
                for kk in ("k3tree", "k3tree-k4"):
                    sp, me, ka, ob = [], [], [], []
                    for m in mods:
                        a, b = idx.get((m, g, kk, w, h)), idx.get((m, g, "octree", w, h))
                        if a and b:
                            sp.append(a["mrays_s"] / b["mrays_s"])
                            me.append(a["memory_bytes"] / b["memory_bytes"])
                            ka.append(a["mrays_s"])
                            ob.append(b["mrays_s"])
                    if not sp:
                        continue
                    ratio_data[(w, h, g, kk)] = (sp, me)
                    tf, tm = thesis_ratio.get(g, (None, None))
                    ratio_rows.append([f"{w}x{h}", g, STRUCT_LABEL[kk], f(np.mean(ka) / np.mean(ob)), f(min(sp)), f(max(sp)),
                                       f(np.mean(me), 3), f(max(me), 3), f(tf), f(tm, 3),
                                       f(tm / 32 if tm else None, 4)])
        body.append("### k3tree / octree: time and memory ratios")
        body.append("")
        body.append(f"Speed ratio = mean k3tree Mrays/s over the models / mean octree Mrays/s (1.0 = as fast; "
                    f"the thesis's FPS ratio, same convention, averaged {thesis_fps_all:.2f}), with the smallest and "
                    f"largest ratio of one model; memory ratio = k3tree / octree `memory_bytes`, mean and largest "
                    f"over the models (the thesis: {thesis_mem_all:.2f} with its x32, i.e. {thesis_mem_all / 32:.4f} "
                    f"raw). Thesis columns: its 7 models at that grid.")
        body.append("")
        body.append(table(["rays", "grid", "structure", "speed ratio", "min", "max", "memory ratio",
                           "max", "thesis speed", "thesis memory (x32)", "thesis memory raw"], ratio_rows))
        body.append("")
        # per-row table at thesis rays
        for (w, h) in res_list:
            body.append(f"### Per model, grid and structure at {w}x{h} rays")
            body.append("")
            hdr = ["model", "grid", "structure", "Mrays/s", "frame ms"]
            if (w, h) == (640, 480):
                hdr += ["engine.cast Mrays/s", "Open3D Mrays/s", "ours/Open3D"]
            hdr += ["jumps avg", "jumps max", "ns/jump", "memory MiB", "bits/voxel", "internal nodes", "voxels",
                    "dim", "voxelize s", "build s"]
            if (w, h) == (256, 144):
                hdr += ["thesis Mrays/s", "thesis jumps", "thesis memory MiB", "thesis internal", "thesis voxels"]
            tab = []
            for r in sorted([r for r in rows if (r["width"], r["height"]) == (w, h)],
                            key=lambda r: (mods.index(r["model"]), r["grid"], list(STRUCT_LABEL).index(r["structure"]))):
                line = [r["model"], r["grid"], STRUCT_LABEL[r["structure"]], f(r["mrays_s"]), f(r["frame_ms"], 1)]
                if (w, h) == (640, 480):
                    o3 = r.get("open3d_mrays_s")
                    line += [f(r.get("cast_mrays_s")), f(o3) if o3 else "unavailable",
                             f(r["mrays_s"] / o3) if o3 else "-"]
                nsj = r["frame_ms"] * 1e6 / max(1.0, r["rays"] * r["jumps_mean"])
                line += [f(r["jumps_mean_box"], 1), r["jumps_max"], f(nsj, 1), mib(r["memory_bytes"]), f(r["bits_per_voxel"]),
                         f(r["internal_nodes"]), f(r["voxels"]), f(r["dimensionality"]), f(r["voxelize_s"]),
                         f(r["build_s"], 3)]
                if (w, h) == (256, 144):
                    t = thesis_by.get((THESIS_DATASET.get(r["model"], r["model"]), THESIS_TYPE.get(r["structure"], ""), r["grid"]))
                    if t:
                        line += [t["Mrps"], t["average_jumps"], mib(float(t["memory_usage"])),
                                 f(int(t["internal_nodes"])) if t["internal_nodes"] else "-",
                                 f(int(t["voxel_count"]))]
                    else:
                        line += ["-"] * 5
                tab.append(line)
            body.append(table(hdr, tab))
            body.append("")
        body.append("Jumps are averaged over the rays that enter the grid's box (the others take none); "
                    "ns/jump = frame wall time / all jumps of the frame (2 threads). "
                    "Thesis columns come from `bench/thesis/output.csv` for the same dataset "
                    "(`menger` is its `cube`; our procedural `city` is a different mesh from the thesis's "
                    "`city`, shown for scale; `city-thesis` is its own city.stl when the run was pointed at "
                    "it).")
        body.append("")
        plot_thesis(rows, thesis_by, img)
        plot_memory(rows, thesis_by, img)
        plot_space_time(rows, img)
        body.append("![Mrays/s vs grid](img/thesis_mrays_vs_grid.png)")
        body.append("")
        body.append("![memory vs voxels](img/memory_vs_voxels.png) ![space-time](img/space_time.png)")
        body.append("")
        # targets 1 and 2
        for (w, h) in res_list:
            k2 = [(g, ratio_data[(w, h, g, "k3tree")]) for g in grids if (w, h, g, "k3tree") in ratio_data]
            allsp = [x for _, (sp, _) in k2 for x in sp]
            allme = [x for _, (_, me) in k2 for x in me]
            sp_ok = all(x >= 1.0 for x in allsp)
            me_ok = all(x <= 0.10 for x in allme)
            grid_sp = ", ".join(f"{g}: {np.mean(sp):.2f}" for g, (sp, _) in k2)
            grid_me = ", ".join(f"{g}: {np.mean(me):.3f}" for g, (_, me) in k2)
            targets.append((f"k3tree (k=2) at least as fast as the octree at every grid ({w}x{h})",
                            sp_ok, f"speed ratio per grid (mean over models) {grid_sp}; "
                                   f"{sum(x >= 1 for x in allsp)}/{len(allsp)} model-grid cases >= 1.0; "
                                   f"thesis {thesis_fps_all:.2f}"))
            targets.append((f"k3tree (k=2) memory <= 0.10 of the octree's at every grid ({w}x{h})",
                            me_ok, f"memory ratio per grid {grid_me}; worst {max(allme):.3f}; thesis {thesis_mem_all:.2f} (x32)"))
            if (w, h) == (640, 480):
                k4 = [x for g in grids if (w, h, g, "k3tree-k4") in ratio_data for x in ratio_data[(w, h, g, "k3tree-k4")][0]]
                if k4:
                    shows.append(f"At 640x480 the k=4 tree's speed ratio to the octree is {np.mean(k4):.2f} on "
                                 f"average (k=2: {np.mean(allsp):.2f}).")
            shows.append(f"At {w}x{h} the k3tree (k=2) runs at {np.mean(allsp):.2f}x the octree's speed on "
                         f"average (range {min(allsp):.2f}-{max(allsp):.2f}; the thesis {thesis_fps_all:.2f}) "
                         f"with {np.mean(allme):.3f}x its memory (the thesis {thesis_mem_all:.2f} with its x32, "
                         f"{thesis_mem_all / 32:.4f} raw).")
        nsj = lambda r: r["frame_ms"] * 1e6 / max(1.0, r["rays"] * r["jumps_mean"])
        for kk in ("octree", "k3tree"):
            a, b = idx.get(("bunny", grids[0], kk, 640, 480)), idx.get(("bunny", grids[-1], kk, 640, 480))
            if a and b and grids[-1] != grids[0]:
                grows = nsj(b) > 1.1 * nsj(a)
                shows.append(f"The bunny's {STRUCT_LABEL[kk]} at 640x480 takes {a['jumps_mean_box']:.1f} jumps a ray "
                             f"at {grids[0]}^3 and {b['jumps_mean_box']:.1f} at {grids[-1]}^3, at {nsj(a):.0f} and "
                             f"{nsj(b):.0f} ns of frame time per jump (2 threads; memory "
                             f"{a['memory_bytes'] / 2 ** 20:.2f} vs {b['memory_bytes'] / 2 ** 20:.1f} MiB): "
                             + ("each step also gets dearer with the grid (likely deeper descents and cache misses)."
                                if grows else "the frame gets slower because rays take more steps, not because a "
                                "step gets dearer."))
        b512 = idx.get(("bunny", 512, "k3tree", 640, 480))
        if b512 and not (hl and hl.get("rows")):
            o3 = b512.get("open3d_mrays_s")
            targets.append(("at least 10 Mrays/s, 640x480 k3tree frame of the bunny at 512",
                            b512["mrays_s"] >= 10.0,
                            f"traversal {b512['mrays_s']:.2f} Mrays/s, engine.cast {f(b512.get('cast_mrays_s'))} Mrays/s; "
                            + (f"Open3D on the same rays {o3:.2f} Mrays/s (ours/Open3D {b512['mrays_s'] / o3:.2f})"
                               if o3 else "Open3D unavailable")))
        # mrays per structure at 640x480 (bunny, each grid)
        per = []
        for g in grids:
            line = [g]
            for kk in STRUCT_LABEL:
                r = idx.get(("bunny", g, kk, 640, 480))
                line.append(f(r["mrays_s"]) if r else "-")
            r = idx.get(("bunny", g, "octree", 640, 480))
            line.append(f(r.get("open3d_mrays_s")) if r and r.get("open3d_mrays_s") else "unavailable")
            per.append(line)
        if any(idx.get(("bunny", g, "octree", 640, 480)) for g in grids):
            body.append("### Mrays/s per structure, bunny, 640x480 (traversal, this benchmark)")
            body.append("")
            body.append(table(["grid"] + [STRUCT_LABEL[k] for k in STRUCT_LABEL] + ["Open3D (mesh)"], per))
            body.append("")

    # ------------------------------------------------ headline
    if hl and hl.get("rows"):
        rows = hl["rows"]
        r0 = rows[0]
        body.append(f"## Headline: Mrays/s per structure, bunny, {r0['width']}x{r0['height']}")
        body.append("")
        body.append(f"A separate, longer measurement ({r0['poses']} poses of the thesis's bunny path, median of "
                    f"{r0['repeats']} repeats after a warm-up, everything interleaved on the same rays): the "
                    f"traversal alone, the public `engine.cast` (validation + world-to-grid transform included), a "
                    f"whole `engine.render` frame in depth mode (primary rays only), and Open3D's "
                    f"`RaycastingScene.cast_rays` on the original triangles.")
        body.append("")
        hidx = {(r["grid"], r["structure"], r["what"]): r for r in rows}
        hgrids = sorted({r["grid"] for r in rows})
        whats = list(dict.fromkeys(r["what"] for r in rows if r["structure"] != "open3d"))
        tab = []
        for g in hgrids:
            o3 = hidx.get((g, "open3d", "cast_rays"))
            for wt in whats:
                line = [g, wt]
                for k in STRUCT_LABEL:
                    r = hidx.get((g, k, wt))
                    line.append(f"{r['mrays_s']:.2f} ({r['frame_ms']:.0f} ms)" if r else "-")
                line.append(f"{o3['mrays_s']:.2f} ({o3['frame_ms']:.0f} ms)" if o3 else "unavailable")
                tab.append(line)
        body.append(table(["grid", "measured"] + [STRUCT_LABEL[k] for k in STRUCT_LABEL] + ["Open3D (mesh)"], tab))
        body.append("")
        k512 = hidx.get((512, "k3tree", "traversal"))
        if k512:
            c512 = hidx.get((512, "k3tree", "engine.cast"))
            r512 = hidx.get((512, "k3tree", "engine.render depth"))
            o3 = hidx.get((512, "open3d", "cast_rays"))
            best = max(x["mrays_s"] for x in (k512, c512, r512) if x)
            targets.append(("at least 10 Mrays/s, 640x480 k3tree frame of the bunny at 512 (headline run)",
                            best >= 10.0,
                            f"traversal {k512['mrays_s']:.2f}, engine.cast {c512['mrays_s']:.2f}"
                            + (f", engine.render {r512['mrays_s']:.2f}" if r512 else "")
                            + (f" Mrays/s; Open3D on the same rays {o3['mrays_s']:.2f} Mrays/s "
                               f"(k3tree traversal / Open3D {k512['mrays_s'] / o3['mrays_s']:.2f})" if o3 else
                               " Mrays/s; Open3D unavailable")))
            shows.append(f"Headline (bunny 512, 640x480): octree {hidx[(512, 'octree', 'traversal')]['mrays_s']:.2f}, "
                         f"k3tree k=2 {k512['mrays_s']:.2f}, k=4 {hidx[(512, 'k3tree-k4', 'traversal')]['mrays_s']:.2f}, "
                         f"array {hidx[(512, 'array', 'traversal')]['mrays_s']:.2f} Mrays/s (traversal)"
                         + (f"; Open3D {o3['mrays_s']:.2f}" if o3 else "") + ". The public engine.cast "
                         f"delivers {c512['mrays_s']:.2f} Mrays/s on the same k3tree frame: its ray validation "
                         f"and world-to-grid transform cost {100 * (1 - c512['mrays_s'] / k512['mrays_s']):.0f} % "
                         f"of the throughput.")

    # ------------------------------------------------ experiment 2
    if tr and tr.get("rows"):
        rows = tr["rows"]
        body.append("## 2. Traversal: accuracy vs time")
        body.append("")
        body.append("Same rays (thesis camera poses, 640x480) over a dense byte occupancy; the exact answer "
                    "is `engine.cast` (the same in every structure). Wrong pixels: the walk hits where the "
                    "exact walk misses, or misses where it hits. Depth error over pixels both hit, in voxels. "
                    "`time vs engine array` is the frame time over the engine's exact dense-array walk, "
                    "measured interleaved. The approximate walks are `bench/approx_walks.py` (marked "
                    "approximate; the engine keeps the exact DDA).")
        body.append("")
        tab = []
        for r in rows:
            tab.append([r["model"], r["grid"], r["walk"], f(r["frame_ms"], 1), f(r["mrays_s"]), f(r["time_vs_engine_array"]),
                        f(r["wrong_hit_pct"], 3), f(r["wrong_miss_pct"], 3), f(r["depth_err_mean_vox"], 3),
                        f(r["depth_err_max_vox"], 2), f(r["steps_per_ray"], 1)])
        body.append(table(["model", "grid", "walk", "frame ms", "Mrays/s", "time vs engine array", "wrong hit %",
                           "wrong miss %", "depth err mean (vox)", "depth err max (vox)", "steps/ray"], tab))
        body.append("")
        plot_pareto(rows, img)
        body.append("![traversal pareto](img/traversal_pareto.png)")
        body.append("")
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
                shows.append(s)

    # ------------------------------------------------ experiment 3
    if vx and vx.get("rows"):
        rows = vx["rows"]
        body.append("## 3. Voxelization: accuracy vs time")
        body.append("")
        body.append(f"Cells missed / added are relative to the exact conservative set (`engine.voxelize`). "
                    f"Frames: the thesis's camera poses at {tuple(meta.get('config', {}).get('vox_resolution', (320, 240)))} "
                    f"through a k3tree of each method's cells; 'pixels differ' = hit cell (or miss) differs from "
                    f"the exact set's frame; 'leak rays' = rays the true mesh stops (exact ray-triangle, "
                    f"{vx.get('truth_backend')}) that pass through the method's voxels without a hit. "
                    f"trimesh runs in a child process with a time cap "
                    f"({meta.get('config', {}).get('trimesh_timeout', '?')} s); '-' = not run (capped or timed out).")
        body.append("")
        cfgm = meta.get("config", {})

        def status(r):
            if r.get("seconds") is not None:
                return f(r.get("seconds"), 3)
            if r["method"].startswith("trimesh"):
                cap = cfgm.get("trimesh_max_grid", {})
                if r["grid"] > cap.get(r["model"], cap.get("default", 0)):
                    return "not run (grid cap)"
                return f"timed out (> {cfgm.get('trimesh_timeout', '?')} s)"
            return f"not run (> {cfgm.get('sample_max_points', 0) / 1e6:.0f}M points)"
        tab = []
        for r in rows:
            tab.append([r["model"], r["grid"], r["method"], status(r), f(r.get("time_vs_engine")),
                        f(r.get("exact_cells")), f(r.get("cells")), f(r.get("missed_cells")), f(r.get("missed_pct"), 3),
                        f(r.get("added_cells")), f(r.get("pixels_differ_pct"), 3), f(r.get("leak_rays")),
                        f(r.get("leak_pct_of_mesh_hits"), 3)])
        body.append(table(["model", "grid", "method", "seconds", "time vs ours", "exact cells", "cells", "missed",
                           "missed %", "added", "pixels differ %", "leak rays", "leak % of mesh hits"], tab))
        body.append("")
        plot_voxelize(rows, img)
        body.append("![voxelize tradeoff](img/voxelize_tradeoff.png)")
        body.append("")
        if plot_leak_frames(results_dir, img):
            body.append("First camera pose of the bunny at the smallest grid, depth through each method's voxels; "
                        "red: rays the mesh stops that leak through the voxels.")
            body.append("")
            body.append("![voxelize frames](img/voxelize_frames.png)")
            body.append("")
        v256 = [r for r in rows if r["grid"] == 256]
        for m in dict.fromkeys(r["model"] for r in v256):
            ours = next(r for r in v256 if r["model"] == m and r["method"].startswith("engine"))
            tm = next((r for r in v256 if r["model"] == m and r["method"].startswith("trimesh")), None)
            if tm and tm.get("seconds"):
                sp = tm["seconds"] / ours["seconds"]
                targets.append((f"voxelize at 256 at least 10x faster than trimesh, zero missed cells ({m})",
                                sp >= 10 and ours["missed_cells"] == 0,
                                f"ours {ours['seconds']:.3f} s, trimesh {tm['seconds']:.2f} s ({sp:.1f}x); "
                                f"ours missed {ours['missed_cells']} cells, trimesh missed {tm['missed_cells']:,} "
                                f"({tm['missed_pct']:.2f} %), leak rays {tm['leak_rays']}"))
            elif tm and not status(tm).startswith("not run"):
                targets.append((f"voxelize at 256 at least 10x faster than trimesh ({m})", None,
                                f"trimesh {status(tm)}"))
        for r in rows:
            if r["method"].startswith("point") and r.get("leak_rays"):
                shows.append(f"Point sampling at {r['method'].split()[-1]} leaks {r['leak_rays']} rays through "
                             f"{r['model']} at {r['grid']}^3 ({r['missed_pct']:.1f} % cells missed); the exact "
                             f"voxelizer leaks none.")
                break
        tms = [r for r in rows if r["method"].startswith("trimesh") and r.get("seconds")]
        if tms:
            shows.append("trimesh's subdivide voxelizer misses " + ", ".join(
                f"{r['missed_pct']:.1f} % of the cells of {r['model']} at {r['grid']}^3 "
                f"({r['time_vs_engine']:.0f}x our time)" for r in tms) + ".")

    # ------------------------------------------------ experiment 4
    if fi and fi.get("rows"):
        rows = fi["rows"]
        body.append("## 4. Grid resolution vs fidelity")
        body.append("")
        body.append(f"Against exact ray-triangle hits on the original mesh ({fi.get('truth_backend')}), the same "
                    f"640x480 rays. Depth error |t_voxel - t_mesh| in mesh units over rays both hit; silhouette "
                    f"IoU of the hit masks; frame times measured interleaved with the mesh ray caster.")
        body.append("")
        tab = []
        for r in rows:
            tab.append([r["model"], r["grid"], f(r["voxels"]), f(r["depth_err_mean"], 5), f(r["depth_err_p95"], 5),
                        f(r["depth_err_mean_pct_extent"], 3), f(r["depth_err_mean_vox"]), f(r["silhouette_iou"], 4),
                        f(r["k3_frame_ms"], 1), f(r["octree_frame_ms"], 1), f(r["mesh_frame_ms"], 1),
                        mib(r["k3_memory_bytes"]), mib(r["octree_memory_bytes"]), mib(r["mesh_bytes"])])
        body.append(table(["model", "grid", "voxels", "depth err mean", "p95", "mean % of size", "mean (voxels)",
                           "silhouette IoU", "k3tree ms", "octree ms", "mesh ray cast ms", "k3tree MiB",
                           "octree MiB", "mesh MiB (float32)"], tab))
        body.append("")
        plot_fidelity(rows, img)
        body.append("![fidelity](img/fidelity.png)")
        body.append("")
        for m in dict.fromkeys(r["model"] for r in rows):
            q = sorted([r for r in rows if r["model"] == m], key=lambda r: r["grid"])
            a, b = q[0], q[-1]
            shows.append(f"{m}: from {a['grid']}^3 to {b['grid']}^3 the mean depth error falls from "
                         f"{a['depth_err_mean_pct_extent']:.2f} % to {b['depth_err_mean_pct_extent']:.3f} % of the "
                         f"model's size (in voxels: mean {a['depth_err_mean_vox']:.1f} and p95 "
                         f"{a['depth_err_p95'] / a['voxel_size']:.1f} at {a['grid']}^3, mean {b['depth_err_mean_vox']:.1f} "
                         f"and p95 {b['depth_err_p95'] / b['voxel_size']:.1f} at {b['grid']}^3) and silhouette IoU rises from {a['silhouette_iou']:.3f} to "
                         f"{b['silhouette_iou']:.4f}, while the k3tree frame goes from {a['k3_frame_ms']:.0f} to "
                         f"{b['k3_frame_ms']:.0f} ms and its memory from {a['k3_memory_bytes'] / 1024:.0f} KiB to "
                         f"{b['k3_memory_bytes'] / 2 ** 20:.1f} MiB.")

    # ------------------------------------------------ experiment 5
    body.append("## 5. Peers on the same work")
    body.append("")
    if th and th.get("rows"):
        rows = [r for r in th["rows"] if (r["width"], r["height"]) == (640, 480)]
        have = [r for r in rows if r.get("open3d_mrays_s")]
        if have:
            tab = []
            for (m, g) in dict.fromkeys((r["model"], r["grid"]) for r in have):
                rr = {r["structure"]: r for r in have if r["model"] == m and r["grid"] == g}
                o3 = next(iter(rr.values()))["open3d_mrays_s"]
                tab.append([m, g, f(o3)] + [f(rr[k]["mrays_s"] / o3) if k in rr else "-" for k in STRUCT_LABEL])
            body.append("Open3D `RaycastingScene.cast_rays` on the original triangles (float32, Embree BVH, all "
                        "cores), the same 640x480 camera rays, timed interleaved with our structures: Open3D's "
                        "Mrays/s and each structure's Mrays/s as a ratio to it (> 1: ours faster).")
            body.append("")
            body.append(table(["model", "grid", "Open3D Mrays/s"] + [f"{STRUCT_LABEL[k]} / Open3D" for k in STRUCT_LABEL], tab))
            body.append("")
        else:
            body.append(f"Open3D: **unavailable** on this machine ({mach.get('open3d')}); its column is empty.")
            body.append("")
    if vx and vx.get("rows"):
        tms = [r for r in vx["rows"] if r["method"].startswith("trimesh")]
        ours = {(r["model"], r["grid"]): r for r in vx["rows"] if r["method"].startswith("engine")}
        tab = [[r["model"], r["grid"], f(ours[(r["model"], r["grid"])]["seconds"], 3), f(r.get("seconds"), 2),
                f(r.get("time_vs_engine"), 1) if r.get("seconds") else "not run / timed out",
                f(r.get("missed_pct"), 2)] for r in tms]
        body.append("trimesh `voxelized` (subdivide) vs `engine.voxelize` on the same triangles:")
        body.append("")
        body.append(table(["model", "grid", "ours s", "trimesh s", "trimesh / ours", "trimesh missed %"], tab))
        body.append("")

    # ------------------------------------------------ effects
    body.append("## 6. Effect cost (issue 5)")
    body.append("")
    if ef and ef.get("rows"):
        rows = ef["rows"]
        body.append("The bunny, 640x480, the thesis's bunny camera, `engine.render(mode='shaded', scene=...)`; "
                    "every effect set of one structure and grid interleaved in the same loop; ratio to the "
                    "primary-only frame (flat albedo, no light) of the same run. `+ shadows`, `+ AO`, `+ fog` each "
                    "add one effect to lambert + smooth normals.")
        body.append("")
        sets = list(dict.fromkeys(r["effects"] for r in rows))
        cols = list(dict.fromkeys((r["grid"], r["structure"]) for r in rows))
        idx = {(r["grid"], r["structure"], r["effects"]): r for r in rows}
        tab = []
        for s in sets:
            line = [s]
            for c in cols:
                r = idx.get((c[0], c[1], s))
                line.append(f"{r['frame_ms']:.0f} ms / {r['ratio_to_primary']:.2f}" if r else "-")
            tab.append(line)
        body.append(table(["effects"] + [f"{g}^3 {STRUCT_LABEL[k]}" for g, k in cols], tab))
        body.append("")
        off = [(c, idx.get((c[0], c[1], "primary only")), idx.get((c[0], c[1], "engine.cast (no frame)"))) for c in cols]
        off = [(c, a["frame_ms"] / b["frame_ms"]) for c, a, b in off if a and b]
        if off:
            mean_off = float(np.mean([x for _, x in off]))
            targets.append(("effects that are off cost under 3 % (primary-only frame / bare engine.cast of the "
                            "same rays, mean over the cases; single cases carry the machine's noise)",
                            mean_off < 1.03, f"mean {mean_off:.3f}; " + ", ".join(f"{g}^3 {STRUCT_LABEL[k]} {x:.2f}" for (g, k), x in off)))
            b512 = [(k, idx.get((512, k, "primary only"))) for k in ("k3tree",)]
            for k, r in b512:
                if r:
                    shows.append(f"A whole primary-only 640x480 frame of the bunny at 512 through the k3tree "
                                 f"(engine.render) takes {r['frame_ms']:.0f} ms, {0.3072 / (r['frame_ms'] / 1e3):.2f} Mrays/s.")
        for name in ("+ shadows", "+ AO 4", "+ AO 16", "+ fog"):
            xs = [idx[(c[0], c[1], name)]["ratio_to_primary"] for c in cols if (c[0], c[1], name) in idx]
            if xs:
                shows.append(f"Effect cost: {name} makes a frame {min(xs):.2f}-{max(xs):.2f}x the primary-only frame.")
        if (img / "effects.png").exists():
            body.append("![effects](img/effects.png)")
            body.append("")
        rays = [(r["effects"], r.get("rays"), r.get("effects_run")) for r in rows if r["grid"] == cols[0][0] and r["structure"] == cols[0][1]]
        body.append("Rays cast by kind and the effects that ran (first column's case): " +
                    "; ".join(f"{e}: {ry} {er}" for e, ry, er in rays if ry is not None) + ".")
        body.append("")
    else:
        body.append("Not measured in this run: the effects experiment did not run.")
        body.append("")

    # ------------------------------------------------ summary first
    L.append("## Targets")
    L.append("")
    L.append(table(["target", "met?", "figures"],
                   [[t, "**yes**" if ok else ("**no**" if ok is False else "n/a"), fig] for t, ok, fig in targets]))
    L.append("")
    L.append("## What this shows")
    L.append("")
    met = [t for t, ok, _ in targets if ok]
    notmet = [t for t, ok, _ in targets if ok is False]
    if targets:
        L.append(f"Of {len(targets)} target checks, {len(met)} are met and {len(notmet)} are not"
                 + (": not met are " + "; ".join(notmet) + "." if notmet else "."))
        L.append("")
    for s in shows:
        L.append(f"- {s}")
    L.append("")
    L.extend(body)
    L.append("## Files")
    L.append("")
    L.append("Raw results: " + ", ".join(f"[`{p.name}`](results/{p.name})" for p in sorted(results_dir.glob("*"))
                                          if p.suffix in (".csv", ".json", ".txt")) + ".")
    L.append("")
    (out / "study.md").write_text("\n".join(L) + "\n")
