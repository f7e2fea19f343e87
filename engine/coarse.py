"""A frame's coarse pass (ESVO's "beam optimisation", done exactly): per tile of pixels, a
distance before which no ray of the tile can hit anything, and tiles with nothing in them.

The structure's occupied cells, coarsened to at most 128^3 blocks, are projected onto the
image: every block in front of the camera covers the tiles of its projected bounding box
(one pixel wider on each side, for rounding), and gives those tiles its Euclidean distance
from the eye as a lower bound of any hit inside it (a block whose image covers many tiles
for the children it holds does so as its occupied half-side children, and such a child as
its own: later starts for the rays that pass them by). A tile covered by no block cannot be
hit; the others start their rays at the smallest bound of their blocks, less a margin far
above rounding, and stop them past the farthest corner of those blocks. The bounds are
exact geometry (a hit lies in an occupied block); the margin covers the rounding of the
crossing times. ``cast_chunks`` also re-traces from 0 any ray whose first cell at its start
is a hit, so a start that lands inside the hit voxel itself still gives the walk's answer.
The pass only saves work: tests compare every ray's t, voxel, attribute and face with and
without it. An orthographic camera's parallel rays get the same pass with the blocks
projected in parallel (``project_blocks_parallel``: no divide by depth, no clipping plane;
a tile's bounds are its blocks' nearest and farthest depth from the image plane).

Each ray of a tile then skips on from the tile's start to the first occupied block it
meets (``skip_empty_blocks``, in the trees' traces), so it walks the tree only from there,
and a ray that meets no occupied block before its tile's far bound is not walked at all.
It skips through a two-level grid of bits (``skip_map``): 64^3 top blocks (128^3 from
1024^3), and for each occupied one a word of its 4^3 sub-blocks (side 2 at 512^3 and
1024^3; the bunny's map takes 160 KB at 512^3, 0.84 MB at 1024^3). Measured side by side
(bunny, 640x480, the framing camera and 3 thesis poses, one thread): against no skip, casts
1.05-1.28x faster on the octree and 1.01-1.22x on the k^3-tree at 512^3; the two levels
against one bit a block of side 4 (128^3 blocks, 256 KiB): 1.00-1.08x (octree) and
1.03-1.15x (k^3-tree) at 512^3, 1.04-1.12x and 1.06-1.18x at 1024^3 (where the sub-blocks
were then of side 4; side 2, see ``SKIP_TOP``, added 1.01-1.12x).
"""
from __future__ import annotations

import functools
import math
import threading

import numpy as np

from numba import get_num_threads, prange

from ._numba import fetch_add, inline, kernel, parallel_kernel, parallel_section, popcount64, run_lanes
from .bitvector import ones_before
from .dda import PENDING_FACE, boundary_time, cell_exit_time, inside, start_index
from .morton import octant

#: tile side in pixels (a 2x2 group of tiles is one chunk of 64 rays). Once the projection
#: had its corners in registers (``_block_tiles``), tiles of 2 and 8 pixels were measured
#: against 4 (bunny 1024^3, 640x480, the framing camera and 3 thesis poses, 2 threads, one
#: process): casts 0.91-0.95x and 0.95-1.00x as fast
TILE = 4
MAX_BLOCKS = 128   # the coarse grid has at most 128^3 blocks (their coordinates fit a uint8)
#: coarse grids tried, finest first: a frame takes the finest whose blocks number at most a
#: quarter of its pixels, and skips the pass when even the coarsest has more (projecting a
#: block costs about what walking 4 rays saves: at 256x144 the 55,000 blocks of the bunny's
#: 128^3 grid made frames 1.9x slower than no pass, at 640x480 they make them 1.6x faster)
BLOCK_GRIDS = (128, 64, 32)
#: (with the cheaper projection, 2 and 1 pixels a block at 256x144, bunny 512^3, gave casts
#: 0.94-1.06x as fast as 4, by camera: no gain over all)
PIXELS_PER_BLOCK = 4
MARGIN = 1e-6      # grid units taken off every bound, plus 1e-9 of the coordinates' size:
                   # crossing times are rounded to ~1e-16 of that size


def block_shift(resolution: int, blocks: int = MAX_BLOCKS) -> int:
    """log2 of the block side, in cells: blocks of side N / blocks (1 below blocks^3)."""
    return max(0, int(resolution).bit_length() - 1 - (int(blocks).bit_length() - 1))


@kernel
def _mark_blocks(coords, shift, side, bits, children, grand):
    """bits[block] = occupied; children[block] |= the bit of its occupied half-side child
    (digit (x*2 + y)*2 + z; none when the blocks are cells); grand[block, child] |= the bit
    of that child's occupied half-side child (none when the children are cells)."""
    for i in range(coords.shape[0]):
        b = ((np.int64(coords[i, 0]) >> shift) * side + (coords[i, 1] >> shift)) * side + (coords[i, 2] >> shift)
        bits[b] = True
        if shift > 0:
            j = octant(coords[i, 0], coords[i, 1], coords[i, 2], shift - 1)
            children[b] |= np.uint8(1 << j)
            if shift > 1:
                grand[b, j] |= np.uint8(1 << octant(coords[i, 0], coords[i, 1], coords[i, 2], shift - 2))


