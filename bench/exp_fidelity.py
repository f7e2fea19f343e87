"""Experiment 4: grid resolution vs fidelity.

Ground truth: exact ray-triangle first hits of the same camera rays on the original mesh
(Open3D's RaycastingScene when installed, else trimesh's intersector). Per grid: depth
error |t_voxel - t_mesh| in mesh units over rays both hit (mean, 95th percentile, and as a
share of the model's largest side), silhouette IoU (hit masks), the k3tree and octree
traversal time of the frame (interleaved with Open3D on the same rays), and the memory of
each structure.
"""
from __future__ import annotations

import gc
from pathlib import Path

import numpy as np

import engine

from .common import MeshRaycaster, interleaved, path_poses, pose_camera, progress
from .report import f, mib, pyplot, table

NAME = "fidelity"
_QUICK = {"models": ["bunny"], "grids": [64, 256, 512], "resolution": (640, 480), "poses": 2, "repeats": 2}
CONFIG = {"quick": _QUICK,
          "full": dict(_QUICK, models=["bunny", "teapot"], grids=[64, 128, 256, 512, 1024], poses=3, repeats=3)}


def run(cfg, models, log, folders) -> dict:
    rows = []
    mods = [m for m in models if m.name in cfg["models"]]
    bar = progress(total=len(mods) * len(cfg["grids"]), desc="exp4 fidelity")
    backend = None
    for model in mods:
        gt = MeshRaycaster(model.mesh.triangles)
        backend = gt.backend
        extent = float((model.mesh.bounds[1] - model.mesh.bounds[0]).max())
        w, h = cfg["resolution"]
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


def report(page, saved) -> None:
    if not (saved and saved.get("rows")):
        return
    rows = saved["rows"]
    page.add("## 4. Grid resolution vs fidelity")
    page.add(f"Against exact ray-triangle hits on the original mesh ({saved.get('truth_backend')}), the same "
             f"640x480 rays. Depth error |t_voxel - t_mesh| in mesh units over rays both hit; silhouette "
             f"IoU of the hit masks; frame times measured interleaved with the mesh ray caster.")
    tab = []
    for r in rows:
        tab.append([r["model"], r["grid"], f(r["voxels"]), f(r["depth_err_mean"], 5), f(r["depth_err_p95"], 5),
                    f(r["depth_err_mean_pct_extent"], 3), f(r["depth_err_mean_vox"]), f(r["silhouette_iou"], 4),
                    f(r["k3_frame_ms"], 1), f(r["octree_frame_ms"], 1), f(r["mesh_frame_ms"], 1),
                    mib(r["k3_memory_bytes"]), mib(r["octree_memory_bytes"]), mib(r["mesh_bytes"])])
    page.add(table(["model", "grid", "voxels", "depth err mean", "p95", "mean % of size", "mean (voxels)",
                    "silhouette IoU", "k3tree ms", "octree ms", "mesh ray cast ms", "k3tree MiB",
                    "octree MiB", "mesh MiB (float32)"], tab))
    plot_fidelity(rows, page.folders.img)
    page.add("![fidelity](img/fidelity.png)")
    for m in dict.fromkeys(r["model"] for r in rows):
        q = sorted([r for r in rows if r["model"] == m], key=lambda r: r["grid"])
        a, b = q[0], q[-1]
        page.shows.append(f"{m}: from {a['grid']}^3 to {b['grid']}^3 the mean depth error falls from "
                          f"{a['depth_err_mean_pct_extent']:.2f} % to {b['depth_err_mean_pct_extent']:.3f} % of the "
                          f"model's size (in voxels: mean {a['depth_err_mean_vox']:.1f} and p95 "
                          f"{a['depth_err_p95'] / a['voxel_size']:.1f} at {a['grid']}^3, mean {b['depth_err_mean_vox']:.1f} "
                          f"and p95 {b['depth_err_p95'] / b['voxel_size']:.1f} at {b['grid']}^3) and silhouette IoU rises from {a['silhouette_iou']:.3f} to "
                          f"{b['silhouette_iou']:.4f}, while the k3tree frame goes from {a['k3_frame_ms']:.0f} to "
                          f"{b['k3_frame_ms']:.0f} ms and its memory from {a['k3_memory_bytes'] / 1024:.0f} KiB to "
                          f"{b['k3_memory_bytes'] / 2 ** 20:.1f} MiB.")


def plot_fidelity(rows, img: Path):
    plt = pyplot()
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
