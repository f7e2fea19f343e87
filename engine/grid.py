"""VoxelGrid: the voxel set every structure is built from.

A grid is a sorted array of unique integer cells plus the map to world space: cell
(i, j, k) is the box ``origin + voxel_size * [i, i+1) x [j, j+1) x [k, k+1)``. Cells are
kept sorted by their linear key ``(i*N + j)*N + k`` so that equal sets compare equal and
lookups are binary searches. Cost: 12 bytes a voxel for coords, 12 for normals, 2 for the
optional contours (``engine.contour``) and, in a grid that keeps its triangle sets
(``voxelize(..., keep_pairs=True)``), 4 bytes a (cell, triangle) pair, 8 a cell and 32 a
triangle for them.

Levels. ``voxelize`` lays every resolution of a mesh over the same cube and a parent's
closed box meets a triangle iff one of its children's does, so the cells at N / 2^s are the
cells at N shifted right by s, and the triangles meeting a coarse cell are the union of its
children's. A voxel's normal is the area-weighted mean over the *distinct* triangles meeting
it, so the coarse normals cannot come from the children's normals (a triangle across
children would count once a child); :meth:`VoxelGrid.coarsen` takes them from the pairs, in
the order a voxelization sums them, so a coarsened grid is byte for byte
``voxelize(mesh, r)``. (A triangle's unit normal and its area at N are those at r times an
exact power of two: the mesh is scaled by r / extent, a power of two times 1 / extent.)
"""
from __future__ import annotations

import time

import numpy as np

from ._numba import SHARE_PART, kernel, run_lanes, take_run
from .errors import GridError
from .morton import level_codes, morton_codes, tree_depth

MAX_RESOLUTION = 4096


def check_resolution(resolution) -> int:
    try:
        n = int(resolution)
    except (TypeError, ValueError):
        raise GridError(f"resolution must be a power of two, got {resolution!r}") from None
    if n != resolution or n < 1 or n > MAX_RESOLUTION or n & (n - 1):
        raise GridError(f"resolution must be a power of two between 1 and {MAX_RESOLUTION}, "
                        f"got {resolution!r}")
    return n


def as_cells(coords) -> np.ndarray:
    """``coords`` as a C-contiguous int64 (m, 3) array of integer cells (one cell may be a (3,)).

    Raises GridError for another shape or non-integer values; the range is the caller's check.
    """
    c = np.asarray(coords)
    if c.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if c.ndim == 1 and c.shape[0] == 3:
        c = c[None, :]
    if c.ndim != 2 or c.shape[1] != 3:
        raise GridError(f"coords must have shape (m, 3), got {c.shape}")
    if not np.issubdtype(c.dtype, np.integer):
        if not np.issubdtype(c.dtype, np.number) or not np.all(np.isfinite(c)) or np.any(c != np.round(c)):
            raise GridError("coords must be integers")
    return np.ascontiguousarray(c, dtype=np.int64)


def linear_keys(coords: np.ndarray, n: int) -> np.ndarray:
    c = coords.astype(np.int64)
    return (c[:, 0] * n + c[:, 1]) * n + c[:, 2]


