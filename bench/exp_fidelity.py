"""Experiment 4: grid resolution vs fidelity (and experiment 5's Open3D column on it).

Ground truth: exact ray-triangle first hits of the same camera rays on the original mesh
(Open3D's RaycastingScene when installed, else trimesh's intersector). Per grid: depth
error |t_voxel - t_mesh| in mesh units over rays both hit (mean, 95th percentile, and as a
share of the model's largest side), silhouette IoU (hit masks), the k3tree and octree
traversal time of the frame (interleaved with Open3D on the same rays), and the memory of
each structure.
"""
from __future__ import annotations

import gc

import numpy as np

import engine

from .common import MeshRaycaster, interleaved, path_poses, pose_camera, progress


def run(cfg, models, log) -> dict:
    rows = []
    mods = [m for m in models if m.name in cfg["fidelity_models"]]
    bar = progress(total=len(mods) * len(cfg["grids"]), desc="exp4 fidelity")
    backend = None
    for model in mods:
        gt = MeshRaycaster(model.mesh.triangles)
        backend = gt.backend
        extent = float((model.mesh.bounds[1] - model.mesh.bounds[0]).max())
        w, h = cfg["peer_resolution"]
        for n in cfg["grids"]:
            grid = engine.voxelize(model.mesh, n)
            oc = engine.build(grid, "octree")
            k3 = engine.build(grid, "k3tree")
            poses = path_poses(model.path_file, cfg["poses"])
            errs = []
            inter = union = 0
            t_k3, t_oc, t_gt = [], [], []
            for pose in poses:
                o, d = pose_camera(grid, pose, w, h).rays()
                og, dg = engine.grid_rays(k3, o, d)
                cont = {"k3": lambda: engine.cast_grid(k3, og, dg, validate=False),
                        "oc": lambda: engine.cast_grid(oc, og, dg, validate=False),
                        "mesh": lambda: gt.cast(o, d)}
                res = interleaved(cont, cfg["repeats"])
                t_k3.append(res["k3"][0]); t_oc.append(res["oc"][0]); t_gt.append(res["mesh"][0])
                # t from grid rays is in units of dg = d / voxel_size: world t = t_grid * 1
                tv = res["k3"][1].t
                tt = res["mesh"][1]
                hv, ht = np.isfinite(tv), np.isfinite(tt)
                both = hv & ht
                errs.append(np.abs(tv[both] - tt[both]))
                inter += int(both.sum())
                union += int((hv | ht).sum())
            err = np.concatenate(errs) if errs else np.zeros(0)
            rays = w * h
            st_k3, st_oc = k3.stats(), oc.stats()
            rows.append({
                "model": model.name, "grid": n, "width": w, "height": h, "poses": len(poses),
                "voxels": len(grid), "voxel_size": grid.voxel_size, "extent": extent,
                "depth_err_mean": float(err.mean()) if err.size else None,
                "depth_err_p95": float(np.percentile(err, 95)) if err.size else None,
                "depth_err_mean_pct_extent": 100.0 * float(err.mean()) / extent if err.size else None,
                "depth_err_mean_vox": float(err.mean()) / grid.voxel_size if err.size else None,
                "silhouette_iou": inter / union if union else None,
                "k3_frame_ms": 1e3 * float(np.mean(t_k3)), "octree_frame_ms": 1e3 * float(np.mean(t_oc)),
                "mesh_frame_ms": 1e3 * float(np.mean(t_gt)),
                "k3_mrays_s": rays / float(np.mean(t_k3)) / 1e6,
                "octree_mrays_s": rays / float(np.mean(t_oc)) / 1e6,
                "mesh_mrays_s": rays / float(np.mean(t_gt)) / 1e6,
                "k3_memory_bytes": st_k3["memory_bytes"], "octree_memory_bytes": st_oc["memory_bytes"],
                "k3_total_bytes": st_k3["memory_bytes"] + st_k3["attribute_bytes"],
                "voxelize_s": grid.voxelize_seconds,
                "mesh_bytes": int(model.mesh.triangles.size * 4),
            })
            log(f"exp4 {model.name} {n}: err {rows[-1]['depth_err_mean']}")
            del grid, oc, k3
            gc.collect()
            bar.update(1)
    bar.close()
    return {"rows": rows, "truth_backend": backend}
