"""The pipeline mesh -> voxel grid -> structure: each step cached in memory (an
:class:`~service.lru.LRUCache`), built once, and grids persisted in the store's
:class:`~service.store.GridStore` (files on disk, or objects shared by every replica).

Keys are content keys (the first 16 hex digits of a mesh's sha256), so a
built-in and an upload of the same bytes share everything:

    ("mesh", key)                        engine.Mesh
    ("grid", key, resolution)            engine.VoxelGrid
    ("structure", key, resolution, kind) built structure

Levels. A grid the service voxelizes keeps each cell's triangles (``keep_pairs``), and is
stored with them, so a grid at a coarser resolution r is ``VoxelGrid.coarsen(r)`` of a finer
one, exact and without voxelizing: a grid missing from memory and from the store at r is
coarsened from the nearest finer grid of the mesh found in memory (a grid's entry, or the
grid of a cached structure), else in the store (loaded into the cache first), and only
voxelized when there is none (``GridInfo.source`` "level"). A level keeps pairs of its own
(so the next coarser one costs its cells, not the finest grid's) unless their copy of the
triangles' normals and areas (32 bytes a triangle) would outweigh its cells and normals. A
level is not stored: the finer grid is. Memory: a level shares no array with the grid it came from (``coarsen`` and
``Structure.level`` make their own), so each entry counts exactly the arrays it keeps alive;
a grid's entry counts its triangle pairs (``VoxelGrid.nbytes``).

Contours. A grid the service voxelizes carries its contours too (``contours=True``: 2 bytes a
voxel; measured on the bunny, upload to first 640x480 frame 317 -> 398 ms at 256^3 and 791 ->
1033 ms at 512^3, min of 3 on 2 shared cores), and is stored with them. A level has none
(``coarsen`` keeps no triangles to clip), nor has a grid an earlier release stored: a contour
frame (``structure(..., contours=True)``) never uses either, but voxelizes its grid at its own
resolution (``GridInfo.source`` "voxelized"), replacing the cached grid and structures at that
resolution and the stored file; their voxel frames stay the same bytes (the same cells and normals).

Every build is bounded before it starts: a mesh's triangles while it is parsed
(``VOXCAST_MAX_TRIANGLES``), a voxelization's (cell, triangle) pairs from
``engine.estimate_pairs`` (``VOXCAST_MAX_VOXELIZE_PAIRS``), and the memory of the builds in
flight together (``VOXCAST_BUILD_MEMORY_BYTES``, held through :class:`~service.admission.Slots`).

Deleting a mesh (:meth:`Pipeline.forget`) bumps its content key's generation. A build
that started before holds the old generation: it still answers its request, but
neither writes its grid to disk nor caches what it built.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import engine

from .admission import Slots
from .lru import LRUCache
from .store import MeshRecord, Store


def _mesh_bytes(mesh: Any) -> int:
    return int(mesh.triangles.nbytes)


def _structure_bytes(structure: Any) -> int:
    # A structure keeps its grid alive (structure.grid), and its nbytes leaves the grid out.
    # Its entry counts the grid too, even while the grid has an entry of its own: the grid
    # then counts twice, so the cache evicts a little early, but the grid's entry may be
    # evicted first while the structure stays, and counting the grid with every structure
    # is what keeps the memory the cached entries hold under the budget whatever the order.
    # It also counts, up front, the light views a sun's shadows will keep on it (a few hundred
    # KB at most, engine.coarse.light_views_bytes): the entry is sized once, when it is stored.
    return int(structure.nbytes + structure.grid.nbytes + engine.light_views_bytes(structure))


@dataclass(frozen=True)
class GridInfo:
    grid: Any
    voxelize_ms: float | None
    source: str  # "memory" | the GridStore's source ("disk" | "store") | "level" | "voxelized"


@dataclass(frozen=True)
class StructureInfo:
    structure: Any
    cached: bool
    grid: GridInfo


class _Absent(LookupError):
    """What a probe of the cache or the store raises where it finds nothing (never leaves here)."""


class MeshGone(LookupError):
    """The mesh was deleted while its request was under way (a 404)."""


class BuildCostError(ValueError):
    """A build that the service's limits refuse before it starts (a 422)."""


