"""Experiment 1: the thesis's benchmark redone (and the peers section's Open3D column).

Per model, grid and structure: the camera visits ``poses`` points of the thesis's own path;
at each pose every structure (and Open3D on the original mesh, at 640x480) casts the same
rays, interleaved, one warm-up then ``repeats`` timed rounds, median per pose. Frame time is
the mean over the poses of those medians; Mrays/s = rays a frame / frame time (every ray of
the frame counts, as in the thesis).

Two timings per structure: ``trav`` is the traversal alone (rays already in grid
coordinates, engine.cast_grid: the thesis's work per frame) and ``cast`` is the public
engine.cast (validation and the world-to-grid transform included).
"""
from __future__ import annotations

import gc
from pathlib import Path

import numpy as np

import engine

from .common import (MeshRaycaster, interleaved_rounds, medians, open3d_module, path_poses, pose_camera,
                     progress, thesis_rows)
from .report import color, f, label, mib, pyplot, structures, table

NAME = "thesis"
_QUICK = {
    "grids": [64, 256],
    "resolutions": [(256, 144), (640, 480)],
    "peer_resolution": (640, 480),    # where Open3D and engine.cast are timed too
    "cast_structures": ["octree", "k3tree"],
    "poses": 2,
    "repeats": 2,
}
CONFIG = {"quick": _QUICK,
          "full": dict(_QUICK, grids=[64, 128, 256, 512, 1024], poses=3, repeats=3)}

# Our names -> the thesis's, in bench/thesis/output.csv.
THESIS_DATASET = {"bunny": "bunny", "teapot": "teapot", "menger": "cube", "city": "city",
                  "city-thesis": "city"}
THESIS_TYPE = {"array": "matrix", "octree": "octree", "k3tree": "k3-tree"}


def run(cfg, models, log, folders) -> dict:
    rows = []
    agree_fail = []
    total = sum(len(cfg["grids"]) for _ in models)
    bar = progress(total=total, desc="exp1 thesis")
    for model in models:
        peer = None
        if open3d_module() is not None:
            peer = MeshRaycaster(model.mesh.triangles)
        for n in cfg["grids"]:
            bar.set_postfix_str(f"{model.name} {n}")
            grid = engine.voxelize(model.mesh, n)
            vox_s = grid.voxelize_seconds
            built = {v.name: v.build(grid) for v in engine.variants()}
            poses = path_poses(model.path_file, cfg["poses"])
            for (w, h) in cfg["resolutions"]:
                acc = {key: {"trav": [], "rounds": [], "cast": [], "jumps_sum": 0, "jumps_max": 0, "box_rays": 0,
                             "hits": 0, "rays": 0} for key in built}
                peer_t = []
                for pose in poses:
                    o, d = pose_camera(grid, pose, w, h).rays()
                    # every structure has the grid's transform: one set of grid rays serves all
                    og, dg = engine.grid_rays(next(iter(built.values())), o, d)
                    cont = {}
                    for key, s in built.items():
                        cont[f"trav:{key}"] = (lambda s=s: engine.cast_grid(s, og, dg, validate=False))
                        if (w, h) == cfg["peer_resolution"] and key in cfg["cast_structures"]:
                            cont[f"cast:{key}"] = (lambda s=s: engine.cast(s, o, d))
                    use_peer = peer is not None and (w, h) == cfg["peer_resolution"]
                    if use_peer:
                        cont["open3d"] = lambda: peer.cast(o, d)
                    rounds = interleaved_rounds(cont, cfg["repeats"])
                    res = medians(rounds)
                    ref = None
                    for key in built:
                        hits = res[f"trav:{key}"][1]
                        a = acc[key]
                        a["trav"].append(res[f"trav:{key}"][0])
                        a["rounds"].append(rounds[f"trav:{key}"][0])
                        if f"cast:{key}" in res:
                            a["cast"].append(res[f"cast:{key}"][0])
                        a["jumps_sum"] += int(hits.jumps.sum())
                        a["jumps_max"] = max(a["jumps_max"], int(hits.jumps.max()))
                        a["box_rays"] += int((hits.jumps > 0).sum())
                        a["hits"] += int(np.isfinite(hits.t).sum())
                        a["rays"] += len(hits)
                        if ref is None:
                            ref = hits
                        elif not (np.array_equal(ref.t, hits.t) and np.array_equal(ref.voxel, hits.voxel)):
                            agree_fail.append((model.name, n, key))
                    if use_peer:
                        peer_t.append(res["open3d"][0])
                    del res, cont
                for key, s in built.items():
                    a = acc[key]
                    st = s.stats()
                    frame_trav = float(np.mean(a["trav"]))
                    frame_cast = float(np.mean(a["cast"])) if a["cast"] else float("nan")
                    rays = w * h
                    row = {
                        "model": model.name, "grid": n, "structure": key, "width": w, "height": h,
                        "rays": rays, "poses": len(poses),
                        "frame_ms": 1e3 * frame_trav, "mrays_s": rays / frame_trav / 1e6,
                        # round r's frame time: the mean over the poses of their round-r times
                        "round_ms": [1e3 * float(x) for x in np.mean(a["rounds"], axis=0)],
                        "cast_frame_ms": 1e3 * frame_cast, "cast_mrays_s": rays / frame_cast / 1e6,
                        "jumps_mean": a["jumps_sum"] / a["rays"],
                        "jumps_mean_box": a["jumps_sum"] / max(1, a["box_rays"]),
                        "jumps_max": a["jumps_max"],
                        "hit_share": a["hits"] / a["rays"], "box_share": a["box_rays"] / a["rays"],
                        "memory_bytes": st["memory_bytes"], "attribute_bytes": st["attribute_bytes"],
                        "bits_per_voxel": st["bits_per_voxel"],
                        "bytes_per_voxel": st["memory_bytes"] / max(1, st["voxels"]),
                        "internal_nodes": st["internal_nodes"], "voxels": st["voxels"],
                        "levels": st["levels"], "dimensionality": st["dimensionality_mean"],
                        "voxelize_s": vox_s, "build_s": st["build_seconds"],
                        "open3d_frame_ms": 1e3 * float(np.mean(peer_t)) if peer_t else None,
                        "open3d_mrays_s": rays / float(np.mean(peer_t)) / 1e6 if peer_t else None,
                    }
                    rows.append(row)
            log(f"exp1 {model.name} {n}: {len(grid)} voxels, voxelize {vox_s:.2f}s")
            del built, grid
            gc.collect()
            bar.update(1)
    bar.close()
    return {"rows": rows, "disagreements": agree_fail,
            "peer_backend": "open3d RaycastingScene.cast_rays" if open3d_module() else None}


