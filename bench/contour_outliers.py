"""Where the contour surface's large depth errors come from (issue 28 item 4, the path camera).

``PYTHONPATH=. python -m bench.contour_outliers [model:grid ...]`` (default: bunny and teapot at
256^3 and 1024^3, menger at 256^3) prints, per case, the thesis path camera's three poses at
640x480 (the fidelity study's own rays, ``bench.exp_fidelity``), the depth error of the contour
surface against the mesh (Open3D, as the study) over the rays both hit, and a classification of
every ray more than 3 voxels off by what its hit voxel holds:

- ``crack``: the mesh caster missed a hit it should have had (an exact float64 ray-triangle test
  over every triangle finds one more than a voxel nearer than Open3D's float32 answer);
- ``hole``: the hit voxel's closed box meets an open boundary edge of the mesh (an edge of one
  triangle only, vertices welded where equal): the slab spans the hole's part of the box;
- ``sheets``: the voxel's triangles, clipped to its box, fall in two or more disjoint groups
  along its normal (a gap of at least one quantization level): the slab spans the gap;
- ``between``: one group, but the clipped mesh lies on both sides of the ray (its projection on
  the plane across the ray surrounds the ray: no line through the ray separates it), a fold or
  a crevice narrower than the voxel;
- ``silhouette``: the rest, the clipped mesh on one side of the ray: the ray passes beside the
  surface through the slab's part that stands out of it.

Per class: its share of the compared rays, its share of the mean error, the median distance
from the contour hit point to the nearest mesh point and the slab's width (voxels), and the
mean and p95 without the class. Then the counterfactual slabs: the share of the outliers whose
ray would still enter its hit voxel's box ∩ slab with the float slab before quantization, and
with the slab over the box's interior only (no triangle that touches the box only on its
boundary): what rounding and boundary touches cost, at that voxel.

Edge coverage (``--edge``, the teapot at 512^3, 4 samples, framing camera, as the study): the
error per edge pixel split by what the contour frame's samples hit there.

Cost: per case one voxelization with contours, an octree build, three casts of 307,200 rays
on each surface and the mesh, and an exact float64 test of the outliers against every triangle
(O(outliers x triangles), the largest part at 1024^3: about a minute a case on 2 cores).
"""
from __future__ import annotations

import math
import sys

import numpy as np

import engine
from engine.contour import OPEN_HI, OPEN_LO, _clip_extent, _quantize, levels, slab_widths
from engine.grid import VoxelGrid
from engine.normals import decode, encode
from engine.voxelize import _grid_triangles, keys_to_coords, voxel_pairs

from .common import MeshRaycaster, _brute_force_hits, load_models, path_poses, pose_camera

CASES = [("bunny", 256), ("bunny", 1024), ("teapot", 256), ("teapot", 1024), ("menger", 256)]
POSES, W, H = 3, 640, 480   # the study's full configuration (bench.exp_fidelity.CONFIG)
OFF = 3.0                   # voxels: the study's "rays > 3 voxels off"
CLASSES = ("crack", "hole", "sheets", "between", "silhouette")


