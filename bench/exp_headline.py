"""Headline: Mrays/s per structure for a 640x480 frame of the bunny, with more repeats.

The bunny at the configured grids, the thesis's bunny path, every structure's traversal,
the public engine.cast, a whole engine.render frame (mode="depth": primary rays only) for
each tree, and Open3D on the original mesh, all on the same rays and interleaved.
"""
from __future__ import annotations

import gc

import numpy as np

import engine

from .common import MeshRaycaster, frame_variants, interleaved, open3d_module, path_poses, pose_camera, progress
from .report import label, structures, table

NAME = "headline"
_QUICK = {"grids": [256], "resolution": (640, 480), "poses": 2, "repeats": 3}
CONFIG = {"quick": _QUICK, "full": dict(_QUICK, grids=[256, 512, 1024], poses=4, repeats=5)}


def run(cfg, models, log, folders) -> dict:
    model = next(m for m in models if m.name == "bunny")
    peer = MeshRaycaster(model.mesh.triangles) if open3d_module() is not None else None
    w, h = cfg["resolution"]
    framed = {v.name for v in frame_variants()}
    rows = []
    bar = progress(total=len(cfg["grids"]), desc="headline")
    for n in cfg["grids"]:
        grid = engine.voxelize(model.mesh, n)
        built = {v.name: v.build(grid) for v in engine.variants()}
        poses = path_poses(model.path_file, cfg["poses"])
        acc = {}
        for pose in poses:
            cam = pose_camera(grid, pose, w, h)
            o, d = cam.rays()
            og, dg = engine.grid_rays(built["octree"], o, d)
            cont = {}
            for key, s in built.items():
                cont[f"{key}|traversal"] = (lambda s=s: engine.cast_grid(s, og, dg, validate=False))
                cont[f"{key}|engine.cast"] = (lambda s=s: engine.cast(s, o, d))
                if key in framed:
                    cont[f"{key}|engine.render depth"] = (lambda s=s: engine.render(s, cam, mode="depth"))
            if peer is not None:
                cont["open3d|cast_rays"] = lambda: peer.cast(o, d)
            res = interleaved(cont, cfg["repeats"])
            for k, (sec, _) in res.items():
                acc.setdefault(k, []).append(sec)
        for k, secs in acc.items():
            key, what = k.split("|")
            ft = float(np.mean(secs))
            rows.append({"model": "bunny", "grid": n, "structure": key, "what": what, "width": w, "height": h,
                         "poses": len(poses), "repeats": cfg["repeats"], "frame_ms": 1e3 * ft,
                         "mrays_s": w * h / ft / 1e6,
                         "memory_bytes": built[key].stats()["memory_bytes"] if key in built else None})
        log(f"headline bunny {n} done")
        del built, grid
        gc.collect()
        bar.update(1)
    bar.close()
    return {"rows": rows}


def report(page, saved) -> None:
    if not (saved and saved.get("rows")):
        return
    rows = saved["rows"]
    r0 = rows[0]
    page.add(f"## Headline: Mrays/s per structure, bunny, {r0['width']}x{r0['height']}")
    page.add(f"A separate, longer measurement ({r0['poses']} poses of the thesis's bunny path, median of "
             f"{r0['repeats']} repeats after a warm-up, everything interleaved on the same rays): the "
             f"traversal alone, the public `engine.cast` (validation + world-to-grid transform included), a "
             f"whole `engine.render` frame in depth mode (primary rays only), and Open3D's "
             f"`RaycastingScene.cast_rays` on the original triangles.")
    hidx = {(r["grid"], r["structure"], r["what"]): r for r in rows}
    hgrids = sorted({r["grid"] for r in rows})
    whats = list(dict.fromkeys(r["what"] for r in rows if r["structure"] != "open3d"))
    tab = []
    for g in hgrids:
        o3 = hidx.get((g, "open3d", "cast_rays"))
        for wt in whats:
            line = [g, wt]
            for k in structures():
                r = hidx.get((g, k, wt))
                line.append(f"{r['mrays_s']:.2f} ({r['frame_ms']:.0f} ms)" if r else "-")
            line.append(f"{o3['mrays_s']:.2f} ({o3['frame_ms']:.0f} ms)" if o3 else "unavailable")
            tab.append(line)
    page.add(table(["grid", "measured"] + [label(k) for k in structures()] + ["Open3D (mesh)"], tab))
    k512 = hidx.get((512, "k3tree", "traversal"))
    if k512:
        c512 = hidx.get((512, "k3tree", "engine.cast"))
        r512 = hidx.get((512, "k3tree", "engine.render depth"))
        o3 = hidx.get((512, "open3d", "cast_rays"))
        best = max(x["mrays_s"] for x in (k512, c512, r512) if x)
        page.targets.append(("at least 10 Mrays/s, 640x480 k3tree frame of the bunny at 512 (headline run)",
                             best >= 10.0,
                             f"traversal {k512['mrays_s']:.2f}, engine.cast {c512['mrays_s']:.2f}"
                             + (f", engine.render {r512['mrays_s']:.2f}" if r512 else "")
                             + (f" Mrays/s; Open3D on the same rays {o3['mrays_s']:.2f} Mrays/s "
                                f"(k3tree traversal / Open3D {k512['mrays_s'] / o3['mrays_s']:.2f})" if o3 else
                                " Mrays/s; Open3D unavailable")))
        page.shows.append(f"Headline (bunny 512, 640x480): octree {hidx[(512, 'octree', 'traversal')]['mrays_s']:.2f}, "
                          f"k3tree k=2 {k512['mrays_s']:.2f}, k=4 {hidx[(512, 'k3tree-k4', 'traversal')]['mrays_s']:.2f}, "
                          f"array {hidx[(512, 'array', 'traversal')]['mrays_s']:.2f} Mrays/s (traversal)"
                          + (f"; Open3D {o3['mrays_s']:.2f}" if o3 else "") + ". The public engine.cast "
                          f"delivers {c512['mrays_s']:.2f} Mrays/s on the same k3tree frame: its ray validation "
                          f"and world-to-grid transform cost {100 * (1 - c512['mrays_s'] / k512['mrays_s']):.0f} % "
                          f"of the throughput.")
