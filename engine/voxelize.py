"""Exact conservative voxelization: a cell is set iff its closed box meets a triangle.

For every triangle we walk only the cells near its surface (a scanline over the two axes
across its dominant normal: slab-clip the triangle to get the candidate range of the
next axis, then the third), and decide each candidate with the 13-axis separating-axis
test of Akenine-Moller (3 box normals, the triangle normal, 9 edge x axis cross products).
Zero-area triangles work unchanged: their zero axes never separate, and the remaining
axes are exactly those of the segment or point they collapse to.

Rounding: the candidate ranges are widened by 1e-6 voxel so they can only over-include;
the SAT only calls a pair separated when the gap exceeds a rounding bound of about
1e-12 of the coordinates' size, so a rounding error can add a cell that touches a
triangle within ~1e-9 voxel but can never drop one that meets it.

Cost: O(T + C) per triangle set, C the candidate cells (about the surface area in
voxels); two parallel passes (count, then fill) and one sort of the (cell, triangle)
pairs, so memory is 12 bytes a pair. No dense N^3 array is ever allocated.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ._numba import SHARE_PART, fetch_add, kernel, run_lanes, take_run
from .errors import GridError
from .grid import TrianglePairs, VoxelGrid, check_resolution
from .mesh import Mesh

_WIDEN = 1e-6


@kernel
def _tri_box_overlap(cx, cy, cz, tri):
    """SAT test of a triangle (3,3) against the closed box of half-size 0.5 at (cx, cy, cz)."""
    h = 0.5
    v0x = tri[0, 0] - cx; v0y = tri[0, 1] - cy; v0z = tri[0, 2] - cz
    v1x = tri[1, 0] - cx; v1y = tri[1, 1] - cy; v1z = tri[1, 2] - cz
    v2x = tri[2, 0] - cx; v2y = tri[2, 1] - cy; v2z = tri[2, 2] - cz
    m = max(abs(v0x), abs(v0y), abs(v0z), abs(v1x), abs(v1y), abs(v1z),
            abs(v2x), abs(v2y), abs(v2z))
    tol_scale = 1e-12 * (1.0 + m)
    # box face normals
    if min(v0x, v1x, v2x) > h + tol_scale or max(v0x, v1x, v2x) < -h - tol_scale:
        return False
    if min(v0y, v1y, v2y) > h + tol_scale or max(v0y, v1y, v2y) < -h - tol_scale:
        return False
    if min(v0z, v1z, v2z) > h + tol_scale or max(v0z, v1z, v2z) < -h - tol_scale:
        return False
    e0x = v1x - v0x; e0y = v1y - v0y; e0z = v1z - v0z
    e1x = v2x - v1x; e1y = v2y - v1y; e1z = v2z - v1z
    e2x = v0x - v2x; e2y = v0y - v2y; e2z = v0z - v2z
    # 9 edge cross axes: a = e x unit_axis
    for i in range(9):
        e = i // 3
        ax = i % 3
        if e == 0:
            ex = e0x; ey = e0y; ez = e0z
        elif e == 1:
            ex = e1x; ey = e1y; ez = e1z
        else:
            ex = e2x; ey = e2y; ez = e2z
        if ax == 0:    # e x (1,0,0) = (0, ez, -ey)
            a0 = 0.0; a1 = ez; a2 = -ey
        elif ax == 1:  # e x (0,1,0) = (-ez, 0, ex)
            a0 = -ez; a1 = 0.0; a2 = ex
        else:          # e x (0,0,1) = (ey, -ex, 0)
            a0 = ey; a1 = -ex; a2 = 0.0
        p0 = a0 * v0x + a1 * v0y + a2 * v0z
        p1 = a0 * v1x + a1 * v1y + a2 * v1z
        p2 = a0 * v2x + a1 * v2y + a2 * v2z
        an = abs(a0) + abs(a1) + abs(a2)
        r = h * an
        tol = an * tol_scale
        if min(p0, p1, p2) > r + tol or max(p0, p1, p2) < -r - tol:
            return False
    # triangle plane
    nx = e0y * e1z - e0z * e1y
    ny = e0z * e1x - e0x * e1z
    nz = e0x * e1y - e0y * e1x
    an = abs(nx) + abs(ny) + abs(nz)
    d = nx * v0x + ny * v0y + nz * v0z
    if abs(d) > h * an + an * tol_scale * (1.0 + m):
        return False
    return True


@kernel
def _clip_range(tri, a, s0, s1, b, c, out):
    """Ranges of coordinates b and c over the part of the triangle with s0 <= x_a <= s1.

    Writes (bmin, bmax, cmin, cmax) to out; returns False if the part is empty.
    """
    bmin = np.inf; bmax = -np.inf; cmin = np.inf; cmax = -np.inf
    for i in range(3):
        p = tri[i]
        if s0 <= p[a] <= s1:
            bmin = min(bmin, p[b]); bmax = max(bmax, p[b])
            cmin = min(cmin, p[c]); cmax = max(cmax, p[c])
    for i in range(3):
        p = tri[i]
        q = tri[(i + 1) % 3]
        pa = p[a]; qa = q[a]
        if pa == qa:
            continue
        for s in (s0, s1):
            if (pa - s) * (qa - s) <= 0.0:
                t = (s - pa) / (qa - pa)
                vb = p[b] + t * (q[b] - p[b])
                vc = p[c] + t * (q[c] - p[c])
                bmin = min(bmin, vb); bmax = max(bmax, vb)
                cmin = min(cmin, vc); cmax = max(cmax, vc)
    out[0] = bmin; out[1] = bmax; out[2] = cmin; out[3] = cmax
    return bmin <= bmax


@kernel
def _cell_lo(x, n):
    """First closed cell [i, i+1] that can touch coordinate x (widened)."""
    i = math.ceil(x - _WIDEN) - 1
    return max(0, min(n - 1, i))


@kernel
def _cell_hi(x, n):
    i = math.floor(x + _WIDEN)
    return max(0, min(n - 1, i))


@kernel
def _visit_triangle(tri, n, out_keys, out_tri, tri_index, start, write, lo, hi, ext, nrm, rng_u, rng_v, cell):
    """Count (write=False) or emit (write=True) the cells the triangle meets. ``lo`` .. ``cell``
    are the caller's scratch arrays (3, 3, 3, 3, 4, 4 and 3 slots), one set per chunk of
    triangles: allocating them here, a triangle at a time, was a third of a 270k-triangle
    scan's voxelization at 64^3 (1.36-1.49 s -> 1.02-1.10 s, outputs identical)."""
    for a in range(3):
        mn = min(tri[0, a], tri[1, a], tri[2, a])
        mx = max(tri[0, a], tri[1, a], tri[2, a])
        if mx < -_WIDEN or mn > n + _WIDEN:
            return 0
        lo[a] = _cell_lo(mn, n)
        hi[a] = _cell_hi(mx, n)
        ext[a] = mx - mn
    # the edges as scalars (the same subtractions as tri[1] - tri[0], without a heap array)
    e00 = tri[1, 0] - tri[0, 0]; e01 = tri[1, 1] - tri[0, 1]; e02 = tri[1, 2] - tri[0, 2]
    e10 = tri[2, 0] - tri[0, 0]; e11 = tri[2, 1] - tri[0, 1]; e12 = tri[2, 2] - tri[0, 2]
    nrm[0] = e01 * e12 - e02 * e11
    nrm[1] = e02 * e10 - e00 * e12
    nrm[2] = e00 * e11 - e01 * e10
    # w: the axis the scan does not iterate by slabs (dominant normal, else smallest extent)
    w = 0
    if nrm[0] == 0.0 and nrm[1] == 0.0 and nrm[2] == 0.0:
        for a in range(3):
            if ext[a] < ext[w]:
                w = a
    else:
        for a in range(3):
            if abs(nrm[a]) > abs(nrm[w]):
                w = a
    u = (w + 1) % 3
    v = (w + 2) % 3
    plane = nrm[w] != 0.0
    d = nrm[0] * tri[0, 0] + nrm[1] * tri[0, 1] + nrm[2] * tri[0, 2]
    count = 0
    for iu in range(lo[u], hi[u] + 1):
        if not _clip_range(tri, u, iu - _WIDEN, iu + 1 + _WIDEN, v, w, rng_u):
            continue
        v0 = max(lo[v], _cell_lo(rng_u[0], n))
        v1 = min(hi[v], _cell_hi(rng_u[1], n))
        for iv in range(v0, v1 + 1):
            if not _clip_range(tri, v, iv - _WIDEN, iv + 1 + _WIDEN, u, w, rng_v):
                continue
            wlo = max(rng_u[2], rng_v[2])
            whi = min(rng_u[3], rng_v[3])
            if plane:
                # the plane's w over the column's square bounds the triangle's part in it
                pmin = np.inf
                pmax = -np.inf
                for cu in (iu, iu + 1):
                    for cv in (iv, iv + 1):
                        pw = (d - nrm[u] * cu - nrm[v] * cv) / nrm[w]
                        pmin = min(pmin, pw)
                        pmax = max(pmax, pw)
                wlo = max(wlo, pmin)
                whi = min(whi, pmax)
            w0 = max(lo[w], _cell_lo(wlo, n))
            w1 = min(hi[w], _cell_hi(whi, n))
            for iw in range(w0, w1 + 1):
                cell[u] = iu
                cell[v] = iv
                cell[w] = iw
                if _tri_box_overlap(cell[0] + 0.5, cell[1] + 0.5, cell[2] + 0.5, tri):
                    if write:
                        out_keys[start + count] = (cell[0] * n + cell[1]) * n + cell[2]
                        out_tri[start + count] = tri_index
                    count += 1
    return count