def boundary_edges(tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(edges (E, 2, 3), per triangle (T, 3) bool: its edge i -> i+1 is open): the edges only one
    triangle has, vertices welded where their coordinates are equal."""
    v = tris.reshape(-1, 3)
    _, vid = np.unique(v, axis=0, return_inverse=True)
    vid = vid.reshape(-1, 3)
    a = vid
    b = np.roll(vid, -1, axis=1)
    key = np.minimum(a, b).astype(np.int64) * (vid.max() + 1) + np.maximum(a, b)
    _, inv, cnt = np.unique(key.ravel(), return_inverse=True, return_counts=True)
    open_ = (cnt[inv] == 1).reshape(-1, 3)
    t, i = np.nonzero(open_)
    edges = np.stack([tris[t, i], tris[t, (i + 1) % 3]], axis=1)
    return edges, open_


def _segment_meets_box(p, q, lo, hi) -> bool:
    """Whether the segment p-q meets the closed box [lo, hi] (slab clipping, float64)."""
    t0, t1 = 0.0, 1.0
    d = q - p
    for a in range(3):
        if d[a] == 0.0:
            if p[a] < lo[a] or p[a] > hi[a]:
                return False
            continue
        u, w = (lo[a] - p[a]) / d[a], (hi[a] - p[a]) / d[a]
        t0, t1 = max(t0, min(u, w)), min(t1, max(u, w))
        if t0 > t1:
            return False
    return True


def clip_to_box(tri: np.ndarray, lo, hi) -> np.ndarray:
    """The triangle's part in the closed box (Sutherland-Hodgman, float64): (k, 3) vertices."""
    poly = [np.asarray(x, float) for x in tri]
    for a in range(3):
        for s, upper in ((lo[a], False), (hi[a], True)):
            out = []
            for i in range(len(poly)):
                p, q = poly[i - 1], poly[i]
                pin = p[a] <= s if upper else p[a] >= s
                qin = q[a] <= s if upper else q[a] >= s
                if pin != qin:
                    t = (s - p[a]) / (q[a] - p[a])
                    x = p + t * (q - p)
                    x[a] = s
                    out.append(x)
                if qin:
                    out.append(q)
            poly = out
            if not poly:
                return np.zeros((0, 3))
    return np.array(poly)


def _on_boundary(poly: np.ndarray, lo, hi) -> bool:
    """Whether a clipped polygon lies in one face plane of the box (touches it only there)."""
    return any(np.all(poly[:, a] == lo[a]) or np.all(poly[:, a] == hi[a]) for a in range(3))


def _surrounds(points: np.ndarray, o, d) -> bool:
    """Whether points projected on the plane across the ray (o, d) surround the ray's axis: the
    largest angular gap between their directions from the axis is under pi (the axis is in
    their convex hull), so that the mesh lies on both sides of the ray."""
    d = d / np.linalg.norm(d)
    u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    r = points - o
    x, y = r @ u, r @ v
    keep = np.hypot(x, y) > 1e-9
    if not keep.any():
        return False
    ang = np.sort(np.arctan2(y[keep], x[keep]))
    gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * math.pi]]))
    return gaps.max() < math.pi


def _sheet_groups(intervals: list, gap: float) -> int:
    """Disjoint groups of [a, b] intervals, two groups apart by more than ``gap``."""
    if not intervals:
        return 0
    iv = sorted(intervals)
    groups, end = 1, iv[0][1]
    for a, b in iv[1:]:
        if a > end + gap:
            groups += 1
        end = max(end, b)
    return groups


def _enters(nx, ny, nz, lo, hi, o, d, cell) -> bool:
    """Whether the ray (grid coordinates) enters the cell's box ∩ {lo <= n.(x - cell) <= hi}
    at t >= 0 (float64: the study's counterfactual, not the traversal's exact rule)."""
    t0, t1 = 0.0, np.inf
    for a in range(3):
        if d[a] == 0.0:
            if not (cell[a] <= o[a] <= cell[a] + 1):
                return False
            continue
        u, w = (cell[a] - o[a]) / d[a], (cell[a] + 1 - o[a]) / d[a]
        t0, t1 = max(t0, min(u, w)), min(t1, max(u, w))
    w0 = nx * (o[0] - cell[0]) + ny * (o[1] - cell[1]) + nz * (o[2] - cell[2])
    s = nx * d[0] + ny * d[1] + nz * d[2]
    if s == 0.0:
        return t0 <= t1 and lo <= w0 <= hi
    a, b = sorted(((lo - w0) / s, (hi - w0) / s))
    return max(t0, a) <= min(t1, b)


def _pct(x) -> str:
    return f"{100 * x:.2f} %"


