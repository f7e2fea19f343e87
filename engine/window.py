"""Short secondary rays through a dense occupancy window (``SECONDARY_SPEEDUPS["ao_window"]``).

An AO ray ends within ``ao_radius`` of its origin, so the AO rays whose origins lie in one
block of cells (``window_block``) all stay inside that block grown by the radius and a cell
(the *window*, at most ``MAX_WINDOW`` = 64 cells a side). Its occupancy is copied once from
the grid the structure was built from (``Structure.grid``: its cells sorted by linear key,
so each row (x, y) of the window is a galloping search and a scan, O(rows log gap + voxels
in the window)) into one 64-bit word a row of cells along z (32 KiB at most, per thread),
and every ray of the block is walked through it with the dense array's unit step
(``engine.structures.array.trace_array``: ``start_ray``'s first cell, the same crossing
times (p - o) * inv, the same stop indices, ties and zero-length cells through
``engine.dda.exit_cell``), one bit test a cell. So every decision (where the ray enters,
which cell it is in, tmax ties, an exclusive origin, zero direction components) is the
array walk's, bit for bit, and only the occupancy lookup changes: t, voxel and face are
every structure's. Before any step, the box of every cell the walk can reach (per axis
from the first cell to the stop index) is tested at once, one AND a row: when it is empty
the ray misses without a walk (68 % of the AO rays from lifted origins, bunny 256^3 and
512^3). What a window cannot answer goes to the structure's own trace, from the ray's start,
unchanged: a ray whose walk leaves its window (a window cut to 64 cells by a large radius,
an origin outside the grid); with ``cast_windowed`` (Hits out) a ray that hits, for its
attribute (the voxel's index in the structure's normals, which only the structure knows:
t, voxel and face stay the window's). The AO pass itself (``ao_occlusion``) makes each
row's k rays inside the windows' kernel (``engine.aosample``: ``effects._ao_rays``'s bits)
and keeps only the share that hit: no ray is written out but those of a row one of whose
rays left its window, which the structure's path then casts (those rays alone).

On the contour surface a hit needs each occupied cell's slab (``surface_hit``), which the
window does not keep: there the windows settle only the rays that reach no occupied cell
(every contour hit lies in one, so each such ray misses, as the structure's contour walk of
the same cells says), of the lifted rows only (a ray from a face first leaves its own piece
of slab, ``Shading.cast``); a ray that reaches one is cast by the structure. Measured (CPU
time, 640x480 AO frames of 16 rays, medians of 7 interleaved, windows on against off, octree
and k^3-tree): 1.04-1.22x on the bunny and the teapot at 256^3 and 512^3, 1.29-1.40x on the
menger's thesis pose at 512^3, its framing (left to the structure by the gate) 1.00x; with
row-granular hand-over (a row cast whole once one of its rays reached an occupied cell: 62 %
of the bunny's lifted rows) 0.94-1.18x. Jumps: a ray settled by the box
counts 1, a walked ray the cells it visits (as the dense array counts them), a ray handed
over the structure's jumps: with the window on, ``Shading.jumps["ao"]`` counts the windows'
steps, not the trees' node steps.

Memory: nothing kept on the structure (the grid's cells are what it keeps already); one
window a thread while a pass runs. Measured (one process, two threads, CPU time, median of
5 after a warm-up, 640x480, 16 AO rays a hit, radius 8, octree and k^3-tree, a host at load
6-8): whole AO frames 1.5-2.0x on the thesis's path pose (bunny and menger, 256^3-1024^3) and
the bunny's framing at 256^3, 1.25-1.38x the bunny's framing at 512^3, 1.04x the menger's at
256^3; 0.77-1.04x where few rays share a block (the framing camera at 1024^3, the menger's at
512^3). The gate (``windows_pay``: the rays a block against a window's fill cost, measured
again at ``MIN_RAYS_PER_BLOCK``) leaves the menger's framing at 512^3 and 1024^3 to the
structure and takes the bunny's. The AO rays alone as Hits
(recorded rays read back, ``cast_window_rays``): 1.4-1.8x on the bunny at 256^3 and 512^3,
0.5-1.2x on the menger, whose structures cross its empty space fast (14-16 Mrays a CPU
second): the frames' gain there is the kernel that makes the rays itself.
Tried and dropped: empty 4^3 bricks of the window left in one ``leave_empty`` step (6.8
steps a ray instead of 13.1, but each brick exit costs the crossings it skips and the brick
test every step: the rays' walks 1.4x slower, bunny 256^3); blocks of 16 cells (windows of
34 cells) in place of the largest: AO frames 1.14-1.23x instead of 1.34-1.35x at 512^3
(framing), where fewer rays share a block and the fill's rows weigh more.
"""
from __future__ import annotations

