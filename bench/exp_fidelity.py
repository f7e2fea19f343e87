"""Experiment 4: grid resolution vs fidelity, for both surfaces (``engine.SURFACES``).

Ground truth: exact ray-triangle first hits of the same camera rays on the original mesh
(``common.MeshRaycaster``: Open3D's RaycastingScene when installed, else trimesh's intersector).
Per model, grid and camera (``Camera.framing`` from the effects-vs-mesh section's view, and
the thesis's path poses) the grid is voxelized twice, without contours (today's grid and
structures, the voxel rows) and with (``voxelize(contours=True)``, the contour rows, cast with
``surface="contour"``); per surface:

- depth error |t_surface - t_mesh| over the rays both hit: mean and 95th percentile in mesh
  units and in voxels (and the mean as a share of the model's largest side), the median and
  the share of rays more than 3 voxels off in voxels (the few that carry the mean: a ray beside
  a silhouette, or through a hole in the mesh, meets a box or slab long before the mesh behind
  it), and the rays the mesh stops that the surface misses (none: both are conservative);
- silhouette IoU of the hit masks;
- time: the frame's primary rays cast through the k3tree and the octree (``cast_grid``) and
  the whole shaded frame (``render``, the default scene), both surfaces' of both structures
  and the mesh caster interleaved in one loop on the same rays; the contour / voxel ratio
  is the median over rounds of each round's ratio (summed over the camera's poses);
- memory: occupancy bytes and occupancy + attributes (normals and, for contours, the 2
  bytes a voxel) of each structure, and the bytes a voxel the contours add (the built
  structures' own figures, with contours minus without).

Edge coverage (``edge_grids``, the framing camera): the anti-aliased frame's coverage per
pixel (unlit white on black, ``edge_samples`` samples) against the mesh silhouette's area
(``coverage_grid``^2 sub-pixel rays on the mesh), mean absolute error over the mesh's edge
pixels: the effects-vs-mesh section's measurement, for both surfaces.

Cost: per case two voxelizations and four builds; (poses + 1) x (repeats + 1) rounds of nine
contenders at ``resolution``; an edge grid adds coverage_grid^2 mesh casts per model (once)
and one anti-aliased frame per surface and sample count.
"""
from __future__ import annotations

import gc
from pathlib import Path

import numpy as np

import engine

from .common import MeshRaycaster, interleaved_rounds, median, path_poses, pose_camera, progress
from .exp_effects_mesh import DEFAULT_VIEW, VIEW, coverage
from .report import f, mib, pyplot, table

NAME = "fidelity"
_QUICK = {"models": ["bunny"], "grids": [64, 256, 512], "resolution": (640, 480), "poses": 2, "repeats": 2,
          "cameras": ["framing", "path"], "edge_grids": [512], "edge_samples": [4], "coverage_grid": 8}
CONFIG = {"quick": _QUICK,
          "full": dict(_QUICK, models=["bunny", "teapot", "menger"], grids=[64, 128, 256, 512, 1024], poses=3,
                       repeats=3)}
SURFACES = engine.SURFACES
STRUCTURES = {"k3": "k3tree", "octree": "octree"}  # row key prefix -> engine.build kind

# the issue-28 targets (docs: issue 28 item 4)
MEAN_VOX, P95_VOX = 0.25, 1.0
IOU_GRID, IOU_VOXEL_GRID = 256, 1024
EDGE_GRID, EDGE_SAMPLES, EDGE_ERROR = 512, 4, 0.12
FRAME_RATIO = 1.25
BYTES_MORE = 2.0


def _cameras(cfg, model, grid):
    """{camera name: [engine.Camera, ...]} for the configured cameras."""
    w, h = cfg["resolution"]
    out = {}
    for name in cfg["cameras"]:
        if name == "framing":
            out[name] = [engine.Camera.framing(model.mesh.bounds, w, h, fov=40,
                                               direction=VIEW.get(model.name, DEFAULT_VIEW))]
        elif name == "path":
            out[name] = [pose_camera(grid, p, w, h) for p in path_poses(model.path_file, cfg["poses"])]
        else:
            raise ValueError(f"unknown camera {name!r}")
    return out


