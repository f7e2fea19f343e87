"""Slow, obviously right references the engine is checked against (tests only).

They restate the engine's documented definitions directly, with no traversal at all:
- a ray's first hit is found by testing it against every occupied cell's half-open box
  (slab test), with the crossing time of plane p on an axis defined as in engine.dda:
  c(p) = (p - o) * (1 / d') after scaling d by a power of two so max |d'| is in [1, 2);
- voxelization is the 13-axis separating-axis test of every triangle against every
  cell of the grid;
- rank is a cumulative sum.
"""
from __future__ import annotations

import math

import numpy as np

AXES = np.eye(3)


def scaled_direction(d):
    d = np.asarray(d, dtype=np.float64)
    big = float(np.max(np.abs(d)))
    _, e = math.frexp(big)
    tscale = math.ldexp(1.0, 1 - e)
    ds = d * tscale
    ds[np.abs(ds) < 4.5e-308] = 0.0
    with np.errstate(divide="ignore"):
        inv = np.where(ds != 0.0, 1.0 / np.where(ds != 0.0, ds, 1.0), 0.0)
    return ds, inv, tscale


def first_hit(coords, o, d, exclusive=False, tmax=np.inf):
    """(t, voxel) of the first occupied cell along one ray, by brute force over all cells.

    Each cell [c, c+1) per axis gives an interval of t; intersecting the three (with
    their open/closed ends) and [0, inf) (or (0, inf) when exclusive) gives the times the
    ray is inside the cell. The hit is the non-empty interval with the smallest lower end,
    a closed end winning a tie (that cell holds the point at that time).
    """
    coords = np.asarray(coords, dtype=np.float64)
    o = np.asarray(o, dtype=np.float64)
    ds, inv, tscale = scaled_direction(d)
    m = len(coords)
    if m == 0:
        return np.inf, (-1, -1, -1)
    lo = np.zeros(m)
    lo_open = np.full(m, bool(exclusive))
    hi = np.full(m, np.inf)
    hi_open = np.ones(m, dtype=bool)
    empty = np.zeros(m, dtype=bool)
    for a in range(3):
        c = coords[:, a]
        if ds[a] == 0.0:
            empty |= ~((c <= o[a]) & (o[a] < c + 1))
            continue
        t0 = (c - o[a]) * inv[a]
        t1 = (c + 1 - o[a]) * inv[a]
        if ds[a] > 0:
            l, l_open, h, h_open = t0, False, t1, True
        else:
            l, l_open, h, h_open = t1, True, t0, False
        # lower = max, open wins ties; upper = min, open wins ties
        lo_open = np.where(l > lo, l_open, np.where(l == lo, lo_open | l_open, lo_open))
        lo = np.maximum(lo, l)
        hi_open = np.where(h < hi, h_open, np.where(h == hi, hi_open | h_open, hi_open))
        hi = np.minimum(hi, h)
    nonempty = ~empty & ((lo < hi) | ((lo == hi) & ~lo_open & ~hi_open))
    nonempty &= lo < tmax / tscale
    if not nonempty.any():
        return np.inf, (-1, -1, -1)
    idx = np.flatnonzero(nonempty)
    key = np.lexsort((lo_open[idx], lo[idx]))
    best = idx[key[0]]
    return float(lo[best] * tscale), tuple(int(x) for x in coords[best])


def first_hits(coords, origins, directions, **kw):
    out_t = np.empty(len(origins))
    out_v = np.empty((len(origins), 3), dtype=np.int64)
    for i, (o, d) in enumerate(zip(origins, directions)):
        out_t[i], out_v[i] = first_hit(coords, o, d, **kw)
    return out_t, out_v


def sat_gaps(tri, n):
    """Signed separation (voxel units) of the triangle from every closed cell of an n^3 grid.

    gap > 0: some axis separates them by that much; gap <= 0: they intersect (13-axis SAT).
    Returns an (n, n, n) array.
    """
    tri = np.asarray(tri, dtype=np.float64)
    ijk = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centers = ijk + 0.5
    edges = [tri[1] - tri[0], tri[2] - tri[1], tri[0] - tri[2]]
    axes = list(AXES) + [np.cross(edges[0], edges[1])]
    axes += [np.cross(e, u) for e in edges for u in AXES]
    gap = np.full(len(centers), -np.inf)
    for a in axes:
        norm = np.linalg.norm(a)
        if norm < 1e-300:
            continue
        # project on the unnormalised axis (exact for dyadic inputs), then scale the gap
        p = tri @ a                       # (3,)
        c = centers @ a                   # (M,)
        r = 0.5 * np.abs(a).sum()
        g = np.maximum(p.min() - (c + r), (c - r) - p.max())
        gap = np.maximum(gap, np.where(g > 0, np.maximum(g / norm, 5e-324), np.minimum(g / norm, 0.0)))
    return gap.reshape(n, n, n)


def sat_voxelize(tris, n, margin=0.0):
    """Cells whose closed box meets some triangle: (definitely, possibly) sets as (m,3) arrays.

    With margin 0 both are the exact set for inputs whose arithmetic is exact.
    """
    sure = np.zeros((n, n, n), dtype=bool)
    maybe = np.zeros((n, n, n), dtype=bool)
    for tri in tris:
        g = sat_gaps(tri, n)
        sure |= g <= -margin
        maybe |= g <= margin
    return np.argwhere(sure), np.argwhere(maybe)
