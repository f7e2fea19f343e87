"""The protocol every structure follows, and helpers they share."""
from __future__ import annotations

import numpy as np

from .._numba import bit_length64, inline, kernel
from ..errors import GridError, StructureError
from ..grid import VoxelGrid

MAX_DEPTH = 16   # deepest tree (k = 2 at 4096 needs 12): the fixed traversal stack's size
CHUNK = 64       # rays per parallel work item; each item allocates one traversal stack


@inline
def new_stack():
    """A traversal stack: node slots for every depth, then the saved entry of the last ray.

    Consecutive rays of a chunk (neighbouring pixels, or the AO rays of one pixel) start
    in the same or a neighbouring cell, so a ray resumes the previous ray's path from the
    root instead of descending again: slots [-4:-1] keep the previous ray's first cell and
    slot [-1] how deep the stack still holds that cell's path (-1: nothing kept).
    """
    stack = np.empty(MAX_DEPTH + 5, np.int64)
    stack[0] = 0          # the root (node 0 / the group at bit 0)
    stack[MAX_DEPTH + 4] = -1
    return stack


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


@kernel
def morton_codes(coords, kbits, depth):
    """k-ary Morton codes (k = 2**kbits): per level the digit (x*k + y)*k + z, root first."""
    m = coords.shape[0]
    out = np.empty(m, np.int64)
    mask = (1 << kbits) - 1
    for i in range(m):
        x = np.int64(coords[i, 0]); y = np.int64(coords[i, 1]); z = np.int64(coords[i, 2])
        code = np.int64(0)
        for lvl in range(depth - 1, -1, -1):
            sh = lvl * kbits
            digit = (((x >> sh) & mask) << (2 * kbits)) | (((y >> sh) & mask) << kbits) | ((z >> sh) & mask)
            code = (code << (3 * kbits)) | digit
        out[i] = code
    return out


def level_codes(codes: np.ndarray, kbits: int, depth: int) -> list[np.ndarray]:
    """Sorted unique node codes per depth 0 (root) .. depth (voxels), from sorted voxel codes."""
    levels = [None] * (depth + 1)
    levels[depth] = codes
    for d in range(depth - 1, -1, -1):
        child = levels[d + 1] >> (3 * kbits)
        if child.size:
            keep = np.empty(child.size, dtype=bool)
            keep[0] = True
            np.not_equal(child[1:], child[:-1], out=keep[1:])
            child = child[keep]
        levels[d] = child
    levels[0] = np.zeros(1, dtype=np.int64)  # the root exists even in an empty grid
    return levels


def check_coords(coords, n: int) -> np.ndarray:
    c = np.asarray(coords)
    if c.ndim == 1 and c.shape[0] == 3:
        c = c[None, :]
    if c.ndim != 2 or c.shape[1] != 3:
        raise GridError(f"coords must have shape (m, 3), got {c.shape}")
    if c.size and not np.issubdtype(c.dtype, np.integer):
        if not np.all(np.isfinite(c)) or np.any(c != np.round(c)):
            raise GridError("coords must be integers")
    return np.ascontiguousarray(c, dtype=np.int64)


class Structure:
    """Common protocol: ``stats()``, ``contains(coords)``, ``nbytes`` and ``_trace``.

    Subclasses set ``kind`` and implement ``_memory_bytes``, ``_attribute_bytes``,
    ``_internal_nodes``, ``_levels``, ``_contains`` (int64 (m,3) in range -> bool) and
    ``_trace(origins, directions)`` on rays already in grid coordinates.
    """

    kind = "structure"

    def __init__(self, grid: VoxelGrid):
        self.grid = grid
        self.resolution = grid.resolution
        self.build_seconds = 0.0

    @classmethod
    def check_options(cls, **options):
        if options:
            raise StructureError(f"{cls.kind} takes no options, got {sorted(options)}")

    @property
    def voxels(self) -> int:
        return len(self.grid)

    @property
    def nbytes(self) -> int:
        return int(self._memory_bytes() + self._attribute_bytes())

    def contains(self, coords) -> np.ndarray:
        """Membership of integer cells (cells outside [0, N) are simply not contained)."""
        c = check_coords(coords, self.resolution)
        n = self.resolution
        ok = np.all((c >= 0) & (c < n), axis=1)
        out = np.zeros(len(c), dtype=bool)
        if ok.any():
            out[ok] = self._contains(np.ascontiguousarray(c[ok]))
        return out

    def stats(self) -> dict:
        mem = int(self._memory_bytes())
        dims = self.grid.dimensionality()
        m = self.voxels
        return {
            "structure": self.kind,
            "resolution": self.resolution,
            "voxels": m,
            "memory_bytes": mem,
            "attribute_bytes": int(self._attribute_bytes()),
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

    def __repr__(self) -> str:
        return f"<{type(self).__name__} resolution={self.resolution} voxels={self.voxels}>"
