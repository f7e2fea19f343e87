"""Exact ray stepping on the unit grid, shared by every structure.

The one definition all structures follow. A ray's direction is first scaled by a power
of two so its largest component lies in [1, 2) (exact: only the exponent changes), and
t is scaled back the same way at the end (exact). On an axis with direction d != 0 the
ray crosses plane p at the computed time

    c(p) = (p - o) * inv,    inv = 1 / d   (always this formula, never an accumulated one)

so every structure, and the tests' brute-force reference, get bit-identical times.
Cells are half-open, so at time t the ray is in cell i where

    d > 0:  c(i) <= t < c(i+1)
    d < 0:  c(i+1) < t <= c(i)     (a point on plane i belongs to the upper cell i)

An axis with d == 0 (or -0.0) never crosses a plane: its cell is floor(o) for ever and
its next crossing is +inf. (A component so much smaller than the largest one that
1/d would overflow, below 2**-1021 of it, is taken as zero.) When planes of several
axes are crossed at the same time, the cell *at* that time (positive axes already
moved, negative ones not yet) is visited first, then the cell just after it; so no
spurious side cell is visited at an edge or a corner, and cells of zero length (two
planes crossed at the same rounded time) are skipped.

A traversal is a sequence of *exits*: from the current cell, leave the aligned empty
node of side s containing it (s = 1 for the dense array, larger for empty tree nodes)
through its first boundary plane, and compute the new cell at that time with
:func:`index_at` (a guess, then corrected by comparing crossing times). With s = 1 this
is Amanatides & Woo's 3D-DDA; with larger s it skips the node's cells in one step and
lands in exactly the cell the unit DDA would have reached first after the node.
Every loop is bounded by the node or the grid, so no ray can loop forever.
"""
from __future__ import annotations

import math

import numpy as np

from ._numba import bits_float, float_bits, inline

INF = math.inf


@inline
def prepare_direction(dx, dy, dz):
    """(dx', dy', dz', inverse components, tscale) of the power-of-two scaled direction.

    d' = d * tscale has its largest component in [1, 2); a time t' along d' is the time
    t = t' * tscale along d (o + t d = o + t' d').
    """
    big = max(abs(dx), abs(dy), abs(dz))
    # big = f * 2**e with f in [0.5, 1) and tscale = 2**(1 - e), read off big's exponent
    # field (biased exponent b = e + 1022 for a normal number): math.frexp and math.ldexp
    # are library calls on every ray
    b = (float_bits(big) >> 52) & 0x7FF
    if 1 <= b <= 2045:
        tscale = bits_float(np.int64(2046 - b) << 52)
    else:  # a subnormal largest component, or one within a factor 2 of the largest double
        _, e = math.frexp(big)
        tscale = math.ldexp(1.0, 1 - e)
    sx = dx * tscale; sy = dy * tscale; sz = dz * tscale
    if abs(sx) < 4.5e-308:
        sx = 0.0
    if abs(sy) < 4.5e-308:
        sy = 0.0
    if abs(sz) < 4.5e-308:
        sz = 0.0
    ix = 1.0 / sx if sx != 0.0 else 0.0
    iy = 1.0 / sy if sy != 0.0 else 0.0
    iz = 1.0 / sz if sz != 0.0 else 0.0
    return sx, sy, sz, ix, iy, iz, tscale


@inline
def index_at(o, d, inv, t, i, lo, hi, inclusive):
    """Cell index on one axis at time t (inclusive: at t; else just after t).

    ``i`` is a guess in [lo, hi]; the answer is searched in [lo, hi]. The answer is the one
    cell in [lo, hi] the comparisons allow, whatever the guess: the loops only move towards
    it. (``index_at_float`` is the same search on float indices, for ``start_index``, whose
    guess is a float; the walks' exits, whose indices are integers, keep this one: written
    as a wrapper converting to floats, it made the octree's and the k^3-tree's walks 6-11 %
    slower at 1024^3.)
    """
    if d > 0.0:
        while i < hi and (i + 1 - o) * inv <= t:
            i += 1
        while i > lo and (i - o) * inv > t:
            i -= 1
    elif inclusive:
        while i > lo and (i - o) * inv < t:
            i -= 1
        while i < hi and (i + 1 - o) * inv >= t:
            i += 1
    else:
        while i > lo and (i - o) * inv <= t:
            i -= 1
        while i < hi and (i + 1 - o) * inv > t:
            i += 1
    return i