def _ratio(rounds, top: str, bottom: str) -> float:
    """Median over rounds of sum(top's times) / sum(bottom's), the sums over the camera's poses
    (each pose's rounds were measured side by side)."""
    a = np.sum([r[top] for r in rounds], axis=0)
    b = np.sum([r[bottom] for r in rounds], axis=0)
    return median(list(a / b))


def run(cfg, models, log, folders) -> dict:
    rows, edge_rows = [], []
    mods = [m for m in models if m.name in cfg["models"]]
    bar = progress(total=len(mods) * len(cfg["grids"]), desc="exp4 fidelity")
    backend = None
    w, h = cfg["resolution"]
    white, black = (255, 255, 255), (0, 0, 0)
    for model in mods:
        gt = MeshRaycaster(model.mesh.triangles)
        backend = gt.backend
        extent = float((model.mesh.bounds[1] - model.mesh.bounds[0]).max())
        cov_m = None
        for n in cfg["grids"]:
            grids = {"voxel": engine.voxelize(model.mesh, n), "contour": engine.voxelize(model.mesh, n, contours=True)}
            built = {(surf, key): engine.build(grids[surf], kind) for surf in SURFACES for key, kind in STRUCTURES.items()}
            grid = grids["voxel"]
            per_cam = {}
            for cam_name, cams in _cameras(cfg, model, grid).items():
                acc = {surf: {"errs": [], "inter": 0, "union": 0, "missed": 0} for surf in SURFACES}
                times, rounds, agree = {}, [], True
                for cam in cams:
                    o, d = cam.rays()
                    og, dg = engine.grid_rays(built["voxel", "k3"], o, d)
                    cont = {}
                    for surf in SURFACES:
                        for key in STRUCTURES:
                            cont[f"cast:{key}:{surf}"] = (lambda s=built[surf, key], surf=surf:
                                                          engine.cast_grid(s, og, dg, validate=False, surface=surf))
                    cont["mesh"] = lambda: gt.cast(o, d)
                    for surf in SURFACES:
                        for key in STRUCTURES:
                            cont[f"frame:{key}:{surf}"] = (lambda s=built[surf, key], surf=surf, cam=cam:
                                                           engine.render(s, cam, surface=surf))
                    res = interleaved_rounds(cont, cfg["repeats"])
                    rounds.append({k: np.asarray(ts) for k, (ts, _) in res.items()})
                    for k, (ts, _) in res.items():
                        times.setdefault(k, []).append(median(ts))
                    # t from grid rays is in units of dg = d / voxel_size: world t = t_grid * 1
                    tt = res["mesh"][1]
                    ht = np.isfinite(tt)
                    for surf in SURFACES:
                        tv = res[f"cast:k3:{surf}"][1].t
                        agree &= bool(np.array_equal(tv, res[f"cast:octree:{surf}"][1].t))
                        hv = np.isfinite(tv)
                        both = hv & ht
                        a = acc[surf]
                        a["errs"].append(np.abs(tv[both] - tt[both]))
                        a["inter"] += int(both.sum())
                        a["union"] += int((hv | ht).sum())
                        a["missed"] += int((ht & ~hv).sum())
                per_cam[cam_name] = (acc, times, rounds, agree, len(cams))
            stats = {k: s.stats() for k, s in built.items()}
            for cam_name, (acc, times, rounds, agree, poses) in per_cam.items():
                for surf in SURFACES:
                    a = acc[surf]
                    g = grids[surf]
                    err = np.concatenate(a["errs"]) if a["errs"] else np.zeros(0)
                    ms = {k: 1e3 * float(np.mean(v)) for k, v in times.items()}
                    row = {
                        "model": model.name, "grid": n, "camera": cam_name, "surface": surf,
                        "width": w, "height": h, "poses": poses,
                        "voxels": len(g), "voxel_size": g.voxel_size, "extent": extent,
                        "depth_err_mean": float(err.mean()) if err.size else None,
                        "depth_err_p95": float(np.percentile(err, 95)) if err.size else None,
                        "depth_err_mean_pct_extent": 100.0 * float(err.mean()) / extent if err.size else None,
                        "depth_err_mean_vox": float(err.mean()) / g.voxel_size if err.size else None,
                        "depth_err_p95_vox": float(np.percentile(err, 95)) / g.voxel_size if err.size else None,
                        "depth_err_median_vox": float(np.median(err)) / g.voxel_size if err.size else None,
                        # the rays the mean is carried by: a ray beside a silhouette, or through a hole
                        # smaller than the voxels, can meet a box or slab far before the mesh behind it
                        "depth_err_over_3vox_pct": 100.0 * float((err > 3 * g.voxel_size).mean()) if err.size else None,
                        "rays_compared": int(err.size), "mesh_hits_missed": a["missed"],
                        "silhouette_iou": a["inter"] / a["union"] if a["union"] else None,
                        "structures_agree": agree,
                        "mesh_frame_ms": ms["mesh"], "mesh_mrays_s": w * h / ms["mesh"] / 1e3,
                        "voxelize_s": g.voxelize_seconds,
                        "mesh_bytes": int(model.mesh.triangles.size * 4),
                    }
                    for key in STRUCTURES:
                        st = stats[surf, key]
                        plain = stats["voxel", key]
                        row[f"{key}_frame_ms"] = ms[f"cast:{key}:{surf}"]
                        row[f"{key}_mrays_s"] = w * h / ms[f"cast:{key}:{surf}"] / 1e3
                        row[f"{key}_render_ms"] = ms[f"frame:{key}:{surf}"]
                        row[f"{key}_memory_bytes"] = st["memory_bytes"]
                        row[f"{key}_total_bytes"] = st["memory_bytes"] + st["attribute_bytes"] + st["contour_bytes"]
                        if surf != "voxel":
                            row[f"{key}_cast_ratio"] = _ratio(rounds, f"cast:{key}:{surf}", f"cast:{key}:voxel")
                            row[f"{key}_frame_ratio"] = _ratio(rounds, f"frame:{key}:{surf}", f"frame:{key}:voxel")
                            row[f"{key}_bytes_per_voxel_more"] = (
                                (row[f"{key}_total_bytes"] - plain["memory_bytes"] - plain["attribute_bytes"]
                                 - plain["contour_bytes"]) / len(g))
                    rows.append(row)
            if n in cfg["edge_grids"] and "framing" in cfg["cameras"]:
                cam = _cameras(dict(cfg, cameras=["framing"]), model, grid)["framing"][0]
                if cov_m is None:  # the mesh silhouette's area per pixel, once per model
                    cov_m = coverage(gt.cast, cam, cfg["coverage_grid"])
                edge = (cov_m > 0) & (cov_m < 1)
                for surf in SURFACES:
                    for k in cfg["edge_samples"]:
                        sc = engine.Scene(lights=(), ambient=1.0, color=white, background=black, samples=k)
                        fr = engine.render(built[surf, "k3"], cam, "shaded", sc, surface=surf)
                        cov = fr.rgb[..., 0] / 255.0
                        edge_rows.append({"model": model.name, "grid": n, "surface": surf, "samples": k,
                                          "edge_pixels": int(edge.sum()),
                                          "edge_error": float(np.abs(cov - cov_m)[edge].mean()),
                                          "edge_bias": float((cov - cov_m)[edge].mean())})
            log(f"exp4 {model.name} {n}: " + ", ".join(
                f"{r['camera']} {r['surface']} mean {r['depth_err_mean_vox']:.3f} p95 {r['depth_err_p95_vox']:.3f} vox "
                f"IoU {r['silhouette_iou']:.4f}" for r in rows[-2 * len(per_cam):])
                + "".join(f", edge {e['surface']} {e['samples']} {e['edge_error']:.3f}" for e in edge_rows
                          if (e["model"], e["grid"]) == (model.name, n)))
            del grids, grid, built
            gc.collect()
            bar.update(1)
    bar.close()
    return {"rows": rows, "edge_rows": edge_rows, "truth_backend": backend}


