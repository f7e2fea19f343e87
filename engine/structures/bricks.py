"""Leaf bricks: a tree's nodes of side 4 walked cell by cell from one 64-bit occupancy word.

Near a surface most of a tree walk's jumps are in its last levels: a jump there climbs a
level or two, descends again (a child pointer or a rank a level) and leaves a node of side
1 or 2. A node of side 4 has 64 cells, so its occupancy fits one word; once a walk is in
such a node it takes the unit step of ``engine.dda.exit_cell`` with one bit test a cell
until it leaves the node or hits, and goes back to the tree only then. The cells are the
unit DDA's, so t, voxel and face are the walk's, and the jumps are counted as the tree
walk counts them: one for each cell of an occupied octant (side-2 child) entered, one for
each empty octant entered (the tree leaves it in one jump), none for the other cells of an
empty octant. So the thesis's jump counts are unchanged.

The word has one of two layouts (``morton``):
- True (binary trees: the octree, the k^3-tree with k = 2): bit (octant << 3) | cell, the
  octant digit from (x >> 1, y >> 1, z >> 1) and the cell digit from (x & 1, y & 1, z & 1):
  byte j is the occupancy of the node's child j, as the trees store their children;
- False (the k^3-tree with k = 4): bit x * 16 + y * 4 + z, its leaf group as stored.
In both the digit is (x * k + y) * k + z, as everywhere in the trees. Cost: a cell step is
the unit step and one shift; entering a node costs what the structure pays to build its
word (the octree keeps it, 8 bytes a node of side 4; the k^3-tree reads it from its bits).
"""
from __future__ import annotations

import numpy as np

from .._numba import inline
from ..dda import exit_cell, inside

#: log2 of a brick's side, in cells
BRICK_SHIFT = 2


@inline
def brick_bit(ix, iy, iz, morton):
    """Bit of cell (ix, iy, iz) in its brick's word (see the module docstring)."""
    x = ix & 3; y = iy & 3; z = iz & 3
    if morton:
        return ((x & 2) << 4) | ((y & 2) << 3) | ((z & 2) << 2) | ((x & 1) << 2) | ((y & 1) << 1) | (z & 1)
    return (x << 4) | (y << 2) | z


@inline
def _octant(ix, iy, iz):
    return (((ix >> 1) & 1) << 2) | (((iy >> 1) & 1) << 1) | ((iz >> 1) & 1)


@inline
def occupied_octants(word, morton):
    """8 bits, bit j set when octant j (side-2 child j) of the brick has an occupied cell.

    Branch-free: the bits of each octant are or-ed into one position, and the eight
    positions gathered into a byte (for the Morton layout by one multiplication: the
    products' bits are all distinct, so no carry reaches the byte read).
    """
    if morton:
        t = word | (word >> 4)
        t |= t >> 2
        t |= t >> 1
        t &= np.int64(0x0101010101010101)
        return ((t * np.int64(0x0102040810204080)) >> 56) & 0xFF
    t = word | (word >> 1)      # z pairs
    t |= t >> 4                 # y pairs
    t |= t >> 16                # x pairs: octant (a, b, c) at bit 32a + 8b + 2c
    return ((t & 1) | ((t >> 1) & 2) | ((t >> 6) & 4) | ((t >> 7) & 8)
            | ((t >> 28) & 16) | ((t >> 29) & 32) | ((t >> 34) & 64) | ((t >> 35) & 128))


@inline
def walk_brick(word, octants, morton, ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz,
               tbx, tby, tbz, t, face, tmax, n, jumps):
    """Walk the brick holding cell (ix, iy, iz) (the tree walk has counted that cell's jump).

    Returns (state, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps): state 1 a
    hit at (ix, iy, iz), brick bit ``bit``; 0 the ray left the brick into cell (ix, iy, iz)
    from (px, py, pz), the last cell in it; -1 the ray is done (t >= tmax or out of the
    grid). O(cells crossed), at most 10.
    """
    px = ix; py = iy; pz = iz
    bit = brick_bit(ix, iy, iz, morton)
    if (word >> bit) & 1:
        return 1, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps
    oc = _octant(ix, iy, iz)
    while True:
        px = ix; py = iy; pz = iz
        t, ix, iy, iz, tbx, tby, tbz, face = exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                       ix, iy, iz, tbx, tby, tbz, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            return -1, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps
        if ((ix ^ px) | (iy ^ py) | (iz ^ pz)) >> BRICK_SHIFT:
            return 0, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps
        nc = _octant(ix, iy, iz)
        if (octants >> nc) & 1:
            jumps += 1
            bit = brick_bit(ix, iy, iz, morton)
            if (word >> bit) & 1:
                return 1, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps
        elif nc != oc:
            jumps += 1  # a new empty octant: the tree leaves it in one jump
        oc = nc