# ---------------------------------------------------------------- the report

def _round_ratios(pairs):
    """(table's, target's) speed ratio per round from (k3tree round_ms, octree round_ms) a model:
    the mean over the models of the k3tree's Mrays/s over that of the octree's (the table's
    convention), and the mean over the models of their ratios (the target's), each from one
    round's times. ([], []) when a row has no rounds (results saved before they were kept)."""
    if not pairs or any(not a or not b or len(a) != len(b) for a, b in pairs):
        return [], []
    k3 = 1.0 / np.array([a for a, _ in pairs])  # per model and round; rays cancel in the ratios
    oc = 1.0 / np.array([b for _, b in pairs])
    return list(k3.mean(axis=0) / oc.mean(axis=0)), list((k3 / oc).mean(axis=0))


def report(page, saved) -> None:
    """Section 1, and the Open3D paragraph of the peers section."""
    if not (saved and saved.get("rows")):
        return
    rows = saved["rows"]
    img = page.folders.img
    headline = page.results.get("headline")
    k3trees = [v.name for v in engine.variants() if v.kind == "k3tree"]
    thesis_by, thesis_ratio, thesis_fps_all, thesis_mem_all = thesis_reference()
    page.add("## 1. The thesis's benchmark, redone")
    page.add("Our frames run the same camera paths over the same kind of models, with 2 threads "
             "(the thesis: 1 thread, C++, i3-10105 at 3.8 GHz). `trav` is the traversal alone "
             "(rays already in grid coordinates: the thesis's work per frame); `engine.cast` adds the "
             "public call's validation and world-to-grid transform. Our memory is the exact bytes "
             "of occupancy + navigation (`memory_bytes`): 1 bit a cell for the array, 32 bytes an "
             "internal node for the octree, T + rank directory + L for the k3tree (normals are "
             "separate, `attribute_bytes`). The thesis's k3-tree memory is its x32 figure.")
    if saved.get("disagreements"):
        page.body.append(f"**Structures disagreed** on {len(saved['disagreements'])} cases: {saved['disagreements'][:5]}")
    else:
        page.add("All structures returned identical `t` and `voxel` for every ray of every frame "
                 "(checked in the run).")
    # ratios per grid
    res_list = list(dict.fromkeys((r["width"], r["height"]) for r in rows))
    grids = sorted({r["grid"] for r in rows})
    idx = {(r["model"], r["grid"], r["structure"], r["width"], r["height"]): r for r in rows}
    mods = list(dict.fromkeys(r["model"] for r in rows))
    ratio_rows = []
    ratio_data = {}
    for (w, h) in res_list:
        for g in grids:
            for kk in k3trees:
                sp, me, ka, ob, pairs = [], [], [], [], []
                for m in mods:
                    a, b = idx.get((m, g, kk, w, h)), idx.get((m, g, "octree", w, h))
                    if a and b:
                        sp.append(a["mrays_s"] / b["mrays_s"])
                        me.append(a["memory_bytes"] / b["memory_bytes"])
                        ka.append(a["mrays_s"])
                        ob.append(b["mrays_s"])
                        pairs.append((a.get("round_ms"), b.get("round_ms")))
                if not sp:
                    continue
                table_rounds, target_rounds = _round_ratios(pairs)
                ratio_data[(w, h, g, kk)] = (sp, me, target_rounds)
                tf, tm = thesis_ratio.get(g, (None, None))
                ratio_rows.append([f"{w}x{h}", g, label(kk), f(np.mean(ka) / np.mean(ob)),
                                   f"{f(min(table_rounds))}-{f(max(table_rounds))}" if table_rounds else "-",
                                   f(min(sp)), f(max(sp)), f(np.mean(me), 3), f(max(me), 3), f(tf), f(tm, 3),
                                   f(tm / 32 if tm else None, 4)])
    page.add("### k3tree / octree: time and memory ratios")
    page.add(f"Speed ratio = mean k3tree Mrays/s over the models / mean octree Mrays/s (1.0 = as fast; "
             f"the thesis's FPS ratio, same convention, averaged {thesis_fps_all:.2f}), with the smallest and "
             f"largest ratio of one model; rounds = the range over the repeats of the speed ratio taken "
             f"within each round (every structure of a frame ran side by side in each), the ratio's own "
             f"noise; memory ratio = k3tree / octree `memory_bytes`, mean and largest "
             f"over the models (the thesis: {thesis_mem_all:.2f} with its x32, i.e. {thesis_mem_all / 32:.4f} "
             f"raw). Thesis columns: its 7 models at that grid.")
    page.add(table(["rays", "grid", "structure", "speed ratio", "rounds", "min", "max", "memory ratio",
                    "max", "thesis speed", "thesis memory (x32)", "thesis memory raw"], ratio_rows))
    # per-row table at thesis rays
    for (w, h) in res_list:
        page.add(f"### Per model, grid and structure at {w}x{h} rays")
        hdr = ["model", "grid", "structure", "Mrays/s", "frame ms"]
        if (w, h) == (640, 480):
            hdr += ["engine.cast Mrays/s", "Open3D Mrays/s", "ours/Open3D"]
        hdr += ["jumps avg", "jumps max", "ns/jump", "memory MiB", "bits/voxel", "internal nodes", "voxels",
                "dim", "voxelize s", "build s"]
        if (w, h) == (256, 144):
            hdr += ["thesis Mrays/s", "thesis jumps", "thesis memory MiB", "thesis internal", "thesis voxels"]
        tab = []
        for r in sorted([r for r in rows if (r["width"], r["height"]) == (w, h)],
                        key=lambda r: (mods.index(r["model"]), r["grid"], structures().index(r["structure"]))):
            line = [r["model"], r["grid"], label(r["structure"]), f(r["mrays_s"]), f(r["frame_ms"], 1)]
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
        page.add(table(hdr, tab))
    page.add("Jumps are averaged over the rays that enter the grid's box (the others take none); "
             "ns/jump = frame wall time / all jumps of the frame (2 threads). "
             "Thesis columns come from `bench/thesis/output.csv` for the same dataset "
             "(`menger` is its `cube`; our procedural `city` is a different mesh from the thesis's "
             "`city`, shown for scale; `city-thesis` is its own city.stl when the run was pointed at "
             "it).")
    plot_thesis(rows, thesis_by, img)
    plot_memory(rows, thesis_by, img)
    plot_space_time(rows, img)
    page.add("![Mrays/s vs grid](img/thesis_mrays_vs_grid.png)")
    page.add("![memory vs voxels](img/memory_vs_voxels.png) ![space-time](img/space_time.png)")
    # targets 1 and 2
    for (w, h) in res_list:
        k2 = [(g, ratio_data[(w, h, g, "k3tree")]) for g in grids if (w, h, g, "k3tree") in ratio_data]
        allsp = [x for _, (sp, _, _) in k2 for x in sp]
        allme = [x for _, (_, me, _) in k2 for x in me]
        # the criterion: at every grid the mean over the models >= 1.0 and no model below 0.95
        sp_ok = bool(k2) and all(np.mean(sp) >= 1.0 and min(sp) >= 0.95 for _, (sp, _, _) in k2)
        me_ok = all(x <= 0.10 for x in allme)
        grid_sp = ", ".join(f"{g}: {np.mean(sp):.3f}, lowest {min(sp):.2f}"
                            + (f" (rounds {min(rr):.2f}-{max(rr):.2f})" if rr else "") for g, (sp, _, rr) in k2)
        grid_me = ", ".join(f"{g}: {np.mean(me):.3f}" for g, (_, me, _) in k2)
        page.targets.append((f"k3tree (k=2) at least as fast as the octree at every grid ({w}x{h}: the mean "
                             f"over the models >= 1.0, none below 0.95)",
                             sp_ok, f"speed ratio per grid (mean over models, lowest model) {grid_sp}; "
                                    f"{sum(x >= 1 for x in allsp)}/{len(allsp)} model-grid cases >= 1.0; "
                                    f"thesis {thesis_fps_all:.2f}"))
        page.targets.append((f"k3tree (k=2) memory <= 0.10 of the octree's at every grid ({w}x{h})",
                             me_ok, f"memory ratio per grid {grid_me}; worst {max(allme):.3f}; thesis {thesis_mem_all:.2f} (x32)"))
        if (w, h) == (640, 480):
            k4 = [x for g in grids if (w, h, g, "k3tree-k4") in ratio_data for x in ratio_data[(w, h, g, "k3tree-k4")][0]]
            if k4:
                page.shows.append(f"At 640x480 the k=4 tree's speed ratio to the octree is {np.mean(k4):.2f} on "
                                  f"average (k=2: {np.mean(allsp):.2f}).")
        page.shows.append(f"At {w}x{h} the k3tree (k=2) runs at {np.mean(allsp):.2f}x the octree's speed on "
                          f"average (range {min(allsp):.2f}-{max(allsp):.2f}; the thesis {thesis_fps_all:.2f}) "
                          f"with {np.mean(allme):.3f}x its memory (the thesis {thesis_mem_all:.2f} with its x32, "
                          f"{thesis_mem_all / 32:.4f} raw).")
    nsj = lambda r: r["frame_ms"] * 1e6 / max(1.0, r["rays"] * r["jumps_mean"])
    for kk in ("octree", "k3tree"):
        a, b = idx.get(("bunny", grids[0], kk, 640, 480)), idx.get(("bunny", grids[-1], kk, 640, 480))
        if a and b and grids[-1] != grids[0]:
            grows = nsj(b) > 1.1 * nsj(a)
            page.shows.append(f"The bunny's {label(kk)} at 640x480 takes {a['jumps_mean_box']:.1f} jumps a ray "
                              f"at {grids[0]}^3 and {b['jumps_mean_box']:.1f} at {grids[-1]}^3, at {nsj(a):.0f} and "
                              f"{nsj(b):.0f} ns of frame time per jump (2 threads; memory "
                              f"{a['memory_bytes'] / 2 ** 20:.2f} vs {b['memory_bytes'] / 2 ** 20:.1f} MiB): "
                              + ("each step also gets dearer with the grid (likely deeper descents and cache misses)."
                                 if grows else "the frame gets slower because rays take more steps, not because a "
                                 "step gets dearer."))
    b512 = idx.get(("bunny", 512, "k3tree", 640, 480))
    if b512 and not (headline and headline.get("rows")):
        o3 = b512.get("open3d_mrays_s")
        page.targets.append(("at least 10 Mrays/s, 640x480 k3tree frame of the bunny at 512",
                             b512["mrays_s"] >= 10.0,
                             f"traversal {b512['mrays_s']:.2f} Mrays/s, engine.cast {f(b512.get('cast_mrays_s'))} Mrays/s; "
                             + (f"Open3D on the same rays {o3:.2f} Mrays/s (ours/Open3D {b512['mrays_s'] / o3:.2f})"
                                if o3 else "Open3D unavailable")))
    # mrays per structure at 640x480 (bunny, each grid)
    per = []
    for g in grids:
        line = [g]
        for kk in structures():
            r = idx.get(("bunny", g, kk, 640, 480))
            line.append(f(r["mrays_s"]) if r else "-")
        r = idx.get(("bunny", g, "octree", 640, 480))
        line.append(f(r.get("open3d_mrays_s")) if r and r.get("open3d_mrays_s") else "unavailable")
        per.append(line)
    if any(idx.get(("bunny", g, "octree", 640, 480)) for g in grids):
        page.add("### Mrays/s per structure, bunny, 640x480 (traversal, this benchmark)")
        page.add(table(["grid"] + [label(k) for k in structures()] + ["Open3D (mesh)"], per))
    _open3d_peer(page, rows)


