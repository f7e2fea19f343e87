"""Slow, obviously right references the engine is checked against (tests only).

They restate the engine's documented definitions directly, with no traversal at all:
- a ray's first hit is found by testing it against every occupied cell's half-open box
  (slab test), with the crossing time of plane p on an axis defined as in engine.dda:
  c(p) = (p - o) * (1 / d') after scaling d by a power of two so max |d'| is in [1, 2);
  many rays at once, and for camera frames only over the cells of the bricks a run of
  neighbouring rays meets (the same answer, much faster);
- voxelization is the 13-axis separating-axis test of every triangle against every
  cell of the grid;
- rank is a cumulative sum;
- a normal's 32-bit octahedral code is decoded one code at a time in Python floats.
"""
from __future__ import annotations

import numpy as np

AXES = np.eye(3)


def scaled_directions(d):
    """(d', 1/d', tscale) per ray: d' = d * tscale, tscale a power of two, max |d'| in [1, 2)."""
    d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    _, e = np.frexp(np.max(np.abs(d), axis=1))
    tscale = np.ldexp(1.0, 1 - e)
    ds = d * tscale[:, None]
    ds[np.abs(ds) < 4.5e-308] = 0.0
    with np.errstate(divide="ignore"):
        inv = np.where(ds != 0.0, 1.0 / np.where(ds != 0.0, ds, 1.0), 0.0)
    return ds, inv, tscale


def box_intervals(coords, o, ds, inv, exclusive=False, n=None):
    """Per ray (rows of ``o``, ``ds``, ``inv`` from :func:`scaled_directions`) and cell (rows of
    ``coords``): the ray's parameter interval in the cell's half-open box, (lo, lo_open, hi, face,
    nonempty) as (rays, cells) arrays: its lower end and whether that end is open, its upper end,
    the axis of the face it enters through (-1: it starts inside, within a grid of side ``n``;
    None: no upper side), and whether the interval holds a point. ``exclusive``: an interval
    starting at 0 is open there (a ray leaving its origin's face)."""
    r, m = len(ds), len(coords)
    lo = np.zeros((r, m))
    lo_open = np.full((r, m), bool(exclusive))
    lows = []
    hi = np.full((r, m), np.inf)
    hi_open = np.ones((r, m), dtype=bool)
    empty = np.zeros((r, m), dtype=bool)
    for a in (0, 2, 1):  # the order in which an axis wins a tie of lower ends
        c = coords[None, :, a]
        oa = o[:, a:a + 1]
        zero = (ds[:, a] == 0.0)[:, None]
        empty |= zero & ~((c <= oa) & (oa < c + 1))
        t0 = (c - oa) * inv[:, a:a + 1]
        t1 = (c + 1 - oa) * inv[:, a:a + 1]
        pos = (ds[:, a] > 0.0)[:, None]
        l = np.where(pos, t0, t1)
        l_open = ~pos
        h = np.where(pos, t1, t0)
        h_open = pos
        # lower = max, open wins ties; upper = min, open wins ties (zero axes: no bound)
        l = np.where(zero, -np.inf, l)
        h = np.where(zero, np.inf, h)
        lows.append((a, l, l_open))
        lo_open = np.where(l > lo, l_open, np.where(l == lo, lo_open | l_open, lo_open))
        lo = np.maximum(lo, l)
        hi_open = np.where(h < hi, h_open, np.where(h == hi, hi_open | h_open, hi_open))
        hi = np.minimum(hi, h)
    face = np.full((r, m), -1)
    for a, l, l_open in reversed(lows):  # x, z, y: the first that ties wins
        face = np.where((l == lo) & (l_open == lo_open), a, face)
    in_grid = np.all((o >= 0) & (o < (np.inf if n is None else n)), axis=1)[:, None]
    face = np.where(in_grid & (lo == 0.0) & (bool(exclusive) | ~lo_open), -1, face)
    nonempty = ~empty & ((lo < hi) | ((lo == hi) & ~lo_open & ~hi_open))
    return lo, lo_open, hi, face, nonempty


