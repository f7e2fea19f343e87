"""The protocol every structure follows, the registry of structures, and the ray loop they share.

A structure is a few flat arrays with a small class around them. The class states what
``cast``, ``render``, the service and the bench use (:class:`Structure`), and registers
itself with :func:`register`; ``engine.build`` and every list of structures (the
service's schema, the bench, the tests) read the registry. A new structure is its module
plus its name in the import line of ``engine/structures/__init__.py``.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from .._numba import SHARE_PART, bit_length64, borrow, float_view, inline, inline_loop, local_buffer, take_run
from ..coarse import BLOCK_GRIDS, block_shift, occupied_blocks, skip_map
from ..contour import BYTES_PER_VOXEL, CONTOUR_FACE, slab, slab_entry
from ..normals import decode_all
from ..errors import StructureError
from ..grid import VoxelGrid, as_cells
from .bricks import walk_brick

MAX_DEPTH = 16   # deepest tree (k = 2 at 4096 needs 12): the fixed traversal stack's size
GROUP = 4        # tiles of a frame's coarse pass per parallel work item (2x2 tiles of 4x4 pixels)
CHUNK = 64       # rays per parallel work item; each item starts one traversal stack
TAKE = 4         # the fewest work items a thread takes at a time (``cast_chunks``)


# -- the ray loop every structure's cast kernel runs --------------------------------------

#: slots of a traversal stack: one node a depth, then the saved entry of the last ray
STACK_SLOTS = MAX_DEPTH + 5
#: entries of a lane's slab cache (``cached_slab``): a power of two
SLAB_SLOTS = 64
#: where the slab cache lies in a trace's ``stack`` buffer (after the traversal stack): its keys
#: (int64 slots), then its values (nx, ny, nz, lo, hi an entry, in slots read as float64)
SLAB_KEYS = STACK_SLOTS
SLAB_VALUES = SLAB_KEYS + SLAB_SLOTS
#: the int64 slots of the buffer ``cast_chunks`` gives a trace as its ``stack``
CHUNK_SLOTS = SLAB_VALUES + 5 * SLAB_SLOTS


@inline
def start_stack(stack):
    """Make ``stack`` (STACK_SLOTS int64, ``engine._numba.local_buffer``) a fresh traversal
    stack: node slots for every depth, then the saved entry of the last ray.

    Consecutive rays of a chunk (neighbouring pixels, or the AO rays of one pixel) start
    in the same or a neighbouring cell, so a ray resumes the previous ray's path from the
    root instead of descending again: slots [-4:-1] keep the previous ray's first cell and
    slot [-1] how deep the stack still holds that cell's path (-1: nothing kept).
    """
    stack[0] = 0          # the root (node 0 / the group at bit 0)
    stack[MAX_DEPTH + 4] = -1


@inline
def start_slab_cache(stack):
    """Make the slab cache of ``stack`` (CHUNK_SLOTS int64, ``local_buffer``) empty: no entry
    holds a voxel (-1 is no attribute)."""
    for i in range(SLAB_SLOTS):
        stack[SLAB_KEYS + i] = -1


@inline
def cached_slab(stack, codes, qs, a):
    """:func:`engine.contour.slab` (nx, ny, nz, lo, hi) of voxel ``a`` (its code ``codes[a]``,
    contour ``qs[2 a], qs[2 a + 1]``), from the slab cache in ``stack`` (its slots from
    SLAB_KEYS) when it holds it, else decoded and kept there. The cache is a lane's, direct
    mapped (entry a mod SLAB_SLOTS: voxels are numbered in Morton order, so the voxels a ray or
    its neighbours meet spread over the entries), for the whole cast call (the structure's
    arrays do not change during it): a value is the one ``slab`` computed for that very voxel,
    so every test is the uncached one bit for bit.

    Why: a contour ray tests 2.3-2.8 occupied cells where a voxel ray stops at one (bunny and
    teapot, 64^3-1024^3, 640x480, octree; menger 1.3-1.5), and each test decodes the normal (a
    square root and three divisions on one chain, two more loads) before its own two divisions.
    Neighbouring rays meet the same voxels: at 64^3 the hit voxel of 68-83 % of the rays was hit
    by an earlier ray of its chunk of 64 (bunny, both cameras), 13-47 % at 256^3, 0-21 % at
    1024^3. Measured side by side with the uncached test (640x480, CPU time, medians of 7,
    bunny, teapot and menger, octree and k3tree, both cameras; contour frame / voxel frame):
    shaded frames 1.30-1.73x -> 1.11-1.40x at 64^3 and 256^3, the same at 1024^3 (1.23-1.52x
    before and after), where a test's cost is the load of the voxel's code and contour, which
    waits on the voxel's index, and not the decode (with every contour the whole box, one test
    a ray: +17-58 % on a coarse voxel cast at 1024^3, +5-9 % at 64^3-256^3).
    O(1): one compare, five loads on a hit; a decode and six stores on a miss."""
    vals = float_view(stack)
    i = a & (SLAB_SLOTS - 1)
    j = SLAB_VALUES + 5 * i
    if stack[SLAB_KEYS + i] == a:
        return vals[j], vals[j + 1], vals[j + 2], vals[j + 3], vals[j + 4]
    nx, ny, nz, lo, hi = slab(codes[a], qs[2 * a], qs[2 * a + 1])
    stack[SLAB_KEYS + i] = a
    vals[j] = nx; vals[j + 1] = ny; vals[j + 2] = nz; vals[j + 3] = lo; vals[j + 4] = hi
    return nx, ny, nz, lo, hi


#: the contours a trace gets for the voxel surface (never read)
_NO_CONTOURS = np.zeros(0, np.uint8)

#: no tile order: rays in chunks of CHUNK in their own order, each from t = 0, no skip of
#: empty blocks (an empty skip map)
NO_TILES = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64), np.zeros(0, np.float64),
            np.zeros(0, np.int64), np.zeros(0, np.int32), np.zeros(0, np.int64), 2, 0)


@inline_loop
def cast_chunks(trace, data, n, org, dirs, exclusive, tmax, tiles,
                out_t, out_v, out_j, out_a, out_f, taken):
    """The loop of every cast kernel: chunks of rays, one traversal stack per chunk, taken from
    the work counter ``taken`` that the threads of one launch share (``run_lanes``).

    ``trace(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack)`` is the
    structure's per-ray traversal and returns (t, x, y, z, attribute, jumps, face). It gets
    ``data`` through ``engine._numba.borrow`` (each array a raw pointer: no reference
    counting a ray, see there) and ``stack``, a pointer to CHUNK_SLOTS int64 on the native
    stack: the chunk's traversal stack (its first STACK_SLOTS, ``start_stack``), then the
    lane's slab cache (``cached_slab``, what ``surface_hit`` reads a contour from: emptied once
    a call, as its entries hold for the whole call). Inlined
    into each structure's own serial ``kernel``, which ``engine._numba.run_lanes`` runs on
    every thread at once, so that kernel's signature is arrays and scalars only (cacheable),
    while the loop is written once. ``org`` may be one (1, 3)
    origin shared by all rays (a camera's), ``tmax`` one value or one per ray.

    ``tiles`` = (order, bounds, tmin, tfar, *skip map) from a frame's coarse pass
    (``engine.coarse``): tile c is the rays order[bounds[c]:bounds[c+1]], none of
    which can hit anything before tmin[c] (inf: the whole tile misses, nothing is traced)
    nor after tfar[c] (so a ray stops there); GROUP consecutive tiles make one chunk (one
    stack). The skip map (``engine.coarse.skip_map``) is what the trees' traces use to
    skip each ray on to its first occupied block (``skip_empty_blocks``). A
    ray started late whose very first cell is a hit, with its entry face unknown (-1), is
    traced again from 0, so a start that was not conservative enough could never change an
    answer (with contours a late start's first occupied cell is such a hit whatever its slab,
    which may lie before the start: ``surface_hit``). ``NO_TILES``: CHUNK rays a chunk in
    their own order, from t = 0. A hit whose time overflows to inf (a tiny direction from
    far away) is written as the miss it looks like.

    Work sharing: each thread takes the chunks from one atomic counter (``take_run``), the
    next max(TAKE, left / SHARE_PART) chunks at a time, in image order, until none are left.
    So a thread works on runs of neighbouring chunks, whose data stays in its own cache, and
    the runs shorten towards the end, so that no thread waits for another. (The threads were
    a prange's lanes until its parallel lowering's compile time was measured: ``run_lanes``.)
    A prange's own split is static halves of its range on this machine's layers (omp,
    workqueue), ``numba.set_parallel_chunksize`` notwithstanding: a frame whose costly rays
    lie in one half ran at 1.5-1.7x one thread's speed on two. Measured against it (bunny,
    640x480, the framing camera and 3 thesis poses, 2 threads, both in one process): casts
    1.08-1.23x faster for the framing camera and 1.10-1.12x for the pose with its costly
    rays in one half, 0.95-1.08x on the two balanced poses, at 256^3-1024^3; walks (no
    coarse pass) 1.01-1.28x at 128^3 and 512^3. Shares of 1 / 4, 1 / 8 or 1 / 32 of what is
    left took 2-5 % longer over all those casts, 1 / 64 7 %, and 4 chunks at a time
    throughout (no runs: the threads on neighbouring chunks and cache lines) was slower
    than the halves. Results do not depend on who takes a chunk: each has its own stack.
    """
    per_ray = tmax.shape[0] > 1
    shared_origin = org.shape[0] == 1
    order, bounds, chunk_tmin, chunk_tfar = tiles[0], tiles[1], tiles[2], tiles[3]
    tiled = bounds.shape[0] > 0
    m = dirs.shape[0]
    ntiles = bounds.shape[0] - 1
    chunks = (ntiles + GROUP - 1) // GROUP if tiled else (m + CHUNK - 1) // CHUNK
    end = 0  # where this lane's last run ended
    stack = local_buffer(CHUNK_SLOTS)  # a walk without a stack (the dense array) ignores it
    start_slab_cache(stack)
    while True:
        first, end = take_run(taken, chunks, TAKE, SHARE_PART, end)
        if first >= end:  # none left
            break
        for chunk in range(first, end):
            view = borrow(data)
            start_stack(stack)
            g0 = chunk * GROUP if tiled else chunk
            g1 = min(ntiles, g0 + GROUP) if tiled else chunk + 1
            for g in range(g0, g1):
                lo = bounds[g] if tiled else chunk * CHUNK
                hi = bounds[g + 1] if tiled else min(m, (chunk + 1) * CHUNK)
                t0 = chunk_tmin[g] if tiled else 0.0
                far = chunk_tfar[g] if tiled else np.inf
                for k in range(lo, hi):
                    r = order[k] if tiled else k
                    if t0 == np.inf:  # the coarse pass found nothing in this tile
                        out_t[r] = np.inf
                        out_v[r, 0] = -1; out_v[r, 1] = -1; out_v[r, 2] = -1
                        out_j[r] = 0; out_a[r] = -1; out_f[r] = -1
                        continue
                    tm = min(tmax[r] if per_ray else tmax[0], far)
                    q = 0 if shared_origin else r
                    start = t0
                    while True:  # one call site: the trace is inlined, a second would double its code
                        t, x, y, z, a, j, f = trace(view, n, org[q, 0], org[q, 1], org[q, 2],
                                                    dirs[r, 0], dirs[r, 1], dirs[r, 2], exclusive, start, tm, stack)
                        if not (start > 0.0 and f == -1 and t < np.inf):
                            break
                        start = 0.0  # started late in the very voxel it hits: trace it again from 0
                    if t == np.inf:  # a hit too far for a double (tiny direction, far origin) is a miss
                        x = -1; y = -1; z = -1; a = -1; f = -1
                    out_t[r] = t
                    out_v[r, 0] = x; out_v[r, 1] = y; out_v[r, 2] = z
                    out_j[r] = j; out_a[r] = a; out_f[r] = f


@inline
def surface_hit(contour, codes, qs, stack, a, ox, oy, oz, dx, dy, dz, ix, iy, iz, t, tbx, tby, tbz, face, tmin,
                tmax):
    """(hit, t, later) at occupied voxel (ix, iy, iz), attribute ``a``, entered at t (scaled
    units, the cell's exit times tbx, tby, tbz): what every structure's trace asks where it
    finds an occupied cell. ``contour`` False (the voxel surface): a hit at t, always.
    ``contour`` True: the ray hits where it enters box ∩ slab (``engine.contour.contour_entry``
    on the voxel's code ``codes[a]`` and contour ``qs[2 a], qs[2 a + 1]``, its slab read through
    the lane's cache in ``stack``: ``cached_slab``), at that time if it is
    before ``tmax``; ``later`` says it is after the box's entry (the face is then the contour
    plane's, ``CONTOUR_FACE`` + the box's). A miss (False): the walk goes on to the next cell.

    A ray started late (``tmin`` > 0, a frame's coarse pass) in this very voxel (face -1) is a
    hit at t whatever its slab, so that ``cast_chunks`` traces it again from 0: the late start
    may have cut off the part of the voxel where its slab was. O(1)."""
    if not contour or (face == -1 and tmin > 0.0):
        return True, t, False
    t_out = min(tbx, tby, tbz)
    nx, ny, nz, lo, hi = cached_slab(stack, codes, qs, a)
    ok, tc, later = slab_entry(nx, ny, nz, lo, hi, ox, oy, oz, dx, dy, dz, ix, iy, iz, t, t_out)
    return ok and tc < tmax, tc, later


@inline
def brick_surface(word, octants, lbytes, lbyte0, fetched, ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz,
                  tbx, tby, tbz, t, face, tmax, n, jumps, layout, skip, voxel_of, where, contour, codes, qs,
                  stack, tmin):
    """The walk through one brick (``engine.structures.bricks.walk_brick``, its arguments up to
    ``skip``) to the first occupied cell that is a hit on the surface (``surface_hit``): an
    occupied cell whose contour the ray misses is left as an empty cell is, and the walk goes
    on from it. The octree's and the k^3-tree's traces share it; ``voxel_of(where, word,
    octants, lbyte0, bit)`` is the structure's attribute of the occupied cell at brick bit
    ``bit`` (its own arrays in ``where``), asked only of the cells the walk stops at.

    Returns (state, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, jumps, hit, tc, later, a):
    ``walk_brick``'s state (1: at an occupied cell, then ``hit`` says whether it is the
    surface's, at ``tc``, voxel ``a``; 0: the ray left the brick; -1: it is done), its cell and
    times. O(cells crossed) and a surface test an occupied cell met."""
    while True:
        state, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, bit, jumps = walk_brick(
            word, octants, lbytes, lbyte0, fetched, ox, oy, oz, dx, dy, dz, vx, vy, vz,
            ix, iy, iz, tbx, tby, tbz, t, face, tmax, n, jumps, layout, skip)
        if state != 1:
            return state, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, jumps, False, t, False, np.int64(-1)
        a = np.int64(voxel_of(where, word, octants, lbyte0, bit))
        hit, tc, later = surface_hit(contour, codes, qs, stack, a, ox, oy, oz, dx, dy, dz, ix, iy, iz,
                                     t, tbx, tby, tbz, face, tmin, tmax)
        if hit:
            return state, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, jumps, True, tc, later, a
        skip = True  # walk_brick gets the word it first got: bytes it reads lazily are read again


@inline
def contour_face(face, later):
    """The face a hit reports: the box's (-1..2), or ``CONTOUR_FACE`` + the box's when the
    ray entered the voxel's contour slab after its box (``surface_hit``'s ``later``)."""
    return face + CONTOUR_FACE if later else face


@inline
def resume_depth(stack, ix, iy, iz, depth, kbits):
    """Deepest stack level valid for a ray starting in cell (ix, iy, iz)."""
    kept = stack[MAX_DEPTH + 4]
    if kept < 0:
        return 0
    hb = bit_length64((ix ^ stack[MAX_DEPTH + 1]) | (iy ^ stack[MAX_DEPTH + 2])
                      | (iz ^ stack[MAX_DEPTH + 3]))
    return min(kept, depth - ((hb + kbits - 1) >> (kbits - 1)))  # kbits is 1 or 2


@inline
def keep_entry(stack, ix, iy, iz, valid_depth):
    stack[MAX_DEPTH + 1] = ix
    stack[MAX_DEPTH + 2] = iy
    stack[MAX_DEPTH + 3] = iz
    stack[MAX_DEPTH + 4] = valid_depth


def contour_bytes(grid: VoxelGrid) -> int:
    """Bytes a structure built from ``grid`` keeps for its contours (``estimate_bytes``)."""
    return BYTES_PER_VOXEL * len(grid) if grid.contours is not None else 0


# -- the protocol ----------------------------------------------------------------------------

class Structure(ABC):
    """What every structure provides, and what ``cast``, ``render`` and the bench use.

    A subclass sets ``kind`` (its name in ``engine.build``), optionally ``variants`` (named
    option sets the bench and tests run, e.g. the k3tree with k = 4) and implements:

    - ``estimate_bytes(grid, **options)`` (classmethod): the bytes a build would take,
      without building (``build(max_bytes=)`` refuses with it before allocating);
    - ``trace(org, dirs, exclusive, tmax, hits, tiles)``: first hits of rays already in grid
      coordinates, written into ``hits`` (an ``engine.Hits``); ``org`` may be one shared
      (1, 3) origin, ``tmax`` (1,) or one per ray, ``exclusive`` starts each ray just
      after its origin, ``tiles`` orders the rays by tile and starts them late (see
      ``cast_chunks``; a ray no tile lists is not traced and keeps what ``hits`` holds: a
      frame lists only the rays of the tiles its coarse pass keeps, the others' directions
      never made). Must give the t and voxel of the exact DDA (``engine.dda``);
    - ``normal_codes``: (voxels,) uint32 unit normals (``engine.normals``: octahedral, 4 bytes
      a voxel) indexed by ``hits.attribute``; ``normals`` decodes them all; the grid's
      contours, when it has them, in the same order (``_keep_contours``, ``contours``), which
      a trace with ``contour=True`` tests at each occupied cell (``surface_hit``);
    - ``_memory_bytes`` (occupancy and navigation), ``_attribute_bytes`` (normals and what
      maps a hit to them; not the contours, which this class counts apart), ``_internal_nodes``,
      ``_levels`` and ``_contains`` (int64 (m, 3) cells inside the grid -> bool) for
      ``stats()`` and ``contains()``.
    """

    kind: ClassVar[str] = "structure"
    #: whether the structure skips empty space; a frame's coarse pass (start distances per
    #: tile) is empty-space skipping, so a baseline without it (the dense array) opts out
    skips_empty_space: ClassVar[bool] = True
    #: variant name -> build options; None means one variant named ``kind`` with no options
    variants: ClassVar[dict[str, dict] | None] = None

    def __init__(self, grid: VoxelGrid):
        self.grid = grid
        self.resolution = grid.resolution
        self.build_seconds = 0.0

    @classmethod
    def check_options(cls, **options) -> None:
        if options:
            raise StructureError(f"{cls.kind} takes no options, got {sorted(options)}")

    @classmethod
    @abstractmethod
    def estimate_bytes(cls, grid: VoxelGrid, **options) -> int:
        """Bytes (occupancy + navigation + attributes) the structure would take."""

    @abstractmethod
    def trace(self, org: np.ndarray, dirs: np.ndarray, exclusive: bool, tmax: np.ndarray, hits,
              tiles=NO_TILES, contour: bool = False) -> None:
        """Fill ``hits`` with the first hit of each grid-space ray (see the class docstring);
        ``tiles`` is a frame's coarse pass (see ``cast_chunks``); ``contour`` the contour
        surface (``surface_hit``; only asked of a structure with ``contours``)."""

    @property
    @abstractmethod
    def normal_codes(self) -> np.ndarray:
        """(voxels,) uint32 encoded normals (``engine.normals``) in the order of ``Hits.attribute``."""

    @property
    def contours(self) -> np.ndarray | None:
        """(voxels, 2) uint8 contours (``engine.contour``) in the order of ``Hits.attribute``, the
        order of ``normal_codes`` (2 bytes a voxel, counted in ``nbytes`` and ``stats()``'s
        ``contour_bytes``, apart from ``attribute_bytes``: the thesis's normals), or None for a
        structure built from a grid without them (``surface="contour"`` then refuses)."""
        return self.__dict__.get("_contours")

    def _contour_bytes(self) -> int:
        c = self.contours
        return 0 if c is None else int(c.nbytes)

    def _keep_contours(self, order=None) -> None:
        """Keep the grid's contours (if any) in the attribute order: the grid's own, or
        ``grid.contours[order]`` where the normals are ``grid.normals[order]``. O(voxels)."""
        c = self.grid.contours
        self._contours = None if c is None else np.ascontiguousarray(c if order is None else c[order])

    def _surface_args(self, contour: bool):
        """(codes, contours as one flat uint8 array, contour) for a trace's data: the surface's
        arrays a trace reads at each occupied cell (``surface_hit``); without ``contour`` an empty
        contour array, never read (one kernel signature for both surfaces)."""
        c = self.contours
        if not contour or c is None:
            return self.normal_codes, _NO_CONTOURS, False
        return self.normal_codes, c.reshape(-1), True

    @property
    def normals(self) -> np.ndarray:
        """(voxels, 3) float32 normals in the order of ``Hits.attribute``, decoded from
        ``normal_codes`` on each call: O(voxels) time and 12 bytes a voxel."""
        return decode_all(self.normal_codes)

    @abstractmethod
    def _memory_bytes(self) -> int: ...

    @abstractmethod
    def _attribute_bytes(self) -> int: ...

    @abstractmethod
    def _internal_nodes(self) -> int: ...

    @abstractmethod
    def _levels(self) -> int: ...

    @abstractmethod
    def _contains(self, coords: np.ndarray) -> np.ndarray: ...

    @property
    def voxels(self) -> int:
        return len(self.grid)

    def coarse_blocks(self, side: int = 128):
        """(occupied blocks of a grid of at most side^3 blocks, log2 of their side): what a
        frame's coarse pass projects (``engine.coarse``). Built on first use of each block
        size (sides that give the same block size, as every side >= N does, share one
        array), O(voxels); 12 bytes a block (its coordinates, its occupied children and
        theirs)."""
        built = self.__dict__.setdefault("_coarse", {})
        shift = block_shift(self.resolution, side)
        if shift not in built:
            built[shift] = occupied_blocks(self.grid, side)
        return built[shift]

    def prepare_frames(self) -> "Structure":
        """Build now what a frame's coarse pass builds on first use: the occupied blocks of
        every grid in ``engine.coarse.BLOCK_GRIDS`` and the skip map, so that ``nbytes``
        counts them from here on (a cache sizes an entry when it stores it). O(voxels) time;
        12 bytes an occupied block of each grid plus the map (the bunny: 1.03 MB at 512^3,
        1.71 MB at 1024^3); nothing for a structure that does not skip empty space (the dense
        array). Returns the structure."""
        if self.skips_empty_space:
            for side in BLOCK_GRIDS:
                self.coarse_blocks(side)
            self.skip_map  # noqa: B018  (built on first use)
        return self

    @property
    def skip_map(self):
        """The two-level occupancy each ray of a frame skips through (``engine.coarse.skip_map``),
        built on first use, O(voxels); 8 bytes an occupied top block and 1.5 bits a top block."""
        if "_skip" not in self.__dict__:
            self.__dict__["_skip"] = skip_map(self.grid)
        return self.__dict__["_skip"]

    @property
    def nbytes(self) -> int:
        """Bytes of the structure's own arrays (memory + attributes + contours + the coarse
        pass's blocks and skip map once built, and the light views a sun's shadows keep on it:
        ``engine.coarse.light_views_bytes`` bounds those), not the grid it keeps."""
        coarse = sum(blocks.nbytes for blocks, _ in self.__dict__.get("_coarse", {}).values())
        coarse += sum(a.nbytes for a in self.__dict__.get("_skip", ())[:3])
        coarse += sum(view.nbytes for view in list(self.__dict__.get("_light_views", {}).values()))
        return int(self._memory_bytes() + self._attribute_bytes() + self._contour_bytes() + coarse)

    def contains(self, coords) -> np.ndarray:
        """Membership of integer cells (cells outside [0, N) are simply not contained)."""
        c = as_cells(coords)
        n = self.resolution
        ok = np.all((c >= 0) & (c < n), axis=1)
        out = np.zeros(len(c), dtype=bool)
        if ok.any():
            out[ok] = self._contains(np.ascontiguousarray(c[ok]))
        return out

    def stats(self) -> dict:
        """Memory and shape of the structure: ``memory_bytes`` (occupancy and navigation),
        ``attribute_bytes`` (the normals and what maps a hit to them, as the thesis's table has
        them), ``contour_bytes`` (the contours, 2 bytes a voxel, 0 for a structure built without
        them: a level's), the node counts and the dimensionality (whose cost is
        ``VoxelGrid.node_counts``'s)."""
        mem = int(self._memory_bytes())
        dims = self.grid.dimensionality()
        m = self.voxels
        return {
            "structure": self.kind,
            "resolution": self.resolution,
            "voxels": m,
            "memory_bytes": mem,
            "attribute_bytes": int(self._attribute_bytes()),
            "contour_bytes": int(self._contour_bytes()),
            "internal_nodes": int(self._internal_nodes()),
            "levels": int(self._levels()),
            "dimensionality": dims,
            "dimensionality_mean": float(np.mean(dims)) if dims else 0.0,
            "bits_per_voxel": (8.0 * mem / m) if m else 0.0,
            "build_seconds": float(self.build_seconds),
            **self._extra_stats(),
        }

    def _extra_stats(self) -> dict:
        return {}

    def build_options(self) -> dict:
        """The options ``engine.build`` took for this structure (k3tree: ``k``)."""
        return {}

    def level(self, resolution: int, max_bytes: int | None = None) -> "Structure":
        """This structure at the coarser ``resolution`` r (a power of two, at most this one's):
        the tree cut at the depth of r, its nodes there the leaves, with the exact normals of
        the coarse cells, from this structure's grid (``VoxelGrid.coarsen``: it needs the
        grid's triangle pairs) and no new voxelization. Frame for frame (t, voxel, face) the
        structure a fresh ``build(voxelize(mesh, r))`` gives, through the same trace kernel;
        r equal to this resolution is this structure. ``max_bytes`` as in ``engine.build``.

        The level shares no array with this structure (nor its grid with this grid): its
        leaves' bits, rank directories, bricks and top table are those of the cut, new, and
        only a tree's upper bits could have been shared (a k^3-tree's T up to the cut), for
        a build that takes milliseconds at the resolutions a level serves. So each keeps
        and counts (``nbytes``) only its own memory. Cost: ``coarsen`` plus a build at r,
        O(m log m) in this grid's m cells.
        """
        from . import build  # the registry's build: options checked, max_bytes, build_seconds
        if int(resolution) == self.resolution and resolution == self.resolution:
            return self
        return build(self.grid.coarsen(resolution), self.kind, max_bytes=max_bytes, **self.build_options())

    def __repr__(self) -> str:
        return f"<{type(self).__name__} resolution={self.resolution} voxels={self.voxels}>"


# -- the registry ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Variant:
    """A structure with fixed build options, as the bench, the tests and the docs list them."""

    name: str            # e.g. "k3tree-k4"
    kind: str            # the name engine.build takes, e.g. "k3tree"
    options: dict = field(default_factory=dict)

    def build(self, grid: VoxelGrid, **kw) -> Structure:
        from . import build
        return build(grid, self.kind, **self.options, **kw)


_KINDS: dict[str, type[Structure]] = {}
_VARIANTS: dict[str, Variant] = {}
#: kind -> structure class, in registration order (read-only view of the registry)
KINDS = MappingProxyType(_KINDS)


def register(cls: type[Structure]) -> type[Structure]:
    """Add a structure class to the registry (usable as a class decorator). O(1)."""
    if not (isinstance(cls, type) and issubclass(cls, Structure)):
        raise StructureError(f"register needs a Structure subclass, got {cls!r}")
    kind = cls.kind
    if not kind or kind == Structure.kind or not kind.isidentifier():
        raise StructureError(f"a structure needs a kind that is a plain name, got {kind!r}")
    if kind in _KINDS and _KINDS[kind] is not cls:
        raise StructureError(f"a structure of kind {kind!r} is registered already")
    variants = cls.variants if cls.variants is not None else {kind: {}}
    for name, options in variants.items():
        cls.check_options(**options)
        if name in _VARIANTS and _VARIANTS[name].kind != kind:
            raise StructureError(f"variant {name!r} is registered already")
    _KINDS[kind] = cls
    for name, options in variants.items():
        _VARIANTS[name] = Variant(name, kind, dict(options))
    return cls


def unregister(kind: str) -> None:
    """Remove a kind and its variants (tests that register a toy structure clean up)."""
    _KINDS.pop(kind, None)
    for name in [n for n, v in _VARIANTS.items() if v.kind == kind]:
        del _VARIANTS[name]


def structure_class(kind) -> type[Structure]:
    try:
        return _KINDS[kind]
    except (KeyError, TypeError):
        raise StructureError(f"unknown structure {kind!r}; choose one of {', '.join(_KINDS)}") from None


def variants() -> tuple[Variant, ...]:
    """Every registered variant, kinds in registration order (array, octree, k3tree, k3tree-k4)."""
    return tuple(_VARIANTS.values())


def variant(name: str) -> Variant:
    try:
        return _VARIANTS[name]
    except (KeyError, TypeError):
        raise StructureError(f"unknown structure variant {name!r}; choose one of {', '.join(_VARIANTS)}") from None