# ---------------------------------------------------------------- the report

def _surface(r) -> str:
    return r.get("surface", "voxel")  # results saved before the contours had voxel rows only


def _camera(r) -> str:
    return r.get("camera", "path")  # ... on the thesis's path only


def _p95_vox(r):
    if r.get("depth_err_p95_vox") is not None:
        return r["depth_err_p95_vox"]
    return r["depth_err_p95"] / r["voxel_size"] if r.get("depth_err_p95") is not None else None


def report(page, saved) -> None:
    if not (saved and saved.get("rows")):
        return
    rows = saved["rows"]
    page.add("## 4. Grid resolution vs fidelity")
    contours = any(_surface(r) == "contour" for r in rows)
    page.add(f"Against exact ray-triangle hits on the original mesh ({saved.get('truth_backend')}), the same "
             f"640x480 rays. Depth error |t_voxel - t_mesh| in mesh units over rays both hit; silhouette "
             f"IoU of the hit masks; frame times measured interleaved with the mesh ray caster."
             + (" Surface `voxel`: the first occupied cell's box (a grid voxelized without contours, today's "
                "structures); `contour`: the first entry into an occupied cell's box ∩ slab (`voxelize(contours="
                "True)`, `surface=\"contour\"`). Cameras: `framing` (`Camera.framing`, the effects-vs-mesh "
                "section's view) and `path` (the thesis's poses). Median and rays > 3 voxels off: the few rays "
                "the mean is carried by (beside a silhouette, or through a hole in the mesh, a ray meets a box "
                "or slab long before the mesh behind it). Cast ms: the frame's primary rays "
                "(`cast_grid`); frame ms: the shaded frame (`render`, default scene); in brackets the "
                "contour / voxel ratio (median of the rounds' ratios). MiB: occupancy, and occupancy + "
                "attributes (normals, and the contours' 2 bytes a voxel)." if contours else ""))
    tab = []
    for r in rows:
        def timed(key, ratio):
            ms = f(r.get(key), 1)
            return ms + (f" ({r[ratio]:.2f}x)" if r.get(ratio) is not None else "")
        tab.append([r["model"], r["grid"], _camera(r), _surface(r), f(r["voxels"]), f(r["depth_err_mean"], 5),
                    f(r["depth_err_p95"], 5), f(r["depth_err_mean_vox"]), f(_p95_vox(r)),
                    f(r.get("depth_err_median_vox"), 3), f(r.get("depth_err_over_3vox_pct"), 3), f(r["silhouette_iou"], 4),
                    timed("k3_frame_ms", "k3_cast_ratio"), timed("octree_frame_ms", "octree_cast_ratio"),
                    f(r["mesh_frame_ms"], 1), timed("k3_render_ms", "k3_frame_ratio"),
                    timed("octree_render_ms", "octree_frame_ratio"), mib(r["k3_memory_bytes"]),
                    mib(r.get("k3_total_bytes")), mib(r.get("octree_total_bytes")), mib(r["mesh_bytes"])])
    page.add(table(["model", "grid", "camera", "surface", "voxels", "depth err mean", "p95", "mean (voxels)",
                    "p95 (voxels)", "median (voxels)", "rays > 3 voxels off %", "silhouette IoU", "k3tree cast ms", "octree cast ms", "mesh ray cast ms",
                    "k3tree frame ms", "octree frame ms", "k3tree MiB", "k3tree MiB + attributes",
                    "octree MiB + attributes", "mesh MiB (float32)"], tab))
    edges = saved.get("edge_rows") or []
    if edges:
        cfg = saved.get("config", {})
        g = cfg.get("coverage_grid", "?")
        page.add(f"Edge coverage: the anti-aliased frame's coverage per pixel (unlit white on black, k3tree, the "
                 f"framing camera) against the mesh silhouette's area ({g}x{g} sub-pixel rays on the mesh), mean "
                 f"absolute error over the mesh's edge pixels (area strictly between 0 and 1) and its signed mean "
                 f"(positive: the surface covers more than the mesh).")
        page.add(table(["model", "grid", "samples", "surface", "edge pixels", "error vs mesh edge", "signed"],
                       [[e["model"], e["grid"], e["samples"], e["surface"], f(e["edge_pixels"]),
                         f"{e['edge_error']:.3f}", f"{e['edge_bias']:+.3f}"] for e in edges]))
    if contours:  # where the contour's large errors come from (bench.contour_outliers' saved figures)
        from .contour_outliers import section
        section(page)
    plot_fidelity(rows, page.folders.img)
    page.add("![fidelity](img/fidelity.png)")
    voxel_rows = [r for r in rows if _surface(r) == "voxel" and _camera(r) == "path"]
    for m in dict.fromkeys(r["model"] for r in voxel_rows):
        q = sorted([r for r in voxel_rows if r["model"] == m], key=lambda r: r["grid"])
        a, b = q[0], q[-1]
        page.shows.append(f"{m}: from {a['grid']}^3 to {b['grid']}^3 the mean depth error falls from "
                          f"{a['depth_err_mean_pct_extent']:.2f} % to {b['depth_err_mean_pct_extent']:.3f} % of the "
                          f"model's size (in voxels: mean {a['depth_err_mean_vox']:.1f} and p95 "
                          f"{_p95_vox(a):.1f} at {a['grid']}^3, mean {b['depth_err_mean_vox']:.1f} "
                          f"and p95 {_p95_vox(b):.1f} at {b['grid']}^3) and silhouette IoU rises from {a['silhouette_iou']:.3f} to "
                          f"{b['silhouette_iou']:.4f}, while the k3tree frame goes from {a['k3_frame_ms']:.0f} to "
                          f"{b['k3_frame_ms']:.0f} ms and its memory from {a['k3_memory_bytes'] / 1024:.0f} KiB to "
                          f"{b['k3_memory_bytes'] / 2 ** 20:.1f} MiB.")
    if contours:
        page.shows.extend(actionable(rows))
        targets(page, rows, edges)


