"""The three voxel structures, one module each, all exposing the same small protocol.

``build(grid, kind, **options)`` returns a :class:`~engine.structures.base.Structure`:
``stats()``, ``contains(coords)``, ``nbytes``, and the private ``_trace`` used by
:func:`engine.cast`.
"""
from __future__ import annotations

import time

from ..errors import StructureError
from ..grid import VoxelGrid
from .array import DenseArray
from .base import Structure
from .k3tree import K3Tree
from .octree import Octree

KINDS = {"array": DenseArray, "octree": Octree, "k3tree": K3Tree}


def _cls(kind):
    try:
        return KINDS[kind]
    except (KeyError, TypeError):
        raise StructureError(f"unknown structure {kind!r}; choose one of "
                             f"{', '.join(KINDS)}") from None


def estimate_bytes(grid: VoxelGrid, kind: str, **options) -> int:
    """Bytes (occupancy + navigation + attributes) the structure would take. Cheap: O(m log N)."""
    return int(_cls(kind).estimate_bytes(grid, **options))


def build(grid: VoxelGrid, kind: str, max_bytes: int | None = None, **options) -> Structure:
    """Build structure ``kind`` ("array", "octree", "k3tree") over the grid.

    ``max_bytes`` refuses, before allocating, a structure whose size would exceed it
    (for instance a dense array at 2048^3 is 1 GiB of bits). k3tree takes ``k`` = 2 or 4.
    """
    if not isinstance(grid, VoxelGrid):
        raise StructureError(f"build needs an engine.VoxelGrid, got {type(grid).__name__}")
    cls = _cls(kind)
    cls.check_options(**options)
    if max_bytes is not None:
        need = cls.estimate_bytes(grid, **options)
        if need > max_bytes:
            raise StructureError(
                f"a {kind} at resolution {grid.resolution} would need about {need / 2**20:.0f} MiB, "
                f"over the limit of {max_bytes / 2**20:.0f} MiB")
    t0 = time.perf_counter()
    s = cls(grid, **options)
    s.build_seconds = time.perf_counter() - t0
    return s


__all__ = ["build", "estimate_bytes", "Structure", "DenseArray", "Octree", "K3Tree", "KINDS"]