#: triangles a scratch set serves (``_visit_triangle``'s buffers, one set per chunk)
TRI_CHUNK = 1024


@kernel
def _triangle_pass(tris, n, write, offsets, keys, tri_ids, counts, taken):
    """Every triangle's cells: their count into ``counts`` (``write`` false: the count pass), or
    the cells themselves into ``keys`` and ``tri_ids`` from ``offsets[i]`` on (the fill pass).
    A serial kernel that ``engine._numba.run_lanes`` runs on every thread, each lane taking the
    next chunk of TRI_CHUNK triangles from the counter ``taken``: the prange over the chunks it
    was compiled 1.2 s where this compiles in a fraction (``engine.warmup``), for the same cells."""
    m = tris.shape[0]
    chunks = (m + TRI_CHUNK - 1) // TRI_CHUNK
    while True:
        c = fetch_add(taken, np.int64(1))
        if c >= chunks:
            break
        first = c * TRI_CHUNK
        lo = np.empty(3, np.int64); hi = np.empty(3, np.int64); ext = np.empty(3); nrm = np.empty(3)
        rng_u = np.empty(4); rng_v = np.empty(4); cell = np.empty(3, np.int64)
        for i in range(first, min(m, first + TRI_CHUNK)):
            found = _visit_triangle(tris[i], n, keys, tri_ids, i, offsets[i] if write else 0, write,
                                    lo, hi, ext, nrm, rng_u, rng_v, cell)
            if not write:
                counts[i] = found