def _by(rows, surface, camera=None):
    """{(model, camera, grid): row} of one surface (one camera if given)."""
    return {(r["model"], _camera(r), r["grid"]): r for r in rows
            if _surface(r) == surface and (camera is None or _camera(r) == camera)}


def actionable(rows) -> list[str]:
    """Per model and camera: the smallest contour grid whose mean depth error (mesh units) is at
    most the voxels' at the finest grid it reaches, with the memory and frame-time ratios of
    the two, and where the voxels' error would meet the contours' at IOU_GRID^3 if it kept
    falling as 1/N from their finest grid."""
    out = []
    for m, cam in dict.fromkeys((r["model"], _camera(r)) for r in rows):
        V = {g: r for (mm, _, g), r in _by(rows, "voxel", cam).items() if mm == m}
        C = {g: r for (mm, _, g), r in _by(rows, "contour", cam).items() if mm == m}
        if not V or not C:
            continue
        pairs = [(N, c) for c in sorted(C) for N in sorted(V)
                 if N >= c and C[c]["depth_err_mean"] <= V[N]["depth_err_mean"]]
        if not pairs:
            out.append(f"{m} ({cam} camera): contours at no grid measured reach the mean depth error of voxels "
                       f"at the same or a finer grid.")
            continue
        N = max(N for N, _ in pairs)
        c = min(c for n, c in pairs if n == N)
        v, k = V[N], C[c]
        finest = ", the finest grid measured," if N == max(V) else ""
        mem = v["k3_total_bytes"] / k["k3_total_bytes"]
        speed = v["k3_render_ms"] / k["k3_render_ms"]
        s = (f"{m} ({cam} camera): contours at {c}^3 reach the mean depth error of voxels at {N}^3{finest} "
             f"({k['depth_err_mean']:.2g} against {v['depth_err_mean']:.2g} mesh units: "
             f"{k['depth_err_mean_vox']:.2f} of their voxels against {v['depth_err_mean_vox']:.2f} of theirs"
             + (f"; medians {k['depth_err_median_vox']:.3f} and {v['depth_err_median_vox']:.2f}"
                if k.get("depth_err_median_vox") is not None and v.get("depth_err_median_vox") is not None else "")
             + ") "
             f"in 1/{mem:.0f} of the k3tree's memory ({k['k3_total_bytes'] / 2 ** 20:.2f} against "
             f"{v['k3_total_bytes'] / 2 ** 20:.2f} MiB with attributes) at {speed:.1f} times the speed of its "
             f"shaded frame ({k['k3_render_ms']:.0f} against {v['k3_render_ms']:.0f} ms)")
        top = V[max(V)]
        # the voxels' error in voxels is about constant over the grids: in mesh units it falls as 1/N
        need = max(V) * top["depth_err_mean"] / C[IOU_GRID]["depth_err_mean"] if IOU_GRID in C else 0
        if need > max(V):  # else the measured pair above already says more
            s += (f"; if the voxels' error kept falling as 1/N from {max(V)}^3, voxels would need about "
                  f"{need:,.0f}^3 to match contours at {IOU_GRID}^3")
        out.append(s + ".")
    return out


