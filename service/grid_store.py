"""What every grid backend shares: :class:`GridStore`, the interface, and :class:`StorageFull`.

A module of its own so that the store (``service.store``) and a backend (``service.grid_files``)
both import it and neither imports the other's importer: the mesh store builds its
:class:`~service.grid_files.GridFiles`, and the backends need only these names.
``service.store`` re-exports both under their old names.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any


class StorageFull(OSError):
    """The data volume is full: what was being written was removed, the request gets 507."""


class GridStore(ABC):
    """Where voxel grids persist between processes, keyed by content key and resolution."""

    #: what ``X-Grid-Source`` says of a grid read from here
    source: str

    @abstractmethod
    def load(self, key: str, resolution: int) -> tuple[Any, float | None] | None:
        """``(grid, voxelize_ms)`` when a usable grid is stored, else None."""

    @abstractmethod
    def save(self, key: str, resolution: int, grid: Any, voxelize_ms: float) -> None:
        """Persist a grid. A full volume raises :class:`StorageFull` (the request answers 507,
        nothing half-written is left); any other failure is logged and the grid served unsaved."""

    @abstractmethod
    def remove(self, key: str) -> None:
        """Every grid of a content key, best effort."""

    def resolutions(self, key: str) -> list[int]:
        """The resolutions stored for a content key, ascending, best effort (a backend that
        cannot list says none): where the pipeline looks for a finer grid to coarsen."""
        return []


#: The layouts of a stored grid (``engine.gridfile``), newest first, by what ends its file or
#: object name: v2 (the compact ``voxcast-grid-v2``) is what a save writes; v1 (the ``.npz``
#: of raw arrays, 24-42 bytes a voxel) is still read, so a store written before keeps
#: serving, and a replica of an older release, which knows only v1's name, never reads a v2.
GRID_SUFFIXES = (".v2.npz", ".npz")


def grid_names(resolution: int) -> list[str]:
    """The names a grid of this resolution may be stored under, newest layout first."""
    return [f"r{int(resolution)}{suffix}" for suffix in GRID_SUFFIXES]


def stored_resolutions(names) -> list[int]:
    """The resolutions in file or object names ``.../r<resolution>.npz`` or
    ``.../r<resolution>.v2.npz``, ascending."""
    out = set()
    for name in names:
        stem = str(name).rsplit("/", 1)[-1]
        for suffix in GRID_SUFFIXES:
            if stem.startswith("r") and stem.endswith(suffix) and stem[1:-len(suffix)].isdigit():
                out.add(int(stem[1:-len(suffix)]))
                break
    return sorted(out)