#: the fewest voxels a lane of _group_normals takes at a time (``take_run``)
_CELL_RUN = 4096


@kernel
def _group_normals(starts, order, tri_ids, tri_normals, tri_areas, out, taken):
    """Area-weighted mean normal per voxel, each triangle's sign aligned to the largest one's.
    Run by ``run_lanes``, each lane taking runs of voxels (``take_run``) where it was a prange."""
    cells = starts.shape[0] - 1
    end = 0
    while True:
        first, end = take_run(taken, cells, _CELL_RUN, SHARE_PART, end)
        if first >= end:
            break
        for g in range(first, end):
            a = starts[g]
            b = starts[g + 1]
            best = order[a]
            for j in range(a, b):
                t = tri_ids[order[j]]
                if tri_areas[t] > tri_areas[tri_ids[best]]:
                    best = order[j]
            r = tri_normals[tri_ids[best]]
            sx = 0.0; sy = 0.0; sz = 0.0
            for j in range(a, b):
                t = tri_ids[order[j]]
                nn = tri_normals[t]
                sgn = 1.0 if nn[0] * r[0] + nn[1] * r[1] + nn[2] * r[2] >= 0.0 else -1.0
                w = tri_areas[t] * sgn
                sx += w * nn[0]; sy += w * nn[1]; sz += w * nn[2]
            norm = math.sqrt(sx * sx + sy * sy + sz * sz)
            if norm > 1e-300:
                out[g, 0] = sx / norm; out[g, 1] = sy / norm; out[g, 2] = sz / norm
            else:  # vanished: shading falls back to the face the ray entered through
                out[g, 0] = 0.0; out[g, 1] = 0.0; out[g, 2] = 0.0