class Pipeline:
    """mesh -> grid -> structure, each step cached and built once (see the module docstring)."""

    def __init__(self, store: Store, budget_bytes: int, max_structure_bytes: int,
                 max_triangles: int, max_pairs: int, builds: Slots):
        self.cache = LRUCache(budget_bytes)
        self.max_structure_bytes = max_structure_bytes
        self.max_triangles = max_triangles
        self.max_pairs = max_pairs
        self.builds = builds
        self.store = store
        self.grid_files = store.grids
        self._grid_meta: dict[tuple[str, int], float | None] = {}
        self._meta_lock = threading.Lock()
        self._generations: dict[str, int] = {}
        # A grid's save and a mesh's removal, one at a time: a save checks the generation
        # and writes, a removal bumps it and deletes, and neither can come between the other's two steps.
        self._files_lock = threading.Lock()

    def _generation(self, key: str) -> int:
        return self._generations.get(key, 0)

    def _still(self, key: str, generation: int) -> Callable[[], bool]:
        """Whether nothing deleted the mesh since ``generation`` (the cache asks before it keeps a value).

        Read without a lock: the cache asks holding its own, and forget() bumps the generation
        before it discards, so a value kept just before the bump is discarded just after it.
        """
        return lambda: self._generation(key) == generation

    # -- mesh ----------------------------------------------------------------
    def parse(self, path: Path, content_key: str) -> Any:
        """The mesh of an upload's bytes, parsed once: the store reads its numbers from it, and
        the upload's first frame finds it in the cache."""
        mesh, _ = self.cache.get_or_build(
            ("mesh", content_key), lambda: engine.load_mesh(path, max_triangles=self.max_triangles),
            size=_mesh_bytes, keep=self._still(content_key, self._generation(content_key)))
        return mesh

    def _mesh(self, record: MeshRecord, generation: int) -> Any:
        key = record.content_key

        def load() -> Any:
            try:
                return engine.load_mesh(self.store.open_mesh(record), max_triangles=self.max_triangles)
            except (engine.MeshError, OSError):
                if self.store.get(record.id) is None:  # deleted since the request looked it up
                    raise MeshGone(record.id) from None
                raise

        mesh, _ = self.cache.get_or_build(("mesh", key), load, size=_mesh_bytes, keep=self._still(key, generation))
        return mesh

    def _fits_memory(self, need: int, what: str) -> None:
        capacity = self.builds.capacity
        if need > capacity:
            raise BuildCostError(
                f"{what} would need about {need} bytes ({need / 2**20:.0f} MiB) of working memory, over the "
                f"limit of {capacity} bytes (VOXCAST_BUILD_MEMORY_BYTES); use a lower resolution")

    def _voxelize(self, mesh: Any, resolution: int) -> Any:
        """Refuse, in O(triangles) and before anything is allocated, a voxelization over the limits."""
        pairs = int(engine.estimate_pairs(mesh, resolution))
        if pairs > self.max_pairs:
            raise BuildCostError(
                f"resolution: voxelizing this mesh at resolution={resolution} would visit about {pairs} "
                f"(cell, triangle) pairs, over the limit of {self.max_pairs} (VOXCAST_MAX_VOXELIZE_PAIRS); "
                f"use a lower resolution")
        need = int(engine.estimate_voxelize_bytes(pairs))
        self._fits_memory(need, f"resolution: voxelizing at resolution={resolution}")
        with self.builds.hold(need):
            # the pairs kept: every coarser grid of the mesh is then a level of this one; the
            # contours too (2 bytes a voxel), so that its contour frames need no second voxelization
            return engine.voxelize(mesh, resolution, max_pairs=self.max_pairs, keep_pairs=True, contours=True)

    # -- grid ----------------------------------------------------------------
    def _cached(self, key: tuple) -> Any:
        """The cached value of ``key``, else _Absent (nothing is built)."""
        if not self.cache.peek(key):
            raise _Absent(key)

        def absent() -> Any:  # evicted since the peek
            raise _Absent(key)

        return self.cache.get_or_build(key, absent)[0]

    def _finer(self, record: MeshRecord, resolution: int, generation: int) -> Any:
        """The nearest finer grid of the mesh that can be coarsened to ``resolution`` (it keeps
        its triangle pairs): in memory, else in the store; None when there is none."""
        key = record.content_key
        finer = [resolution << s for s in range(1, 16) if resolution << s <= engine.MAX_RESOLUTION]
        for r in finer:
            for k in [("grid", key, r)] + [("structure", key, r, kind) for kind in engine.KINDS]:
                try:
                    value = self._cached(k)
                except _Absent:
                    continue
                grid = value if k[0] == "grid" else value.grid
                if grid.pairs is not None:
                    return grid
        for r in self.grid_files.resolutions(key):
            if r <= resolution:
                continue
            loaded = self.grid_files.load(key, r)
            if loaded is None or loaded[0].pairs is None:  # gone, or stored without its pairs
                continue
            stored, ms = loaded
            # kept in memory: the next coarser request finds it there (another request that
            # loaded it meanwhile has its own in the cache, the same grid)
            grid, hit = self.cache.get_or_build(("grid", key, r), lambda: stored,
                                                keep=self._still(key, generation))
            if not hit:
                with self._meta_lock:
                    if self._generation(key) == generation:
                        self._grid_meta[(key, r)] = ms
            return grid
        return None

    def _grid(self, record: MeshRecord, resolution: int, generation: int, contours: bool = False,
              saves: list | None = None) -> GridInfo:
        """The grid at ``resolution``: cached, stored, a level of a finer one, or voxelized.
        ``contours``: a grid with its contours (a contour frame's): a cached or stored grid without
        them (a level, or stored by an earlier release) is voxelized again, its entry and file replaced.
        ``saves``: a voxelized grid's save is appended there (a call) instead of done before it is
        cached (see :meth:`structure`)."""
        key = record.content_key
        for _ in range(3):  # a concurrent voxel frame may put a grid without contours back: bounded
            g = self._grid_once(record, resolution, generation, contours, saves=saves)
            if not contours or g.grid.contours is not None:
                return g
            self._drop_resolution(key, resolution)
        return self._grid_once(record, resolution, generation, contours, cache=False, saves=saves)

    def _drop_resolution(self, key: str, resolution: int) -> None:
        """Forget the cached grid and structures of a content key at one resolution (they lack contours)."""
        self.cache.discard(lambda k: k[0] in ("grid", "structure") and k[1] == key and k[2] == resolution)

    def _grid_once(self, record: MeshRecord, resolution: int, generation: int, contours: bool,
                   cache: bool = True, saves: list | None = None) -> GridInfo:
        key = record.content_key
        built: dict[str, Any] = {}

        def build() -> Any:
            loaded = self.grid_files.load(key, resolution)
            if loaded is not None and (not contours or loaded[0].contours is not None):
                grid, built["voxelize_ms"] = loaded
                built["source"] = self.grid_files.source
                return grid
            # a level has no contours (VoxelGrid.coarsen keeps no triangles to clip): a contour
            # frame's grid is voxelized at its own resolution
            finer = None if contours else self._finer(record, resolution, generation)
            if finer is not None:
                t0 = time.perf_counter()
                grid = finer.coarsen(resolution, keep_pairs=True)
                pairs = grid.pairs
                if pairs.tri_unit.nbytes + pairs.tri_area.nbytes > grid.coords.nbytes + grid.normals.nbytes:
                    grid.pairs = None  # a copy of the triangles larger than the level: coarser ones come from above
                built["voxelize_ms"], built["source"] = (time.perf_counter() - t0) * 1000.0, "level"
                return grid
            mesh = self._mesh(record, generation)
            t0 = time.perf_counter()
            grid = self._voxelize(mesh, resolution)
            ms = (time.perf_counter() - t0) * 1000.0
            save = lambda: self._save(key, resolution, grid, ms, generation)  # noqa: E731
            save() if saves is None else saves.append(save)
            built["voxelize_ms"], built["source"] = ms, "voxelized"
            return grid

        if cache:
            grid, hit = self.cache.get_or_build(("grid", key, resolution), build, keep=self._still(key, generation))
        else:
            grid, hit = build(), False
        if hit:
            with self._meta_lock:
                voxelize_ms = self._grid_meta.get((key, resolution))
            return GridInfo(grid, voxelize_ms, "memory")
        with self._meta_lock:
            if self._generation(key) == generation:
                self._grid_meta[(key, resolution)] = built["voxelize_ms"]
        return GridInfo(grid, built["voxelize_ms"], built["source"])

    def _save(self, key: str, resolution: int, grid: Any, ms: float, generation: int) -> None:
        with self._files_lock:
            if self._generation(key) == generation:  # not after a delete (forget() holds the lock)
                self.grid_files.save(key, resolution, grid, ms)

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

    def structure(self, record: MeshRecord, resolution: int, kind: str, contours: bool = False,
                  saves: list | None = None) -> StructureInfo:
        """The ``kind`` structure at ``resolution``, cached; ``contours``: one with contours (a
        contour frame's): a cached one without them (built from a level, or from a grid stored by
        an earlier release) is dropped with its grid, and the grid voxelized again with them.
        ``saves``: the store's save of a grid voxelized here is appended to it, for the caller to
        run once the structure is cached (``service.first_frame``: the requests waiting for the
        structure need not wait for the save, about as long as the voxelization at 64^3 for a
        large mesh, pairs and all), instead of run before the grid is cached (a save that fails
        then fails the request: 507); a grid is in memory before it is in the store either way."""
        content = record.content_key
        key = ("structure", content, resolution, kind)
        for _ in range(3):  # bounded, as _grid's: a concurrent voxel frame may cache one without them
            if contours and self.cache.peek(key):
                try:
                    if self._cached(key).contours is None:
                        self._drop_resolution(content, resolution)
                except _Absent:
                    pass
            info = self._structure(record, resolution, kind, contours, saves)
            if not contours or info.structure.contours is not None:
                break
        return info  # (still none after three tries: the engine's SurfaceError, a 422)

    def _structure(self, record: MeshRecord, resolution: int, kind: str, contours: bool,
                   saves: list | None = None) -> StructureInfo:
        content = record.content_key
        generation = self._generation(content)  # a delete from now on: nothing of this request is kept
        key = ("structure", content, resolution, kind)
        if not self.cache.peek(key):
            self.precheck(resolution, kind)
        grid_info: list[GridInfo] = []

        def build() -> Any:
            g = self._grid(record, resolution, generation, contours, saves)
            grid_info.append(g)
            need = int(engine.estimate_bytes(g.grid, kind))
            self._fits_memory(need, f"structure={kind} at resolution={resolution}")
            with self.builds.hold(need):
                # what its frames would build on first use is built now, so the cache entry's
                # size (taken when it is stored) counts it
                return engine.build(g.grid, kind, max_bytes=self.max_structure_bytes).prepare_frames()

        s, hit = self.cache.get_or_build(key, build, size=_structure_bytes, keep=self._still(content, generation))
        if grid_info:
            g = grid_info[0]
        else:  # the structure was cached: say where its grid came from without touching it
            with self._meta_lock:
                ms = self._grid_meta.get((content, resolution))
            g = GridInfo(None, ms, "memory")
        return StructureInfo(s, hit, g)

    def holdings(self, record: MeshRecord, kind: str, resolutions: list[int],
                 contours: bool = False) -> dict[int, str]:
        """How the ``kind`` structure at each of ``resolutions`` would come now, without building or
        touching anything: ``built`` (cached), ``grid`` (its grid in memory: the structure to build),
        ``stored`` (its grid in the store), ``level`` (a finer grid in memory or stored: coarsened;
        whether that one kept its triangle pairs is not checked here) or ``voxelize`` (what
        ``costmodel.HOWS`` names). Cost: a few cache probes a resolution, and one listing of the
        store's grids only where memory holds nothing as fine as the finest of ``resolutions``.
        ``contours`` (a contour frame's): a level is voxelized (``voxelize``), and so is a grid held
        without contours (a stored one is not read to know: ``stored``)."""
        key = record.content_key
        all_res = [1 << e for e in range(4, engine.MAX_RESOLUTION.bit_length())]
        held = {r for r in all_res if self.cache.peek(("grid", key, r))
                or any(self.cache.peek(("structure", key, r, k)) for k in engine.KINDS)}
        top = max(resolutions)
        stored = set() if any(r >= top for r in held) else set(self.grid_files.resolutions(key))
        out = {}
        for r in resolutions:
            if self.cache.peek(("structure", key, r, kind)) and (not contours or self._has_contours(key, r, kind)):
                out[r] = "built"
            elif r in held and (not contours or self._has_contours(key, r)):
                out[r] = "grid"
            elif r in stored:
                out[r] = "stored"
            elif not contours and any(h > r for h in held | stored):
                out[r] = "level"
            else:
                out[r] = "voxelize"
        return out

    def _has_contours(self, key: str, resolution: int, kind: str | None = None) -> bool:
        """Whether the cached structure (``kind``), else the grid or any structure, at ``resolution``
        holds contours (False where none is cached any more)."""
        keys = ([("structure", key, resolution, kind)] if kind else
                [("grid", key, resolution)] + [("structure", key, resolution, k) for k in engine.KINDS])
        for k in keys:
            try:
                if self._cached(k).contours is not None:
                    return True
            except _Absent:
                continue
        return False

    def forget(self, record: MeshRecord, remove_files: bool = True) -> None:
        """Drop a deleted mesh's cached values (and its grid files), and any a build in flight would keep."""
        key = record.content_key
        with self._files_lock:
            self._generations[key] = self._generation(key) + 1
            if remove_files:
                self.grid_files.remove(key)
        self.cache.discard(lambda k: k[1] == key)
        with self._meta_lock:
            for k in [k for k in self._grid_meta if k[0] == key]:
                del self._grid_meta[k]
