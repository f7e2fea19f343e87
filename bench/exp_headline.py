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


def run(cfg, models, log) -> dict:
    model = next(m for m in models if m.name == "bunny")
    peer = MeshRaycaster(model.mesh.triangles) if open3d_module() is not None else None
    w, h = cfg["peer_resolution"]
    framed = {v.name for v in frame_variants()}
    rows = []
    bar = progress(total=len(cfg["headline_grids"]), desc="headline")
    for n in cfg["headline_grids"]:
        grid = engine.voxelize(model.mesh, n)
        built = {v.name: v.build(grid) for v in engine.variants()}
        poses = path_poses(model.path_file, cfg["headline_poses"])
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
            res = interleaved(cont, cfg["headline_repeats"])
            for k, (sec, _) in res.items():
                acc.setdefault(k, []).append(sec)
        for k, secs in acc.items():
            key, what = k.split("|")
            ft = float(np.mean(secs))
            rows.append({"model": "bunny", "grid": n, "structure": key, "what": what, "width": w, "height": h,
                         "poses": len(poses), "repeats": cfg["headline_repeats"], "frame_ms": 1e3 * ft,
                         "mrays_s": w * h / ft / 1e6,
                         "memory_bytes": built[key].stats()["memory_bytes"] if key in built else None})
        log(f"headline bunny {n} done")
        del built, grid
        gc.collect()
        bar.update(1)
    bar.close()
    return {"rows": rows}