def _open3d_peer(page, rows) -> None:
    """Open3D's Mrays/s and ours as a ratio to it, for the peers section."""
    have = [r for r in rows if (r["width"], r["height"]) == (640, 480) and r.get("open3d_mrays_s")]
    if have:
        tab = []
        for (m, g) in dict.fromkeys((r["model"], r["grid"]) for r in have):
            rr = {r["structure"]: r for r in have if r["model"] == m and r["grid"] == g}
            o3 = next(iter(rr.values()))["open3d_mrays_s"]
            tab.append([m, g, f(o3)] + [f(rr[k]["mrays_s"] / o3) if k in rr else "-" for k in structures()])
        page.peers.append("Open3D `RaycastingScene.cast_rays` on the original triangles (float32, Embree BVH, all "
                          "cores), the same 640x480 camera rays, timed interleaved with our structures: Open3D's "
                          "Mrays/s and each structure's Mrays/s as a ratio to it (> 1: ours faster).")
        page.peers.append("")
        page.peers.append(table(["model", "grid", "Open3D Mrays/s"] + [f"{label(k)} / Open3D" for k in structures()], tab))
        page.peers.append("")
    else:
        why = page.meta.get("machine", {}).get("open3d")
        page.peers.append(f"Open3D: **unavailable** on this machine ({why}); its column is empty.")
        page.peers.append("")


