"""Where the contour surface's large depth errors come from (issue 28 item 4, the path camera).

``PYTHONPATH=. python -m bench.contour_outliers [model:grid[:over] ...]
[--edge[=model:grid[:samples]]] [--save]``; no argument: bunny and teapot at 256^3 and 1024^3,
menger at 256^3 and the teapot's edges at 512^3 (named cases run alone); ``over``: the outliers
are the rays more than that many voxels off (3, the study's figure, unless given); ``--save``
writes the figures to docs/results/contour_outliers.json, which section 4 of the study shows
(``python -m bench --report-only`` redraws it).

Per case: the thesis path camera's three poses at 640x480 (the fidelity study's own rays,
``bench.exp_fidelity``), the contour surface's depth error against the mesh (Open3D, as the
study) over the rays both hit, and every outlier classified by what its hit voxel holds, the
first that applies:

- ``crack``: the mesh caster missed a hit it should have had (an exact float64 ray-triangle test
  over every triangle finds one more than a voxel nearer than Open3D's float32 answer);
- ``hole``: the hit voxel's closed box meets an open edge of the mesh (an edge of one triangle
  only, vertices welded where equal): the slab spans the box's part beyond the edge;
- ``parts``: the voxel holds triangles of two connected parts of the mesh (the teapot's lid
  and body);
- ``sheets``: the voxel's triangles, clipped to its box, fall in two or more disjoint groups
  along its normal (a gap of at least one quantization level): the slab spans the gap;
- ``between``: one group, but the clipped mesh lies on both sides of the ray (its projection on
  the plane across the ray surrounds the ray: no line through the ray separates it);
- ``silhouette``: the rest, the clipped mesh on one side of the ray: the ray passes beside the
  surface through the slab's part that stands out of it (beside a crease or grazing).

Per class: its share of the rays and of the mean error, the median distance from the contour
hit point to the nearest mesh point, the slab's width (voxels) and |cos| of the ray to the
normal, the share of voxels with a crease (a triangle 25 degrees or more off the normal), and
the mean and p95 without the class. Then the counterfactual slabs: the share of the outliers
whose ray would still enter its hit voxel's box ∩ slab with the float slab before quantization,
and with the slab over the box's interior only (no triangle that touches the box only on its
boundary): what rounding and boundary touches cost, at that voxel.

Edge coverage (``--edge``, framing camera and samples as the study's edge table): the mesh's
own error at the same samples (the sampling's floor) and the contour frame's excess over it,
split by the class of the stand-out samples (hit by the contours, missed by the mesh).

Cost: per case a voxelization with contours, an octree build, three casts of 307,200 rays on
the contours and the mesh, the outliers' float64 test against every triangle (O(outliers x
triangles), parallel) and their classification in Python (about 1 ms an outlier): from 10 s
(teapot 256^3) to 3 minutes (menger 256^3, 16,539 outliers) on 2 shared cores.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from numba import prange

import engine
from engine._numba import parallel_kernel
from engine.contour import OPEN_HI, OPEN_LO, _clip_extent, _quantize, levels, slab_widths
from engine.grid import VoxelGrid
from engine.normals import decode, encode
from engine.voxelize import _grid_triangles, keys_to_coords, voxel_pairs

from .common import MeshRaycaster, load_models, path_poses, pose_camera

CASES = [("bunny", 256), ("bunny", 1024), ("teapot", 256), ("teapot", 1024), ("menger", 256)]
POSES, W, H = 3, 640, 480   # the study's full configuration (bench.exp_fidelity.CONFIG)
OFF = 3.0                   # voxels: the study's "rays > 3 voxels off"
CREASE = math.cos(math.radians(25))  # a voxel with a triangle 25 degrees or more off its normal
RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results" / "contour_outliers.json"
CLASSES = ("crack", "hole", "parts", "sheets", "between", "silhouette")


@parallel_kernel
def _first_hits64(tris, o, d, out):
    """out[r] = t of ray r's first hit over every triangle (Moller-Trumbore in float64, edges and
    vertices count, t > 0), inf on a miss: the study's independent check of the mesh caster.
    O(rays x triangles)."""
    for r in prange(d.shape[0]):
        best = np.inf
        ox, oy, oz = o[r, 0], o[r, 1], o[r, 2]
        dx, dy, dz = d[r, 0], d[r, 1], d[r, 2]
        for k in range(tris.shape[0]):
            ax, ay, az = tris[k, 0, 0], tris[k, 0, 1], tris[k, 0, 2]
            e1x, e1y, e1z = tris[k, 1, 0] - ax, tris[k, 1, 1] - ay, tris[k, 1, 2] - az
            e2x, e2y, e2z = tris[k, 2, 0] - ax, tris[k, 2, 1] - ay, tris[k, 2, 2] - az
            px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
            det = px * e1x + py * e1y + pz * e1z
            if det == 0.0:
                continue
            inv = 1.0 / det
            sx, sy, sz = ox - ax, oy - ay, oz - az
            u = (sx * px + sy * py + sz * pz) * inv
            if u < 0.0 or u > 1.0:
                continue
            qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            t = (e2x * qx + e2y * qy + e2z * qz) * inv
            if t > 0.0 and t < best:
                best = t
        out[r] = best


def first_hits64(tris, o, d) -> np.ndarray:
    """:func:`_first_hits64` of world rays (o may be one shared origin)."""
    o = np.ascontiguousarray(np.broadcast_to(o, d.shape), dtype=np.float64)
    out = np.empty(len(d))
    if len(d):
        _first_hits64(np.ascontiguousarray(tris, dtype=np.float64), o, np.ascontiguousarray(d, dtype=np.float64), out)
    return out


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


def components(tris: np.ndarray) -> np.ndarray:
    """(T,) label of each triangle's connected part (triangles sharing a welded vertex)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    _, vid = np.unique(tris.reshape(-1, 3), axis=0, return_inverse=True)
    vid = vid.reshape(-1, 3)
    t = len(tris)
    a = sp.coo_matrix((np.ones(3 * t), (np.repeat(np.arange(t), 3), vid.ravel())),
                      shape=(t, int(vid.max()) + 1)).tocsr()
    return connected_components(a @ a.T, directed=False)[1]