def occupied_blocks(grid, blocks: int = MAX_BLOCKS) -> tuple[np.ndarray, int]:
    """(blocks (k, 12) uint8, shift): the occupied blocks of a grid of at most ``blocks``^3
    blocks, in block units (columns 0-2), which of their eight half-side children hold a
    voxel (column 3: bit (x*2 + y)*2 + z; 0 for blocks of one cell), and for each child j
    which of its own eight half-side children do (column 4 + j, the same digits; 0 for
    children of one cell). 12 bytes a block; O(voxels) time, 18 MiB while building at
    128^3 blocks."""
    assert blocks <= MAX_BLOCKS
    shift = block_shift(grid.resolution, blocks)
    side = max(1, grid.resolution >> shift)
    bits = np.zeros(side ** 3, dtype=np.bool_)  # 2 MiB at 128^3, only while building
    children = np.zeros(side ** 3, dtype=np.uint8)  # 2 MiB at 128^3, only while building
    grand = np.zeros((side ** 3, 8), dtype=np.uint8)  # 16 MiB at 128^3, only while building
    _mark_blocks(grid.coords, shift, side, bits, children, grand)
    lin = np.flatnonzero(bits)
    out = np.empty((lin.size, 12), np.uint8)  # block coordinates are < MAX_BLOCKS <= 256
    out[:, 0] = lin // (side * side)
    out[:, 1] = (lin // side) % side
    out[:, 2] = lin % side
    out[:, 3] = children[lin]
    out[:, 4:] = grand[lin]
    return out, shift


# -- the rays' skip of empty blocks ------------------------------------------------------

#: the skip's top grid has at most this many blocks a side (one bit each): 64 (32 KiB) up to
#: 512^3, where the top blocks are 8 cells wide and their sub-blocks 2; 128 (256 KiB) from
#: 1024^3, so that there too the sub-blocks are 2 cells wide, not 4. Measured at 1024^3
#: (bunny, 640x480, framing and 3 thesis poses, two threads, both maps interleaved in one
#: process, two runs): casts 1.01-1.09x faster on the octree and 1.02-1.12x on the k^3-tree,
#: for a map of 0.84 MB instead of 0.16 MB (2048^3 and 4096^3 were not measured).
SKIP_TOP = 64
SKIP_TOP_LARGE = 128


def skip_top(resolution: int) -> int:
    """The top grid's most blocks a side for a grid of this side (see ``SKIP_TOP``)."""
    return SKIP_TOP if resolution <= 512 else SKIP_TOP_LARGE


@kernel
def _mark_sub_blocks(coords, top_shift, top_side, top_bits, sub):
    """top_bits[top block] = occupied; sub[top block] |= the bit of the occupied sub-block."""
    sub_shift = top_shift - 2
    for i in range(coords.shape[0]):
        x = np.int64(coords[i, 0]); y = np.int64(coords[i, 1]); z = np.int64(coords[i, 2])
        b = ((x >> top_shift) * top_side + (y >> top_shift)) * top_side + (z >> top_shift)
        top_bits[b] = True
        digit = (((x >> sub_shift) & 3) << 4) | (((y >> sub_shift) & 3) << 2) | ((z >> sub_shift) & 3)
        sub[b] |= np.int64(1) << digit


def skip_map(grid, top: int | None = None):
    """(top words, top rank, sub words, top shift, top side): the occupancy the rays skip
    through (``skip_empty_blocks``), a two-level grid of bits.

    Top blocks of side T = 2**shift >= 4 (at most ``top``^3 of them, by default
    ``skip_top(N)``: T = 4 up to 256^3, 8 at 512^3 and 1024^3, N / 128 above), one bit each
    (bit (x * side + y) * side + z of the int64 top words); each occupied top block has one
    word of its 4^3 sub-blocks of side T / 4, bit (x * 4 + y) * 4 + z, stored in the order
    of the top blocks and found by rank (``top rank``, int32: the ones before each top
    word). So the skip resolves blocks of side 2 at 512^3 and 1024^3 in about 8 bytes an
    occupied top block plus 12 bytes a top word (the bunny: 160 KB at 512^3, 0.84 MB at
    1024^3), where one bit a block of side 2 would take 2 MiB at 512^3 and 16 MiB at 1024^3.
    O(voxels) to build.
    """
    n = grid.resolution
    top = skip_top(n) if top is None else top
    top_shift = max(2, (n - 1).bit_length() - (int(top).bit_length() - 1))
    side = max(1, n >> top_shift)
    bits = np.zeros(side ** 3, dtype=np.bool_)
    sub = np.zeros(side ** 3, dtype=np.int64)
    _mark_sub_blocks(grid.coords, top_shift, side, bits, sub)
    words = np.packbits(bits, bitorder="little")
    words = np.concatenate([words, np.zeros((-len(words)) % 8 + 8, np.uint8)]).view(np.int64)
    rank = ones_before(words)  # < top blocks <= 2^31
    return words, rank, np.ascontiguousarray(sub[bits]), top_shift, side


@inline
def _top_rank(words, rank, b):
    """(occupied, index among the occupied top blocks) of top block b."""
    w = np.uint64(b >> 6)
    word = words[w]
    off = b & 63
    return (word >> off) & 1, rank[w] + popcount64(word & ((np.int64(1) << off) - 1))


@inline
def _sub_at(o, d, inv, t, n, sub_shift, u):
    """Sub-block on this axis of the cell the walk is in at time t (``enter_grid``'s late start)."""
    if d == 0.0:
        return u
    return start_index(o, d, inv, t, n, True) >> sub_shift


@inline
def _next_plane(d, u, size):
    """The exit plane of the block after block u (of this side) along the axis, as a float."""
    return float((u + 2) * size) if d > 0.0 else float((u - 1) * size)


@inline
def _block_planes(ox, oy, oz, dx, dy, dz, vx, vy, vz, cellx, celly, cellz, bx, by, bz, size):
    """(cx, cy, cz, fx, fy, fz, gx, gy, gz) to walk blocks of this side from block (bx, by, bz),
    which holds cell (cellx, celly, cellz): its exit times, the next blocks' exit planes as
    floats, and their step along each axis."""
    return (boundary_time(ox, dx, vx, cellx, size), boundary_time(oy, dy, vy, celly, size),
            boundary_time(oz, dz, vz, cellz, size), _next_plane(dx, bx, size), _next_plane(dy, by, size),
            _next_plane(dz, bz, size), float(size) if dx > 0.0 else -float(size),
            float(size) if dy > 0.0 else -float(size), float(size) if dz > 0.0 else -float(size))


@inline
def _block_step(ox, oy, oz, vx, vy, vz, cx, cy, cz, fx, fy, fz, gx, gy, gz):
    """One step of a block walk: (axis, t, cx, cy, cz, fx, fy, fz) after the one axis that
    leaves the block first crosses into the next block at t. Axis -1 when no axis does so
    alone, or the next block has zero length: t is then the time the exact walk must take
    the ray from (the tie, or the zero-length block's plane)."""
    if cx < cy and cx < cz:
        tn = (fx - ox) * vx
        if tn > cx:
            return 0, cx, tn, cy, cz, fx + gx, fy, fz
        return -1, cx, cx, cy, cz, fx, fy, fz
    if cy < cx and cy < cz:
        tn = (fy - oy) * vy
        if tn > cy:
            return 1, cy, cx, tn, cz, fx, fy + gy, fz
        return -1, cy, cx, cy, cz, fx, fy, fz
    if cz < cx and cz < cy:
        tn = (fz - oz) * vz
        if tn > cz:
            return 2, cz, cx, cy, tn, fx, fy, fz + gz
        return -1, cz, cx, cy, cz, fx, fy, fz
    return -1, min(cx, cy, cz), cx, cy, cz, fx, fy, fz


@inline
def skip_empty_blocks(words, rank, sub, top_shift, side, ox, oy, oz, dx, dy, dz, vx, vy, vz, n, t,
                      ix, iy, iz, tbx, tby, tbz, face, tmax):
    """Move a ray in cell (ix, iy, iz) at time t on to the first occupied block of the skip map
    (``skip_map``; an empty map: no skip).

    The per-ray part of the coarse pass: a tile's start bound is the nearest block of the
    tile, a ray's the first block it meets. Blocks are left by the unit step in block units
    (the crossing formula on block planes, which are cell planes: the same times as the
    cells' walk; the next plane kept as a float, exact): empty top blocks whole, and in an
    occupied one its sub-blocks, until an occupied sub-block. A step moves one axis and
    keeps the others, as the unit step does; entering an occupied top block, the other
    axes' sub-blocks at that time are found as a late start finds its cell. At a tie of
    two axes, or a block of zero length, the skip stops at that time, so it never passes a
    block the walk would enter. The cell at the new time is found as ``enter_grid`` finds a
    late start (the walk from 0 is in it then), its face left to ``entry_face``. Returns
    (ok, t, ix, iy, iz, tbx, tby, tbz, face); ok False: no occupied block before tmax or the
    grid's edge, a miss. O(blocks crossed); one bit test and a rank when the ray starts in
    an occupied sub-block.

    Measured at 1024^3 (bunny, 640x480, the framing camera and 3 thesis poses): a step
    costs about 7 ns between top blocks and 10-12 between sub-blocks, and a ray takes
    4-14 of them; walking each ray twice in a row took 1.7-2.0x once, so the steps'
    arithmetic, not the map's memory, is their cost. Leaving an empty 2x2x2 quarter of
    sub-blocks in one step (exact: the same answers on 3.6 million rays) took 18-35 % fewer
    sub-block steps, but the skip ran 4-14 % slower and frames 3-9 %, its tie tests dearer
    than the steps they saved (15-26 % slower written with selects); the unit step written
    with selects instead of branches ran at the same speed.
    """
    if side == 0:  # the empty map (``NO_TILES``)
        return True, t, ix, iy, iz, tbx, tby, tbz, face
    start = t
    sub_shift = top_shift - 2
    limit = max(1, n >> sub_shift)  # sub-blocks a side inside the grid
    sx = 1 if dx > 0.0 else -1
    sy = 1 if dy > 0.0 else -1
    sz = 1 if dz > 0.0 else -1
    ux = ix >> sub_shift; uy = iy >> sub_shift; uz = iz >> sub_shift
    while True:
        occupied, slot = _top_rank(words, rank, ((ux >> 2) * side + (uy >> 2)) * side + (uz >> 2))
        if occupied:  # its sub-blocks, while empty; on into the next top block while occupied
            word = sub[np.uint64(slot)]
            if (word >> (((ux & 3) << 4) | ((uy & 3) << 2) | (uz & 3))) & 1:
                break
            cx, cy, cz, fx, fy, fz, gx, gy, gz = _block_planes(
                ox, oy, oz, dx, dy, dz, vx, vy, vz, ux << sub_shift, uy << sub_shift, uz << sub_shift,
                ux, uy, uz, np.int64(1) << sub_shift)
            stop = False
            while True:
                wx = ux; wy = uy; wz = uz
                axis, t, cx, cy, cz, fx, fy, fz = _block_step(ox, oy, oz, vx, vy, vz, cx, cy, cz,
                                                              fx, fy, fz, gx, gy, gz)
                if axis == 0:
                    ux += sx
                elif axis == 1:
                    uy += sy
                elif axis == 2:
                    uz += sz
                else:  # a tie or a block of zero length: the walk takes it from t
                    stop = True
                    break
                if t >= tmax or ux < 0 or ux >= limit or uy < 0 or uy >= limit or uz < 0 or uz >= limit:
                    return False, t, ix, iy, iz, tbx, tby, tbz, face
                if ((ux ^ wx) | (uy ^ wy) | (uz ^ wz)) >= 4:  # into the next top block
                    occupied, slot = _top_rank(words, rank, ((ux >> 2) * side + (uy >> 2)) * side + (uz >> 2))
                    if not occupied:
                        break
                    word = sub[np.uint64(slot)]
                if (word >> (((ux & 3) << 4) | ((uy & 3) << 2) | (uz & 3))) & 1:
                    stop = True
                    break
            if stop:
                break
        # an empty top block: leave empty top blocks until an occupied one
        ax = ux >> 2; ay = uy >> 2; az = uz >> 2
        cx, cy, cz, fx, fy, fz, gx, gy, gz = _block_planes(
            ox, oy, oz, dx, dy, dz, vx, vy, vz, ux << sub_shift, uy << sub_shift, uz << sub_shift,
            ax, ay, az, np.int64(1) << top_shift)
        while True:
            axis, t, cx, cy, cz, fx, fy, fz = _block_step(ox, oy, oz, vx, vy, vz, cx, cy, cz,
                                                          fx, fy, fz, gx, gy, gz)
            if axis == 0:
                ax += sx
            elif axis == 1:
                ay += sy
            elif axis == 2:
                az += sz
            else:  # a tie or a block of zero length
                break
            if ax < 0 or ax >= side or ay < 0 or ay >= side or az < 0 or az >= side or t >= tmax:
                return False, t, ix, iy, iz, tbx, tby, tbz, face
            if _top_rank(words, rank, (ax * side + ay) * side + az)[0]:
                break
        if axis < 0:  # stopped at a tie or a block of zero length
            break
        # entered an occupied top block through one axis at t: the others' sub-blocks then
        if axis == 0:
            ux = (ax << 2) + (0 if sx > 0 else 3)
            uy = _sub_at(oy, dy, vy, t, n, sub_shift, uy)
            uz = _sub_at(oz, dz, vz, t, n, sub_shift, uz)
        elif axis == 1:
            uy = (ay << 2) + (0 if sy > 0 else 3)
            ux = _sub_at(ox, dx, vx, t, n, sub_shift, ux)
            uz = _sub_at(oz, dz, vz, t, n, sub_shift, uz)
        else:
            uz = (az << 2) + (0 if sz > 0 else 3)
            ux = _sub_at(ox, dx, vx, t, n, sub_shift, ux)
            uy = _sub_at(oy, dy, vy, t, n, sub_shift, uy)
        if (ux >> 2) != ax or (uy >> 2) != ay or (uz >> 2) != az:
            break  # the other axes should not have left their top blocks: stop here
    if t >= tmax:
        return False, t, ix, iy, iz, tbx, tby, tbz, face
    if t == start:  # no time skipped: the ray goes on from its own cell (say, a grid entry)
        return True, t, ix, iy, iz, tbx, tby, tbz, face
    ix = start_index(ox, dx, vx, t, n, True)
    iy = start_index(oy, dy, vy, t, n, True)
    iz = start_index(oz, dz, vz, t, n, True)
    if not inside(ix, iy, iz, n):
        return False, t, ix, iy, iz, tbx, tby, tbz, face
    return (True, t, ix, iy, iz, cell_exit_time(ox, dx, vx, ix), cell_exit_time(oy, dy, vy, iy),
            cell_exit_time(oz, dz, vz, iz), PENDING_FACE - 1)


@inline
def _corner(x0, y0, z0, a, c):
    """Camera-space corner c (bits i j l: + i, j, l times the axes) of the block whose first
    corner is (x0, y0, z0); ``a`` the nine axis components (a[3 * axis + coordinate])."""
    i = (c >> 2) & 1; j = (c >> 1) & 1; l = c & 1
    return (x0 + i * a[0] + j * a[3] + l * a[6], y0 + i * a[1] + j * a[4] + l * a[7],
            z0 + i * a[2] + j * a[5] + l * a[8])


@inline
def _image(x, y, z, ax, bx, ay, by):
    """(column, row) pixel position of camera-space point (x, y, z), z > 0: column
    x / z * ax + bx, row by - y / z * ay."""
    q = 1.0 / z
    return x * q * ax + bx, by - y * q * ay


@inline
def _grow(cmin, cmax, rmin, rmax, x, y, z, ax, bx, ay, by):
    """The image box (cmin, cmax, rmin, rmax) grown by the pixel position of camera-space
    point (x, y, z), z > 0 (``_image``)."""
    col, row = _image(x, y, z, ax, bx, ay, by)
    return min(cmin, col), max(cmax, col), min(rmin, row), max(rmax, row)


@kernel
def _tile_bounds(blocks, size, eye, f, r, u, tan_h, tan_v, w, h, tiles_x, tiles_y, near, far, refine, refine2,
                 taken):
    """near[part, tile] / far[part, tile] = smallest / largest eye-to-block distance (nearest
    point / farthest corner) over the blocks of part ``part`` whose projection covers the
    tile (parts: one per thread, part p taking every parts-th block from block p, so that no
    part is the near half of the model; the caller reduces over the parts: the same bounds in
    any split. Measured against halves, 2 threads, bunny 640x480: 1.75 -> 1.37 ms at 1024^3
    for thesis pose 1, where the halves' work was uneven; the same on the other cameras).

    A block is clipped by the plane z = dist / k in front of the eye (z along the view,
    k = sqrt(1 + tan_h^2 + tan_v^2)): a point of the frame's view frustum closer to that
    plane lies nearer than dist, so no point of the block there is seen. What is left has
    z > 0 and projects to a bounded box: its corners beyond the plane and its edges'
    crossings of it. A block whose bounding sphere lies wholly outside one side plane of
    the frustum (by far more than rounding) is seen by no ray of the frame and is skipped
    before any of that. A block whose box covers at least ``refine`` tiles for each of its
    occupied half-side children (``blocks[:, 3]``, see ``occupied_blocks``) is projected as
    those children instead, and a child whose box covers at least ``refine2`` tiles for each
    of its own occupied children (``blocks[:, 4 + child]``) as those: every occupied cell lies
    in one of them, so their bounds hold too, and they start the block's tiles later where
    the rays pass its empty parts by (a block near the eye, or a thin sheet of surface
    crossing a block that projects large). The rule weighs what a refinement costs (one
    projection a child) against the tiles it can tighten.
    Cost: O(blocks + tiles covered), about 60 flops a block and as much again a child or
    grandchild projected.

    A serial kernel that ``engine._numba.run_lanes`` runs on every thread, each lane taking the
    next part from the counter ``taken`` (``fetch_add``) until none is left: as the prange over
    the parts it was, its own cold compile took 2.8 s of CPU, now 0.7 s (beside the inlined
    projection's own, about 1 s either way), for the same parts in the same time.
    """
    k = math.sqrt(1.0 + tan_h * tan_h + tan_v * tan_v)
    parts = near.shape[0]
    m = blocks.shape[0]
    # camera-space images of the grid's axes times the block side: a block's corners are
    # its first corner plus sums of these
    axes = np.empty((3, 3))
    for a in range(3):
        axes[a, 0] = size * r[a]; axes[a, 1] = size * u[a]; axes[a, 2] = size * f[a]
    halves = 0.5 * axes  # a refined block's children (exact: a power of two)
    quarters = 0.25 * axes  # and their children
    while True:
        part = fetch_add(taken, np.int64(1))
        if part >= parts:
            break
        _project_blocks(blocks, part, m, parts, size, eye, f, r, u, axes, halves, quarters,
                        tan_h, tan_v, k, w, h, tiles_x, tiles_y, near[part], far[part], refine, refine2)


#: a block whose image box covers at least this many tiles for each occupied child it has is
#: projected as those children (``_tile_bounds``); REFINE2_TILES the same for a child and its
#: own children. Measured first as one level and a fixed count (bunny 1024^3, 640x480, 3
#: thesis poses, 2 threads, same process): at 64 tiles, casts 1.00-1.14x faster for 0.1-0.6
#: ms more projection; at 16, 1.02-1.14x for 1.4-3.0 ms more, which ate the gain. The count
#: per child, two levels, against 64 tiles and one level (the bunny, the framing camera and 3
#: thesis poses, both in one process): whole casts 0.99-1.11x (octree) and 0.99-1.06x
#: (k^3-tree) at 1024^3, 0.99-1.22x and 0.98-1.15x at 512^3, 1.00-1.03x and 0.96-1.02x at
#: 256^3 (one level there: the children are cells), the most on the pose whose tiles start
#: in front of thin sheets of surface; projection 0.04-0.6 ms more. 4 tiles a child, or the
#: convex hull of the corners' images in place of their box, made starts later still but
#: cost 2-7 ms more projection a frame for 0.5-4 ms less tracing. With the cheaper projection
#: (general case in registers), (4, 4), (4, 8), (8, 4) and (16, 16) against (8, 8) at 1024^3:
#: framing 1.01-1.08x (the most with the least refining), the 3 poses 0.97-1.01x; kept.
REFINE_TILES = 8
REFINE2_TILES = 8


@inline
def _project_blocks(blocks, b0, b1, step, size, eye, f, r, u, axes, halves, quarters, tan_h, tan_v, k, w, h,
                    tiles_x, tiles_y, near, far, refine, refine2):
    # the image's scale and offset (``_image``), the frustum's side-plane norms, the blocks' radii
    lens = np.array([0.5 * w / tan_h, 0.5 * w - 0.5, 0.5 * h / tan_v, 0.5 * h - 0.5,
                     math.sqrt(1.0 + tan_h * tan_h), math.sqrt(1.0 + tan_v * tan_v)])
    radius = 0.5 * size * math.sqrt(3.0)
    for b in range(b0, b1, step):
        lo0 = blocks[b, 0] * size - eye[0]; lo1 = blocks[b, 1] * size - eye[1]; lo2 = blocks[b, 2] * size - eye[2]
        ok, dist, reach, c0, c1, r0, r1 = _block_tiles(lo0, lo1, lo2, size, radius, f, r, u, axes, lens, tan_h,
                                                       tan_v, k, w, h, tiles_x, tiles_y)
        if not ok:
            continue
        children = np.int64(blocks[b, 3])
        if children == 0 or dist <= 0.0 or (c1 - c0 + 1) * (r1 - r0 + 1) < refine * popcount64(children):
            _cover_tiles(c0, c1, r0, r1, tiles_x, dist, reach, near, far)
            continue
        # the two levels are written out: one loop over a stack of pieces (one _block_tiles
        # site) compiled 1 s faster but projected 0.1-0.2 ms slower a frame (bunny 1024^3)
        half = 0.5 * size
        for j in range(8):
            if not (children >> j) & 1:
                continue
            l0 = lo0 + ((j >> 2) & 1) * half; l1 = lo1 + ((j >> 1) & 1) * half; l2 = lo2 + (j & 1) * half
            ok, dist, reach, c0, c1, r0, r1 = _block_tiles(
                l0, l1, l2, half, 0.5 * radius, f, r, u, halves, lens, tan_h, tan_v, k, w, h, tiles_x, tiles_y)
            if not ok:
                continue
            gc = np.int64(blocks[b, 4 + j])
            if gc == 0 or dist <= 0.0 or (c1 - c0 + 1) * (r1 - r0 + 1) < refine2 * popcount64(gc):
                _cover_tiles(c0, c1, r0, r1, tiles_x, dist, reach, near, far)
                continue
            quarter = 0.25 * size
            for i in range(8):
                if not (gc >> i) & 1:
                    continue
                ok, dist, reach, c0, c1, r0, r1 = _block_tiles(
                    l0 + ((i >> 2) & 1) * quarter, l1 + ((i >> 1) & 1) * quarter, l2 + (i & 1) * quarter, quarter,
                    0.25 * radius, f, r, u, quarters, lens, tan_h, tan_v, k, w, h, tiles_x, tiles_y)
                if ok:
                    _cover_tiles(c0, c1, r0, r1, tiles_x, dist, reach, near, far)


@inline
def _cover_tiles(c0, c1, r0, r1, tiles_x, dist, reach, near, far):
    for ty in range(r0, r1 + 1):
        for tx in range(c0, c1 + 1):
            t = ty * tiles_x + tx
            near[t] = min(near[t], dist)
            far[t] = max(far[t], reach)


@inline
def _block_tiles(lo0, lo1, lo2, size, radius, f, r, u, axes, lens, tan_h, tan_v, k, w, h, tiles_x, tiles_y):
    """(seen, dist, reach, c0, c1, r0, r1) of the block of this side (and this bounding radius)
    whose first corner lies at (lo0, lo1, lo2) from the eye: its nearest and farthest distance
    and the tiles its image covers (``_tile_bounds``); ``axes`` are the grid's axes times the
    side in camera space, ``lens`` the image's scale and offset and the side planes' norms."""
    ax = lens[0]; bx = lens[1]; ay = lens[2]; by = lens[3]; nh = lens[4]; nv = lens[5]
    # the axes read once into scalars (``_corner``) and every corner and box in registers: with
    # the corners and the box stored in arrays, every read of ``axes`` was a reload after each
    # store (the compiler cannot tell the arrays apart), and the mere presence of the general
    # case's stores slowed the usual case down too. Measured side by side (bunny 1024^3,
    # 640x480, the framing camera and 3 thesis poses, the same bounds bit for bit): the usual
    # case's corners in registers, projection 1.02-1.08x faster; then the general case's too,
    # 1.4-2.3x faster again (2 threads: 1.7-2.0 -> 0.9-1.4 ms a frame, 1 thread 3.4-3.9 -> 1.6-2.6)
    a = (axes[0, 0], axes[0, 1], axes[0, 2], axes[1, 0], axes[1, 1], axes[1, 2], axes[2, 0], axes[2, 1], axes[2, 2])
    x0 = lo0 * r[0] + lo1 * r[1] + lo2 * r[2]
    y0 = lo0 * u[0] + lo1 * u[1] + lo2 * u[2]
    z0 = lo0 * f[0] + lo1 * f[1] + lo2 * f[2]
    # the bounding sphere against the frustum's four side planes
    xc = x0 + 0.5 * (a[0] + a[3] + a[6])
    yc = y0 + 0.5 * (a[1] + a[4] + a[7])
    zc = z0 + 0.5 * (a[2] + a[5] + a[8])
    slack = radius + 1e-6 * (abs(zc) + abs(xc) + abs(yc) + radius)
    if ((abs(xc) - zc * tan_h) > slack * nh) or ((abs(yc) - zc * tan_v) > slack * nv):
        return False, 0.0, 0.0, 0, 0, 0, 0
    # distance from the eye to the box (0 inside it): a lower bound of every hit in it
    d0 = max(lo0, 0.0, -(lo0 + size))
    d1 = max(lo1, 0.0, -(lo1 + size))
    d2 = max(lo2, 0.0, -(lo2 + size))
    dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    e0 = max(abs(lo0), abs(lo0 + size))
    e1 = max(abs(lo1), abs(lo1 + size))
    e2 = max(abs(lo2), abs(lo2 + size))
    reach = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if dist <= 0.0:  # the eye is in the block: every ray may hit it at once
        return True, dist, reach, 0, tiles_x - 1, 0, tiles_y - 1
    zcut = 0.999 * dist / k
    crossed = False  # some corner lies before the plane
    for c in range(8):
        crossed = crossed or _corner(x0, y0, z0, a, c)[2] < zcut
    cmin = np.inf; cmax = -np.inf; rmin = np.inf; rmax = -np.inf  # the image box, grown below
    if not crossed:
        # the usual case: the box of the 8 corners' images (the same values as the general
        # case below, which would find no edge crossing)
        for c in range(8):
            x, y, z = _corner(x0, y0, z0, a, c)
            cmin, cmax, rmin, rmax = _grow(cmin, cmax, rmin, rmax, x, y, z, ax, bx, ay, by)
    else:  # the corners beyond the plane and the edges' crossings of it
        for c in range(8):
            x, y, z = _corner(x0, y0, z0, a, c)
            front = z >= zcut
            if front:
                cmin, cmax, rmin, rmax = _grow(cmin, cmax, rmin, rmax, x, y, z, ax, bx, ay, by)
            for bit in (1, 2, 4):  # the edges from this corner to a corner with a larger index
                c2 = c | bit
                if c2 == c:
                    continue
                x2, y2, z2 = _corner(x0, y0, z0, a, c2)
                if front == (z2 >= zcut):
                    continue
                s_ = (zcut - z) / (z2 - z)
                cmin, cmax, rmin, rmax = _grow(cmin, cmax, rmin, rmax, x + s_ * (x2 - x), y + s_ * (y2 - y), zcut,
                                               ax, bx, ay, by)
        if cmin > cmax:
            return False, 0.0, 0.0, 0, 0, 0, 0  # nothing of the block beyond the plane: unseen
    c0 = int(math.floor(max(cmin, -2.0))) - 1; c1 = int(math.ceil(min(cmax, w + 2.0))) + 1
    r0 = int(math.floor(max(rmin, -2.0))) - 1; r1 = int(math.ceil(min(rmax, h + 2.0))) + 1
    if c1 < 0 or r1 < 0 or c0 >= w or r0 >= h:
        return False, 0.0, 0.0, 0, 0, 0, 0
    return True, dist, reach, max(c0, 0) // TILE, min(c1, w - 1) // TILE, max(r0, 0) // TILE, min(r1, h - 1) // TILE


# -- the parallel (orthographic) projection ---------------------------------------------
#
# The same bounds for parallel rays: every ray runs along ``f`` from its own point of the
# image plane through ``origin`` (perpendicular to f), the point at (x, y) on the plane's
# axes r, u landing on pixel column x * sx + bx and row by - y * sy. A point p lies on the
# ray of its image at t = (p - origin) . f from the plane, so the hits in a block lie
# between the smallest and largest z = (p - origin) . f of its corners (0 at the least: a
# ray starts on the plane), and the block covers the tiles of its corners' image box, one
# pixel wider on each side: no divide by depth, no clipping plane, no frustum. Used by
# orthographic cameras, and written to take any plane: a directional light's shadow rays
# are parallel too.

@inline
def _block_tiles_parallel(lo0, lo1, lo2, axes, f, r, u, lens, w, h, tiles_x, tiles_y):
    """(seen, near, reach, c0, c1, r0, r1) of the block whose first corner lies at
    (lo0, lo1, lo2) from the plane's origin under the parallel projection: the smallest
    (not below 0) and largest depth of its corners along f and the tiles its corners'
    image box covers, one pixel wider on each side. Unseen: wholly behind the plane (by
    far more than rounding), or off the frame. ``axes`` the grid's axes times the block
    side in plane coordinates (x, y, z), ``lens`` (sx, bx, sy, by) the pixels a unit and
    the offsets."""
    sx = lens[0]; bx = lens[1]; sy = lens[2]; by = lens[3]
    a = (axes[0, 0], axes[0, 1], axes[0, 2], axes[1, 0], axes[1, 1], axes[1, 2], axes[2, 0], axes[2, 1], axes[2, 2])
    x0 = lo0 * r[0] + lo1 * r[1] + lo2 * r[2]
    y0 = lo0 * u[0] + lo1 * u[1] + lo2 * u[2]
    z0 = lo0 * f[0] + lo1 * f[1] + lo2 * f[2]
    cmin = np.inf; cmax = -np.inf; rmin = np.inf; rmax = -np.inf
    zmin = np.inf; zmax = -np.inf
    for c in range(8):
        x, y, z = _corner(x0, y0, z0, a, c)
        col = x * sx + bx
        row = by - y * sy
        cmin = min(cmin, col); cmax = max(cmax, col); rmin = min(rmin, row); rmax = max(rmax, row)
        zmin = min(zmin, z); zmax = max(zmax, z)
    if zmax < -1e-6 * (1.0 + abs(x0) + abs(y0) + abs(z0) + abs(a[0]) + abs(a[1]) + abs(a[2])):
        return False, 0.0, 0.0, 0, 0, 0, 0  # behind the plane: no ray reaches it
    c0 = int(math.floor(max(cmin, -2.0))) - 1; c1 = int(math.ceil(min(cmax, w + 2.0))) + 1
    r0 = int(math.floor(max(rmin, -2.0))) - 1; r1 = int(math.ceil(min(rmax, h + 2.0))) + 1
    if c1 < 0 or r1 < 0 or c0 >= w or r0 >= h:
        return False, 0.0, 0.0, 0, 0, 0, 0
    return (True, max(zmin, 0.0), max(zmax, 0.0), max(c0, 0) // TILE, min(c1, w - 1) // TILE,
            max(r0, 0) // TILE, min(r1, h - 1) // TILE)


@inline
def _project_blocks_parallel(blocks, b0, b1, step, size, origin, f, r, u, axes, halves, quarters, lens, w, h,
                             tiles_x, tiles_y, near, far, refine, refine2):
    """``_project_blocks`` under the parallel projection (``_block_tiles_parallel``): the same
    refinement of blocks into children and grandchildren by the tiles they cover."""
    for b in range(b0, b1, step):
        lo0 = blocks[b, 0] * size - origin[0]; lo1 = blocks[b, 1] * size - origin[1]
        lo2 = blocks[b, 2] * size - origin[2]
        ok, dist, reach, c0, c1, r0, r1 = _block_tiles_parallel(lo0, lo1, lo2, axes, f, r, u, lens, w, h,
                                                                tiles_x, tiles_y)
        if not ok:
            continue
        children = np.int64(blocks[b, 3])
        if children == 0 or (c1 - c0 + 1) * (r1 - r0 + 1) < refine * popcount64(children):
            _cover_tiles(c0, c1, r0, r1, tiles_x, dist, reach, near, far)
            continue
        half = 0.5 * size
        for j in range(8):
            if not (children >> j) & 1:
                continue
            l0 = lo0 + ((j >> 2) & 1) * half; l1 = lo1 + ((j >> 1) & 1) * half; l2 = lo2 + (j & 1) * half
            ok, dist, reach, c0, c1, r0, r1 = _block_tiles_parallel(l0, l1, l2, halves, f, r, u, lens, w, h,
                                                                    tiles_x, tiles_y)
            if not ok:
                continue
            gc = np.int64(blocks[b, 4 + j])
            if gc == 0 or (c1 - c0 + 1) * (r1 - r0 + 1) < refine2 * popcount64(gc):
                _cover_tiles(c0, c1, r0, r1, tiles_x, dist, reach, near, far)
                continue
            quarter = 0.25 * size
            for i in range(8):
                if not (gc >> i) & 1:
                    continue
                ok, dist, reach, c0, c1, r0, r1 = _block_tiles_parallel(
                    l0 + ((i >> 2) & 1) * quarter, l1 + ((i >> 1) & 1) * quarter, l2 + (i & 1) * quarter,
                    quarters, f, r, u, lens, w, h, tiles_x, tiles_y)
                if ok:
                    _cover_tiles(c0, c1, r0, r1, tiles_x, dist, reach, near, far)


@kernel
def _tile_bounds_parallel(blocks, size, origin, f, r, u, half_w, half_h, w, h, tiles_x, tiles_y, near, far,
                          refine, refine2, taken):
    """``_tile_bounds`` for parallel rays along f from the plane through ``origin`` spanned
    by r and u (half-extents half_w, half_h: the frame's edges): near / far = the smallest
    / largest depth along f of the blocks covering a tile. Cost: O(blocks + tiles covered),
    about 40 flops a block projected. Run by ``run_lanes`` as ``_tile_bounds`` is."""
    parts = near.shape[0]
    m = blocks.shape[0]
    axes = np.empty((3, 3))
    for a in range(3):
        axes[a, 0] = size * r[a]; axes[a, 1] = size * u[a]; axes[a, 2] = size * f[a]
    halves = 0.5 * axes
    quarters = 0.25 * axes
    # pixel position (column, row) of plane point (x, y): pixel centres at integers, as the rays
    lens = np.array([0.5 * w / half_w, 0.5 * w - 0.5, 0.5 * h / half_h, 0.5 * h - 0.5])
    while True:
        part = fetch_add(taken, np.int64(1))
        if part >= parts:
            break
        _project_blocks_parallel(blocks, part, m, parts, size, origin, f, r, u, axes, halves, quarters,
                                 lens, w, h, tiles_x, tiles_y, near[part], far[part], refine, refine2)


@kernel
def _tile_limits(near, far, seq, margin, voxel_size, tmin, tfar):
    """tmin[s] / tfar[s] of tile seq[s] in world units: the parts' smallest near bound less the
    margin (not below 0) and largest far bound plus it, times the voxel size; inf for a tile
    no block covers. O(tiles x parts), one pass."""
    for s in range(seq.shape[0]):
        t = seq[s]
        lo = np.inf
        hi = 0.0
        for part in range(near.shape[0]):
            lo = min(lo, near[part, t])
            hi = max(hi, far[part, t])
        if lo < np.inf:
            tmin[s] = max(lo - margin, 0.0) * voxel_size
            tfar[s] = (hi + margin) * voxel_size
        else:
            tmin[s] = np.inf
            tfar[s] = np.inf


@kernel
def _tile_order(w, h, tiles_x, tiles_y, order, bounds, seq):
    """Rays (row-major pixel indices) listed tile by tile, tiles in 2x2 groups, row-major within."""
    k = 0
    s = 0
    for gy in range(0, tiles_y, 2):
        for gx in range(0, tiles_x, 2):
            for ty in range(gy, min(gy + 2, tiles_y)):
                for tx in range(gx, min(gx + 2, tiles_x)):
                    seq[s] = ty * tiles_x + tx
                    bounds[s] = k
                    s += 1
                    for row in range(ty * TILE, min(h, ty * TILE + TILE)):
                        for col in range(tx * TILE, min(w, tx * TILE + TILE)):
                            order[k] = row * w + col
                            k += 1
    bounds[tiles_x * tiles_y] = k


#: frames of at most this many pixels keep their tile order (``tile_order``): with 4 sizes
#: kept, at most 4 x 8 bytes x 2 Mi = 64 MiB stay allocated between frames
KEPT_ORDER_PIXELS = 1 << 21


def tile_order(w: int, h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(order, bounds, seq) of a w x h frame's tiles (see ``_tile_order``): 8 bytes a pixel,
    O(pixels) to build. Kept for the next frames of that size when the frame has at most
    ``KEPT_ORDER_PIXELS`` pixels (the last 4 sizes). Shared: callers never write them (they
    stay writeable arrays so the cast kernels keep one signature)."""
    if w * h <= KEPT_ORDER_PIXELS:
        return _kept_tile_order(w, h)
    return _build_tile_order(w, h)


@functools.lru_cache(maxsize=4)
def _kept_tile_order(w: int, h: int):
    return _build_tile_order(w, h)


def _build_tile_order(w: int, h: int):
    tiles_x = (w + TILE - 1) // TILE
    tiles_y = (h + TILE - 1) // TILE
    order = np.empty(w * h, np.int64)
    bounds = np.empty(tiles_x * tiles_y + 1, np.int64)
    seq = np.empty(tiles_x * tiles_y, np.int64)
    _tile_order(w, h, tiles_x, tiles_y, order, bounds, seq)
    return order, bounds, seq


def project_blocks(blocks, shift, cam, eye_grid, parts: int, voxel_size: float = 1.0):
    """(near, far), each (parts, tiles): ``_tile_bounds`` of the camera's w x h frame for these
    occupied blocks (``occupied_blocks``, of side 2**shift) seen from ``eye_grid`` (grid
    units), the blocks split between ``parts`` threads; the bounds are the min over the
    parts of ``near`` and the max of ``far``, the same for any ``parts``. An orthographic
    camera's are its parallel projection's (``project_blocks_parallel``, its image plane's
    extents divided by ``voxel_size`` into grid units). O(blocks + tiles covered) time,
    16 bytes a tile a part."""
    if cam.orthographic:
        half_w, half_h = cam.half_extents()
        return project_blocks_parallel(blocks, shift, eye_grid, cam.forward, cam.right, cam.true_up,
                                       half_w / voxel_size, half_h / voxel_size, cam.width, cam.height, parts)
    w, h = cam.width, cam.height
    tiles_x = (w + TILE - 1) // TILE
    tiles_y = (h + TILE - 1) // TILE
    near = np.full((parts, tiles_x * tiles_y), np.inf)
    far = np.zeros((parts, tiles_x * tiles_y))
    tan_v = math.tan(math.radians(cam.fov) / 2)
    run_lanes(_tile_bounds, blocks, float(1 << shift), np.asarray(eye_grid, np.float64).reshape(3), cam.forward,
              cam.right, cam.true_up, tan_v * w / h, tan_v, w, h, tiles_x, tiles_y, near, far, REFINE_TILES,
              REFINE2_TILES)
    return near, far


def project_blocks_parallel(blocks, shift, origin, forward, right, up, half_w, half_h, w: int, h: int, parts: int):
    """(near, far), each (parts, tiles): per TILE x TILE tile of a w x h frame of parallel
    rays along unit ``forward``, each from its pixel's point of the plane through ``origin``
    spanned by the unit ``right`` and ``up`` (pixel centres as ``Camera.origins`` places
    them, the frame ``2 half_w`` by ``2 half_h``), the smallest / largest depth along
    ``forward`` from that plane of the blocks whose image covers the tile (inf / 0: none),
    all in grid units (``_tile_bounds_parallel``). An orthographic camera's coarse pass;
    a directional light's view of the grid the same way. The same bounds for any
    ``parts``; O(blocks + tiles covered) time, 16 bytes a tile a part."""
    tiles_x = (w + TILE - 1) // TILE
    tiles_y = (h + TILE - 1) // TILE
    near = np.full((parts, tiles_x * tiles_y), np.inf)
    far = np.zeros((parts, tiles_x * tiles_y))
    vec = [np.ascontiguousarray(v, dtype=np.float64).reshape(3) for v in (origin, forward, right, up)]
    run_lanes(_tile_bounds_parallel, blocks, float(1 << shift), *vec, float(half_w), float(half_h), w, h, tiles_x,
              tiles_y, near, far, REFINE_TILES, REFINE2_TILES)
    return near, far


#: an orthographic frame whose pixels are narrower than this share of its coordinates' size
#: skips the coarse pass: the rays' origins are rounded to ~1e-16 of that size, and the
#: tiles' one-pixel margin must cover that rounding many times over
ORTHO_MIN_PIXEL = 1e-9


def camera_tiles(structure, cam, eye_grid: np.ndarray, voxel_size: float, samples: int = 1):
    """(order, bounds, tmin, tfar, *skip map) of ``cast_chunks`` for the camera's primary rays,
    t in world units: a hit lies in a block, so between its nearest point and its farthest
    corner; the structure's ``skip_map`` for the rays' skip. None when the frame is too
    small for the pass to pay (see ``BLOCK_GRIDS``).

    An orthographic camera's rays are parallel, each from its pixel's point of the image
    plane through the eye: its blocks are projected in parallel (``project_blocks_parallel``)
    and t is measured from that plane; a frame whose pixels are too fine for the bounds'
    rounding margin skips the pass (``ORTHO_MIN_PIXEL``).

    With ``samples`` > 1 the rays are that many frames one after the other (sub-pixel
    positions less than half a pixel off the centres, inside the one-pixel margin): each
    frame gets the same tiles.
    """
    
    w, h = cam.width, cam.height
    for side in BLOCK_GRIDS:
        blocks, shift = structure.coarse_blocks(side)
        if len(blocks) * PIXELS_PER_BLOCK <= w * h:
            break
    else:
        return None  # even the coarsest grid costs more than it can save on a frame this small
    eye_grid = np.asarray(eye_grid, np.float64).reshape(3)
    size = float(np.abs(eye_grid).max()) + structure.resolution  # the coordinates' size
    if cam.orthographic:
        half_w, half_h = cam.half_extents()
        size += (half_w + half_h) / voxel_size  # the rays' origins reach this far from the eye
        if 2.0 * half_h / voxel_size / h < ORTHO_MIN_PIXEL * size:
            return None  # pixels too fine for the bounds' rounding margin (see ORTHO_MIN_PIXEL)
    order, bounds, seq = tile_order(w, h)
    # one row of bounds per thread (a part of the blocks each), reduced after
    near, far = project_blocks(blocks, shift, cam, eye_grid, max(1, min(get_num_threads(), len(blocks) // 4096)),
                               voxel_size)
    # grid units -> world distance (the rays' t), less the margin; a bound near 0 is no bound
    margin = MARGIN + 1e-9 * size
    tmin = np.empty(len(seq))
    tfar = np.empty(len(seq))
    _tile_limits(near, far, seq, margin, float(voxel_size), tmin, tfar)
    if samples > 1:
        frame = w * h
        order = (order[None, :] + frame * np.arange(samples)[:, None]).reshape(-1)
        bounds = np.concatenate([bounds[:-1][None, :] + frame * np.arange(samples)[:, None],
                                 [[frame * samples]]], axis=None)
        tmin = np.tile(tmin, samples)
        tfar = np.tile(tfar, samples)
    return (order, bounds, tmin, tfar) + structure.skip_map


# -- a directional light's view: an end for every shadow ray ------------------------------
#
# A directional light's shadow rays are parallel (each along the unit vector L towards the
# light), so the blocks are projected once in the light's own orthographic view
# (``project_blocks_parallel``, rays along f = -L from a plane in front of the grid): per
# tile, the smallest depth along f of the blocks covering it. A shadow ray from o lands on
# the pixel of o's image (all its points share it) and moves towards smaller depth, one
# unit a unit of t; a voxel it hits lies in a block covering that pixel's tile, so the hit
# is at depth >= that tile's near bound, i.e. at t <= depth(o) - near. The ray is cast with
# that end (plus a margin far above rounding) as its tmax: a tmax past the hit changes no
# answer (t, voxel, attribute, face), it only stops the rays that reach the light early,
# where before they walked on to the grid's edge; a tile no block covers gives an end below 0, a
# miss without a walk. The view costs O(blocks + tiles covered), once a light a frame.

#: pixels of the light's view a block side (its tiles are TILE pixels). Measured on the
#: bunny's shadow rays (512^3, 640x480, Camera.framing, sun (-0.6, -1, -0.5), k3tree, one
#: thread, the view's build included): the plain walk 19.1-20.8 ms (515,318 jumps); blocks of
#: 128^3 at 1, 2, 4, 8 pixels a block 17.8, 16.5, 15.4-15.9, 16.7 ms (308k, 268k, 232k, 193k
#: jumps); the coarser 64^3 blocks at 1, 2, 4: 17.5, 16.9, 16.7 ms
LIGHT_PIXELS_PER_BLOCK = 4


#: light views a structure keeps (``light_view``): the most recent, per direction and block size
LIGHT_VIEWS_KEPT = 2
_views_lock = threading.Lock()


def light_view(structure, toward, side: int = MAX_BLOCKS) -> "LightView":
    """The structure's ``LightView`` for a light ``toward`` (unit, grid space), built on first
    use and kept on the structure (the LIGHT_VIEWS_KEPT most recent directions): the same
    view a fresh build gives (it depends on the structure's blocks and the direction only),
    without its O(blocks) projection on every frame of the same sun (4-5 ms a frame of the
    bunny, one thread). 8 bytes a tile a view kept (0.4 MB at the default side)."""
    key = (np.asarray(toward, np.float64).reshape(3).tobytes(), int(side))
    kept = structure.__dict__.setdefault("_light_views", {})
    with _views_lock:  # frames of one structure render on several threads
        view = kept.get(key)
    if view is None:  # built outside the lock: two threads may both build it, the same view
        view = LightView(structure, toward, side)
    with _views_lock:
        kept.pop(key, None)
        kept[key] = view  # last in the dict: the most recent
        while len(kept) > LIGHT_VIEWS_KEPT:
            kept.pop(next(iter(kept)))
    return view


def light_views_bytes(structure, side: int = MAX_BLOCKS) -> int:
    """The most bytes the light views ``light_view`` keeps on ``structure`` can hold: LIGHT_VIEWS_KEPT
    views, each 8 bytes a tile of a raster whose size depends on the grid and the block size
    only, not on the direction (``LightView``); 0 for a structure that skips no empty space (it
    keeps none). What a cache that sizes an entry once (the service's) must count for them
    up front. O(1) once the structure's blocks of that side are built."""
    if not structure.skips_empty_space:
        return 0
    return LIGHT_VIEWS_KEPT * (8 * _view_tiles(structure.resolution, structure.coarse_blocks(side)[1])
                               + _VIEW_VECTORS_BYTES)


_VIEW_VECTORS_BYTES = 4 * 3 * 8 + 4 * 8  # a view's origin, f, r, u and lens (``LightView.nbytes``)


def _view_tiles(n: int, shift: int) -> int:
    """Tiles of a light view's raster over a grid of side n with blocks of side 2^shift."""
    radius = 0.5 * math.sqrt(3.0) * n + 2.0  # the grid's bounding sphere, and a margin
    pixel = (1 << shift) / LIGHT_PIXELS_PER_BLOCK
    w = max(TILE, int(math.ceil(2.0 * radius / pixel)))
    tiles_x = (w + TILE - 1) // TILE
    return tiles_x * tiles_x


class LightView:
    """The blocks of a structure seen from a directional light (unit ``toward``, grid space):
    the plane's origin and axes, the raster, and per tile the nearest block depth (inf: none).
    ``side``: the coarse grid's blocks a side (``Structure.coarse_blocks``). O(blocks +
    tiles covered), about 4 ms for the bunny's 55,000 blocks at 512^3 (one thread); 8 bytes
    a tile, (sqrt(3) N LIGHT_PIXELS_PER_BLOCK / block side)^2 / TILE^2 tiles (49,000: 0.4 MB)."""

    def __init__(self, structure, toward, side: int = MAX_BLOCKS):
        n = structure.resolution
        blocks, shift = structure.coarse_blocks(side)
        f = -np.asarray(toward, np.float64).reshape(3)
        f = f / np.linalg.norm(f)
        # any unit vector off f's axis, then two orthonormal ones across f
        helper = np.zeros(3)
        helper[int(np.argmin(np.abs(f)))] = 1.0
        r = np.cross(f, helper)
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        radius = 0.5 * math.sqrt(3.0) * n + 2.0  # the grid's bounding sphere, and a margin
        centre = np.full(3, 0.5 * n)
        self.origin = centre - radius * f
        self.f, self.r, self.u = f, r, u
        pixel = (1 << shift) / LIGHT_PIXELS_PER_BLOCK
        self.w = self.h = max(TILE, int(math.ceil(2.0 * radius / pixel)))
        half = 0.5 * self.w * pixel  # the raster covers the sphere's image, square pixels
        self.lens = np.array([0.5 * self.w / half, 0.5 * self.w - 0.5, 0.5 * self.h / half, 0.5 * self.h - 0.5])
        self.tiles_x = (self.w + TILE - 1) // TILE
        parts = max(1, min(get_num_threads(), len(blocks) // 4096))
        near, _ = project_blocks_parallel(blocks, shift, self.origin, f, r, u, half, half, self.w, self.h, parts)
        self.near = near.min(axis=0)
        self.margin = MARGIN + 1e-9 * (n + 2.0 * radius)

    @property
    def nbytes(self) -> int:
        """Bytes of the view's arrays: 8 a tile (``near``) and its few vectors."""
        return int(self.near.nbytes + self.origin.nbytes + self.f.nbytes + self.r.nbytes + self.u.nbytes
                   + self.lens.nbytes)

    def ends(self, origins, out=None):
        """Per ray from ``origins`` (grid space) along ``-f``: a t past any hit it can have,
        below 0 where none can be (see above). O(rays), one parallel pass; 8 bytes a ray."""
        o = np.ascontiguousarray(origins, np.float64)
        out = np.empty(o.shape[0]) if out is None else out
        with parallel_section():
            _light_ends(o, self.origin, self.f, self.r, self.u, self.lens, self.w, self.h, self.tiles_x,
                        self.near, self.margin, out)
        return out


@parallel_kernel
def _light_ends(o, origin, f, r, u, lens, w, h, tiles_x, near, margin, out):
    """out[i] = ``light_end`` of o[i]: depth(o[i]) - near[tile of o[i]'s pixel] + margin, -1
    where no block covers the tile, inf where o[i]'s pixel lies off the raster (no bound)."""
    for i in prange(o.shape[0]):
        out[i] = light_end(o[i, 0], o[i, 1], o[i, 2], origin, f, r, u, lens, w, h, tiles_x, near, margin)


@inline
def light_end(o0, o1, o2, origin, f, r, u, lens, w, h, tiles_x, near, margin):
    """The end of one shadow ray from (o0, o1, o2) in a light's view (``LightView.ends``'s
    value for it), for kernels that make the rays and their ends in one pass. O(1)."""
    p0 = o0 - origin[0]; p1 = o1 - origin[1]; p2 = o2 - origin[2]
    x = p0 * r[0] + p1 * r[1] + p2 * r[2]
    y = p0 * u[0] + p1 * u[1] + p2 * u[2]
    z = p0 * f[0] + p1 * f[1] + p2 * f[2]
    col = math.floor(x * lens[0] + lens[1] + 0.5)  # the nearest pixel centre
    row = math.floor(lens[3] - y * lens[2] + 0.5)
    if not (0.0 <= col < w and 0.0 <= row < h):
        return np.inf
    nr = near[(np.int64(row) // TILE) * tiles_x + np.int64(col) // TILE]
    return z - nr + margin if nr < np.inf else -1.0