class TrianglePairs:
    """The triangles meeting each cell of a grid: cell g's are ``tri_ids[starts[g]:starts[g+1]]``,
    ascending, each once; ``tri_unit`` (T, 3) and ``tri_area`` (T,) float64 are every
    triangle's unit normal and area in the grid's coordinates (what the normals are
    computed from). Read-only once made. Cost: 8 bytes a cell, 4 a pair, 32 a triangle."""

    def __init__(self, starts, tri_ids, tri_unit, tri_area):
        self.starts = np.ascontiguousarray(starts, dtype=np.int64)
        self.tri_ids = np.ascontiguousarray(tri_ids, dtype=np.int32)
        self.tri_unit = np.ascontiguousarray(tri_unit, dtype=np.float64)
        self.tri_area = np.ascontiguousarray(tri_area, dtype=np.float64)
        for a in (self.starts, self.tri_ids, self.tri_unit, self.tri_area):
            a.flags.writeable = False

    @property
    def nbytes(self) -> int:
        return int(self.starts.nbytes + self.tri_ids.nbytes + self.tri_unit.nbytes + self.tri_area.nbytes)

    def check(self, cells: int) -> None:
        """A :class:`GridError` unless these are well-formed pairs of ``cells`` cells. O(pairs)."""
        s, t, u, a = self.starts, self.tri_ids, self.tri_unit, self.tri_area
        tris = len(a)
        if s.shape != (cells + 1,) or s[0] != 0 or s[-1] != len(t) or t.ndim != 1 or np.any(np.diff(s) < 1):
            raise GridError("the grid's triangle pairs do not match its cells")
        if u.shape != (tris, 3) or a.shape != (tris,) or not (np.isfinite(u).all() and np.isfinite(a).all()):
            raise GridError(f"the grid's triangle normals and areas must be ({tris}, 3) and ({tris},) finite values")
        if len(t) and (t.min() < 0 or t.max() >= tris):
            raise GridError("the grid's triangle pairs name triangles it does not have")
        rising = np.diff(t.astype(np.int64)) > 0
        rising[s[1:-1] - 1] = True  # a new cell may start lower
        if not rising.all():
            raise GridError("each cell's triangles must be ascending and distinct")


@kernel
def _merge_children(order, groups, starts, tri_ids, out_starts, out_ids, counts, taken):
    """Coarse cell c's triangles: the sorted union of its children's, the children being the
    fine cells ``order[groups[c]:groups[c+1]]``, written from ``out_starts[c]`` (the children's
    pair count before c: an upper bound), their distinct count in ``counts[c]``. Coarse cells
    in parallel; a cell's few triangles sorted in place (insertion), many by ``np.sort``.
    O(pairs log(pairs of a cell)). Run by ``run_lanes``, each lane taking runs of coarse cells
    (``take_run``), where it was a prange (1.6 s of cold compile, a fraction of it now)."""
    cells = groups.shape[0] - 1
    end = 0
    while True:
        first, end = take_run(taken, cells, 1024, SHARE_PART, end)
        if first >= end:
            break
        for c in range(first, end):
            at = out_starts[c]
            k = at
            for j in range(groups[c], groups[c + 1]):
                g = order[j]
                for p in range(starts[g], starts[g + 1]):
                    out_ids[k] = tri_ids[p]
                    k += 1
            if k - at > 32:
                # element by element: a slice assignment checks the shapes with a formatted
                # error message, whose string kernels cost 1.5 s of cold compile
                srt = np.sort(out_ids[at:k])
                for i in range(k - at):
                    out_ids[at + i] = srt[i]
            else:
                for i in range(at + 1, k):
                    v = out_ids[i]
                    q = i - 1
                    while q >= at and out_ids[q] > v:
                        out_ids[q + 1] = out_ids[q]
                        q -= 1
                    out_ids[q + 1] = v
            w = at
            for i in range(at, k):
                if i == at or out_ids[i] != out_ids[i - 1]:
                    out_ids[w] = out_ids[i]
                    w += 1
            counts[c] = w - at


@kernel
def _bucket_order(keys, cells):
    """The stable order that sorts ``keys`` (each in [0, cells)): a counting sort, O(m + cells)."""
    first = np.zeros(cells + 1, np.int64)
    for i in range(keys.shape[0]):
        first[keys[i] + 1] += 1
    for c in range(cells):
        first[c + 1] += first[c]
    order = np.empty(keys.shape[0], np.int64)
    for i in range(keys.shape[0]):
        order[first[keys[i]]] = i
        first[keys[i]] += 1
    return order