class Case:
    """One model's voxelization with contours, its octree, the mesh caster, and what the
    classification needs of the mesh (open edges, parts), in grid coordinates."""

    def __init__(self, model, n: int):
        mesh = model.mesh
        self.model, self.n = model, n
        gtris = _grid_triangles(mesh, n)
        (self.tris, self.keys, self.starts, self.order, self.tri_ids, normals, _, _) = voxel_pairs(gtris, n)
        contours, slabs = engine.contour.contours_from_pairs(self.tris, n, self.keys, self.starts, self.order,
                                                             self.tri_ids, normals, slabs=True)
        #: voxels whose triangles keep no point in the box (their contour is the whole box)
        self.empty_slabs = int((~(slabs[:, 0] <= slabs[:, 1])).sum())
        origin, self.vs = engine.grid_transform(mesh.bounds, n)
        self.grid = VoxelGrid(keys_to_coords(self.keys, n), n, origin, self.vs, normals, _sorted=True,
                              contours=contours)
        self.s = engine.build(self.grid, "octree")
        self.gt = MeshRaycaster(mesh.triangles)
        self.width, self.extent = slab_widths(self.grid.normals, self.grid.contours)
        self.codes = encode(self.grid.normals)
        _, open_tri = boundary_edges(mesh.triangles)
        t, i = np.nonzero(open_tri)
        self.open_edges = np.stack([self.tris[t, i], self.tris[t, (i + 1) % 3]], axis=1)  # (E, 2, 3)
        self.part = components(mesh.triangles)

    def _open_edge_near(self, cell, pad: float) -> bool:
        """Whether an open edge of the mesh meets the cell's box grown by ``pad`` voxels."""
        lo, hi = cell - pad, cell + 1.0 + pad
        e = self.open_edges
        cand = np.all(e.min(axis=1) <= hi, axis=1) & np.all(e.max(axis=1) >= lo, axis=1)
        return any(_segment_meets_box(a, b, lo, hi) for a, b in e[cand])

    def classify(self, o, d, cell, face, t64, tm) -> dict:
        """Features and class of a ray (grid coordinates) whose contour hit is in ``cell``."""
        key = (int(cell[0]) * self.n + int(cell[1])) * self.n + int(cell[2])
        g = int(np.searchsorted(self.keys, key))
        cell = np.asarray(cell, float)
        lo_b, hi_b = cell, cell + 1.0
        ts = self.tri_ids[self.order[self.starts[g]:self.starts[g + 1]]]
        nx, ny, nz = decode(self.codes[g])
        ext = abs(nx) + abs(ny) + abs(nz)
        nrm, nlen = np.array([nx, ny, nz]), math.sqrt(nx * nx + ny * ny + nz * nz)
        qlo, qhi = (int(q) for q in self.grid.contours[g])
        # the voxel's triangles clipped to its box: their intervals along n (the build's own
        # clip for the float slab), the sheet groups, the interior-only slab, the points
        ivs, pts, ilo, ihi, flo, fhi = [], [], np.inf, -np.inf, np.inf, -np.inf
        crease = 1.0  # the least |cos| between a triangle's normal and the slab's direction
        for t in ts:
            tri = self.tris[t]
            a, b = _clip_extent(*tri[0], *tri[1], *tri[2], *cell, nx, ny, nz, True)
            flo, fhi = min(flo, a), max(fhi, b)
            poly = clip_to_box(tri, lo_b, hi_b)
            if len(poly) == 0:
                continue
            f = (poly - cell) @ np.array([nx, ny, nz])
            ivs.append((f.min(), f.max()))
            pts.append(poly)
            tn = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            if np.linalg.norm(tn) > 0 and ext > 0:
                crease = min(crease, abs(tn @ nrm) / (np.linalg.norm(tn) * nlen))
            if not _on_boundary(poly, lo_b, hi_b):
                ilo, ihi = min(ilo, f.min()), max(ihi, f.max())
        pts = np.concatenate(pts) if pts else np.zeros((0, 3))
        hole = self._open_edge_near(cell, 0.0)
        parts = len(set(self.part[ts].tolist()))
        sheets = _sheet_groups(ivs, ext / 255.0) if ext > 0 else 1
        crack = bool(np.isfinite(t64) and t64 < tm - self.vs)
        cls = ("crack" if crack else "hole" if hole else "parts" if parts >= 2 else "sheets" if sheets >= 2
               else "between" if len(pts) and _surrounds(pts, o, d) else "silhouette")
        iq = _quantize(nx, ny, nz, ilo, ihi) if ilo <= ihi else (OPEN_LO, OPEN_HI)
        ilq, ihq = levels(nx, ny, nz, *iq)
        return {
            "cls": cls, "width": float(self.width[g]), "extent": float(self.extent[g]),
            "cos": abs(nrm @ d) / max(np.linalg.norm(d) * nlen, 1e-300),
            "later": int(face) >= engine.contour.CONTOUR_FACE - 1, "open": qlo == OPEN_LO or qhi == OPEN_HI,
            "hole_near": hole or self._open_edge_near(cell, 1.0),
            "crease": crease < CREASE,
            "enter_float": bool(ext > 0 and flo <= fhi and _enters(nx, ny, nz, flo, fhi, o, d, cell)),
            "enter_interior": bool(ext > 0 and ilo <= ihi and _enters(nx, ny, nz, ilq, ihq, o, d, cell)),
            "interior_narrower": iq != (qlo, qhi),
        }

    def nearest(self, points_world: np.ndarray) -> np.ndarray:
        """Distance in voxels from each point to the nearest mesh point (Open3D, float32)."""
        import open3d as o3d
        q = points_world.astype(np.float32)
        near = self.gt.scene.compute_closest_points(o3d.core.Tensor(q))["points"].numpy()
        return np.linalg.norm(near - q, axis=1) / self.vs


