"""Leaf bricks: a binary tree's nodes of side 4 walked cell by cell from one 64-bit word.

Near a surface most of a tree walk's jumps are in its last levels: a jump there climbs a
level or two, descends again (a child pointer or a rank a level) and leaves a node of side
1 or 2. A node of side 4 has 64 cells, so its occupancy fits one word; once a walk is in
such a node it takes the unit step of ``engine.dda.exit_cell`` with one bit test a cell
until it leaves the node or hits, and goes back to the tree only then. The cells are the
unit DDA's, so t, voxel and face are the walk's, and the jumps are counted as the tree
walk counts them: one for each cell of an occupied octant (side-2 child) entered, one for
each empty octant entered (the tree leaves it in one jump), none for the other cells of an
empty octant. So the thesis's jump counts are unchanged.

The word's bit (octant << 3) | cell has the octant digit from (x >> 1, y >> 1, z >> 1) and
the cell digit from (x & 1, y & 1, z & 1), digits (x * 2 + y) * 2 + z as in the trees: byte j
is the occupancy of the node's child j, as the trees store their children. The octree
keeps each node's word (8 bytes a node of side 4); the k^3-tree (k = 2) reads a child's
byte from L when the ray enters that child. The k = 4 tree's leaf groups are such words
already, in its own digit order (layout 1: bit (x * 4 + y) * 4 + z, its 2x2x2 parts from
``occupied_quarters``), and are walked as they lie in L, with the parts counted as the
tree leaves them (an empty quarter in one jump). Cost: a cell step is the unit step and a
shift.
Measured (bunny 512^3, 640x480, one thread pinned to a core, both walks inlined in one
process, best of 31 calls each; noise about 2 %): casts 0-7 % faster for the octree and
0-3 % for the k^3-tree (k = 2). For k = 4, each leaf group reordered into this layout by
three swaps of index bits was 0.95-1.04x its tree walk; walked in its own layout, and its
first cell tested before the walk starts (most rays that reach a leaf group hit there,
and gathering its parts costs 11 operations), k = 4 walks (no coarse pass; bunny, menger,
city at 128^3 and 512^3, 3 thesis poses, both ray counts, side by side) ran 1.02-1.07x
faster (1.034x over all) and coarse frames (bunny, 256^3-1024^3, framing and 3 thesis
poses) 1.00-1.08x (1.021x); without that first test, 0.97-0.99x on one of the poses.
"""
from __future__ import annotations

import numpy as np

from .._numba import inline, popcount64
from ..dda import exit_cell, inside

#: log2 of a brick's side, in cells
BRICK_SHIFT = 2


@inline
def brick_bit(ix, iy, iz):
    """Bit of cell (ix, iy, iz) in its brick's word (see the module docstring)."""
    x = ix & 3; y = iy & 3; z = iz & 3
    return ((x & 2) << 4) | ((y & 2) << 3) | ((z & 2) << 2) | ((x & 1) << 2) | ((y & 1) << 1) | (z & 1)


@inline
def _octant(ix, iy, iz):
    return (((ix >> 1) & 1) << 2) | (((iy >> 1) & 1) << 1) | ((iz >> 1) & 1)


@inline
def cell_bit(ix, iy, iz, layout):
    """The cell's bit in its brick's word: ``brick_bit`` (layout 0), or the k = 4 tree's
    own digit (x * 4 + y) * 4 + z (layout 1: a leaf group of L is the word)."""
    if layout == 0:
        return brick_bit(ix, iy, iz)
    return ((ix & 3) << 4) | ((iy & 3) << 2) | (iz & 3)


@inline
def part(ix, iy, iz, layout):
    """Which of the brick's eight 2x2x2 parts holds the cell: the octant digit (layout 0), or
    qx + 2 qz + 4 qy (layout 1: the order ``occupied_quarters`` gathers them in)."""
    if layout == 0:
        return _octant(ix, iy, iz)
    return ((ix >> 1) & 1) | (((iz >> 1) & 1) << 1) | (((iy >> 1) & 1) << 2)