def _where(r) -> str:
    return f"{r['model']} {r['grid']}^3 {_camera(r)}"


def targets(page, rows, edges) -> None:
    """Issue 28's targets for the contour surface, each met, not met, or n/a (not measured)."""
    C = [r for r in rows if _surface(r) == "contour" and r.get("depth_err_mean_vox") is not None]
    V = [r for r in rows if _surface(r) == "voxel" and r.get("depth_err_mean_vox") is not None]
    if not C:
        return
    vr = (f"; voxels {min(r['depth_err_mean_vox'] for r in V):.2f}-{max(r['depth_err_mean_vox'] for r in V):.2f}"
          if V else "")
    worst = max(C, key=lambda r: r["depth_err_mean_vox"])
    page.targets.append((f"contour depth error mean <= {MEAN_VOX} voxel (every model, grid and camera)",
                         all(r["depth_err_mean_vox"] <= MEAN_VOX for r in C),
                         f"{min(r['depth_err_mean_vox'] for r in C):.3f}-{worst['depth_err_mean_vox']:.3f} voxels over "
                         f"{len(C)} cases, worst {_where(worst)}{vr}"))
    worst = max(C, key=_p95_vox)
    vr = f"; voxels {min(map(_p95_vox, V)):.2f}-{max(map(_p95_vox, V)):.2f}" if V else ""
    page.targets.append((f"contour depth error p95 <= {P95_VOX:g} voxel (every model, grid and camera)",
                         all(_p95_vox(r) <= P95_VOX for r in C),
                         f"{min(map(_p95_vox, C)):.3f}-{_p95_vox(worst):.3f} voxels, worst {_where(worst)}{vr}"))
    cs, vs = _by(rows, "contour"), _by(rows, "voxel")
    pairs = [(cs[m, cam, IOU_GRID], vs[m, cam, IOU_VOXEL_GRID]) for (m, cam, g) in cs
             if g == IOU_GRID and (m, cam, IOU_VOXEL_GRID) in vs]
    name = f"silhouette IoU with contours at {IOU_GRID}^3 >= the voxels' at {IOU_VOXEL_GRID}^3"
    if pairs:
        page.targets.append((name, all(c["silhouette_iou"] >= v["silhouette_iou"] for c, v in pairs),
                             ", ".join(f"{c['model']} {_camera(c)} {c['silhouette_iou']:.4f} vs "
                                       f"{v['silhouette_iou']:.4f}" for c, v in pairs)))
    else:
        page.targets.append((name, None, f"not measured (grids {sorted({r['grid'] for r in rows})})"))
    name = f"edge coverage error vs the mesh's silhouette <= {EDGE_ERROR} at {EDGE_GRID}^3, {EDGE_SAMPLES} samples"
    ce = [e for e in edges if (e["surface"], e["grid"], e["samples"]) == ("contour", EDGE_GRID, EDGE_SAMPLES)]
    ve = {e["model"]: e for e in edges if (e["surface"], e["grid"], e["samples"]) == ("voxel", EDGE_GRID, EDGE_SAMPLES)}
    if ce:
        page.targets.append((name, all(e["edge_error"] <= EDGE_ERROR for e in ce),
                             ", ".join(f"{e['model']} {e['edge_error']:.3f}"
                                       + (f" (voxels {ve[e['model']]['edge_error']:.3f})" if e["model"] in ve else "")
                                       for e in ce)))
    else:
        page.targets.append((name, None, "not measured"))
    ratios = [(r[f"{k}_frame_ratio"], k, r) for r in C for k in STRUCTURES if r.get(f"{k}_frame_ratio") is not None]
    casts = [r[f"{k}_cast_ratio"] for r in C for k in STRUCTURES if r.get(f"{k}_cast_ratio") is not None]
    if ratios:
        x, k, r = max(ratios, key=lambda t: t[0])
        page.targets.append((f"a contour frame <= {FRAME_RATIO}x the voxel frame's time (k3tree and octree, shaded, "
                             f"every model, grid and camera)", x <= FRAME_RATIO,
                             f"worst {x:.2f}x ({STRUCTURES[k]} {_where(r)}), median {median([t[0] for t in ratios]):.2f}x; "
                             f"the primary cast alone {median(casts):.2f}x median, {max(casts):.2f}x worst"))
    more = [(r[f"{k}_bytes_per_voxel_more"], k, r) for r in C for k in STRUCTURES
            if r.get(f"{k}_bytes_per_voxel_more") is not None]
    if more:
        x, k, r = max(more, key=lambda t: t[0])
        page.targets.append((f"contours add <= {BYTES_MORE:g} bytes a voxel (every structure)", x <= BYTES_MORE,
                             f"at most {x:.3f} bytes a voxel ({STRUCTURES[k]} {_where(r)}), the built structures' "
                             f"occupancy + attributes with contours minus without"))