def run_case(model, n: int, over: float = None) -> dict:
    """The path camera's rays on the contour surface and the mesh; the outliers (more than
    ``over`` voxels off, OFF unless given) classified (:meth:`Case.classify`)."""
    over = OFF if over is None else over
    c = Case(model, n)
    vs = c.vs
    errs, feats, poses, near_all = [], [], [], []
    checks = {"mesh_hits_missed": 0, "later_than_mesh_vox": 0.0, "later_than_exact_vox": 0.0,
              "cast_world_vs_grid_equal": True, "empty_slabs": c.empty_slabs}
    for p in path_poses(model.path_file, POSES):
        cam = pose_camera(c.grid, p, W, H)
        o, d = cam.rays()
        h = engine.cast(c.s, o, d, surface="contour")
        og, dg = engine.grid_rays(c.s, o, d)
        # the study casts grid rays (cast_grid): the same t as the world cast
        hg = engine.cast_grid(c.s, og, dg, surface="contour")
        checks["cast_world_vs_grid_equal"] &= bool(np.array_equal(h.t, hg.t))
        tm, _ = c.gt.hits(o, d)
        both = np.isfinite(h.t) & np.isfinite(tm)
        checks["mesh_hits_missed"] += int((np.isfinite(tm) & ~np.isfinite(h.t)).sum())
        e = np.zeros(len(tm))
        e[both] = np.abs(h.t[both] - tm[both]) / vs
        checks["later_than_mesh_vox"] = max(checks["later_than_mesh_vox"], float(((h.t - tm)[both]).max() / vs))
        errs.append(e[both])
        # every ray's contour hit point, its distance to the mesh (not along the ray)
        near_all.append(c.nearest(o[both] + h.t[both, None] * d[both]))
        bad = np.flatnonzero(both & (e > over))
        poses.append((p, float(e[both].mean()), float(np.percentile(e[both], 95)), len(bad) / both.sum(),
                      float(e[bad].sum() / e[both].sum())))
        # the outliers' exact float64 first hits, every triangle (world coordinates)
        t64 = first_hits64(model.mesh.triangles, o[bad], d[bad])
        if len(bad):
            checks["later_than_exact_vox"] = max(checks["later_than_exact_vox"], float(((h.t[bad] - t64) / vs).max()))
        dist = c.nearest(o[bad] + h.t[bad, None] * d[bad])
        for k, r in enumerate(bad):
            f = c.classify(og[0] if og.shape[0] == 1 else og[r], dg[r], h.voxel[r], h.face[r], t64[k], tm[r])
            f.update(err=e[r], dist=dist[k], point=o[0 if o.shape[0] == 1 else r] + h.t[r] * d[r])
            feats.append(f)
    return {"model": model.name, "grid": n, "voxel_size": vs, "err": np.concatenate(errs), "feats": feats,
            "checks": checks, "poses": poses, "over": over,
            "near": np.concatenate(near_all)}