def voxelize_triangles(tris: np.ndarray, resolution: int, max_pairs: int | None = None,
                       keep_pairs: bool = False, contours: bool = False):
    """Voxelize triangles already in grid coordinates. Returns (sorted unique keys, normals),
    then with ``keep_pairs`` the :class:`~engine.grid.TrianglePairs` of the cells
    (what :meth:`VoxelGrid.coarsen` needs for exact coarse normals: 4 bytes a pair, 8 a
    cell, 32 a triangle, from arrays the voxelization has anyway but for one gather), then
    with ``contours=True`` each voxel's conservative contour (``engine.contour``, (m, 2)
    uint8) from the same (cell, triangle) pairs, O(pairs) more.

    ``max_pairs``: a :class:`GridError` when the count pass finds more (cell, triangle)
    pairs, before the pairs' memory is allocated.
    """
    n = check_resolution(resolution)
    tris, unique_keys, starts, order, tri_ids, normals, unit, area = voxel_pairs(tris, n, max_pairs)
    out = [unique_keys, normals]
    if keep_pairs:
        # the stable sort leaves each cell's triangles in ascending order, each once
        out.append(TrianglePairs(starts, tri_ids[order], unit, area))
    if contours:
        from .contour import _contours

        out.append(_contours(tris, n, unique_keys, starts, order, tri_ids, normals))
    return tuple(out)