import math

import numpy as np

from ._numba import SHARE_PART, inline, kernel, parallel_section, run_lanes, take_run
from .aosample import ao_basis, ao_direction
from .cast import Hits
from .dda import cell_exit_time, enter_grid, exit_cell, prepare_direction
from .structures.array import _stop_index

#: largest side of a window, cells (a block grown by a larger radius is cut to it); its rows
#: of cells along z are one 64-bit word each
MAX_WINDOW = 64
#: the least side of the blocks of cells the rays are grouped by (their origin's cell)
MIN_BLOCK = 8
#: the fewest rays a block (on average over the blocks), per unit of a window's fill cost
#: (``fill_units``), for which the windows are used: a window's fill costs its rows' searches in
#: the grid's cells and its voxels, whatever its rays, so a dense grid needs more rays a block
#: to pay for it than a thin shell does. Measured (``python -m bench.ao_window_gate``: 640x480
#: AO frames of 16 rays a pixel, radius 8, octree and k^3-tree, one process, windows forced on
#: against off, medians of 7 interleaved, CPU time; rays a block / fill units in brackets):
#: teapot 512^3 framing 1.52x (1,576), bunny 512^3 1.45-1.81x (650), teapot 1024^3 1.26x (454),
#: bunny 1024^3 1.07x (190), menger 512^3 0.98-1.09x (120), menger 1024^3 0.60-0.63x (27); every
#: thesis pose of both models at 256^3-1024^3 1.6-3.4x (wall time, 5,275 rays a block and more).
#: A count of rays a block alone (4,000 before) could not tell the bunny's 512^3 framing (2,845
#: a block, 3.4 voxels a grid row: windows 1.5x faster) from the menger's (3,075 a block, 24.6 a
#: row: even).
MIN_RAYS_PER_BLOCK = 128


def fill_units(s) -> float:
    """A window's fill cost in units of its rows' searches: 1 + the mean voxels a row of cells
    holds over the whole grid (voxels / n^2), a proxy for the voxels its rows hold. O(1)."""
    n = float(s.resolution)
    return 1.0 + s.voxels / (n * n)


def windows_pay(s, rays: int, blocks: int, min_rays=None) -> bool:
    """Whether ``rays`` rays in ``blocks`` blocks of structure ``s``'s grid are worth the windows'
    fills: at least ``min_rays`` (by default ``MIN_RAYS_PER_BLOCK``) a block per fill unit."""
    per = MIN_RAYS_PER_BLOCK if min_rays is None else min_rays
    return rays >= per * fill_units(s) * blocks


def window_block(margin: int) -> int:
    """Side of the blocks the rays are grouped by: the largest whose window (the block and the
    margin on each side) fits ``MAX_WINDOW``, at least ``MIN_BLOCK``. On a surface a window
    fills (block + 2 margin)^2 rows for a block's block^2 of it, so the largest block fills
    the fewest rows a ray."""
    return max(MIN_BLOCK, MAX_WINDOW - 2 * margin)
#: a ray's answer from its window walk
MISS, HIT, HANDED = 0, 1, 2


