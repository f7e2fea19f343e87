"""Headline: Mrays/s per structure for a 640x480 frame of the bunny, with more repeats.

The bunny at the configured grids, the thesis's bunny path, every structure's traversal,
the public engine.cast, a whole engine.render frame (mode="depth": primary rays only) for
each tree, and Open3D on the original mesh, all on the same rays and interleaved.
"""
from __future__ import annotations

import gc

import numpy as np

import engine
from engine.cast import cast_grid_rays, check_rays, to_grid

from .common import (MeshRaycaster, interleaved, open3d_module, path_poses, pose_rays, progress,
                     thesis_forward)

STRUCTURES = [("array", "array", {}), ("octree", "octree", {}),
              ("k3tree-k2", "k3tree", {"k": 2}), ("k3tree-k4", "k3tree", {"k": 4})]


def run(cfg, models, log) -> dict:
    model = next(m for m in models if m.name == "bunny")
    peer = MeshRaycaster(model.mesh.triangles) if open3d_module() is not None else None
    w, h = cfg["peer_resolution"]
    rows = []
    bar = progress(total=len(cfg["headline_grids"]), desc="headline")
    for n in cfg["headline_grids"]:
        grid = engine.voxelize(model.mesh, n)
        built = {key: engine.build(grid, kind, **kw) for key, kind, kw in STRUCTURES
                 if not (kind == "array" and n > cfg["array_max"])}
        poses = path_poses(model.path_file, cfg["headline_poses"])
        acc = {}
        for pose in poses:
            o, d = pose_rays(grid, pose, w, h)
            oc, dc = check_rays(o, d)
            og, dg = to_grid(built["octree"], oc, dc)
            eye = grid.origin + pose[:3] * n * grid.voxel_size
            cam = None
            if hasattr(engine, "Camera") and hasattr(engine, "render"):
                cam = engine.Camera(eye, eye + thesis_forward(pose[3], pose[4]) * n * grid.voxel_size,
                                    up=(0, 1, 0), fov=60, width=w, height=h)
            cont = {}
            for key, s in built.items():
                cont[f"{key}|traversal"] = (lambda s=s: cast_grid_rays(s, og, dg))
                cont[f"{key}|engine.cast"] = (lambda s=s: engine.cast(s, o, d))
                if cam is not None and key != "array":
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