def voxel_pairs(tris: np.ndarray, n: int, max_pairs: int | None = None):
    """The voxelization's pieces: (tris as float64, the m sorted unique keys, starts (m + 1,),
    order, tri_ids, normals (m, 3) float32, the triangles' unit normals and areas); voxel g's
    triangles are
    ``tri_ids[order[starts[g]:starts[g + 1]]]`` (the pairs sorted by key). Cost: see the module."""
    tris = np.ascontiguousarray(tris, dtype=np.float64)
    counts = np.zeros(len(tris), dtype=np.int64)
    no_keys, no_ids = np.empty(0, np.int64), np.empty(0, np.int32)
    run_lanes(_triangle_pass, tris, n, False, counts, no_keys, no_ids, counts)
    offsets = np.zeros(len(tris) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    total = int(offsets[-1])
    if max_pairs is not None and total > max_pairs:
        raise GridError(f"voxelizing needs {total} (cell, triangle) pairs, over the limit of {max_pairs}")
    keys = np.empty(total, dtype=np.int64)
    tri_ids = np.empty(total, dtype=np.int32)
    run_lanes(_triangle_pass, tris, n, True, offsets, keys, tri_ids, counts)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    if total:
        boundary = np.flatnonzero(np.diff(sorted_keys)) + 1
        starts = np.concatenate([[0], boundary, [total]]).astype(np.int64)
    else:
        starts = np.zeros(1, dtype=np.int64)
    unique_keys = sorted_keys[starts[:-1]]
    cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    area = np.linalg.norm(cross, axis=1)
    unit = np.zeros_like(cross)
    nz = area > 0
    unit[nz] = cross[nz] / area[nz, None]
    normals = np.zeros((len(unique_keys), 3), dtype=np.float32)
    # read-only views, as pair_normals passes them: one signature (see _readonly)
    run_lanes(_group_normals, *map(_readonly, (starts, order, tri_ids, unit, area)), normals)
    return tris, unique_keys, starts, order, tri_ids, normals, unit, area


def _readonly(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (O(1)): Numba types read-only and writable arrays as two
    signatures, each compiled (a kernel's machine code is the same for both); a grid's kept
    triangles are read-only (TrianglePairs), a fresh voxelization's writable, so both callers
    of _group_normals pass read-only views (1.4 s of cold compile less)."""
    v = a.view()
    v.flags.writeable = False
    return v


def pair_normals(starts: np.ndarray, tri_ids: np.ndarray, tri_unit: np.ndarray,
                 tri_area: np.ndarray) -> np.ndarray:
    """(cells, 3) float32 normals of cells whose triangles are ``tri_ids[starts[g]:starts[g+1]]``
    (ascending, each once): the same area-weighted, sign-aligned mean, summed in the same
    order, as a voxelization computes. O(pairs), parallel."""
    out = np.zeros((len(starts) - 1, 3), dtype=np.float32)
    order = np.arange(len(tri_ids), dtype=np.int64)
    run_lanes(_group_normals, *map(_readonly, (np.ascontiguousarray(starts, dtype=np.int64), order,
                                               np.ascontiguousarray(tri_ids, dtype=np.int32),
                                               np.ascontiguousarray(tri_unit, dtype=np.float64),
                                               np.ascontiguousarray(tri_area, dtype=np.float64))), out)
    return out


def keys_to_coords(keys: np.ndarray, n: int) -> np.ndarray:
    coords = np.empty((len(keys), 3), dtype=np.int32)
    coords[:, 2] = keys % n
    coords[:, 1] = (keys // n) % n
    coords[:, 0] = keys // (n * n)
    return coords


def grid_transform(bounds, resolution: int) -> tuple[np.ndarray, float]:
    """(origin, voxel_size) of the grid ``voxelize`` lays over a mesh with these bounds: the
    mesh scaled uniformly so its longest side spans the grid, its lower corner at cell 0."""
    bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    extent = float((hi - lo).max())
    if not extent > 0 or not math.isfinite(extent):
        raise GridError("the mesh has no extent to voxelize")
    return lo.copy(), extent / resolution


def voxelize(mesh: Mesh, resolution: int, max_pairs: int | None = None,
             keep_pairs: bool = False, contours: bool = False) -> VoxelGrid:
    """Exact conservative voxelization of a mesh into an N^3 grid (N a power of two, 1..4096).

    The mesh is scaled uniformly so its longest side spans the grid (a flat mesh is fine).
    Each voxel gets the area-weighted, sign-aligned mean normal of the triangles touching it.
    ``max_pairs`` bounds the pairs as :func:`voxelize_triangles` does; :func:`estimate_pairs`
    tells beforehand, in O(T), about how many a voxelization will visit. ``keep_pairs``
    keeps each cell's triangles in the grid (``grid.pairs``: 4 bytes a (cell, triangle) pair,
    8 a cell, 32 a triangle), so that :meth:`VoxelGrid.coarsen` gives every coarser grid
    with its exact normals and no new voxelization. ``contours=True``: the grid carries each
    voxel's conservative contour too (``engine.contour``; 2 bytes a voxel, from the same
    pairs; a coarsened grid has none).
    """
    if not isinstance(mesh, Mesh):
        raise GridError(f"voxelize needs an engine.Mesh, got {type(mesh).__name__}")
    n = check_resolution(resolution)
    t0 = time.perf_counter()
    origin, voxel_size = grid_transform(mesh.bounds, n)
    keys, normals, *rest = voxelize_triangles(_grid_triangles(mesh, n), n, max_pairs, keep_pairs,
                                              contours=contours)
    grid = VoxelGrid(keys_to_coords(keys, n), n, origin, voxel_size, normals, _sorted=True,
                     contours=rest[-1] if contours else None)
    grid.pairs = rest[0] if keep_pairs else None
    grid.voxelize_seconds = time.perf_counter() - t0
    return grid


#: Bytes a (cell, triangle) pair costs while voxelizing: its key (int64) and triangle id
#: (int32), then the sort's order (int64) and the sorted keys (int64).
PAIR_BYTES = 28


def _grid_scale(mesh: Mesh, n: int) -> tuple[np.ndarray, float]:
    """(origin, scale) that lay ``mesh`` over the N^3 grid as ``voxelize`` does: a vertex v at
    (v - origin) * scale in cell units."""
    origin, _ = grid_transform(mesh.bounds, n)
    return origin, n / float((mesh.bounds[1] - mesh.bounds[0]).max())


def _grid_triangles(mesh: Mesh, n: int) -> np.ndarray:
    origin, scale = _grid_scale(mesh, n)
    return (mesh.triangles - origin) * scale


def estimate_pairs_of(tris: np.ndarray, resolution: int) -> int:
    """Upper estimate of the (cell, triangle) candidates ``voxelize_triangles`` visits.

    From each triangle's box and normal alone, O(T) in one pass (``_pair_bounds``), nothing
    of size N^3 or C: the scan walks the columns of the triangle's projection across its
    dominant normal axis w (its projected area, plus the cells its edges cross, plus one),
    and in each column the cells of the plane's slope across it (|n_u| + |n_v|) / |n_w|
    plus two; no triangle counts more than the cells of its box clipped to the grid. A
    zero-area triangle counts its box. 8 bytes a triangle of scratch.
    """
    n = check_resolution(resolution)
    tris = np.ascontiguousarray(np.asarray(tris, dtype=np.float64).reshape(-1, 3, 3))
    return _pair_total(tris, np.zeros(3), 1.0, n)


def _pair_total(tris, origin, scale, n) -> int:
    """The estimate over ``tris`` laid over the grid as (v - origin) * scale."""
    if not len(tris):
        return 0
    bound = np.empty(len(tris))
    _pair_bounds(tris, origin, float(scale), np.int64(n), bound)
    return int(bound.sum())


@kernel
def _pair_bounds(tris, origin, scale, n, out):
    """out[i] = triangle i's bound of ``estimate_pairs_of``, its vertices taken as (v - origin)
    * scale: the float64 operations of the vectorised formula it replaced, in its order (the
    nine edge lengths summed as NumPy's pairwise sum does, eight partial sums and then the
    ninth), so the same totals, 20-30x faster and with no (T, 3, 3) temporaries (a 270,000-
    triangle scan at 64^3: 98 ms -> about 4, most of what a voxelization's precheck cost the
    service before the voxelization itself). O(T)."""
    v = np.empty((3, 3))
    e = np.empty(9)
    top = n - 1.0
    for i in range(tris.shape[0]):
        for k in range(3):
            for a in range(3):
                v[k, a] = (tris[i, k, a] - origin[a]) * scale
        box = 1.0
        for a in range(3):
            lo = min(max(math.floor(min(v[0, a], v[1, a], v[2, a])) - 1.0, 0.0), top)
            hi = min(max(math.floor(max(v[0, a], v[1, a], v[2, a])) + 1.0, 0.0), top)
            box *= hi - lo + 1.0
        p0 = v[1, 0] - v[0, 0]; p1 = v[1, 1] - v[0, 1]; p2 = v[1, 2] - v[0, 2]
        q0 = v[2, 0] - v[0, 0]; q1 = v[2, 1] - v[0, 1]; q2 = v[2, 2] - v[0, 2]
        c0 = abs(p1 * q2 - p2 * q1)
        c1 = abs(p2 * q0 - p0 * q2)
        c2 = abs(p0 * q1 - p1 * q0)
        w = 0
        nw = c0
        if c1 > nw:
            w = 1; nw = c1
        if c2 > nw:
            w = 2; nw = c2
        for k in range(3):  # edge k: vertex k + 1 (mod 3) minus vertex k, |.| per axis
            j = (k + 1) % 3
            for a in range(3):
                e[3 * k + a] = abs(v[j, a] - v[k, a])
        every = (((e[0] + e[1]) + (e[2] + e[3])) + ((e[4] + e[5]) + (e[6] + e[7]))) + e[8]
        along_w = (e[w] + e[3 + w]) + e[6 + w]
        cross_w = every - along_w  # the edges' L1 length in the u, v plane
        if nw > 0.0:
            columns = nw / 2.0 + cross_w + 1.0
            depth = (((c0 + c1) + c2) - nw) / nw + 2.0
            scan = columns * depth
        else:
            scan = np.inf
        out[i] = min(box, scan)


def estimate_pairs(mesh: Mesh, resolution: int) -> int:
    """:func:`estimate_pairs_of` for ``mesh`` laid over the grid as :func:`voxelize` lays it
    (``_grid_scale``, applied per vertex in the kernel: no copy of the triangles)."""
    n = check_resolution(resolution)
    origin, scale = _grid_scale(mesh, n)
    return _pair_total(np.ascontiguousarray(mesh.triangles, dtype=np.float64), origin, scale, n)


def estimate_voxelize_bytes(pairs: int) -> int:
    """Working memory of a voxelization with ``pairs`` (cell, triangle) pairs, at most."""
    return int(pairs) * PAIR_BYTES