def thesis_reference():
    """The thesis's own figures: its rows by (dataset, structure, grid), its k3-tree / octree
    (speed, memory) ratios per grid, and the means of those ratios over the grids."""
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

def plot_thesis(rows, thesis_by, img: Path, res=(256, 144)):
    plt = pyplot()
    models = list(dict.fromkeys(r["model"] for r in rows))
    fig, axes = plt.subplots(1, len(models), figsize=(3.4 * len(models), 3.2), squeeze=False)
    for ax, m in zip(axes[0], models):
        for key in structures():
            rr = sorted([r for r in rows if r["model"] == m and r["structure"] == key
                         and (r["width"], r["height"]) == tuple(res)], key=lambda r: r["grid"])
            if rr:
                ax.plot([r["grid"] for r in rr], [r["mrays_s"] for r in rr], "o-", color=color(key),
                        label=f"ours {label(key)}")
            tk = THESIS_TYPE.get(key)
            if tk:
                tr = [(g, thesis_by.get((THESIS_DATASET.get(m, m), tk, g))) for g in (64, 128, 256, 512, 1024)]
                tr = [(g, float(t["Mrps"])) for g, t in tr if t]
                if tr:
                    ax.plot(*zip(*tr), "s--", color=color(key), alpha=0.55, label=f"thesis {tk}")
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
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    seen = set()
    for key in structures():
        rr = [r for r in rows if r["structure"] == key and (r["width"], r["height"]) == (256, 144)]
        if rr:
            ax.scatter([r["voxels"] for r in rr], [r["memory_bytes"] for r in rr], color=color(key),
                       label=f"ours {label(key)}", s=18)
    for (ds, tk, g), t in thesis_by.items():
        key = {v: k for k, v in THESIS_TYPE.items()}[tk]
        lab = f"thesis {tk}" if tk not in seen else None
        seen.add(tk)
        ax.scatter(float(t["voxel_count"]), float(t["memory_usage"]), marker="x", color=color(key),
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
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for key in structures():
        rr = [r for r in rows if r["structure"] == key and (r["width"], r["height"]) == tuple(res)]
        if not rr:
            continue
        for m in dict.fromkeys(r["model"] for r in rr):
            q = sorted([r for r in rr if r["model"] == m], key=lambda r: r["grid"])
            ax.plot([r["memory_bytes"] for r in q], [r["frame_ms"] for r in q], "o-", color=color(key),
                    alpha=0.7, ms=3, label=label(key) if m == rr[0]["model"] else None)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("memory bytes")
    ax.set_ylabel(f"frame ms ({res[0]}x{res[1]}, traversal)")
    ax.set_title("Space-time trade-off (one line per model, grids 64..1024)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(img / "space_time.png")
    plt.close(fig)