class VoxelGrid:
    """Unique occupied cells of an N^3 grid (N a power of two) with per-voxel unit normals."""

    def __init__(self, coords, resolution, origin=(0.0, 0.0, 0.0), voxel_size=1.0, normals=None,
                 _sorted=False, contours=None):
        n = check_resolution(resolution)
        coords = np.asarray(coords)
        if coords.ndim != 2 and coords.size:  # a grid takes (m, 3) only, not one bare cell
            raise GridError(f"coords must have shape (m, 3), got {coords.shape}")
        coords = as_cells(coords)
        if coords.size and (coords.min() < 0 or coords.max() >= n):
            raise GridError(f"coords must lie in [0, {n}), got values in "
                            f"[{coords.min()}, {coords.max()}]")
        coords = coords.astype(np.int32)
        origin = np.asarray(origin, dtype=np.float64).reshape(3)
        voxel_size = float(voxel_size)
        if not np.all(np.isfinite(origin)) or not np.isfinite(voxel_size) or voxel_size <= 0:
            raise GridError("origin must be finite and voxel_size finite and positive")
        if normals is not None:
            normals = np.asarray(normals, dtype=np.float32)
            if normals.shape != coords.shape:
                raise GridError(f"normals must have shape {coords.shape}, got {normals.shape}")
        if contours is not None:  # (m, 2) uint8, valid for these normals (engine.contour)
            from .contour import check_contours
            contours = check_contours(contours, len(coords))
        if not _sorted:
            keys = linear_keys(coords, n)
            keys, first = np.unique(keys, return_index=True)
            coords = coords[first]
            if normals is not None:
                normals = normals[first]
            if contours is not None:
                contours = contours[first]
        if normals is None:
            normals = np.zeros(coords.shape, dtype=np.float32)
        self.coords = np.ascontiguousarray(coords)
        self.normals = np.ascontiguousarray(normals)
        self.contours = None if contours is None else np.ascontiguousarray(contours)
        self.resolution = n
        self.origin = origin
        self.voxel_size = voxel_size
        self.voxelize_seconds = 0.0
        #: each cell's triangles (:class:`TrianglePairs`) when voxelize kept them, else None
        self.pairs: TrianglePairs | None = None

    @classmethod
    def from_coords(cls, coords, resolution) -> "VoxelGrid":
        """A grid in its own coordinates (origin 0, voxel_size 1) from integer cells."""
        return cls(coords, resolution)

    def __len__(self) -> int:
        return int(self.coords.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays the grid holds: cells, normals and, when kept, its contours and
        triangle pairs."""
        pairs = self.pairs.nbytes if self.pairs is not None else 0
        contours = self.contours.nbytes if self.contours is not None else 0
        return int(self.coords.nbytes + self.normals.nbytes + pairs + contours)

    def coarsen(self, resolution: int, keep_pairs: bool = False) -> "VoxelGrid":
        """The grid at ``resolution`` r (a power of two, at most this one's) over the same cube:
        cell for cell, normal for normal what ``voxelize(mesh, r)`` gives, with no new
        voxelization (see the module docstring). Needs the grid's triangle pairs
        (``voxelize(..., keep_pairs=True)``); r equal to this resolution is this grid.
        ``keep_pairs`` gives the coarse grid pairs of its own (with a copy of the triangles'
        normals and areas, 32 bytes a triangle), so that it can be coarsened in turn, at the
        cost of its cells rather than this grid's. Either way the coarse grid shares no array
        with this one, so each one's ``nbytes`` is exactly the memory it keeps alive.

        Cost: O(m) to order the m cells by coarse key (a counting sort where the coarse grid
        has at most about 2m cells, else O(m log m), a sort) plus O(P log p) for the P pairs
        merged (p a coarse cell's, in parallel), one pass of the normals over them; memory
        about 24 bytes a cell and 8 a pair while it runs. So it costs this grid's size, not
        r's: measured (2 shared cores, best of 3), bunny 512^3 -> 256^3 116 ms against 255 ms
        for ``voxelize(mesh, 256)``, menger 256^3 -> 128^3 147 ms against 419 ms, but about
        110 ms (bunny) and 250 ms (menger) to any r down to 16, where a voxelization at r takes
        70-160 ms: coarsen from the nearest finer grid that keeps its pairs.
        """
        try:
            r = check_resolution(resolution)
        except GridError:
            raise GridError(f"coarsen needs a power of two between 1 and {self.resolution}, got {resolution!r}") from None
        n = self.resolution
        if r > n:
            raise GridError(f"coarsen needs a resolution at most the grid's {n}, got {r}")
        if r == n:
            return self
        if self.pairs is None:
            raise GridError("this grid keeps no triangle pairs to coarsen from: voxelize it with keep_pairs=True")
        from .voxelize import keys_to_coords, pair_normals  # voxelize imports this module
        shift = (n // r).bit_length() - 1
        t0 = time.perf_counter()
        coarse_keys = linear_keys(self.coords >> shift, r)
        m = len(coarse_keys)
        if r ** 3 <= 2 * m + 4096:  # a coarse grid no larger than its cells: counted, not sorted
            order = _bucket_order(coarse_keys, r ** 3)
        else:
            order = np.argsort(coarse_keys, kind="stable")
        sorted_keys = coarse_keys[order]
        first = np.ones(m, dtype=bool)
        if m:
            np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
        heads = np.flatnonzero(first)
        groups = np.append(heads, m).astype(np.int64)
        p = self.pairs
        child_pairs = np.diff(p.starts)[order]
        bound = np.zeros(len(heads) + 1, dtype=np.int64)
        np.cumsum(np.add.reduceat(child_pairs, heads) if m else child_pairs, out=bound[1:])
        merged = np.empty(int(bound[-1]), dtype=np.int32)
        counts = np.zeros(len(heads), dtype=np.int64)
        run_lanes(_merge_children, order, groups, p.starts, p.tri_ids, bound, merged, counts)
        starts = np.zeros(len(heads) + 1, dtype=np.int64)
        np.cumsum(counts, out=starts[1:])
        keep = np.repeat(bound[:-1] - starts[:-1], counts) + np.arange(int(starts[-1]))
        tri_ids = merged[keep]
        normals = pair_normals(starts, tri_ids, p.tri_unit, p.tri_area)
        grid = VoxelGrid(keys_to_coords(sorted_keys[heads], r), r, self.origin,
                         self.voxel_size * (n // r), normals, _sorted=True)
        if keep_pairs:
            grid.pairs = TrianglePairs(starts, tri_ids, p.tri_unit.copy(), p.tri_area.copy())
        grid.voxelize_seconds = time.perf_counter() - t0
        return grid

    def keys(self) -> np.ndarray:
        """Sorted linear keys of the cells."""
        return linear_keys(self.coords, self.resolution)

    def world_to_grid(self, points: np.ndarray) -> np.ndarray:
        return (points - self.origin) / self.voxel_size

    def node_counts(self, kbits: int = 1) -> list[int]:
        """Non-empty nodes per depth of a k-ary tree (k = 2**kbits), root first, voxels last.

        Cached. Cost: O(m log N) (one sort of Morton codes, then a pass per level).
        """
        cache = self.__dict__.setdefault("_node_counts", {})
        if kbits not in cache:
            depth = tree_depth(self.resolution, kbits)
            codes = np.sort(morton_codes(self.coords, kbits, depth))
            cache[kbits] = [len(c) for c in level_codes(codes, kbits, depth)]
        return cache[kbits]

    def dimensionality(self) -> list[float]:
        """Laine & Karras dimensionality per level: D(l) = log2(N(l) / N(l+1)).

        N(l) counts the non-empty nodes of side 2^l (l = 0 are the voxels), listed from the
        voxels up. About 2 for surfaces, 3 for solids. Cost: that of node_counts.
        """
        if not len(self):
            return []
        counts = self.node_counts(1)[::-1]  # voxels first
        return [float(np.log2(counts[l] / counts[l + 1])) for l in range(len(counts) - 1)]

    def save(self, file, version: int = 2) -> None:
        """Write the grid to an .npz file (path or binary file object).

        ``version`` 2 (the default): the compact, versioned layout of :mod:`engine.gridfile`
        (``format`` = ``voxcast-grid-v2``): cells as key steps, the triangle pairs packed, the
        normals left out when they are the pairs' own, each array zlib'd; 0.7-4.4 bytes a
        voxel for the built-in models' grids with their pairs where v1 takes 38-42
        (docs/load.md, "Replicas").
        Cost O(m + pairs): one pass of the normals over the pairs, to check they may be left
        out, plus zlib at level 1. ``version`` 1: the raw arrays as before, contours under the
        versioned key ``engine.contour.NPZ_KEY``; what engines before v2 read."""
        if version == 2:
            from .gridfile import encode

            np.savez(file, **encode(self))
            return
        if version != 1:
            raise GridError(f"grid files are version 1 or 2, got {version!r}")
        from .contour import NPZ_KEY

        pairs = {}
        if self.pairs is not None:  # what coarsen needs, so a stored grid serves every coarser one
            pairs = dict(pair_starts=self.pairs.starts, pair_tris=self.pairs.tri_ids,
                         tri_unit=self.pairs.tri_unit, tri_area=self.pairs.tri_area)
        if self.contours is not None:
            pairs[NPZ_KEY] = self.contours
        np.savez(file, coords=self.coords, normals=self.normals, resolution=self.resolution,
                 origin=self.origin, voxel_size=self.voxel_size,
                 voxelize_seconds=self.voxelize_seconds, **pairs)

    @classmethod
    def load(cls, file) -> "VoxelGrid":
        """A grid saved by :meth:`save`, either version (a v2 file says so in its ``format``
        key), validated, never trusted: a :class:`GridError` for an empty, truncated or
        corrupted file, wrong shapes or dtypes, cells that are not sorted and unique (what
        ``_sorted`` assumes), non-finite normals, or triangle pairs that do not fit the cells
        (:meth:`TrianglePairs.check`); v2's own checks in :mod:`engine.gridfile`. A file without
        contours (saved before them, or by a grid without) loads with ``contours`` None:
        absent, not computed (that needs the mesh: ``voxelize(mesh, n, contours=True)``).
        Cost: O(m + pairs)."""
        from .contour import NPZ_KEY
        from .gridfile import decode

        try:
            with np.load(file, allow_pickle=False) as z:
                if "format" in z.files:
                    return decode(z, cls)
                coords, normals = z["coords"], z["normals"]
                if coords.ndim != 2 or coords.shape[1:] != (3,) or not np.issubdtype(coords.dtype, np.integer):
                    raise GridError(f"coords must be (m, 3) integers, got {coords.dtype} {coords.shape}")
                if normals.shape != coords.shape or not np.isfinite(normals).all():
                    raise GridError(f"normals must be {coords.shape} finite values")
                contours = z[NPZ_KEY] if NPZ_KEY in z.files else None
                grid = cls(coords, int(z["resolution"]), z["origin"], float(z["voxel_size"]), normals,
                           _sorted=True, contours=contours)
                grid.voxelize_seconds = float(z["voxelize_seconds"])
                if "pair_starts" in z.files:
                    pairs = TrianglePairs(z["pair_starts"], z["pair_tris"], z["tri_unit"], z["tri_area"])
                    pairs.check(len(grid))
                    grid.pairs = pairs
        except GridError:
            raise
        except Exception as exc:  # zip, pickle and numpy errors of a damaged file are of many types
            raise GridError(f"not a saved voxel grid: {type(exc).__name__}: {exc}") from None
        if len(grid) > 1 and not (np.diff(grid.keys()) > 0).all():
            raise GridError("the grid's cells are not sorted and unique")
        return grid

    def __repr__(self) -> str:
        return (f"VoxelGrid(voxels={len(self)}, resolution={self.resolution}, "
                f"origin={self.origin.tolist()}, voxel_size={self.voxel_size:g})")