@inline
def _key(coords, i, n):
    return (np.int64(coords[i, 0]) * n + coords[i, 1]) * n + coords[i, 2]


@inline
def _seek(coords, m, n, p, target):
    """The first index >= p whose cell's key is >= target (galloping from p). O(log gap)."""
    if p >= m or _key(coords, p, n) >= target:
        return p
    step = 1
    lo = p  # key(lo) < target
    while lo + step < m and _key(coords, lo + step, n) < target:
        lo += step
        step <<= 1
    hi = min(m, lo + step)  # key(hi) >= target or hi = m
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if _key(coords, mid, n) < target:
            lo = mid
        else:
            hi = mid
    return hi


@inline
def _fill_window(coords, m, n, x0, y0, z0, x1, y1, z1, rows):
    """Clear the window [x0, x1) x [y0, y1) x [z0, z1) (z1 - z0 <= 64) and set the bits of its
    occupied cells: bit z - z0 of rows[(x - x0) * (y1 - y0) + (y - y0)], one word a row of
    cells along z. O(rows log gap + voxels in it)."""
    wy = y1 - y0
    for w in range((x1 - x0) * wy):
        rows[w] = 0
    p = _seek(coords, m, n, 0, (np.int64(x0) * n + y0) * n + z0)
    for x in range(x0, x1):
        for y in range(y0, y1):
            row = (np.int64(x) * n + y) * n
            p = _seek(coords, m, n, p, row + z0)
            w = (x - x0) * wy + (y - y0)
            while p < m:
                k = _key(coords, p, n)
                if k >= row + z1:
                    break
                rows[w] |= np.int64(1) << (k - row - z0)
                p += 1


@inline
def _first_index(o, d, exclusive):
    """``engine.dda.start_index`` at t = 0 for an origin inside the grid on this axis (d the
    scaled direction): its search from floor(o) moves only for an exclusive start on a cell
    plane moving down (cell o - 1); see ``_walk_window``."""
    i = int(math.floor(o))
    if exclusive and d < 0.0 and o == i:
        i -= 1
    return i


@inline
def _box_is_empty(rows, wy, x0, y0, z0, xa, xb, ya, yb, za, zb):
    """Whether the window's cells [xa, xb] x [ya, yb] x [za, zb] (inside it) are all empty:
    one AND a row of cells along z. O((xb - xa + 1) (yb - ya + 1))."""
    lo = za - z0
    width = zb - za + 1
    mask = (np.int64(-1) if width >= 64 else ((np.int64(1) << width) - 1)) << lo
    for x in range(xa, xb + 1):
        base = (x - x0) * wy - y0
        for y in range(ya, yb + 1):
            if rows[base + y] & mask:
                return False
    return True