def run_case(model, n: int, log=print) -> dict:
    mesh = model.mesh
    gtris = _grid_triangles(mesh, n)
    tris, keys, starts, order, tri_ids, normals, _, _ = voxel_pairs(gtris, n)
    contours = engine.contour.contours_from_pairs(tris, n, keys, starts, order, tri_ids, normals)
    origin, vs = engine.grid_transform(mesh.bounds, n)
    grid = VoxelGrid(keys_to_coords(keys, n), n, origin, vs, normals, _sorted=True, contours=contours)
    s = engine.build(grid, "octree")
    gt = MeshRaycaster(mesh.triangles)
    width, extent = slab_widths(grid.normals, grid.contours)
    codes = encode(grid.normals)
    _, open_tri = boundary_edges(mesh.triangles)
    gedges = [(gtris[t, i], gtris[t, (i + 1) % 3]) for t, i in zip(*np.nonzero(open_tri))]
    edge_tris = set(np.nonzero(open_tri.any(axis=1))[0].tolist())

    errs, feats = [], []
    checks = {"mesh_hits_missed": 0, "later_than_mesh_vox": 0.0, "later_than_exact_vox": 0.0,
              "cast_world_vs_grid_equal": True}
    for p in path_poses(model.path_file, POSES):
        cam = pose_camera(grid, p, W, H)
        o, d = cam.rays()
        h = engine.cast(s, o, d, surface="contour")
        og, dg = engine.grid_rays(s, o, d)
        hg = engine.cast_grid(s, og, dg, surface="contour")
        checks["cast_world_vs_grid_equal"] &= bool(np.array_equal(h.t, hg.t))
        tm, tri_m = gt.hits(o, d)
        both = np.isfinite(h.t) & np.isfinite(tm)
        checks["mesh_hits_missed"] += int((np.isfinite(tm) & ~np.isfinite(h.t)).sum())
        e = np.where(both, np.abs(h.t - tm), 0.0) / vs
        checks["later_than_mesh_vox"] = max(checks["later_than_mesh_vox"],
                                            float(((h.t - tm)[both]).max() / vs))
        errs.append(e[both])
        bad = np.flatnonzero(both & (e > OFF))
        # the exact float64 first hit of the outliers, every triangle (world coordinates)
        t64 = _brute_force_hits(mesh.triangles, o[bad], d[bad])[0] if len(bad) else np.zeros(0)
        if len(bad):
            checks["later_than_exact_vox"] = max(checks["later_than_exact_vox"],
                                                 float(((h.t[bad] - t64) / vs).max()))
        import open3d as o3d
        q = (o[bad] + h.t[bad, None] * d[bad]).astype(np.float32)
        near = gt.scene.compute_closest_points(o3d.core.Tensor(q))["points"].numpy()
        dist = np.linalg.norm(near - q, axis=1) / vs
        cells = h.voxel[bad]
        gi = np.searchsorted(keys, (cells[:, 0].astype(np.int64) * n + cells[:, 1]) * n + cells[:, 2])
        for k, r in enumerate(bad):
            g = gi[k]
            cell = cells[k].astype(float)
            lo_b, hi_b = cell, cell + 1.0
            ts = tri_ids[order[starts[g]:starts[g + 1]]]
            nx, ny, nz = decode(codes[g])
            ext = abs(nx) + abs(ny) + abs(nz)
            qlo, qhi = grid.contours[g]
            slo, shi = levels(nx, ny, nz, qlo, qhi)
            orr, drr = og[0] if og.shape[0] == 1 else og[r], dg[r]
            # the voxel's triangles clipped to its box: f-intervals (as the contour's build
            # computes them), sheet groups, the interior-only slab and the points for the sides
            ivs, pts, ilo, ihi, flo, fhi = [], [], np.inf, -np.inf, np.inf, -np.inf
            for t in ts:
                a, b = _clip_extent(*tris[t, 0], *tris[t, 1], *tris[t, 2], *cell, nx, ny, nz, True)
                flo, fhi = min(flo, a), max(fhi, b)
                poly = clip_to_box(tris[t], lo_b, hi_b)
                if len(poly) == 0:
                    continue
                f = (poly - cell) @ np.array([nx, ny, nz])
                ivs.append((f.min(), f.max()))
                pts.append(poly)
                if not _on_boundary(poly, lo_b, hi_b):
                    ilo, ihi = min(ilo, f.min()), max(ihi, f.max())
            pts = np.concatenate(pts) if pts else np.zeros((0, 3))
            hole = any(t in edge_tris for t in ts) and any(
                _segment_meets_box(a_, b_, lo_b, hi_b) for a_, b_ in gedges
                if a_.min() <= hi_b.max() + 1 and a_.max() >= lo_b.min() - 1
                and np.all(np.minimum(a_, b_) <= hi_b) and np.all(np.maximum(a_, b_) >= lo_b))
            sheets = _sheet_groups(ivs, ext / 255.0) if ext > 0 else 1
            crack = bool(np.isfinite(t64[k]) and t64[k] < tm[r] - vs)
            cls = ("crack" if crack else "hole" if hole else "sheets" if sheets >= 2
                   else "between" if len(pts) and _surrounds(pts, orr, drr) else "silhouette")
            # counterfactual slabs at this voxel: float (no quantization), interior only
            fq = _quantize(nx, ny, nz, ilo, ihi) if ilo <= ihi else (OPEN_LO, OPEN_HI)
            ilq, ihq = levels(nx, ny, nz, *fq)
            feats.append({
                "err": e[r], "cls": cls, "dist": dist[k], "width": width[g], "extent": extent[g],
                "cos": abs(nx * drr[0] + ny * drr[1] + nz * drr[2])
                / max(np.linalg.norm(drr) * math.sqrt(nx * nx + ny * ny + nz * nz), 1e-300),
                "later": h.face[r] >= engine.contour.CONTOUR_FACE - 1, "open": qlo == OPEN_LO or qhi == OPEN_HI,
                "enter_float": ext > 0 and flo <= fhi and _enters(nx, ny, nz, flo, fhi, orr, drr, cell),
                "enter_interior": ext > 0 and ilo <= ihi and _enters(nx, ny, nz, ilq, ihq, orr, drr, cell),
                "interior_narrower": fq != (int(qlo), int(qhi)),
            })
    err = np.concatenate(errs)
    return {"model": model.name, "grid": n, "voxel_size": vs, "err": err, "feats": feats, "checks": checks}