@inline
def occupied_quarters(word):
    """8 bits, bit ``part(x, y, z, 1)`` set when that 2x2x2 part of a k = 4 leaf word is not
    empty. Part (qx, qy, qz) has the bits 32 qx + 8 qy + 2 qz + {0, 1, 4, 5, 16, 17, 20, 21}:
    three or-shifts gather each part's bits into its lowest, and two fold the eight lowest
    (bits 0, 2, 8, 10, 32, 34, 40, 42) into a byte. Branch-free, 11 operations."""
    t = word | (word >> 1)
    t |= t >> 4
    t |= t >> 16
    t &= np.int64(0x0000050500000505)
    t |= t >> 31
    t |= t >> 4
    return t & 0xFF


@inline
def occupied_octants(word):
    """8 bits, bit j set when byte j of the word (octant j) is not zero.

    Branch-free: each byte's bits are or-ed into its lowest, and the eight gathered into a
    byte by one multiplication (the products' bits are all distinct: no carry reaches it).
    """
    t = word | (word >> 4)
    t |= t >> 2
    t |= t >> 1
    t &= np.int64(0x0101010101010101)
    return ((t * np.int64(0x0102040810204080)) >> 56) & 0xFF


@inline
def walk_brick(word, octants, lbytes, lbyte0, fetched, ox, oy, oz, dx, dy, dz, vx, vy, vz,
               ix, iy, iz, tbx, tby, tbz, t, face, tmax, n, jumps, layout=0, skip=False):
    """Walk the brick holding cell (ix, iy, iz) (the tree walk has counted that cell's jump).

    ``word`` holds the bytes of the octants whose bit is set in ``fetched`` (the octree: all);
    the byte of an occupied octant not fetched yet (the k^3-tree passes 0 and none) is read
    when the ray enters it: ``lbytes[lbyte0 + occupied octants before it]``, the way its
    children lie in L. Gathering all eight on entry took 20 ns a brick, and a ray sees two or
    three octants of it.
    ``layout`` (a constant) is the word's bit order: 0 the bricks' (``brick_bit``, octants),
    1 the k = 4 leaf groups' (``cell_bit``, 2x2x2 parts in ``part`` order).
    Returns (state, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps): state 1 a
    hit at (ix, iy, iz), brick bit ``bit``; 0 the ray left the brick into cell (ix, iy, iz)
    from (px, py, pz), the last cell in it; -1 the ray is done (t >= tmax or out of the
    grid). O(cells crossed), at most 10. ``skip``: the cell (ix, iy, iz) is not a hit whatever
    its bit (an occupied cell whose contour the ray missed, ``surface_hit``): the walk goes on
    from it (a caller passes the word it first passed: bytes read lazily are read again).
    """
    px = ix; py = iy; pz = iz
    oc = part(ix, iy, iz, layout)
    bit = cell_bit(ix, iy, iz, layout)
    if not (fetched >> oc) & 1 and (octants >> oc) & 1:
        word |= np.int64(lbytes[lbyte0 + popcount64(octants & ((1 << oc) - 1))]) << (8 * oc)
        fetched |= 1 << oc
    if not skip and (word >> bit) & 1:
        return 1, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps
    while True:
        px = ix; py = iy; pz = iz
        t, ix, iy, iz, tbx, tby, tbz, face = exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                       ix, iy, iz, tbx, tby, tbz, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            return -1, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps
        if ((ix ^ px) | (iy ^ py) | (iz ^ pz)) >> BRICK_SHIFT:
            return 0, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps
        nc = part(ix, iy, iz, layout)
        if (octants >> nc) & 1:
            jumps += 1
            if not (fetched >> nc) & 1:
                word |= np.int64(lbytes[lbyte0 + popcount64(octants & ((1 << nc) - 1))]) << (8 * nc)
                fetched |= 1 << nc
            bit = cell_bit(ix, iy, iz, layout)
            if (word >> bit) & 1:
                return 1, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps
        elif nc != oc:
            jumps += 1  # a new empty octant: the tree leaves it in one jump
        oc = nc
