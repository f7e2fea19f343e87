"""Experiment 1: the thesis's benchmark redone (and experiment 5's Open3D column).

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

import numpy as np

import engine

from .common import MeshRaycaster, interleaved, open3d_module, path_poses, pose_camera, progress

CAST_TIMED = ("octree", "k3tree")  # the structures whose public engine.cast is timed too


def run(cfg, models, log) -> dict:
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
                acc = {key: {"trav": [], "cast": [], "jumps_sum": 0, "jumps_max": 0, "box_rays": 0,
                             "hits": 0, "rays": 0} for key in built}
                peer_t = []
                for pose in poses:
                    o, d = pose_camera(grid, pose, w, h).rays()
                    # every structure has the grid's transform: one set of grid rays serves all
                    og, dg = engine.grid_rays(next(iter(built.values())), o, d)
                    cont = {}
                    for key, s in built.items():
                        cont[f"trav:{key}"] = (lambda s=s: engine.cast_grid(s, og, dg, validate=False))
                        if (w, h) == cfg["peer_resolution"] and key in CAST_TIMED:
                            cont[f"cast:{key}"] = (lambda s=s: engine.cast(s, o, d))
                    use_peer = peer is not None and (w, h) == cfg["peer_resolution"]
                    if use_peer:
                        cont["open3d"] = lambda: peer.cast(o, d)
                    res = interleaved(cont, cfg["repeats"])
                    ref = None
                    for key in built:
                        hits = res[f"trav:{key}"][1]
                        a = acc[key]
                        a["trav"].append(res[f"trav:{key}"][0])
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