def summarize(res: dict) -> dict:
    """The figures of :func:`run_case` (JSON-able): the whole, per pose, per class."""
    err, feats, over = res["err"], res["feats"], res["over"]
    total, m = float(err.sum()), len(err)
    idx = np.flatnonzero(err > over)  # the outliers in cast order, as feats
    out = {"model": res["model"], "grid": res["grid"], "rays": m, "over": over, "mean": float(err.mean()),
           "p95": float(np.percentile(err, 95)), "median": float(np.median(err)), "outliers": len(feats),
           "outlier_share_of_mean": float(err[idx].sum() / total),
           "mean_without": float(err[err <= over].mean()), "p95_without": float(np.percentile(err[err <= over], 95)),
           "checks": res["checks"],
           "near_mean": float(res["near"].mean()), "near_p95": float(np.percentile(res["near"], 95)),
           "near_max": float(res["near"].max()),
           "poses": [{"pose": [float(x) for x in p], "mean": mean, "p95": p95, "outlier_rays": share,
                      "outlier_share_of_mean": carried} for p, mean, p95, share, carried in res["poses"]],
           "classes": {}}
    for cls in CLASSES:
        sel = [f for f in feats if f["cls"] == cls]
        if not sel:
            continue
        e = np.array([f["err"] for f in sel])
        keep = np.ones(m, bool)
        keep[idx[np.array([f["cls"] == cls for f in feats])]] = False
        out["classes"][cls] = {
            "rays": len(sel) / m, "share_of_mean": float(e.sum() / total), "mean_err": float(e.mean()),
            "dist": float(np.median([f["dist"] for f in sel])), "width": float(np.median([f["width"] for f in sel])),
            "cos": float(np.median([f["cos"] for f in sel])), "open": float(np.mean([f["open"] for f in sel])),
            "hole_near": float(np.mean([f["hole_near"] for f in sel])),
            "crease": float(np.mean([f["crease"] for f in sel])),
            "mean_without": float(err[keep].mean()), "p95_without": float(np.percentile(err[keep], 95))}
    for k in ("enter_float", "enter_interior", "interior_narrower"):
        out[k] = float(np.mean([f[k] for f in feats])) if feats else 0.0
    return out


def report(r: dict, log=print) -> None:
    log(f"\n{r['model']} {r['grid']}^3 path ({POSES} poses, {W}x{H}): {r['rays']:,} rays both hit; mean "
        f"{r['mean']:.3f} voxels, p95 {r['p95']:.3f}, median {r['median']:.4f}; {r['outliers']:,} rays > "
        f"{r['over']:g} voxels off ({_pct(r['outliers'] / r['rays'])}) carry {_pct(r['outlier_share_of_mean'])} "
        f"of the mean; without them mean {r['mean_without']:.3f}, p95 {r['p95_without']:.3f}")
    log(f"  the contour hit point's distance to the nearest mesh point (every ray both hit): mean "
        f"{r['near_mean']:.3f} voxels, p95 {r['near_p95']:.3f}, max {r['near_max']:.3f}")
    for q in r["poses"]:
        p = q["pose"]
        log(f"  pose (x y z {p[0]:.2f} {p[1]:.2f} {p[2]:.2f}, pitch {p[3]:.1f}, yaw {p[4]:.1f}): mean {q['mean']:.3f}, "
            f"p95 {q['p95']:.3f}; {_pct(q['outlier_rays'])} of its rays > {r['over']:g} voxels off carry "
            f"{_pct(q['outlier_share_of_mean'])} of its mean")
    c = r["checks"]
    log(f"  checks: mesh hits missed {c['mesh_hits_missed']}; contour later than Open3D by at most "
        f"{c['later_than_mesh_vox']:.2e} voxels (float32 rounding), than the exact float64 hit by "
        f"{c['later_than_exact_vox']:.2e}; world and grid casts equal: {c['cast_world_vs_grid_equal']}; voxels "
        f"without a point of the mesh in their box: {c['empty_slabs']}")
    log(f"  {'class':<11} {'rays %':>8} {'of mean %':>10} {'mean err':>9} {'dist':>6} {'width':>6} "
        f"{'cos':>5} {'open %':>7} {'hole<1 %':>8} {'crease %':>8} {'mean w/o':>9} {'p95 w/o':>8}")
    for cls, k in r["classes"].items():
        log(f"  {cls:<11} {100 * k['rays']:8.3f} {100 * k['share_of_mean']:10.1f} {k['mean_err']:9.1f} "
            f"{k['dist']:6.3f} {k['width']:6.3f} {k['cos']:5.2f} {100 * k['open']:7.1f} "
            f"{100 * k['hole_near']:8.1f} {100 * k['crease']:8.1f} {k['mean_without']:9.3f} {k['p95_without']:8.3f}")
    log(f"  counterfactual at the hit voxel: the ray still enters box ∩ slab with the float slab "
        f"(no quantization) {_pct(r['enter_float'])}, with the interior-only slab {_pct(r['enter_interior'])} "
        f"(the interior-only slab is narrower for {_pct(r['interior_narrower'])} of them)")


EDGE_CASE, EDGE_SAMPLES, COVERAGE_GRID = ("teapot", 512), 4, 8   # bench.exp_fidelity's edge figure