def first_hits(coords, origins, directions, exclusive=False, tmax=np.inf, n=None, block=1 << 20):
    """(t, voxel, face) of the first occupied cell along each ray, by brute force over all cells.

    Each cell [c, c+1) per axis gives an interval of t; intersecting the three (with
    their open/closed ends) and [0, inf) (or (0, inf) when exclusive) gives the times the
    ray is inside the cell. The hit is the non-empty interval with the smallest lower end,
    a closed end winning a tie (that cell holds the point at that time).

    ``face`` is the axis of the plane the ray crossed last to be in the cell: one whose
    crossing time is the lower end. If that end is closed the ray is in the cell *at* that
    time, so it got there by a closed (d > 0) crossing at that time; if it is open the ray
    is in the cell only just after, through an open (d < 0) crossing at that time (any
    closed crossings at the same time took it first to the cell in between). Among several
    x wins, then z, then y (as engine.dda states). face = -1 when the ray starts in the
    cell: its origin is in the grid [0, N)^3, the lower end is t = 0, and it holds the
    start (closed, or the ray is exclusive and starts just after its origin).
    Misses, and hits whose time overflows a double: t = inf, voxel (-1, -1, -1),
    face -1. ``tmax`` (scalar or per ray) keeps only
    hits with t < tmax; ``n`` is the grid's resolution (default: no cell outside it).
    Rays are done ``block`` ray-cell pairs at a time.
    """
    coords = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
    o_all = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    ds_all, inv_all, ts_all = scaled_directions(directions)
    r_all = len(ds_all)
    o_all = np.broadcast_to(o_all, (r_all, 3))
    tmax_all = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (r_all,))
    out_t = np.full(r_all, np.inf)
    out_v = np.full((r_all, 3), -1, dtype=np.int64)
    out_f = np.full(r_all, -1, dtype=np.int64)
    m = len(coords)
    if m == 0 or r_all == 0:
        return out_t, out_v, out_f
    step = max(1, block // m)
    for s in range(0, r_all, step):
        sl = slice(s, min(r_all, s + step))
        o, ds, inv, ts = o_all[sl], ds_all[sl], inv_all[sl], ts_all[sl]
        r = len(ds)
        lo, lo_open, hi, face, nonempty = box_intervals(coords, o, ds, inv, exclusive, n)
        nonempty &= lo < (tmax_all[sl] / ts)[:, None]
        best_lo = np.where(nonempty, lo, np.inf).min(axis=1)
        cand = nonempty & (lo == best_lo[:, None])
        closed = cand & ~lo_open
        pick = np.where(closed.any(axis=1), closed.argmax(axis=1), cand.argmax(axis=1))
        with np.errstate(over="ignore"):
            t = best_lo * ts
        hit = cand.any(axis=1) & np.isfinite(t)  # a hit too far for a double is a miss
        rows = np.flatnonzero(hit)
        idx = np.arange(s, s + r)[rows]
        out_t[idx] = t[rows]
        out_v[idx] = coords[pick[rows]].astype(np.int64)
        out_f[idx] = face[rows, pick[rows]]
    return out_t, out_v, out_f


def first_hits_bricked(coords, origins, directions, brick=8, rays=64, margin=1e-3, **kw):
    """:func:`first_hits`, run for each run of ``rays`` consecutive rays only over the cells
    of the bricks (aligned cubes of ``brick`` cells) that some ray of the run meets.

    Fast for camera frames (neighbouring pixels meet the same few bricks). The same answer:
    a cell a ray meets lies in a brick the ray meets, and the brick test (a slab test on
    the brick grown by ``margin`` cells) cannot lose one to rounding.
    """
    coords = np.asarray(coords, dtype=np.int64).reshape(-1, 3)
    o_all = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d_all = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    o_all = np.broadcast_to(o_all, d_all.shape)
    tmax = np.broadcast_to(np.asarray(kw.pop("tmax", np.inf), dtype=np.float64), (len(d_all),))
    which, cell_brick = np.unique(coords // brick, axis=0, return_inverse=True)
    cell_brick = cell_brick.reshape(-1)
    lo_b = which * brick - margin
    hi_b = (which + 1) * brick + margin
    out_t = np.full(len(d_all), np.inf)
    out_v = np.full((len(d_all), 3), -1, dtype=np.int64)
    out_f = np.full(len(d_all), -1, dtype=np.int64)
    for s in range(0, len(d_all), rays):
        o, d = o_all[s:s + rays], d_all[s:s + rays]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0 = (lo_b[None] - o[:, None]) * inv[:, None]
            t1 = (hi_b[None] - o[:, None]) * inv[:, None]
        zero = (d == 0.0)[:, None, :]
        inside = (lo_b[None] <= o[:, None]) & (o[:, None] <= hi_b[None])
        enter = np.where(zero, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1)).max(axis=2)
        leave = np.where(zero, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1)).min(axis=2)
        met = np.flatnonzero(((enter <= leave) & (leave >= 0)).any(axis=0))
        cells = np.flatnonzero(np.isin(cell_brick, met))
        if cells.size:
            t, v, f = first_hits(coords[cells], o, d, tmax=tmax[s:s + rays], **kw)
            out_t[s:s + rays], out_v[s:s + rays], out_f[s:s + rays] = t, v, f
    return out_t, out_v, out_f


def first_hit(coords, o, d, exclusive=False, tmax=np.inf):
    """(t, voxel) of one ray: :func:`first_hits` for a single ray."""
    t, v, _ = first_hits(coords, [o], [d], exclusive=exclusive, tmax=tmax)
    return float(t[0]), tuple(int(x) for x in v[0])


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


def decode_normals(codes):
    """(m, 3) float64 normals of 32-bit octahedral codes (engine.normals), the decode written the
    obvious way, one code at a time in Python floats (IEEE float64, as the kernels): the
    branch-free kernel must give the same bits; NONE decodes as the zero vector."""
    out = np.zeros((len(codes), 3))
    for i, c in enumerate(int(x) for x in codes):
        a, b = (c >> 16) & 0xFFFF, c & 0xFFFF
        if a == 0x8000 and b == 0x8000:
            continue
        a, b = (a - 0x10000 if a >= 0x8000 else a), (b - 0x10000 if b >= 0x8000 else b)
        u, v = a / 32767.0, b / 32767.0
        z = 1.0 - abs(u) - abs(v)
        if z < 0.0:
            u, v = (1.0 - abs(v)) * (1.0 if u >= 0.0 else -1.0), (1.0 - abs(u)) * (1.0 if v >= 0.0 else -1.0)
        k = 1.0 / np.sqrt(u * u + v * v + z * z)
        out[i] = u * k, v * k, z * k
    return out