@inline
def index_at_float(o, d, inv, t, g, lo, hi, inclusive):
    """:func:`index_at` with the index, its guess g and the bounds as floats (exact integers):
    the same crossing times, (g + 1 - o) * inv and (g - o) * inv, with no integer-to-float
    conversion a comparison."""
    if d > 0.0:
        while g < hi and (g + 1.0 - o) * inv <= t:
            g += 1.0
        while g > lo and (g - o) * inv > t:
            g -= 1.0
    elif inclusive:
        while g > lo and (g - o) * inv < t:
            g -= 1.0
        while g < hi and (g + 1.0 - o) * inv >= t:
            g += 1.0
    else:
        while g > lo and (g - o) * inv <= t:
            g -= 1.0
        while g < hi and (g + 1.0 - o) * inv > t:
            g += 1.0
    return g


@inline
def boundary_time(o, d, inv, i, s):
    """Time the ray leaves, on this axis, the aligned interval of side s holding cell i."""
    if d > 0.0:
        return ((i & ~(s - 1)) + s - o) * inv
    if d < 0.0:
        return ((i & ~(s - 1)) - o) * inv
    return INF


@inline
def _axis_after_exit(o, d, inv, i, s, tb, tx, inclusive, n):
    if d == 0.0:
        return i
    lo = i & ~(s - 1)
    if tb == tx:  # this axis leaves the node now
        if d > 0.0:
            return index_at(o, d, inv, tx, lo + s, lo + s, max(n, lo + s), True)
        g = lo if inclusive else lo - 1
        return index_at(o, d, inv, tx, g, min(-1, g), lo, inclusive)
    if s == 1:
        return i
    g = math.floor(o + tx * d)
    if d > 0.0:
        g = max(i, min(lo + s - 1, g))
        return index_at(o, d, inv, tx, g, i, lo + s - 1, inclusive)
    g = max(lo, min(i, g))
    return index_at(o, d, inv, tx, g, lo, i, inclusive)


@inline
def _first_exit(tbx, tby, tbz, dx, dy, dz):
    """(time, axis, inclusive) of the first of three boundary crossings.

    ``inclusive`` says the cell *at* that time is a new one, i.e. a positive-direction
    axis leaves now. The axis is the face the next cell is entered through (x wins ties,
    then z, then y): when inclusive only the positive axes have moved into the cell at
    that time (a tied negative axis is leaving it at that instant, not entering it), else
    the tied axes are all negative.
    """
    tx = min(tbx, tby, tbz)
    inclusive = (tbx == tx and dx > 0.0) or (tby == tx and dy > 0.0) or (tbz == tx and dz > 0.0)
    if inclusive:
        return tx, _tied_axis(tbx if dx > 0.0 else INF, tby if dy > 0.0 else INF,
                              tbz if dz > 0.0 else INF, tx), inclusive
    return tx, _tied_axis(tbx, tby, tbz, tx), inclusive


@inline
def _tied_axis(tx, ty, tz, t):
    """The axis whose crossing time is t: x wins ties, then z, then y."""
    if tx == t:
        return 0
    if tz == t:
        return 2
    if ty == t:
        return 1
    return 0


@inline
def exit_node(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, s, n):
    """Leave the empty aligned node of side s holding cell (ix, iy, iz).

    (vx, vy, vz) are the inverse direction components. Returns (t, ix, iy, iz, face): the
    time of the exit, the next cell, and the axis of the plane crossed (the face the new
    cell is entered through). Indices are clamped to [-1, n], so a ray leaving the grid
    lands outside it and callers stop.
    """
    tbx = boundary_time(ox, dx, vx, ix, s)
    tby = boundary_time(oy, dy, vy, iy, s)
    tbz = boundary_time(oz, dz, vz, iz, s)
    tx, face, inclusive = _first_exit(tbx, tby, tbz, dx, dy, dz)
    nx = _axis_after_exit(ox, dx, vx, ix, s, tbx, tx, inclusive, n)
    ny = _axis_after_exit(oy, dy, vy, iy, s, tby, tx, inclusive, n)
    nz = _axis_after_exit(oz, dz, vz, iz, s, tbz, tx, inclusive, n)
    if s > 1:
        # an axis that is not the node's boundary may cross a cell plane at the same time
        # (the ray leaves the node through an edge or corner of the cells inside it): the
        # face is the landing cell's, as the unit DDA would report it
        face = _tied_axis(_entry_time(ox, dx, vx, nx, inclusive), _entry_time(oy, dy, vy, ny, inclusive),
                          _entry_time(oz, dz, vz, nz, inclusive), tx)
    return tx, nx, ny, nz, face