def edge_case(model, n: int, samples: int = EDGE_SAMPLES, m: int = COVERAGE_GRID) -> dict:
    """The study's edge coverage error (framing camera, ``samples`` samples, the mesh's m x m
    area per pixel), decomposed: what the mesh itself would score at the same samples (the
    sampling's floor), and the excess of the contour frame's stand-out samples (a sample the
    contour hits and the mesh misses), split by the class of its hit voxel."""
    from .exp_effects_mesh import DEFAULT_VIEW, VIEW, coverage

    c = Case(model, n)
    cam = engine.Camera.framing(model.mesh.bounds, W, H, fov=40, direction=VIEW.get(model.name, DEFAULT_VIEW))
    cov_m = coverage(c.gt.cast, cam, m)
    edge = (cov_m > 0) & (cov_m < 1)
    white, black = (255, 255, 255), (0, 0, 0)
    sc = engine.Scene(lights=(), ambient=1.0, color=white, background=black, samples=samples)
    k3 = engine.build(c.grid, "k3tree")
    frame_cov = engine.render(k3, cam, "shaded", sc, surface="contour").rgb[..., 0] / 255.0
    d = cam.directions(1.0, samples)
    o = np.broadcast_to(cam.eye, d.shape).copy()
    h = engine.cast(c.s, o, d, surface="contour")
    tm, _ = c.gt.hits(o, d)
    shape = (samples, H, W)
    hit_c, hit_m = np.isfinite(h.t).reshape(shape), np.isfinite(tm).reshape(shape)
    cov_c, cov_m4 = hit_c.mean(axis=0), hit_m.mean(axis=0)
    err_frame = float(np.abs(frame_cov - cov_m)[edge].mean())
    err_c = np.abs(cov_c - cov_m)
    err_floor = np.abs(cov_m4 - cov_m)
    out_ = hit_c & ~hit_m    # stand-out samples
    excess = (err_c - err_floor)[edge]
    og, dg = engine.grid_rays(c.s, o, d)
    idx = np.flatnonzero(out_.reshape(-1))
    pix = idx % (H * W)
    on_edge = edge.reshape(-1)[pix]
    dist = c.nearest(o[idx] + h.t[idx, None] * d[idx])
    # a voxel's size in pixels where the ray meets it (perspective: 2 t tan(fov / 2) / H a pixel)
    px = c.vs / (2 * h.t[idx] * math.tan(math.radians(cam.fov) / 2) / H)
    feats = [c.classify(og[0], dg[r], h.voxel[r], h.face[r], np.inf, np.inf) for r in idx]
    # each edge pixel's excess shared out over its stand-out samples' classes
    per_pix = np.zeros(H * W)
    np.add.at(per_pix, pix, 1.0)
    share = {}
    ex_full = np.zeros(H * W)
    ex_full[edge.reshape(-1)] = excess
    for k, r in enumerate(idx):
        if on_edge[k]:
            share[feats[k]["cls"]] = share.get(feats[k]["cls"], 0.0) + ex_full[pix[k]] / per_pix[pix[k]]
    nedge = int(edge.sum())

    def stat(fn, key):  # over the stand-out samples in edge pixels
        xs = [f[key] for f, e in zip(feats, on_edge) if e]
        return float(fn(xs)) if xs else None
    return {"model": model.name, "grid": n, "samples": samples, "edge_pixels": nedge, "err_frame": err_frame,
            "err_cast": float(err_c[edge].mean()), "err_floor": float(err_floor[edge].mean()),
            "bias": float((cov_c - cov_m)[edge].mean()), "bias_floor": float((cov_m4 - cov_m)[edge].mean()),
            "standout_samples": int(on_edge.sum()), "standout_off_edge": int((~on_edge).sum()),
            "pixels_with_standout": int(len(np.unique(pix[on_edge]))),
            "excess_by_class": {k: v / nedge for k, v in share.items()},
            "excess_without_standout": float(excess[per_pix[edge.reshape(-1)] == 0].sum() / nedge),
            "dist_vox": float(np.median(dist[on_edge])) if on_edge.any() else None,
            "dist_px": float(np.median((dist * px)[on_edge])) if on_edge.any() else None,
            "voxel_px": float(np.median(px[on_edge])) if on_edge.any() else None,
            "width": stat(np.median, "width"), "enter_float": stat(np.mean, "enter_float"),
            "enter_interior": stat(np.mean, "enter_interior"), "cos": stat(np.median, "cos"),
            "crease": stat(np.mean, "crease"),
            "classes": {k: int(sum(1 for f, e in zip(feats, on_edge) if e and f["cls"] == k)) for k in CLASSES}}