def report(res: dict, log=print) -> None:
    err, feats = res["err"], res["feats"]
    total = err.sum()
    m = len(err)
    log(f"\n{res['model']} {res['grid']}^3 path ({POSES} poses, {W}x{H}): {m:,} rays both hit; mean "
        f"{err.mean():.3f} voxels, p95 {np.percentile(err, 95):.3f}, median {np.median(err):.4f}; "
        f"{len(feats):,} rays > {OFF:g} voxels off ({_pct(len(feats) / m)}) carry "
        f"{_pct(sum(f['err'] for f in feats) / total)} of the mean; without them mean "
        f"{err[err <= OFF].mean():.3f}, p95 {np.percentile(err[err <= OFF], 95):.3f}")
    c = res["checks"]
    log(f"  checks: mesh hits missed {c['mesh_hits_missed']}; contour later than Open3D by at most "
        f"{c['later_than_mesh_vox']:.2e} voxels (float32 rounding), than the exact float64 hit by "
        f"{c['later_than_exact_vox']:.2e}; world and grid casts equal: {c['cast_world_vs_grid_equal']}")
    log(f"  {'class':<11} {'rays %':>8} {'of mean %':>10} {'mean err':>9} {'dist':>6} {'width':>6} "
        f"{'cos':>5} {'open %':>7} {'mean w/o':>9} {'p95 w/o':>8}")
    for cls in CLASSES:
        sel = [f for f in feats if f["cls"] == cls]
        if not sel:
            continue
        e = np.array([f["err"] for f in sel])
        # the error array without this class: drop its rays (by value, the class's own errors)
        mask = np.ones(m, bool)
        idx = np.flatnonzero(err > OFF)  # the outliers in cast order, as feats
        cls_mask = np.array([f["cls"] == cls for f in feats])
        mask[idx[cls_mask]] = False
        log(f"  {cls:<11} {100 * len(sel) / m:8.3f} {100 * e.sum() / total:10.1f} {e.mean():9.1f} "
            f"{np.median([f['dist'] for f in sel]):6.3f} {np.median([f['width'] for f in sel]):6.3f} "
            f"{np.median([f['cos'] for f in sel]):5.2f} {100 * np.mean([f['open'] for f in sel]):7.1f} "
            f"{err[mask].mean():9.3f} {np.percentile(err[mask], 95):8.3f}")
    still_f = np.mean([f["enter_float"] for f in feats]) if feats else 0
    still_i = np.mean([f["enter_interior"] for f in feats]) if feats else 0
    narrower = np.mean([f["interior_narrower"] for f in feats]) if feats else 0
    log(f"  counterfactual at the hit voxel: the ray still enters box ∩ slab with the float slab "
        f"(no quantization) {_pct(still_f)}, with the interior-only slab {_pct(still_i)} "
        f"(the interior-only slab is narrower for {_pct(narrower)} of them)")


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    cases = [(a.split(":")[0], int(a.split(":")[1])) for a in argv] if argv else CASES
    models = {m.name: m for m in load_models(sorted({c[0] for c in cases}))}
    for name, n in cases:
        report(run_case(models[name], n))


if __name__ == "__main__":
    main()