@inline
def _entry_time(o, d, inv, i, inclusive):
    """Time the ray crosses into cell i on this axis, if that crossing can be the entry of
    a cell the ray is in *at* it (inclusive: d > 0) or just after it (d < 0); else inf."""
    if inclusive:
        return (i - o) * inv if d > 0.0 else INF
    return (i + 1 - o) * inv if d < 0.0 else INF


@inline
def cell_exit_time(o, d, inv, i):
    """Time the ray leaves cell i on this axis (the s = 1 boundary): cached by traversals."""
    if d > 0.0:
        return (i + 1 - o) * inv
    if d < 0.0:
        return (i - o) * inv
    return INF


@inline
def _step_axis(o, d, inv, i, tb, tx, inclusive, n):
    """(index, exit time) of one axis after leaving a unit cell at time tx."""
    if tb != tx:
        return i, tb
    if d > 0.0:
        j = index_at(o, d, inv, tx, i + 1, i + 1, max(n, i + 1), True)
        return j, (j + 1 - o) * inv
    if not inclusive:
        j = index_at(o, d, inv, tx, i - 1, min(-1, i - 1), i, False)
        return j, (j - o) * inv
    return i, tb  # a negative axis tied with a positive one moves just after tx


@inline
def _step_one(o, d, inv, i, tb):
    """(next cell, its exit time) along one axis when it alone leaves the cell at time tb."""
    if d > 0.0:
        return i + 1, (i + 2 - o) * inv
    return i - 1, (i - 1 - o) * inv


@inline
def exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, tbx, tby, tbz, n):
    """exit_node for s = 1 with the cell's exit times (tbx, tby, tbz) cached.

    The cached times are the same formula's values, so the result is bit-identical to
    exit_node(..., s=1); only the axes that move are recomputed. Returns
    (t, ix, iy, iz, tbx, tby, tbz, face).

    The common step, one axis strictly first and the next cell of non-zero length, is
    taken directly (the general path below would compute the same values with more
    comparisons); ties and zero-length cells go the general way.
    """
    if tbx < tby and tbx < tbz:
        j, tn = _step_one(ox, dx, vx, ix, tbx)
        if tn > tbx:
            return tbx, j, iy, iz, tn, tby, tbz, 0
    elif tby < tbx and tby < tbz:
        j, tn = _step_one(oy, dy, vy, iy, tby)
        if tn > tby:
            return tby, ix, j, iz, tbx, tn, tbz, 1
    elif tbz < tbx and tbz < tby:
        j, tn = _step_one(oz, dz, vz, iz, tbz)
        if tn > tbz:
            return tbz, ix, iy, j, tbx, tby, tn, 2
    tx, face, inclusive = _first_exit(tbx, tby, tbz, dx, dy, dz)
    nx, tbx = _step_axis(ox, dx, vx, ix, tbx, tx, inclusive, n)
    ny, tby = _step_axis(oy, dy, vy, iy, tby, tx, inclusive, n)
    nz, tbz = _step_axis(oz, dz, vz, iz, tbz, tx, inclusive, n)
    return tx, nx, ny, nz, tbx, tby, tbz, face


@inline
def _entry_axis(o, d, inv, n):
    """(ok, t, from_top) at which this axis's coordinate enters [0, n); t = 0 if inside."""
    if d == 0.0:
        return (0.0 <= o < n), 0.0, False
    if o < 0.0:
        return d > 0.0, (0.0 - o) * inv, False
    if o >= n:
        return d < 0.0, (n - o) * inv, True
    return True, 0.0, False