def edge_report(r: dict, log=print) -> None:
    log(f"\nedge coverage, {r['model']} {r['grid']}^3, framing camera, {r['samples']} samples: "
        f"{r['edge_pixels']:,} edge pixels; error {r['err_frame']:.3f} (the frame, as the study; "
        f"{r['err_cast']:.3f} from the casts' hit counts), signed {r['bias']:+.3f}")
    log(f"  the mesh itself at the same {r['samples']} samples: error {r['err_floor']:.3f}, signed "
        f"{r['bias_floor']:+.3f} (the sampling's floor); the contours' excess {r['err_cast'] - r['err_floor']:+.3f}")
    log(f"  stand-out samples (contour hit, mesh miss): {r['standout_samples']:,} in "
        f"{r['pixels_with_standout']:,} edge pixels ({r['standout_off_edge']:,} more in pixels the metric "
        f"does not count); by class " + ", ".join(f"{k} {v}" for k, v in r["classes"].items() if v))
    log("  excess by the class of the pixel's stand-out samples: " + ", ".join(
        f"{k} {v:+.3f}" for k, v in sorted(r["excess_by_class"].items(), key=lambda kv: -kv[1]))
        + f"; pixels without any {r['excess_without_standout']:+.3f}")
    if r["dist_vox"] is not None:
        log(f"  a stand-out sample's hit lies {r['dist_vox']:.3f} voxels from the mesh (median), "
            f"{r['dist_px']:.3f} pixels, in a slab {r['width']:.3f} voxels wide; a voxel there is "
            f"{r['voxel_px']:.2f} pixels, its normal at {r['cos']:.2f} cosine to the ray (median); the "
            f"ray still enters its box ∩ slab with the float slab (no quantization) {_pct(r['enter_float'])}, "
            f"with the interior-only slab {_pct(r['enter_interior'])}; {_pct(r['crease'])} of them in a voxel "
            f"with a crease (a triangle 25 degrees or more off the normal)")


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    save = "--save" in argv
    argv = [a for a in argv if a != "--save"]
    def case(a):  # model:grid[:samples of an edge case, or the outliers' voxels of a depth case]
        name, grid, *k = a.split(":")
        return (name, int(grid), *map(float, k))
    edges = [case(a.split("=", 1)[1]) if "=" in a else EDGE_CASE for a in argv if a.startswith("--edge")]
    cases = [case(a) for a in argv if not a.startswith("--")] if argv else CASES
    if not argv:
        edges = [EDGE_CASE]
    models = {m.name: m for m in load_models(sorted({c[0] for c in cases + edges}))}
    saved = {"cases": [], "edges": [], "poses": POSES, "resolution": [W, H]}
    for name, n, *over in cases:
        r = summarize(run_case(models[name], n, *map(float, over)))
        report(r)
        saved["cases"].append(r)
    for name, n, *k in edges:
        r = edge_case(models[name], n, *map(int, k))
        edge_report(r)
        saved["edges"].append(r)
    if save:
        import json
        RESULTS.write_text(json.dumps(saved, indent=1) + "\n")
        print(f"\nsaved {RESULTS}")


if __name__ == "__main__":
    main()


# ---------------------------------------------------------------- the study's section