@inline
def _walk_window(rows, n, x0, y0, z0, x1, y1, z1, ox, oy, oz, dx, dy, dz, exclusive, tmax):
    """(state, t, x, y, z, jumps, face) of one ray through the window, state ``MISS``, ``HIT``
    or ``HANDED`` (the walk left the window before its end: the structure must trace it).

    ``trace_array``'s walk (see there), cell for cell: the start of ``start_ray`` (for an
    origin inside the grid its search's answer written out, ``_first_index``: floor(o), or
    o - 1 for an exclusive start on a plane moving down; t = 0, no face), the stop indices
    (``_stop_index``: every cell the walk can visit lies between the start's and them, per
    axis), the unit step, ties and zero-length cells through ``exit_cell``. The cells
    between the start and the stop indices are first tested as one box: when they are all
    empty the ray misses without a step (68 % of the AO rays of the bunny at 256^3 and 512^3
    from lifted origins). Jumps: 1 for a ray settled by the box, else the cells visited."""
    dx, dy, dz, vx, vy, vz, tscale = prepare_direction(dx, dy, dz)
    tmax = tmax / tscale
    jumps = 0
    if 0.0 <= ox < n and 0.0 <= oy < n and 0.0 <= oz < n:
        ix = _first_index(ox, dx, exclusive)
        iy = _first_index(oy, dy, exclusive)
        iz = _first_index(oz, dz, exclusive)
        ok = ix >= 0 and iy >= 0 and iz >= 0
        t = 0.0
        face = -1
    else:
        ok, t, ix, iy, iz, face = enter_grid(ox, oy, oz, dx, dy, dz, vx, vy, vz, n, exclusive, 0.0)
    if not ok or t >= tmax:
        return MISS, np.inf, -1, -1, -1, jumps, -1
    if not (x0 <= ix < x1 and y0 <= iy < y1 and z0 <= iz < z1):
        return HANDED, np.inf, -1, -1, -1, jumps, -1
    tbx = cell_exit_time(ox, dx, vx, ix)
    tby = cell_exit_time(oy, dy, vy, iy)
    tbz = cell_exit_time(oz, dz, vz, iz)
    lx = _stop_index(ox, dx, vx, ix, n, tmax)
    ly = _stop_index(oy, dy, vy, iy, n, tmax)
    lz = _stop_index(oz, dz, vz, iz, n, tmax)
    wy = np.int64(y1 - y0)
    # the box of every cell the walk can reach (inside the grid: the stop indices are at
    # most its edges)
    xa = ix if dx >= 0.0 else lx + 1
    xb = lx - 1 if dx > 0.0 else ix
    ya = iy if dy >= 0.0 else ly + 1
    yb = ly - 1 if dy > 0.0 else iy
    za = iz if dz >= 0.0 else lz + 1
    zb = lz - 1 if dz > 0.0 else iz
    if dx == 0.0:
        xa = ix; xb = ix
    if dy == 0.0:
        ya = iy; yb = iy
    if dz == 0.0:
        za = iz; zb = iz
    if (x0 <= xa and xb < x1 and y0 <= ya and yb < y1 and z0 <= za and zb < z1
            and _box_is_empty(rows, wy, x0, y0, z0, xa, xb, ya, yb, za, zb)):
        return MISS, np.inf, -1, -1, -1, 1, -1
    sx = 1 if dx > 0.0 else -1
    sy = 1 if dy > 0.0 else -1
    sz = 1 if dz > 0.0 else -1
    # the index at which a unit step along each axis leaves the window (an axis that never
    # moves: one no walk reaches); the stop indices are tested first
    ex = (x1 if dx > 0.0 else x0 - 1) if dx != 0.0 else -3
    ey = (y1 if dy > 0.0 else y0 - 1) if dy != 0.0 else -3
    ez = (z1 if dz > 0.0 else z0 - 1) if dz != 0.0 else -3
    ux = 1 if dx > 0.0 else 0
    uy = 1 if dy > 0.0 else 0
    uz = 1 if dz > 0.0 else 0
    px = float(ix + sx + ux)
    py = float(iy + sy + uy)
    pz = float(iz + sz + uz)
    gx = float(sx)
    gy = float(sy)
    gz = float(sz)
    r = (ix - x0) * wy + (iy - y0)
    bz = np.int64(iz - z0)
    stx = sx * wy
    while True:
        jumps += 1
        if (rows[np.uint64(r)] >> bz) & 1:
            return HIT, t * tscale, ix, iy, iz, jumps, face
        if tbx < tby and tbx < tbz:
            tn = (px - ox) * vx
            if tn > tbx:  # else the next cell has zero length: the general step skips it
                ix += sx
                if ix == lx:
                    return MISS, np.inf, -1, -1, -1, jumps, -1
                if ix == ex:
                    return HANDED, np.inf, -1, -1, -1, jumps, -1
                t = tbx
                tbx = tn
                px += gx
                face = 0
                r += stx
                continue
        elif tby < tbx and tby < tbz:
            tn = (py - oy) * vy
            if tn > tby:
                iy += sy
                if iy == ly:
                    return MISS, np.inf, -1, -1, -1, jumps, -1
                if iy == ey:
                    return HANDED, np.inf, -1, -1, -1, jumps, -1
                t = tby
                tby = tn
                py += gy
                face = 1
                r += sy
                continue
        elif tbz < tbx and tbz < tby:
            tn = (pz - oz) * vz
            if tn > tbz:
                iz += sz
                if iz == lz:
                    return MISS, np.inf, -1, -1, -1, jumps, -1
                if iz == ez:
                    return HANDED, np.inf, -1, -1, -1, jumps, -1
                t = tbz
                tbz = tn
                pz += gz
                face = 2
                bz += sz
                continue
        t, ix, iy, iz, tbx, tby, tbz, face = exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                       ix, iy, iz, tbx, tby, tbz, n)
        if t >= tmax or not (0 <= ix < n and 0 <= iy < n and 0 <= iz < n):
            return MISS, np.inf, -1, -1, -1, jumps, -1
        if not (x0 <= ix < x1 and y0 <= iy < y1 and z0 <= iz < z1):
            return HANDED, np.inf, -1, -1, -1, jumps, -1
        px = float(ix + sx + ux)
        py = float(iy + sy + uy)
        pz = float(iz + sz + uz)
        r = (ix - x0) * wy + (iy - y0)
        bz = np.int64(iz - z0)


