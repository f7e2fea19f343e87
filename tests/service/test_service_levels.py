"""Levels over HTTP: a coarser frame or stats of a mesh is served from its finer grid.

A grid at resolution r missing from memory and from the store is coarsened from the nearest
finer grid of the mesh in memory or stored (``X-Grid-Source: level``), not voxelized. The
frames it gives are checked against frames of a mesh with the same triangles but other
bytes (so another content key: voxelized at r), and the stats' ``levels`` against the
engine's fresh builds at each r. The session server serves the first two tests (each with
a mesh of its own, so no other test's requests change the grid sources); the store and the
cache's byte counts are checked on in-process apps over a data directory of their own.
"""

from __future__ import annotations

import io

import anyio
import httpx
import numpy as np
import pytest

import engine
from service.app import create_app
from service.settings import Settings
from service_support import MODELS

TEAPOT = engine.load_mesh(MODELS / "teapot.stl")


def _stl(tris: np.ndarray, header: bytes) -> bytes:
    rec = np.zeros(len(tris), dtype=[("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["v"] = tris
    return header.ljust(80, b" ") + np.uint32(len(tris)).tobytes() + rec.tobytes()


def _teapot_stl(tag: str) -> bytes:
    """The teapot's triangles (as float32, what an STL holds) under a header of its own."""
    return _stl(TEAPOT.triangles.astype(np.float32), f"voxcast test_service_levels {tag}".encode())


def _upload(client, body: bytes) -> str:
    r = client.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
    assert r.status_code in (200, 201), r.text
    return r.json()["id"]


FRAME = {"width": 40, "height": 30, "structure": "octree"}


def test_a_coarser_frame_is_a_level_of_the_finer_grid(client):
    mid, twin = _upload(client, _teapot_stl("frames")), _upload(client, _teapot_stl("frames twin"))
    fine = client.get(f"/meshes/{mid}/frame", params={**FRAME, "resolution": 128})
    assert fine.status_code == 200 and fine.headers["X-Grid-Source"] == "voxelized", fine.text
    for r, structure in ((16, "array"), (32, "k3tree")):  # the twin's 16 first: 32 is then no level of it
        for fmt in ("png", "npy"):
            p = {**FRAME, "resolution": r, "structure": structure, "format": fmt}
            got = client.get(f"/meshes/{mid}/frame", params=p)
            want = client.get(f"/meshes/{twin}/frame", params=p)  # the same triangles, voxelized at r
            assert got.status_code == want.status_code == 200, (got.text, want.text)
            assert got.headers["X-Grid-Source"] == ("level" if fmt == "png" else "memory")
            assert want.headers["X-Grid-Source"] == ("voxelized" if fmt == "png" else "memory")
            assert got.content == want.content, (r, structure, fmt)
    # the stats at a resolution not asked for yet: a level too, the twin's voxelized
    got = client.get(f"/meshes/{mid}/stats", params={**FRAME, "resolution": 64}).json()
    want = client.get(f"/meshes/{twin}/stats", params={**FRAME, "resolution": 64}).json()
    assert (got["grid_source"], want["grid_source"]) == ("level", "voxelized")
    assert got["voxels"] == want["voxels"] == len(engine.voxelize(TEAPOT, 64))
    # the same numbers but the times, and the contours the twin's voxelized grid has and a level has not
    timeless = lambda st: {k: v for k, v in st.items()  # noqa: E731
                           if k not in ("build_ms", "build_seconds", "contour_bytes")}
    assert set(got["structures"]) == set(want["structures"]) == {"octree"}
    for kind in got["structures"]:
        assert timeless(got["structures"][kind]) == timeless(want["structures"][kind]), kind
        assert (got["structures"][kind]["contour_bytes"], want["structures"][kind]["contour_bytes"]) \
            == (0, 2 * want["voxels"])


def _same_stats(got: dict, engine_stats: dict, where) -> None:
    """Every field of the engine's ``Structure.stats()`` equal in the route's answer (the build's
    time apart: ``build_ms`` there, timed)."""
    fields = set(engine_stats) - {"build_seconds"}
    assert fields <= set(got), (where, fields - set(got))
    for key in sorted(fields):
        assert got[key] == engine_stats[key], (where, key, got[key], engine_stats[key])


def test_stats_levels_are_the_table_of_one_build(client):
    mid = _upload(client, _teapot_stl("levels"))
    p = {"width": 24, "height": 16, "resolution": 64}
    r = client.get(f"/meshes/{mid}/stats", params={**p, "levels": "true"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["grid_source"] == "voxelized"
    # the grid voxelized here carries its contours (the service's grids do), reported apart from the
    # normals: every field the engine's stats of a fresh voxelization with contours
    top = engine.voxelize(TEAPOT, 64, contours=True)
    for kind, st in body["structures"].items():
        _same_stats(st, engine.build(top, kind).stats(), (64, kind))
        assert st["contour_bytes"] == 2 * body["voxels"] > 0
    levels = body["levels"]
    assert [lv["resolution"] for lv in levels] == [32, 16]  # down to the least resolution the service takes
    for lv in levels:
        assert lv["grid_source"] == "level"
        grid = engine.voxelize(TEAPOT, lv["resolution"], contours=True)
        assert lv["voxels"] == len(grid)
        assert set(lv["structures"]) == set(engine.KINDS)
        for kind, st in lv["structures"].items():
            fresh = engine.build(grid, kind).stats()
            # a level has no contours (nothing to clip them from): field by field the fresh
            # voxelization's but those, its normals' attribute_bytes the same
            assert (st["contour_bytes"], fresh["contour_bytes"]) == (0, 2 * len(grid))
            _same_stats(st, {**fresh, "contour_bytes": 0}, (lv["resolution"], kind))
            assert st["jumps"]["rays"] == 24 * 16
    # the same table again: every level now in memory, the same numbers but for the times
    again = client.get(f"/meshes/{mid}/stats", params={**p, "levels": "true"}).json()["levels"]
    assert [lv["grid_source"] for lv in again] == ["memory"] * 2
    for a, b in zip(levels, again):
        for kind in engine.KINDS:
            assert a["structures"][kind]["jumps"] == b["structures"][kind]["jumps"]
    assert client.get(f"/meshes/{mid}/stats", params=p).json()["levels"] is None
    assert client.get(f"/meshes/{mid}/stats", params={**p, "levels": "sometimes"}).status_code == 422


def _app(data):
    return create_app(Settings(data=data, models=MODELS, warmup=False))


def _get(app, *requests):
    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=120) as c:
            return [await c.get(url, params=params) for url, params in requests]

    return anyio.run(go)


TEAPOT_FRAME = "/meshes/teapot/frame"


def test_a_stored_finer_grid_serves_a_fresh_process(tmp_path):
    data = tmp_path / "data"
    p = {**FRAME, "resolution": 64}
    (first,) = _get(_app(data), (TEAPOT_FRAME, p))
    assert first.headers["X-Grid-Source"] == "voxelized"
    (stored,) = (data / "grids").rglob("r64.v2.npz")
    assert engine.VoxelGrid.load(stored).pairs is not None  # stored with what coarsen needs
    app = _app(data)  # a fresh process: nothing in memory
    level, fine, fresh_fine = _get(app, (TEAPOT_FRAME, {**p, "resolution": 16}), (TEAPOT_FRAME, p),
                                   (TEAPOT_FRAME, {**p, "structure": "k3tree"}))
    assert level.status_code == 200 and level.headers["X-Grid-Source"] == "level", level.text
    assert fine.headers["X-Grid-Source"] == "memory"  # loaded into the cache to be coarsened
    assert fresh_fine.content == _get(_app(data), (TEAPOT_FRAME, {**p, "structure": "k3tree"}))[0].content
    assert sorted(f.name for f in stored.parent.glob("*.npz")) == ["r64.v2.npz"]  # a level is not stored
    (want,) = _get(_app(tmp_path / "other"), (TEAPOT_FRAME, {**p, "resolution": 16}))
    assert want.headers["X-Grid-Source"] == "voxelized" and level.content == want.content

    # a grid stored without its pairs (an older file: v1, the raw arrays, in the v2 file's place)
    # still serves its own resolution, not levels
    g = engine.VoxelGrid.load(stored)
    g.pairs = None
    stored.unlink()
    g.save(stored.with_name("r64.npz"), version=1)
    app = _app(data)
    old, own = _get(app, (TEAPOT_FRAME, {**p, "resolution": 32}), (TEAPOT_FRAME, p))
    assert old.headers["X-Grid-Source"] == "voxelized" and own.headers["X-Grid-Source"] == "disk"


def test_cache_counts_each_level_once_and_exactly(tmp_path):
    app = _app(tmp_path / "data")
    params = {**FRAME, "resolution": 64}
    answers = _get(app, *[(f"/meshes/{name}/frame", {**params, "resolution": r, "structure": kind})
                          for name in ("teapot", "bunny") for r in (64, 32, 16) for kind in ("octree", "k3tree")])
    assert [a.headers["X-Grid-Source"] for a in answers] == ["voxelized", "memory", "level", "memory",
                                                             "level", "memory"] * 2
    cache = app.state.pipeline.cache
    entries = dict(cache._items)  # (value, counted bytes) per key
    for mesh, keeps in (("teapot", {64, 32}), ("bunny", {64})):
        record = app.state.store.get(mesh)
        grids = {k[2]: v for k, (v, _) in entries.items() if k[:2] == ("grid", record.content_key)}
        counted = {k[2]: n for k, (_, n) in entries.items() if k[:2] == ("grid", record.content_key)}
        assert sorted(grids) == [16, 32, 64]
        # a level keeps pairs where the copy of the triangles' normals and areas is no larger than it
        # (the teapot's 894 triangles at 32^3; none of the bunny's 16301 below 64^3, whose 16^3 then
        # comes from 64^3, not from the level at 32^3 that cannot be coarsened)
        assert {r for r, g in grids.items() if g.pairs is not None} == keeps, mesh
        for r, grid in grids.items():
            # the voxelized grid's contours too (the service voxelizes with them; a level has none)
            own = [grid.coords, grid.normals, *(vars(grid.pairs).values() if grid.pairs is not None else ()),
                   *(() if grid.contours is None else (grid.contours,))]
            assert counted[r] == sum(a.nbytes for a in own), (mesh, r)
            for other, g in grids.items():  # no level shares an array with another grid
                theirs = [g.coords, g.normals, *(vars(g.pairs).values() if g.pairs is not None else ())]
                assert other == r or not any(np.shares_memory(a, b) for a in own for b in theirs), (mesh, r, other)
        for k, (s, n) in entries.items():
            if k[:2] == ("structure", record.content_key):
                assert s.grid is grids[k[2]]
                # the pipeline's rule: a structure counts its grid and the light views it may keep
                assert n == s.nbytes + s.grid.nbytes + engine.light_views_bytes(s)
    assert cache.bytes == sum(n for _, n in entries.values())
