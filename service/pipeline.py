"""The pipeline mesh -> voxel grid -> structure: each step cached in memory (an
:class:`~service.lru.LRUCache`), built once, and grids persisted on disk.

Keys are content keys (the first 16 hex digits of a mesh's sha256), so a
built-in and an upload of the same bytes share everything:

    ("mesh", key)                       engine.Mesh
    ("grid", key, resolution)           engine.VoxelGrid
    ("structure", key, resolution, kind) built structure

Grids are also written to ``<data>/grids/<engine version>/<key>/r<resolution>.npz``
(temp file + ``os.replace``) with a small JSON beside it that remembers how
long the voxelization took, so a restarted server loads them instead of
voxelizing again.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import secrets
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import engine

from .lru import LRUCache
from .store import MeshRecord, pid_alive

log = logging.getLogger("voxcast.pipeline")


@dataclass(frozen=True)
class GridInfo:
    grid: Any
    voxelize_ms: float | None
    source: str  # "memory" | "disk" | "voxelized"


@dataclass(frozen=True)
class StructureInfo:
    structure: Any
    cached: bool
    grid: GridInfo


class Pipeline:
    """mesh -> grid -> structure, each step cached and built once."""

    def __init__(self, data_dir: Path, budget_bytes: int, max_structure_bytes: int):
        self.cache = LRUCache(budget_bytes)
        self.max_structure_bytes = max_structure_bytes
        version = str(getattr(engine, "__version__", "0")).replace(os.sep, "_")
        self.grid_root = Path(data_dir) / "grids" / f"engine-{version}"
        self._grid_meta: dict[tuple[str, int], float | None] = {}
        self._meta_lock = threading.Lock()

    # -- mesh ----------------------------------------------------------------
    def mesh(self, record: MeshRecord) -> Any:
        mesh, _ = self.cache.get_or_build(("mesh", record.content_key), lambda: engine.load_mesh(record.path))
        return mesh

    # -- grid ----------------------------------------------------------------
    def _grid_path(self, key: str, resolution: int) -> Path:
        return self.grid_root / key / f"r{resolution}.npz"

    def _load_grid(self, key: str, resolution: int) -> tuple[Any, float | None] | None:
        path = self._grid_path(key, resolution)
        if not path.exists():
            return None
        try:
            grid = engine.VoxelGrid.load(path)
        except Exception as e:  # a damaged file: voxelize again
            log.warning("could not load %s (%s); voxelizing again", path, e)
            with contextlib.suppress(OSError):
                path.unlink()
            return None
        if int(grid.resolution) != resolution:
            return None
        voxelize_ms = None
        with contextlib.suppress(OSError, ValueError, KeyError):
            voxelize_ms = json.loads(path.with_suffix(".json").read_text())["voxelize_ms"]
        return grid, voxelize_ms

    def _save_grid(self, key: str, resolution: int, grid: Any, voxelize_ms: float) -> None:
        path = self._grid_path(key, resolution)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            for stale in path.parent.glob(".tmp-*"):  # left by a process killed while saving
                pid = stale.name.split("-")[1]
                if pid.isdigit() and not pid_alive(int(pid)):
                    with contextlib.suppress(OSError):
                        stale.unlink()
            token = f"{os.getpid()}-{secrets.token_hex(6)}"
            meta_tmp = path.parent / f".tmp-{token}.json"
            meta_tmp.write_text(json.dumps({"voxelize_ms": voxelize_ms, "resolution": resolution,
                                            "voxels": int(len(grid.coords))}))
            os.replace(meta_tmp, path.with_suffix(".json"))
            grid_tmp = path.parent / f".tmp-{token}.npz"
            grid.save(grid_tmp)
            os.replace(grid_tmp, path)
        except OSError as e:  # a full or read-only disk must not fail the request
            log.warning("could not persist grid %s: %s", path, e)
            for p in path.parent.glob(f".tmp-{token}.*"):
                with contextlib.suppress(OSError):
                    p.unlink()

    def grid(self, record: MeshRecord, resolution: int) -> GridInfo:
        key = record.content_key
        built: dict[str, Any] = {}

        def build() -> Any:
            loaded = self._load_grid(key, resolution)
            if loaded is not None:
                grid, built["voxelize_ms"] = loaded
                built["source"] = "disk"
                return grid
            mesh = self.mesh(record)
            t0 = time.perf_counter()
            grid = engine.voxelize(mesh, resolution)
            ms = (time.perf_counter() - t0) * 1000.0
            self._save_grid(key, resolution, grid, ms)
            built["voxelize_ms"], built["source"] = ms, "voxelized"
            return grid

        grid, hit = self.cache.get_or_build(("grid", key, resolution), build)
        with self._meta_lock:
            if not hit:
                self._grid_meta[(key, resolution)] = built["voxelize_ms"]
            voxelize_ms = self._grid_meta.get((key, resolution))
        return GridInfo(grid, voxelize_ms, "memory" if hit else built["source"])

    # -- structure -------------------------------------------------------------
    def precheck(self, resolution: int, kind: str) -> None:
        """Refuse, before voxelizing, a structure whose empty-grid size already breaks the limit.

        A dense array's size depends on the resolution alone, so this turns an
        ``array`` at 2048 into a quick 422 instead of a long voxelization first.
        """
        try:
            empty = engine.VoxelGrid.from_coords([], resolution)
            need = int(engine.estimate_bytes(empty, kind))
        except Exception:  # the engine may refuse an empty grid: skip the shortcut
            return
        if need > self.max_structure_bytes:
            raise engine.StructureError(
                f"structure={kind} at resolution={resolution} would need at least {need} bytes "
                f"({need / 2**20:.0f} MiB), over the limit of {self.max_structure_bytes} bytes "
                f"(VOXCAST_MAX_STRUCTURE_BYTES); use a lower resolution or structure=octree|k3tree"
            )

    def structure(self, record: MeshRecord, resolution: int, kind: str) -> StructureInfo:
        key = ("structure", record.content_key, resolution, kind)
        if not self.cache.peek(key):
            self.precheck(resolution, kind)
        grid_info: list[GridInfo] = []

        def build() -> Any:
            g = self.grid(record, resolution)
            grid_info.append(g)
            return engine.build(g.grid, kind, max_bytes=self.max_structure_bytes)

        s, hit = self.cache.get_or_build(key, build)
        if grid_info:
            g = grid_info[0]
        else:  # the structure was cached: say where its grid came from without touching it
            with self._meta_lock:
                ms = self._grid_meta.get((record.content_key, resolution))
            g = GridInfo(None, ms, "memory")
        return StructureInfo(s, hit, g)

    def forget(self, record: MeshRecord, remove_files: bool = True) -> None:
        key = record.content_key
        self.cache.discard(lambda k: len(k) > 1 and k[1] == key)
        if remove_files:
            shutil.rmtree(self.grid_root / key, ignore_errors=True)