@kernel
def _group_keys(org, block, n, starts, keys):
    """Runs of consecutive rays with one origin (``starts``: each run's first ray, then the
    ray count; returns the number of runs) and each run's key: the block of side ``block``
    holding its origin's cell (clamped into the grid), (bx * nb + by) * nb + bz."""
    m = org.shape[0]
    nb = (n + block - 1) // block
    g = 0
    for r in range(m):
        if r == 0 or org[r, 0] != org[r - 1, 0] or org[r, 1] != org[r - 1, 1] or org[r, 2] != org[r - 1, 2]:
            starts[g] = r
            c0 = min(max(math.floor(org[r, 0]), 0.0), n - 1.0)
            c1 = min(max(math.floor(org[r, 1]), 0.0), n - 1.0)
            c2 = min(max(math.floor(org[r, 2]), 0.0), n - 1.0)
            keys[g] = (np.int64(c0) // block * nb + np.int64(c1) // block) * nb + np.int64(c2) // block
            g += 1
    starts[g] = m
    return g


@kernel
def _cast_windows(coords, n, block, margin, side, org, dirs, exclusive, tmax, starts, order, bounds, keys,
                  out_t, out_v, out_j, out_f, state, taken):
    """One lane of ``run_lanes``: the buckets (runs of groups order[bounds[b]:bounds[b+1]] with
    key keys[b]) taken from ``taken``, each filled into this lane's window once and its rays
    walked through it (``_walk_window``). O(voxels in the windows + cells the rays cross)."""
    m = coords.shape[0]
    nb = (n + block - 1) // block
    cells = np.empty(side * side, np.int64)
    per_ray = tmax.shape[0] > 1
    buckets = bounds.shape[0] - 1
    end = 0
    while True:
        first, end = take_run(taken, buckets, 1, SHARE_PART, end)
        if first >= end:
            break
        for b in range(first, end):
            key = keys[b]
            bz = key % nb
            by = (key // nb) % nb
            bx = key // (nb * nb)
            # the block grown by the margin, cut to the grid and to ``side`` cells a side
            x0 = max(0, bx * block - margin); x1 = min(n, bx * block + block + margin)
            y0 = max(0, by * block - margin); y1 = min(n, by * block + block + margin)
            z0 = max(0, bz * block - margin); z1 = min(n, bz * block + block + margin)
            x1 = min(x1, x0 + side); y1 = min(y1, y0 + side); z1 = min(z1, z0 + side)
            _fill_window(coords, m, n, x0, y0, z0, x1, y1, z1, cells)
            for gi in range(bounds[b], bounds[b + 1]):
                g = order[gi]
                for r in range(starts[g], starts[g + 1]):
                    s, t, x, y, z, j, f = _walk_window(cells, n, x0, y0, z0, x1, y1, z1,
                                                       org[r, 0], org[r, 1], org[r, 2],
                                                       dirs[r, 0], dirs[r, 1], dirs[r, 2], exclusive,
                                                       tmax[r] if per_ray else tmax[0])
                    if s == HIT and t == np.inf:  # a hit too far for a double is a miss (``cast_chunks``)
                        s = MISS
                        x = -1; y = -1; z = -1; f = -1
                    state[r] = s
                    out_t[r] = t
                    out_v[r, 0] = x; out_v[r, 1] = y; out_v[r, 2] = z
                    out_j[r] = j; out_f[r] = f


def window_margin(tmax: np.ndarray, dirs: np.ndarray) -> int | None:
    """Cells a window needs beyond its block for rays of these ends (the largest tmax times
    the largest direction component, and a cell), or None when some ray has no finite end."""
    t = float(np.max(tmax)) if tmax.size else 0.0
    if not math.isfinite(t) or dirs.shape[0] == 0:
        return None
    reach = t * float(np.max(np.abs(dirs)))
    if not math.isfinite(reach) or reach > 4 * MAX_WINDOW:
        return None
    return int(math.ceil(reach)) + 1


def cast_windowed(s, org: np.ndarray, dirs: np.ndarray, exclusive: bool, tmax: np.ndarray, hits, min_rays=None):
    """Fill ``hits`` (an ``engine.Hits`` of len(dirs)) with the first hits of short rays (one
    origin a ray, (m, 3); a finite tmax, one or one a ray) through windows (the module
    docstring): the same t, voxel, attribute and face as ``s.trace``. Returns each ray's
    window answer (``MISS``, ``HIT``, ``HANDED``: int8), or None (and fills nothing) when the
    rays have no finite end, one too long for a window, or too few a block on average for
    the fills to pay (``windows_pay``). Cost:
    O(rays) to group them, O(voxels in the windows + cells crossed) for the walks, plus the
    structure's trace of the rays it is handed (those that hit or leave their window)."""
    margin = window_margin(tmax, dirs)
    if margin is None or org.shape[0] != dirs.shape[0]:
        return None
    n = s.resolution
    m = dirs.shape[0]
    block = window_block(margin)
    starts = np.empty(m + 1, np.int64)
    keys = np.empty(m, np.int64)
    groups = _group_keys(org, block, n, starts, keys)
    starts = starts[:groups + 1]
    keys = keys[:groups]
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    heads = np.flatnonzero(np.concatenate(([True], sk[1:] != sk[:-1])))
    bounds = np.append(heads, groups).astype(np.int64)
    if not windows_pay(s, m, heads.size, min_rays):
        return None
    side = min(MAX_WINDOW, block + 2 * margin)
    state = np.empty(m, np.int8)
    run_lanes(_cast_windows, s.grid.coords, n, block, margin, side, org, dirs, bool(exclusive), tmax, starts,
              order, bounds, sk[heads], hits.t, hits.voxel, hits.jumps, hits.face, state)
    hits.attribute[:] = -1
    again = np.flatnonzero(state != MISS)
    if again.size:
        sub = Hits(np.empty(again.size), np.empty((again.size, 3), np.int32), np.empty(again.size, np.int32),
                   np.empty(again.size, np.int64), np.empty(again.size, np.int8))
        tm = tmax[again] if tmax.shape[0] > 1 else tmax
        s.trace(np.ascontiguousarray(org[again]), np.ascontiguousarray(dirs[again]), bool(exclusive), tm, sub)
        handed = state[again] == HANDED
        # the hits keep the window's t, voxel and face (the structure's, bit for bit) and take
        # its attribute; the rays handed over take everything the structure says
        hits.attribute[again] = sub.attribute
        h = again[handed]
        hits.t[h] = sub.t[handed]
        hits.voxel[h] = sub.voxel[handed]
        hits.jumps[h] = sub.jumps[handed]
        hits.face[h] = sub.face[handed]
    return state


def cast_window_rays(s, org: np.ndarray, dirs: np.ndarray, exclusive: bool, tmax, min_rays=None):
    """``engine.cast.cast_grid_rays``'s Hits for short voxel-surface rays through windows
    (``cast_windowed``), or None when they do not suit one (no finite end, a shared origin, too
    few rays a block: ``windows_pay`` with ``min_rays``)."""
    m = dirs.shape[0]
    tm = np.atleast_1d(np.asarray(np.inf if tmax is None else tmax, dtype=np.float64))
    if m == 0 or org.shape[0] != m:
        return None
    hits = Hits(np.empty(m), np.empty((m, 3), np.int32), np.empty(m, np.int32), np.empty(m, np.int64),
                np.empty(m, np.int8))
    with parallel_section():
        if cast_windowed(s, np.ascontiguousarray(org, dtype=np.float64),
                         np.ascontiguousarray(dirs, dtype=np.float64), exclusive, tm, hits, min_rays) is None:
            return None
    return hits


# -- the AO pass's rays made and walked in one kernel -----------------------------------------

@kernel
def _row_keys(src, rows, block, n, keys):
    """keys[i] = the block of side ``block`` holding row rows[i]'s origin src[rows[i]] (its cell
    clamped into the grid), (bx * nb + by) * nb + bz."""
    nb = (n + block - 1) // block
    for i in range(rows.shape[0]):
        r = rows[i]
        c0 = min(max(math.floor(src[r, 0]), 0.0), n - 1.0)
        c1 = min(max(math.floor(src[r, 1]), 0.0), n - 1.0)
        c2 = min(max(math.floor(src[r, 2]), 0.0), n - 1.0)
        keys[i] = (np.int64(c0) // block * nb + np.int64(c1) // block) * nb + np.int64(c2) // block


@kernel
def _ao_windows(coords, n, block, margin, side, src, normals, rows, ray_keys, k, seed, exclusive, tmax,
                contour, order, bounds, bkeys, occ, handed, confirmed, cast, jumps, taken):
    """One lane of ``run_lanes``: for each bucket of rows (rows[order[bounds[b]:bounds[b+1]]],
    their origins in block bkeys[b]) taken from ``taken``, the window filled once, then each
    row's k AO rays made (``ao_basis``, ``ao_direction``: ``effects._ao_rays``'s bits) and
    walked through it (``_walk_window``): occ[rows[i]] = the share that hit (``_ao_share``'s
    value). A ray the window cannot answer, one that left it, sets cast[i k + j] (its row's
    handed[i], and occ is left): the structure then casts those rays alone, and the row's
    share is its window hits (confirmed[i]) and theirs. With ``contour`` a ray that reaches
    an occupied cell is cast too (whether it hits there is the cell's slab, which the window
    does not keep); every other ray misses, as the structure's contour walk of the same cells
    says. jumps[i]: the window steps of the row's rays the window answered. O(voxels in the
    windows + cells the rays cross); no ray is written out."""
    m = coords.shape[0]
    nb = (n + block - 1) // block
    cells = np.empty(side * side, np.int64)
    buckets = bounds.shape[0] - 1
    end = 0
    while True:
        first, end = take_run(taken, buckets, 1, SHARE_PART, end)
        if first >= end:
            break
        for bb in range(first, end):
            key = bkeys[bb]
            bz = key % nb
            by = (key // nb) % nb
            bx = key // (nb * nb)
            x0 = max(0, bx * block - margin); x1 = min(n, bx * block + block + margin)
            y0 = max(0, by * block - margin); y1 = min(n, by * block + block + margin)
            z0 = max(0, bz * block - margin); z1 = min(n, bz * block + block + margin)
            x1 = min(x1, x0 + side); y1 = min(y1, y0 + side); z1 = min(z1, z0 + side)
            _fill_window(coords, m, n, x0, y0, z0, x1, y1, z1, cells)
            for gi in range(bounds[bb], bounds[bb + 1]):
                i = order[gi]
                row = rows[i]
                ox = src[row, 0]; oy = src[row, 1]; oz = src[row, 2]
                nx = normals[row, 0]; ny = normals[row, 1]; nz = normals[row, 2]
                a, b, t1x, t1y, t1z, t2x, t2y, t2z = ao_basis(ray_keys[row], seed, nx, ny, nz)
                hit = 0
                steps = 0
                left = False
                for j in range(k):
                    dx, dy, dz = ao_direction(j, k, a, b, t1x, t1y, t1z, t2x, t2y, t2z, nx, ny, nz)
                    s, t, x, y, z, jj, f = _walk_window(cells, n, x0, y0, z0, x1, y1, z1,
                                                        ox, oy, oz, dx, dy, dz, exclusive, tmax)
                    ask = s == HANDED or (contour and s == HIT)
                    cast[i * k + j] = ask
                    if ask:
                        left = True
                        continue
                    steps += jj
                    if s == HIT and t < np.inf:  # a hit too far for a double is a miss (``cast_chunks``)
                        hit += 1
                jumps[i] = steps
                handed[i] = left
                confirmed[i] = hit
                if not left:
                    occ[row] = np.float64(hit) / k


def ao_occlusion(s, src, normals, rows, ray_keys, k, seed, exclusive, tmax, occ, min_rays=None, contour=False):
    """The AO pass's share of blocked rays for hit rows ``rows`` (k rays each from src[row] about
    normals[row], ``effects._ao_rays``'s directions, ending at ``tmax``) into occ[row], through
    windows (the module docstring), no ray written out. Returns (the indices i into ``rows``
    of the rows whose rays the window could not all answer; for them, (len, k) which rays the
    structure must cast and their hits the window confirmed; the window jumps), or None (occ
    untouched) when tmax is too long for a window or the rows' blocks hold too few rays on
    average for the fills to pay (``windows_pay``). ``contour``: the rays are a contour frame's,
    so one that reaches an occupied cell is the structure's too (``_ao_windows``). O(rows) to
    group them, then O(voxels in the windows + cells crossed)."""
    d_bound = np.ones((1, 3))  # AO directions are unit vectors (components at most 1, rounded)
    margin = window_margin(np.atleast_1d(np.float64(tmax)), d_bound * (1.0 + 1e-12))
    if margin is None:
        return None
    n = s.resolution
    block = window_block(margin)
    keys = np.empty(rows.size, np.int64)
    _row_keys(src, rows, block, n, keys)
    # the blocks counted before the rows are sorted: a frame the gate turns away pays O(rows)
    nb = (n + block - 1) // block
    blocks = int(np.count_nonzero(np.bincount(keys))) if nb ** 3 <= 1 << 18 else int(np.unique(keys).size)
    if not windows_pay(s, k * rows.size, blocks, min_rays):
        return None
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    heads = np.flatnonzero(np.concatenate(([True], sk[1:] != sk[:-1]))) if rows.size else np.zeros(0, np.int64)
    bounds = np.append(heads, rows.size).astype(np.int64)
    side = min(MAX_WINDOW, block + 2 * margin)
    handed = np.zeros(rows.size, np.bool_)
    confirmed = np.zeros(rows.size, np.int64)
    cast = np.empty(rows.size * k, np.bool_)
    jumps = np.zeros(rows.size, np.int64)
    run_lanes(_ao_windows, s.grid.coords, n, block, margin, side, np.ascontiguousarray(src),
              np.ascontiguousarray(normals), rows, ray_keys, np.int64(k), np.uint64(seed), bool(exclusive),
              float(tmax), bool(contour), order, bounds, sk[heads], occ, handed, confirmed, cast, jumps)
    back = np.flatnonzero(handed)
    return back, cast.reshape(rows.size, k)[back], confirmed[back], int(jumps.sum())
