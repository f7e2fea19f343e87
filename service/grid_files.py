"""Voxel grids persisted on disk, so a restarted server loads them instead of voxelizing again.

Each grid is ``<data>/grids/engine-<version>/<content key>/r<resolution>.v2.npz`` (the compact
``voxcast-grid-v2`` of :mod:`engine.gridfile`; a ``r<resolution>.npz`` of the raw arrays an
earlier release wrote is still read when there is no v2 file) with a small JSON,
``r<resolution>.json``, beside it that remembers how long the voxelization took. Both are written to temp
files first, locked by their writer (:mod:`service.tmpfiles`), and moved into place with
``os.replace``; temp files nobody holds (their writer was killed) are removed at the next
save in that folder. A file that does not load as a valid grid (``engine.VoxelGrid.load``
validates it) is removed and the grid voxelized again.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import secrets
import shutil
from pathlib import Path
from typing import Any

import engine

from .grid_store import GridStore, StorageFull, grid_names, stored_resolutions
from .tmpfiles import create_owned, remove_if_abandoned

log = logging.getLogger("voxcast.grid_files")


class GridFiles(GridStore):
    source = "disk"

    def __init__(self, data_dir: Path):
        version = str(engine.__version__).replace(os.sep, "_")
        self.root = Path(data_dir) / "grids" / f"engine-{version}"

    def path(self, key: str, resolution: int) -> Path:
        """Where a save writes the grid (the newest layout, v2)."""
        return self.root / key / grid_names(resolution)[0]

    def _meta(self, key: str, resolution: int) -> Path:
        return self.root / key / f"r{resolution}.json"

    def load(self, key: str, resolution: int) -> tuple[Any, float | None] | None:
        """(grid, voxelize_ms) when a usable grid is on disk (v2, else v1), else None (a damaged
        file is removed)."""
        for name in grid_names(resolution):
            path = self.root / key / name
            if not path.exists():
                continue
            try:
                grid = engine.VoxelGrid.load(path)
            except Exception as e:  # a damaged file: the next layout's, else voxelize again
                log.warning("could not load %s (%s); voxelizing again", path, e)
                with contextlib.suppress(OSError):
                    path.unlink()
                continue
            if int(grid.resolution) != resolution:
                continue
            voxelize_ms = None
            with contextlib.suppress(OSError, ValueError, KeyError):
                voxelize_ms = json.loads(self._meta(key, resolution).read_text())["voxelize_ms"]
            return grid, voxelize_ms
        return None

    def save(self, key: str, resolution: int, grid: Any, voxelize_ms: float) -> None:
        path = self.path(key, resolution)
        token = secrets.token_hex(6)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            for stale in path.parent.glob(".tmp-*"):  # left by a process killed while saving
                remove_if_abandoned(stale)
            # the grid first: a volume that fills up leaves no metadata naming a grid that is not there
            grid_tmp = path.parent / f".tmp-{token}.npz"
            with create_owned(grid_tmp) as f:
                grid.save(f)
                f.flush()
                os.replace(grid_tmp, path)
            meta_tmp = path.parent / f".tmp-{token}.json"
            with create_owned(meta_tmp, "x") as f:
                f.write(json.dumps({"voxelize_ms": voxelize_ms, "resolution": resolution,
                                    "voxels": int(len(grid.coords))}))
                f.flush()
                os.replace(meta_tmp, self._meta(key, resolution))
        except OSError as e:
            for p in path.parent.glob(f".tmp-{token}.*"):
                with contextlib.suppress(OSError):
                    p.unlink()
            if e.errno in (errno.ENOSPC, errno.EDQUOT):  # a full volume: the request says so (507)
                raise StorageFull(f"storage: the voxel grid could not be saved ({e.strerror or e}); "
                                  "nothing was kept") from None
            log.warning("could not persist grid %s: %s", path, e)  # e.g. read-only: served unsaved

    def resolutions(self, key: str) -> list[int]:
        try:
            return stored_resolutions(os.listdir(self.root / key))
        except OSError:
            return []

    def remove(self, key: str) -> None:
        """Every grid of a content key."""
        shutil.rmtree(self.root / key, ignore_errors=True)