@inline
def start_index(o, d, inv, t, n, inclusive):
    """Cell index on one axis at time t of a walk started there (``enter_grid``).

    The search of :func:`index_at_float` from the position's floor: its answer does not
    depend on the guess in [-1, n], so the guess costs one floor and two clamps and no
    conversion (measured on a frame's late starts, bunny 512^3, one thread: ``enter_grid``
    13-15 % faster than with integer indices)."""
    if d == 0.0:
        return int(math.floor(o))
    top = float(n)
    g = np.floor(o + t * d)
    if not g >= -1.0:  # below the grid, or NaN: search from -1, as from any guess
        g = -1.0
    elif g > top:
        g = top
    return int(index_at_float(o, d, inv, t, g, -1.0, top, inclusive))


@inline
def enter_grid(ox, oy, oz, dx, dy, dz, vx, vy, vz, n, exclusive, tmin):
    """First cell of the grid [0, n)^3 the ray is in, at t >= max(0, tmin).

    ``tmin`` > 0 starts the ray later (a frame's coarse pass proved nothing is hit
    before it); the cell *at* that time is the one the walk from t = 0 would be in then,
    found by the same crossing comparisons, so the rest of the walk is the same.

    ``exclusive`` starts the ray just after t = 0 instead of at it: a secondary ray whose
    origin lies exactly on the face of the voxel it leaves then starts in the neighbour
    across that face, never in the voxel itself.
    Returns (ok, t, ix, iy, iz, face); face = -1 when the origin is inside the grid.
    """
    okx, tx, negx = _entry_axis(ox, dx, vx, n)
    oky, ty, negy = _entry_axis(oy, dy, vy, n)
    okz, tz, negz = _entry_axis(oz, dz, vz, n)
    if not (okx and oky and okz):
        return False, INF, -1, -1, -1, -1
    entry = max(tx, ty, tz, 0.0)
    t = max(entry, tmin)
    # entering through the top plane n of an axis puts the ray inside only just after t
    inclusive = not ((negx and tx == t) or (negy and ty == t) or (negz and tz == t))
    at_t = inclusive
    if exclusive and t == 0.0:
        inclusive = False
    ix = start_index(ox, dx, vx, t, n, inclusive)
    iy = start_index(oy, dy, vy, t, n, inclusive)
    iz = start_index(oz, dz, vz, t, n, inclusive)
    if ix < 0 or ix >= n or iy < 0 or iy >= n or iz < 0 or iz >= n:
        return False, INF, -1, -1, -1, -1
    face = -1  # inside from the start, or started late (inside the grid by then)
    if ((ox < 0.0 or ox >= n) or (oy < 0.0 or oy >= n) or (oz < 0.0 or oz >= n)) and t == entry:
        # the face entered through: a plane crossed into the first cell at t (the grid's,
        # or a cell plane of an axis already inside crossed at the same time), of an axis
        # moving up when the ray is in the cell at t, down when it is in it only after t
        face = _tied_axis(_entry_time(ox, dx, vx, ix, at_t), _entry_time(oy, dy, vy, iy, at_t),
                          _entry_time(oz, dz, vz, iz, at_t), t)
    return True, t, ix, iy, iz, face


@inline
def inside(ix, iy, iz, n):
    return 0 <= ix < n and 0 <= iy < n and 0 <= iz < n


@inline
def start_ray(ox, oy, oz, dx, dy, dz, n, exclusive, tmin):
    """Everything a traversal keeps per ray: the scaled direction and its inverse, the
    time scale, the first cell at t >= tmin (in units of the given direction) and its
    per-axis exit times.

    Returns (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale, tbx, tby, tbz).
    """
    dx, dy, dz, vx, vy, vz, tscale = prepare_direction(dx, dy, dz)
    # tscale is a power of two: the start time along the scaled direction is exact
    ok, t, ix, iy, iz, face = enter_grid(ox, oy, oz, dx, dy, dz, vx, vy, vz, n, exclusive, tmin / tscale)
    tbx = cell_exit_time(ox, dx, vx, ix)
    tby = cell_exit_time(oy, dy, vy, iy)
    tbz = cell_exit_time(oz, dz, vz, iz)
    return ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale, tbx, tby, tbz


