"""VoxelGrid: the voxel set every structure is built from.

A grid is a sorted array of unique integer cells plus the map to world space: cell
(i, j, k) is the box ``origin + voxel_size * [i, i+1) x [j, j+1) x [k, k+1)``. Cells are
kept sorted by their linear key ``(i*N + j)*N + k`` so that equal sets compare equal and
lookups are binary searches. Cost: 12 bytes a voxel for coords, 12 for normals, and 2 for
the optional contours (``engine.contour``).
"""
from __future__ import annotations

import numpy as np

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

    @classmethod
    def from_coords(cls, coords, resolution) -> "VoxelGrid":
        """A grid in its own coordinates (origin 0, voxel_size 1) from integer cells."""
        return cls(coords, resolution)

    def __len__(self) -> int:
        return int(self.coords.shape[0])

    @property
    def nbytes(self) -> int:
        return int(self.coords.nbytes + self.normals.nbytes
                   + (0 if self.contours is None else self.contours.nbytes))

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

    def save(self, file) -> None:
        """Write the grid to an .npz file (path or binary file object); contours, when the grid
        has them, under the versioned key ``engine.contour.NPZ_KEY``."""
        from .contour import NPZ_KEY

        extra = {} if self.contours is None else {NPZ_KEY: self.contours}
        np.savez(file, coords=self.coords, normals=self.normals, resolution=self.resolution,
                 origin=self.origin, voxel_size=self.voxel_size,
                 voxelize_seconds=self.voxelize_seconds, **extra)

    @classmethod
    def load(cls, file) -> "VoxelGrid":
        """A grid saved by :meth:`save`, validated, never trusted: a :class:`GridError` for an
        empty, truncated or corrupted file, wrong shapes or dtypes, cells that are not sorted
        and unique (what ``_sorted`` assumes), or non-finite normals. A file without contours
        (saved before them, or by a grid without) loads with ``contours`` None: absent, not
        computed (that needs the mesh: ``voxelize(mesh, n, contours=True)``). Cost: O(m)."""
        from .contour import NPZ_KEY

        try:
            with np.load(file, allow_pickle=False) as z:
                coords, normals = z["coords"], z["normals"]
                if coords.ndim != 2 or coords.shape[1:] != (3,) or not np.issubdtype(coords.dtype, np.integer):
                    raise GridError(f"coords must be (m, 3) integers, got {coords.dtype} {coords.shape}")
                if normals.shape != coords.shape or not np.isfinite(normals).all():
                    raise GridError(f"normals must be {coords.shape} finite values")
                contours = z[NPZ_KEY] if NPZ_KEY in z.files else None
                grid = cls(coords, int(z["resolution"]), z["origin"], float(z["voxel_size"]), normals,
                           _sorted=True, contours=contours)
                grid.voxelize_seconds = float(z["voxelize_seconds"])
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
