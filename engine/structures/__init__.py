"""The voxel structures, one module each, behind one protocol and one registry.

``build(grid, kind, **options)`` returns a :class:`~engine.structures.base.Structure`.
Each module registers its structure (``@register``); the import line below is the list of
structures, in the order every listing shows them. A new structure is a new module plus
its name on that line.
"""
from __future__ import annotations

import time

from ..errors import StructureError
from ..grid import VoxelGrid
from .base import KINDS, Structure, Variant, register, structure_class, unregister, variant, variants
from . import array, octree, k3tree  # noqa: E402,F401  (the registry: each module registers itself)
from .array import DenseArray
from .k3tree import K3Tree
from .octree import Octree


def estimate_bytes(grid: VoxelGrid, kind: str, **options) -> int:
    """Bytes (occupancy + navigation + attributes) the structure would take. Cheap: O(m log N)."""
    cls = structure_class(kind)
    cls.check_options(**options)
    return int(cls.estimate_bytes(grid, **options))


def build(grid: VoxelGrid, kind: str, max_bytes: int | None = None, **options) -> Structure:
    """Build structure ``kind`` (a name of ``KINDS``: "array", "octree", "k3tree") over the grid.

    ``max_bytes`` refuses, before allocating, a structure whose size would exceed it
    (for instance a dense array at 2048^3 is 1 GiB of bits). k3tree takes ``k`` = 2 or 4.
    """
    if not isinstance(grid, VoxelGrid):
        raise StructureError(f"build needs an engine.VoxelGrid, got {type(grid).__name__}")
    cls = structure_class(kind)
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


__all__ = ["build", "estimate_bytes", "Structure", "Variant", "KINDS", "register", "unregister",
           "structure_class", "variant", "variants", "DenseArray", "Octree", "K3Tree"]