#: side from which an axis that does not leave the node finds its cell by a guess from the
#: position (``_axis_after_exit``) rather than by crossing the node's cells one by one
_STEP_LIMIT = 8


@inline
def _cross(o, d, inv, i, tb, tx, inclusive, low, high):
    """(cell, cell exit time) of one axis at tx, walking its crossings from cell i (exit time
    tb) within [low, high]: the comparisons of :func:`index_at` (a negative axis crosses a
    plane at tx only when no positive axis leaves its cell then, ``inclusive`` false)."""
    if d > 0.0:
        while i < high and tb <= tx:
            i += 1
            tb = (i + 1 - o) * inv
    else:
        while i > low and (tb < tx or (tb == tx and not inclusive)):
            i -= 1
            tb = (i - o) * inv
    return i, tb


@inline
def _advance(o, d, inv, i, tb, bnode, tx, inclusive, s, n):
    """(cell, cell exit time) of one axis after the ray leaves the node of side s at tx.

    ``tb`` is the exit time of cell i on this axis and ``bnode`` the node's boundary time.
    The answer is the one cell the crossing comparisons of :func:`index_at` allow in the
    same range, found by walking the crossings from the current cell (the axis leaving
    the node starts from the node's boundary): the same values as ``exit_node`` followed
    by ``cell_exit_time``, in fewer operations when the node is small.
    """
    if d == 0.0:
        return i, tb
    lo = i & ~(s - 1)
    if bnode == tx:  # this axis leaves the node now: from the boundary cell, out of the node
        if d > 0.0:
            return _cross(o, d, inv, lo + s - 1, bnode, tx, inclusive, lo, max(n, lo + s))
        return _cross(o, d, inv, lo, bnode, tx, inclusive, min(-1, lo - 1), lo)
    if s >= _STEP_LIMIT:
        j = _axis_after_exit(o, d, inv, i, s, bnode, tx, inclusive, n)
        return j, cell_exit_time(o, d, inv, j)
    return _cross(o, d, inv, i, tb, tx, inclusive, lo, lo + s - 1)


@inline
def leave_empty(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, tbx, tby, tbz, s, n):
    """Leave the empty node of side s holding the cell; keeps the cell exit times current.

    Returns (t, ix, iy, iz, tbx, tby, tbz, face), the values of ``exit_node`` and the new
    cell's ``cell_exit_time``s (the unit step of ``exit_cell`` for s = 1), except that after
    a node of side > 1 the face is a placeholder that :func:`entry_face` turns into
    ``exit_node``'s face.
    """
    if s == 1:
        return exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, tbx, tby, tbz, n)
    bx = boundary_time(ox, dx, vx, ix, s)
    by = boundary_time(oy, dy, vy, iy, s)
    bz = boundary_time(oz, dz, vz, iz, s)
    tx = min(bx, by, bz)
    inclusive = (bx == tx and dx > 0.0) or (by == tx and dy > 0.0) or (bz == tx and dz > 0.0)
    nx, tbx = _advance(ox, dx, vx, ix, tbx, bx, tx, inclusive, s, n)
    ny, tby = _advance(oy, dy, vy, iy, tby, by, tx, inclusive, s, n)
    nz, tbz = _advance(oz, dz, vz, iz, tbz, bz, tx, inclusive, s, n)
    # the face is the landing cell's, as the unit DDA would report it (see exit_node); only
    # a hit needs it, so it is left to entry_face (PENDING_FACE - inclusive stands for it)
    return tx, nx, ny, nz, tbx, tby, tbz, PENDING_FACE - np.int64(inclusive)


#: ``leave_empty``'s face after leaving a node of side > 1: not yet known (``entry_face``)
PENDING_FACE = -2


@inline
def entry_face(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, t, face):
    """The face a hit cell was entered through, from ``leave_empty``'s face: computed here,
    once a ray, when the last step left a node of side > 1 (three crossing times)."""
    if face > PENDING_FACE:
        return face
    inclusive = face < PENDING_FACE
    return _tied_axis(_entry_time(ox, dx, vx, ix, inclusive), _entry_time(oy, dy, vy, iy, inclusive),
                      _entry_time(oz, dz, vz, iz, inclusive), t)