def plot_fidelity(rows, img: Path):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    cams = list(dict.fromkeys(_camera(r) for r in rows))
    cam = "path" if "path" in cams else cams[0]
    for m in dict.fromkeys(r["model"] for r in rows):
        for surf in SURFACES:
            q = sorted([r for r in rows if r["model"] == m and _surface(r) == surf and _camera(r) == cam],
                       key=lambda r: r["grid"])
            if not q:
                continue
            e = [r["depth_err_mean_pct_extent"] for r in q]
            p95 = [100 * r["depth_err_p95"] / r["extent"] for r in q]
            mark = "o-" if surf == "voxel" else "D-"
            axes[0].plot([r["k3_frame_ms"] for r in q], e, mark, label=f"{m} {surf} mean")
            axes[0].plot([r["k3_frame_ms"] for r in q], p95, "x--", label=f"{m} {surf} p95")
            axes[1].plot([r.get("k3_total_bytes") or r["k3_memory_bytes"] for r in q], e, mark, label=f"{m} {surf} k3tree")
            axes[1].plot([r.get("octree_total_bytes") or r["octree_memory_bytes"] for r in q], e, "s:",
                         label=f"{m} {surf} octree")
            for r in q:
                axes[0].annotate(str(r["grid"]), (r["k3_frame_ms"], r["depth_err_mean_pct_extent"]), fontsize=6.5)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylabel("depth error, % of model size")
        ax.legend(fontsize=6)
    axes[0].set_xlabel(f"k3tree primary cast ms (640x480, {cam} camera)")
    axes[1].set_xlabel("memory bytes (occupancy + attributes where measured)")
    fig.suptitle("Grid resolution vs fidelity (against exact ray-triangle hits)")
    fig.tight_layout()
    fig.savefig(img / "fidelity.png")
    plt.close(fig)