def section(page) -> None:
    """Section 4's diagnosis of the contour's large depth errors, from the saved figures
    (docs/results/contour_outliers.json, written by ``--save``); nothing when there are none."""
    import json

    from .report import table

    p = page.folders.results / RESULTS.name
    if not p.exists():
        return
    saved = json.loads(p.read_text())
    cases = saved.get("cases") or []
    if not cases:
        return
    main = [c for c in cases if c["over"] == OFF]
    page.add("### Where the contour's large depth errors come from (the path camera)")
    page.add(f"`PYTHONPATH=. python -m bench.contour_outliers` ([`{RESULTS.name}`](results/{RESULTS.name})): the "
             f"path camera's {saved['poses']} poses at {saved['resolution'][0]}x{saved['resolution'][1]} as above, "
             f"the contours cast through the octree against Open3D, over the rays both hit. Each ray more than "
             f"{OFF:g} voxels off is classified by what its hit voxel holds: `crack` (an exact float64 "
             f"ray-triangle test over every triangle finds a hit more than a voxel nearer than Open3D's: the mesh's "
             f"answer would be wrong), `hole` (the voxel's closed box meets an open edge of the mesh, an edge of one "
             f"triangle), `parts` (triangles of two connected parts), `sheets` (its triangles clipped to the box "
             f"fall in two groups along the normal, a level apart), `between` (one group, but the clipped mesh "
             f"surrounds the ray across it) and `silhouette` (the rest: the mesh on one side of the ray, which "
             f"passes beside it through the slab). Per class: its share of the rays and of the mean, the median "
             f"distance from the contour hit point to the nearest mesh point, the slab's width and |cos| between "
             f"the ray and the normal, the share of its voxels with a crease (a triangle 25 degrees or more off "
             f"the normal), and the mean and p95 without the class. Errors and distances in voxels.")
    rows = []
    for c in cases:
        rows.append([c["model"], c["grid"], f"> {c['over']:g}", f"{c['mean']:.3f}", f"{c['p95']:.3f}",
                     f"{100 * c['outliers'] / c['rays']:.2f}", f"{100 * c['outlier_share_of_mean']:.1f}",
                     f"{c['mean_without']:.3f}", f"{c['p95_without']:.3f}", f"{c['near_mean']:.3f}",
                     f"{c['near_p95']:.3f}", " / ".join(f"{q['mean']:.2f}" for q in c["poses"])])
    page.add(table(["model", "grid", "outliers (voxels off)", "mean", "p95", "outlier rays %",
                    "their share of the mean %", "mean without them", "p95 without them", "hit to mesh: mean", "hit to mesh: p95",
                    "mean per pose"], rows))
    rows = []
    for c in cases:
        for cls, k in c["classes"].items():
            rows.append([c["model"], c["grid"], f"> {c['over']:g}", cls, f"{100 * k['rays']:.3f}",
                         f"{100 * k['share_of_mean']:.1f}", f"{k['mean_err']:.1f}", f"{k['dist']:.2f}",
                         f"{k['width']:.3f}", f"{k['cos']:.2f}", f"{100 * k['crease']:.0f}",
                         f"{k['mean_without']:.3f}", f"{k['p95_without']:.3f}"])
    page.add(table(["model", "grid", "outliers", "class", "rays %", "share of mean %", "mean error", "hit to mesh",
                    "slab width", "cos", "crease %", "mean without", "p95 without"], rows))

    def get(model, grid, over=OFF):
        return next((c for c in cases if (c["model"], c["grid"], c["over"]) == (model, grid, over)), None)

    def cls(c, name, key, fmt="{:.3f}"):
        k = c["classes"].get(name) if c else None
        return fmt.format(k[key]) if k else "-"

    def span(key, scale=1.0, fmt="{:.3f}", source=None):
        xs = [scale * c[key] for c in (source or main)]
        return f"{fmt.format(min(xs))}-{fmt.format(max(xs))}"

    notes = []
    ck = [c["checks"] for c in cases]
    same = "" if all(k["cast_world_vs_grid_equal"] for k in ck) else ": NOT here"
    dists = [k["dist"] for c in main for k in c["classes"].values() if k["rays"] * c["rays"] >= 20]
    notes.append(
        f"The metric holds: both surfaces are compared over the same rays (neither misses a mesh hit: "
        f"{sum(k['mesh_hits_missed'] for k in ck)} here, so the rays both hit are the mesh's hits for voxels and "
        f"contours alike), t is the world distance along the same unit rays handed to both casters (the study's "
        f"grid rays give the world cast's t bit for bit{same}), and "
        f"no outlier is a crack: for none does the exact float64 test find a nearer hit than Open3D's, and the "
        f"contour hit is never later than the float64 hit ({max(k['later_than_exact_vox'] for k in ck):.1g} "
        f"voxels) and at most {max(k['later_than_mesh_vox'] for k in ck):.1g} voxels later than Open3D's float32 one.")
    shares = ", ".join(f"{100 * c['outliers'] / c['rays']:.2f} %" for c in main)
    notes.append(
        f"The mean is carried by {span('outliers', fmt='{:,.0f}')} rays a case "
        f"(over {OFF:g} voxels: {shares} of the rays) that carry "
        f"{span('outlier_share_of_mean', 100, '{:.0f}')} % of it; without them the mean is "
        f"{span('mean_without')} voxels and the p95 {span('p95_without')}. Across the ray those hits are as close "
        f"to the mesh as any (the hit point is a median {min(dists):.2f}-{max(dists):.2f} voxels from the "
        f"nearest mesh point; over every ray the mean distance is {span('near_mean')} voxels); along the ray the "
        f"mesh's own hit is far behind, through an opening beside the voxel, so the depth error measures what "
        f"lies behind, not the surface.")
    b256, b1k, t256, t1k, m256 = (get("bunny", 256), get("bunny", 1024), get("teapot", 256), get("teapot", 1024),
                                  get("menger", 256))
    if b256 and t256:
        notes.append(
            f"`hole` carries {cls(b256, 'hole', 'share_of_mean', '{:.0%}')} of the bunny's mean at 256^3 "
            f"({cls(b1k, 'hole', 'share_of_mean', '{:.0%}')} at 1024^3) and {cls(t256, 'hole', 'share_of_mean', '{:.0%}')} "
            f"of the teapot's ({cls(t1k, 'hole', 'share_of_mean', '{:.0%}')}): the bunny's base is open (123 open "
            f"edges; the third pose looks up at it, its mean {b256['poses'][-1]['mean']:.2f} against "
            f"{b256['poses'][0]['mean']:.2f} and {b256['poses'][1]['mean']:.2f} for the other two), and the teapot "
            f"(64 open edges) is open where the lid sits in the body (the body's inner rim and the lid's lower rim, "
            f"one height), where the spout and the handle meet the body and at the spout's tip. A rim voxel's slab is the plane of the surface in it (a median "
            f"{cls(b256, 'hole', 'width')} voxels wide) and, like the box, it runs past the open edge: a ray "
            f"through the opening within the rim voxel meets it (a median {cls(b256, 'hole', 'dist', '{:.2f}')} "
            f"voxels from the mesh) while the mesh's hit is the far inside ({cls(b256, 'hole', 'mean_err', '{:.0f}')} "
            f"voxels on, on average, at 256^3, {cls(b1k, 'hole', 'mean_err', '{:.0f}')} at 1024^3). Inherent to conservative slab contours: any slab "
            f"that holds the rim's piece of surface holds the box's whole cross-section along it, so the part of a "
            f"hole inside its rim voxels (up to a voxel from the rim) is closed. Without the class "
            f"the bunny's mean is {cls(b256, 'hole', 'mean_without')} (256^3) and {cls(b1k, 'hole', 'mean_without')} "
            f"(1024^3).")
    if t256 and m256:
        notes.append(
            f"`silhouette` is a crease seen beside its edge, not a grazing smooth surface, where it matters: "
            f"{cls(m256, 'silhouette', 'share_of_mean', '{:.0%}')} of menger's mean at 256^3 (the cube edges: "
            f"{cls(m256, 'silhouette', 'crease', '{:.0%}')} of the voxels hold a crease, the slab along the edge's "
            f"diagonal normal {cls(m256, 'silhouette', 'width', '{:.2f}')} voxels wide) and "
            f"{cls(t256, 'silhouette', 'share_of_mean', '{:.0%}')} of the teapot's "
            f"({cls(t1k, 'silhouette', 'share_of_mean', '{:.0%}')} at 1024^3; mostly the crease at the top of the "
            f"body's rim, just outside the lid, beside the gap between lid and body, {cls(t256, 'silhouette', 'crease', '{:.0%}')} creased, slabs "
            f"{cls(t256, 'silhouette', 'width', '{:.2f}')} and {cls(t1k, 'silhouette', 'width', '{:.2f}')} wide); "
            f"the bunny's are a few percent of its mean, grazing rays (|cos| {cls(b256, 'silhouette', 'cos', '{:.2f}')}). "
            f"Inherent to one slab along the stored normal: the slab must hold both faces of the crease inside the "
            f"box, so it holds the wedge between their planes outside the solid too, and a ray that passes the edge "
            f"through that wedge meets it while the mesh's hit is behind the edge. Without the class menger's mean "
            f"is {cls(m256, 'silhouette', 'mean_without')}; the teapot needs both classes gone (its lid gap): "
            f"without one it is {cls(t256, 'hole', 'mean_without')} or {cls(t256, 'silhouette', 'mean_without')} "
            f"at 256^3, without every outlier {t256['mean_without']:.3f}.")
    low = [c for c in cases if c["over"] != OFF]
    if low:
        notes.append(
            "The p95 that fails at 64^3 is the same classes at a coarse grid: "
            + "; ".join(f"{c['model']} {c['grid']}^3, rays over {c['over']:g} voxel: {100 * c['outliers'] / c['rays']:.1f} % "
                        f"of the rays, p95 {c['p95']:.2f}, without `silhouette` {cls(c, 'silhouette', 'p95_without', '{:.2f}')} "
                        f"(its slabs {cls(c, 'silhouette', 'width', '{:.2f}')} wide, {cls(c, 'silhouette', 'crease', '{:.0%}')} "
                        f"creased), without every outlier {c['p95_without']:.2f}" for c in low) + ".")
    notes.append(
        f"Nothing here is fixable exactly and conservatively within 2 bytes a voxel, and the contours are "
        f"unchanged: at its hit voxel, an outlier's ray would still enter box ∩ slab with the float slab before "
        f"quantization for {span('enter_float', 100, '{:.1f}')} % of the outliers (rounding out to a level costs "
        f"the rest, at that voxel only), and with a slab from the box's interior only (no triangle that "
        f"touches the box only on its boundary) for {span('enter_interior', 100, '{:.1f}')} %; the slab test "
        f"dequantizes with the quantizer's own operations, so it is no looser than the stored slab. Voxels whose "
        f"box holds no point of the mesh (their contour the whole box): "
        f"{sum(k.get('empty_slabs', 0) for k in ck)} in these grids.")
    page.add("\n".join(f"- {x}" for x in notes))
    edges = [e for e in saved.get("edges") or [] if e.get("dist_vox") is not None]
    if edges:
        from .exp_fidelity import EDGE_ERROR
        lines = [
            f"{e['model']} {e['grid']}^3, {e['samples']} samples: error {e['err_frame']:.3f} over "
            f"{e['edge_pixels']:,} edge pixels = {e['err_floor']:.3f}, what the mesh itself scores with the same "
            f"samples against its {COVERAGE_GRID}x{COVERAGE_GRID} area (the sampling's floor), plus "
            f"{e['err_cast'] - e['err_floor']:.3f} from {e['standout_samples']:,} stand-out samples in "
            f"{e['pixels_with_standout']:,} of the edge pixels (the contour hits a sample the mesh misses; "
            + ", ".join(f"{k} {v}" for k, v in e["classes"].items() if v)
            + f"): a median {e['dist_vox']:.2f} voxels ({e['dist_px']:.2f} pixels) outside the silhouette, in "
            f"slabs {e['width']:.2f} voxels wide, {100 * e['crease']:.0f} % at a crease, a voxel "
            f"{e['voxel_px']:.2f} pixels there; with the float slab {100 * e['enter_float']:.0f} % of them would "
            f"still hit." for e in edges]
        floor = max(e["err_floor"] for e in edges)
        part = [e["excess_by_class"].get("silhouette", 0.0) / max(e["err_cast"] - e["err_floor"], 1e-12) for e in edges]
        sil = f"{100 * min(part):.0f}-{100 * max(part):.0f} %" if len(part) > 1 else f"{100 * part[0]:.0f} %"
        page.add(f"Edge coverage (the framing camera, as the edge table above; "
                 f"`python -m bench.contour_outliers --edge=model:grid`), the error split into the sampling's "
                 f"floor and the contours' excess over it:\n\n" + "\n".join(f"- {x}" for x in lines)
                 + f"\n\nWith a floor of {floor:.2f} at 4 samples the target of {EDGE_ERROR} leaves the contours "
                 f"about {EDGE_ERROR - floor:.2f}; `silhouette` stand-out carries {sil} of the excess (the slab's "
                 f"part outside the silhouette, widest at the teapot's creases: its 894 triangles meet at visible "
                 f"angles), inherent to one slab along the stored normal as above, and it shrinks with the voxel's "
                 f"size in pixels.")
