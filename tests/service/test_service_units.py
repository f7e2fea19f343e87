"""Fast unit tests: routes through httpx's ASGI transport, the LRU cache, the store."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import anyio
import httpx
import pytest
from pydantic import ValidationError

import engine
from service_support import DATA, MODELS
import service.app as service_app
from service.app import create_app
from service.lru import LRUCache
from service.settings import Settings
from service.store import MeshStore


def make_app(tmp_path, **overrides):
    settings = Settings(data=tmp_path / "data", models=MODELS, **overrides)
    return create_app(settings)


@pytest.fixture
def app(tmp_path):
    return make_app(tmp_path, max_upload_bytes=100_000)


def aclient(app):
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test", timeout=300)


# -- settings -----------------------------------------------------------------

def test_settings_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("VOXCAST_DATA", str(tmp_path))
    monkeypatch.setenv("VOXCAST_CACHE_BYTES", "12345")
    monkeypatch.setenv("VOXCAST_MAX_UPLOAD_BYTES", "999")
    monkeypatch.setenv("VOXCAST_TOKEN", "t")
    monkeypatch.setenv("VOXCAST_MAX_STRUCTURE_BYTES", "777")
    s = Settings()
    assert (s.data, s.cache_bytes, s.max_upload_bytes, s.token, s.max_structure_bytes) == (
        tmp_path, 12345, 999, "t", 777)
    for k in ("VOXCAST_DATA", "VOXCAST_CACHE_BYTES", "VOXCAST_MAX_UPLOAD_BYTES", "VOXCAST_TOKEN",
              "VOXCAST_MAX_STRUCTURE_BYTES"):
        monkeypatch.delenv(k)
    s = Settings()
    assert s.data.as_posix() == "data" and s.cache_bytes == 2 << 30 and s.max_upload_bytes == 64 << 20
    assert s.token is None and s.models.is_dir()


# -- routes through ASGI ------------------------------------------------------

def test_max_resolution_setting_is_a_power_of_two_the_engine_takes(monkeypatch):
    assert Settings().max_resolution == 2048
    monkeypatch.setenv("VOXCAST_MAX_RESOLUTION", "512")
    assert Settings().max_resolution == 512
    for bad in (1000, 8, engine.MAX_RESOLUTION * 2):
        with pytest.raises(ValidationError, match="max_resolution"):
            Settings(max_resolution=bad)


@pytest.mark.anyio
async def test_schemas_take_the_app_resolution_cap_and_the_engine_names(tmp_path):
    app = make_app(tmp_path, max_resolution=32, warmup=False)
    async with aclient(app) as c:
        spec = (await c.get("/openapi.json")).json()
        for route in ("frame", "stats"):
            r = await c.get(f"/meshes/teapot/{route}", params={"resolution": 64, "width": 8, "height": 8})
            assert r.status_code == 422 and [e["loc"] for e in r.json()["errors"]] == [["query", "resolution"]]
        r = await c.post("/meshes/teapot/frame", json={"resolution": 64, "width": 8, "height": 8})
        assert r.status_code == 422 and [e["loc"] for e in r.json()["errors"]] == [["body", "resolution"]]
        r = await c.get("/meshes/teapot/frame", params={"resolution": 32, "width": 8, "height": 8})
        assert r.status_code == 200, r.text
    for route in ("frame", "stats"):
        names = {p["name"]: p["schema"] for p in spec["paths"][f"/meshes/{{mesh_id}}/{route}"]["get"]["parameters"]}
        assert names["resolution"]["maximum"] == 32
        assert names["structure"]["enum"] == list(engine.KINDS)
        assert names["mode"]["enum"] == list(engine.MODES)
    assert spec["components"]["schemas"]["FrameRequest"]["properties"]["resolution"]["maximum"] == 32
    default = (make_app(tmp_path / "default", warmup=False)).openapi()
    assert default["components"]["schemas"]["FrameRequest"]["properties"]["resolution"]["maximum"] == 2048


def test_scene_parameters_are_the_engines():
    from service.schemas import FrameQuery, FrameRequest, SceneParams

    assert set(SceneParams.model_fields) == set(engine.SCENE_PARAMS)
    assert set(engine.SCENE_PARAMS) - {"lights"} <= set(FrameQuery.model_fields)
    assert set(FrameRequest.model_fields) - {"lights"} <= set(FrameQuery.model_fields)
    scene = engine.Scene()
    for param, field in engine.SCENE_PARAMS.items():
        if param != "lights":  # the request's default light is "left out": the engine's headlight
            assert SceneParams.model_fields[param].default == getattr(scene, field), param



@pytest.mark.anyio
async def test_health_says_warming_during_the_warm_up_then_ready_and_logs_both(tmp_path, monkeypatch, caplog):
    started, release = threading.Event(), threading.Event()

    def slow_warm_up(log):  # stands in for engine.warm_up: holds the warm-up until released
        started.set()
        assert release.wait(30)
        return 1.25

    monkeypatch.setattr(service_app, "warm_up", slow_warm_up)
    caplog.set_level("INFO", logger="uvicorn.error")
    app = make_app(tmp_path)
    async with aclient(app) as c:
        assert (await c.get("/health")).json()["engine"] == "cold"  # before the lifespan starts it
        async with app.router.lifespan_context(app):
            assert started.wait(30)
            body = (await c.get("/health")).json()
            assert (body["status"], body["engine"]) == ("ok", "warming") and body["version"]
            assert "compiling the engine's kernels" in caplog.text
            release.set()
            deadline = time.monotonic() + 30
            while (await c.get("/health")).json()["engine"] != "ready":
                assert time.monotonic() < deadline, "the warm-up finished but /health never said ready"
                await anyio.sleep(0.01)
    assert "engine kernels ready in 1.2 s" in caplog.text


@pytest.mark.anyio
async def test_health_says_cold_without_a_warm_up_or_after_a_failed_one(tmp_path, monkeypatch):
    def failing_warm_up(log):
        raise RuntimeError("no compiler today")

    monkeypatch.setattr(service_app, "warm_up", failing_warm_up)
    for warmup in (False, True):
        app = make_app(tmp_path / str(warmup), warmup=warmup)
        async with aclient(app) as c, app.router.lifespan_context(app):
            deadline = time.monotonic() + 30
            while (engine_state := (await c.get("/health")).json()["engine"]) == "warming":
                assert time.monotonic() < deadline
                await anyio.sleep(0.01)
            assert engine_state == "cold"


@pytest.mark.anyio
async def test_openapi_documents_parameters_and_errors(app):
    async with aclient(app) as c:
        spec = (await c.get("/openapi.json")).json()
        assert (await c.get("/docs")).status_code == 200
    frame = spec["paths"]["/meshes/{mesh_id}/frame"]["get"]
    names = {p["name"]: p for p in frame["parameters"]}
    for n in ("mesh_id", "structure", "resolution", "width", "height", "eye", "target", "up", "fov", "mode"):
        assert n in names and names[n].get("description"), n
    assert {"401", "404", "422"} <= set(frame["responses"])
    assert "image/png" in frame["responses"]["200"]["content"]
    assert "X-Render-Ms" in frame["responses"]["200"]["headers"]
    post = spec["paths"]["/meshes"]["post"]
    assert {"400", "401", "413", "415", "422"} <= set(post["responses"])
    assert {"multipart/form-data", "model/stl", "application/octet-stream"} <= set(post["requestBody"]["content"])
    assert "403" in spec["paths"]["/meshes/{mesh_id}"]["delete"]["responses"]
    stats = spec["paths"]["/meshes/{mesh_id}/stats"]["get"]
    assert {"structure", "resolution", "eye"} <= {p["name"] for p in stats["parameters"]}


@pytest.mark.anyio
async def test_upload_limits_stream(app):
    small = (DATA / "sphereWithHole.stl").read_bytes()
    big = (DATA / "octagonal_pocket.stl").read_bytes()

    async def chunks(data, size=8192):  # no Content-Length: the limit is enforced while streaming
        for i in range(0, len(data), size):
            yield data[i:i + size]

    async with aclient(app) as c:
        r = await c.post("/meshes", content=big, headers={"Content-Type": "model/stl"})
        assert r.status_code == 413 and "limit" in r.json()["detail"]
        r = await c.post("/meshes", content=chunks(big), headers={"Content-Type": "model/stl"})
        assert r.status_code == 413, r.text
        r = await c.post("/meshes", files={"file": ("big.stl", big)})
        assert r.status_code == 413, r.text
        r = await c.post("/meshes", content=chunks(small), headers={"Content-Type": "model/stl"})
        assert r.status_code == 201, r.text
        r = await c.post("/meshes", content=b"x", headers={"Content-Type": "model/stl", "Content-Length": "zz"})
        assert r.status_code == 400
    data = app.state.settings.data
    assert not list((data / "tmp").iterdir())
    assert len(list((data / "meshes").glob("*.json"))) == 1


@pytest.mark.anyio
async def test_multipart_name_and_format(app):
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n"
    async with aclient(app) as c:
        r = await c.post("/meshes", files={"file": ("tri.obj", obj)}, data={"name": "my part"})
        assert r.status_code == 201, r.text
        info = r.json()
        assert info["name"] == "my part" and info["format"] == "obj" and info["triangles"] == 2
        r = await c.post("/meshes", content=(DATA / "Spider_binary.stl").read_bytes(),
                         headers={"Content-Type": "application/octet-stream"}, params={"name": "spider.stl"})
        assert r.status_code == 201 and r.json()["name"] == "spider.stl" and r.json()["format"] == "stl"
        r = await c.post("/meshes", files={"file": ("sphere.stl", (DATA / "sphereWithHole.stl").read_bytes())})
        assert r.json()["name"] == "sphere.stl"
        # No name, a generic type: the engine tells the format from the bytes.
        obj2 = obj + b"f 2 3 4\n"
        r = await c.post("/meshes", content=obj2, headers={"Content-Type": "application/octet-stream"})
        assert r.status_code == 201, r.text
        assert r.json()["triangles"] == 3 and r.json()["format"] is None
        r = await c.get(f"/meshes/{r.json()['id']}/frame", params={"resolution": 16, "width": 8, "height": 8})
        assert r.status_code == 200


@pytest.mark.anyio
async def test_multipart_edge_cases(app):
    body = (DATA / "sphereWithHole.stl").read_bytes()
    async with aclient(app) as c:
        r = await c.post("/meshes", files=[("file", ("a.stl", body)), ("file", ("b.stl", body))])
        assert r.status_code == 400 and "more than one" in r.json()["detail"]
        r = await c.post("/meshes", files={"file": ("a.stl", body)}, data={"name": "n" * 5000})
        assert r.status_code == 400 and r.json()["detail"].startswith("name:")
        r = await c.post("/meshes", files={"file": ("a.stl", body)}, data={"name": "  ok\x00 name  ", "x": "y"})
        assert r.status_code == 201 and r.json()["name"] == "ok name"
    assert not list((app.state.settings.data / "tmp").iterdir())


@pytest.mark.anyio
async def test_token(tmp_path):
    app = make_app(tmp_path, token="abc")
    async with aclient(app) as c:
        assert (await c.get("/health")).status_code == 200
        r = await c.get("/meshes")
        assert r.status_code == 401 and r.json() == {"detail": "Authorization: missing or wrong bearer token"}
        assert (await c.get("/meshes", headers={"Authorization": "Bearer abd"})).status_code == 401
        assert (await c.get("/meshes", headers={"Authorization": "Bearer abc"})).status_code == 200


@pytest.mark.anyio
async def test_validation_detail_is_readable(app):
    async with aclient(app) as c:
        r = await c.get("/meshes/teapot/frame", params={"resolution": 4096, "fov": "abc"})
    assert r.status_code == 422
    body = r.json()
    assert "resolution" in body["detail"] and "fov" in body["detail"]
    assert {tuple(e["loc"]) for e in body["errors"]} == {("query", "resolution"), ("query", "fov")}


@pytest.mark.anyio
async def test_unexpected_engine_value_error_is_4xx(app, monkeypatch):
    def boom(*a, **k):
        raise ValueError("something the engine did not like")

    monkeypatch.setattr(engine, "render", boom)
    async with aclient(app) as c:
        r = await c.get("/meshes/teapot/frame", params={"resolution": 16, "width": 8, "height": 8})
    assert r.status_code == 422
    assert r.json() == {"detail": "something the engine did not like"}


@pytest.mark.anyio
async def test_frame_and_cache_headers(app):
    p = {"resolution": 16, "width": 24, "height": 16, "structure": "octree"}
    async with aclient(app) as c:
        r1 = await c.get("/meshes/teapot/frame", params=p)
        r2 = await c.get("/meshes/teapot/frame", params=p)
    assert r1.status_code == r2.status_code == 200
    assert (r1.headers["x-cache"], r1.headers["x-grid-source"]) == ("miss", "voxelized")
    assert r2.headers["x-cache"] == "hit"
    assert r1.content == r2.content
    grids = list((app.state.settings.data / "grids").rglob("r16.v2.npz"))
    assert len(grids) == 1
    # A temp file of a process killed while saving (nobody holds its lock) is removed at the next save there.
    stale = grids[0].parent / ".tmp-abc.npz"
    stale.write_bytes(b"half")
    async with aclient(app) as c:
        r = await c.get("/meshes/teapot/frame", params={**p, "resolution": 32})
    assert r.status_code == 200 and not stale.exists()


# -- the LRU cache -------------------------------------------------------------

class Blob:
    def __init__(self, n):
        self.nbytes = n


def test_lru_evicts_by_bytes():
    c = LRUCache(100)
    for k in "abc":
        c.get_or_build(k, lambda: Blob(40))
    assert c.info()["entries"] == 2 and not c.peek("a") and c.peek("b") and c.peek("c")
    c.get_or_build("b", lambda: pytest.fail("cached"))  # b becomes most recent
    c.get_or_build("d", lambda: Blob(40))
    assert c.peek("b") and c.peek("d") and not c.peek("c")
    v, hit = c.get_or_build("huge", lambda: Blob(1000))  # larger than the budget: served, not cached
    assert not hit and v.nbytes == 1000 and not c.peek("huge") and c.info()["bytes"] <= 100


def test_lru_single_flight_and_errors():
    c = LRUCache(1 << 20)
    calls = []
    gate = threading.Event()

    def build():
        calls.append(1)
        gate.wait(5)
        return Blob(1)

    # every thread must have taken its decision (owner or waiter) under the cache's lock before the
    # build may finish; a sleep would only hope so, and a late thread would find the value cached
    # and pass without testing the single flight
    passed = threading.Condition()
    entered = [0]

    class CountingLock:
        def __init__(self, lock):
            self.lock = lock

        def __enter__(self):
            self.lock.acquire()

        def __exit__(self, *exc):
            self.lock.release()
            with passed:
                entered[0] += 1
                passed.notify_all()

    c._lock = CountingLock(c._lock)
    results = []
    threads = [threading.Thread(target=lambda: results.append(c.get_or_build("k", build))) for _ in range(8)]
    for t in threads:
        t.start()
    with passed:
        assert passed.wait_for(lambda: entered[0] >= 8 and calls, timeout=10), "the threads never all asked"
    gate.set()
    for t in threads:
        t.join(5)
    assert len(calls) == 1 and len(results) == 8
    assert len({id(v) for v, _ in results}) == 1
    assert sorted(hit for _, hit in results) == [False] + [True] * 7

    def fail():
        raise engine.StructureError("too big")

    for _ in range(2):  # errors are not cached: every try builds again
        with pytest.raises(engine.StructureError):
            c.get_or_build("bad", fail)
    assert not c.peek("bad")


def _frame(app, mesh_id, **params):
    async def go():
        async with aclient(app) as c:
            return await c.get(f"/meshes/{mesh_id}/frame", params={"width": 16, "height": 12, **params})
    return anyio.run(go)


def test_delete_during_a_build_keeps_nothing(tmp_path, monkeypatch):
    """A DELETE while the mesh's grid is being voxelized: the frame asked before it is still
    served, but neither its grid is written to disk nor anything of it cached."""
    app = make_app(tmp_path, warmup=False)
    pipeline = app.state.pipeline
    started, release = threading.Event(), threading.Event()
    voxelize = engine.voxelize

    def voxelize_when_released(mesh, resolution, **limits):
        started.set()
        assert release.wait(60)
        return voxelize(mesh, resolution, **limits)

    monkeypatch.setattr(engine, "voxelize", voxelize_when_released)
    body = (DATA / "sphereWithHole.stl").read_bytes()

    async def upload():
        async with aclient(app) as c:
            r = await c.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
            assert r.status_code == 201, r.text
            return r.json()["id"]

    async def delete(mid):
        async with aclient(app) as c:
            return (await c.delete(f"/meshes/{mid}")).status_code

    mid = anyio.run(upload)
    answer = {}
    frame = threading.Thread(target=lambda: answer.update(r=_frame(app, mid, resolution=16)))
    frame.start()
    assert started.wait(60)
    assert anyio.run(delete, mid) == 204
    release.set()
    frame.join(120)
    assert answer["r"].status_code == 200, answer["r"].text
    assert not list(pipeline.grid_files.root.rglob("*.npz")) and not list(pipeline.grid_files.root.rglob("*.json"))
    assert pipeline.cache.info()["entries"] == 0
    # The same bytes again, nothing deleted: the grid is persisted and all three steps cached.
    mid = anyio.run(upload)
    assert _frame(app, mid, resolution=16).status_code == 200
    assert pipeline.grid_files.path(mid, 16).exists() and pipeline.cache.info()["entries"] == 3


def test_cache_budget_counts_the_grid_a_structure_keeps(tmp_path):
    """Real structures under a small VOXCAST_CACHE_BYTES: what the cached entries keep alive
    (a structure keeps its grid, whether or not the grid's own entry is still cached) stays
    within the budget, and entries are evicted to keep it so."""
    mesh = engine.load_mesh(MODELS / "teapot.stl")
    grids = {r: engine.voxelize(mesh, r) for r in (32, 64)}
    own = {(r, kind): engine.build(grids[r], kind).nbytes for r in grids for kind in engine.KINDS}
    # The k3tree at 32 is built, then asked again (a hit refreshes it, not its grid), then the
    # array at 64 needs room: a cache counting structures without their grids would evict the
    # grid at 32 alone and keep the k3tree, which still holds that grid, over the budget.
    budget = (mesh.triangles.nbytes + own[32, "k3tree"] + grids[64].nbytes + own[64, "array"]
              + grids[32].nbytes // 2)
    app = make_app(tmp_path, cache_bytes=budget, warmup=False)
    cache = app.state.pipeline.cache
    key = app.state.store.get("teapot").content_key

    def kept_alive() -> int:
        n = mesh.triangles.nbytes if cache.peek(("mesh", key)) else 0
        for r, grid in grids.items():
            structures = [kind for kind in engine.KINDS if cache.peek(("structure", key, r, kind))]
            n += sum(own[r, kind] for kind in structures)
            if structures or cache.peek(("grid", key, r)):
                n += grid.nbytes
        return n

    for r, kind in ((32, "k3tree"), (32, "k3tree"), (64, "array"), (64, "k3tree"), (32, "octree")):
        assert _frame(app, "teapot", resolution=r, structure=kind).status_code == 200
        assert cache.info()["bytes"] <= budget and kept_alive() <= budget, (r, kind, cache.info())
    assert cache.info()["evictions"] > 0
    assert any(cache.peek(("structure", key, r, kind)) for r in grids for kind in engine.KINDS)


def test_a_cached_structure_is_sized_with_what_its_frames_build(tmp_path):
    """The cache sizes an entry once, when it stores it: a tree's coarse blocks and skip map
    (built by its first frame otherwise) are built before that, and the light views a sun's
    shadows keep on it are counted at their most (engine.light_views_bytes), so every entry's
    size still bounds the memory it holds after any number of frames, and is that memory once
    as many suns as it keeps have been seen."""
    app = make_app(tmp_path, warmup=False)
    cache = app.state.pipeline.cache
    key = app.state.store.get("teapot").content_key
    suns = ("-1,-2,-1", "1,-2,0.5", "0,-1,0")
    for kind in ("k3tree", "octree", "array"):
        assert _frame(app, "teapot", resolution=32, structure=kind).status_code == 200
        s, size = cache._items[("structure", key, 32, kind)]
        assert size == s.nbytes + s.grid.nbytes + engine.light_views_bytes(s)
        assert ("_skip" in s.__dict__) == s.skips_empty_space
        for w, h in ((640, 480), (40, 30)):  # frames large and small: every block grid
            assert _frame(app, "teapot", resolution=32, structure=kind, width=w, height=h).status_code == 200
        for sun in suns:  # a sun's view kept per direction, the least recent dropped
            assert _frame(app, "teapot", resolution=32, structure=kind, width=64, height=48, light=sun,
                          shadows="true").status_code == 200
            assert s.nbytes + s.grid.nbytes <= size, (kind, sun)
        assert s.nbytes + s.grid.nbytes == size, kind


class _WatchedCondition(threading.Condition):
    """A Condition that counts the threads, other than the one that made it, that have waited
    on it: a holder blocked inside the budget, seen without guessing how long it takes to get there."""

    def __init__(self):
        super().__init__()
        self._watcher = threading.get_ident()
        self._waited: set[int] = set()
        self.waits = 0

    def wait(self, timeout=None):
        me = threading.get_ident()
        if me != self._watcher and me not in self._waited:  # under the condition's lock, as wait() is
            self._waited.add(me)
            self.waits = len(self._waited)
            self.notify_all()  # wakes the watcher's wait_for (once a thread: no ping-pong of waiters)
        return super().wait(timeout)


def test_pixel_budget_blocks_what_does_not_fit_and_lets_in_what_does():
    from service.rendering import PixelBudget

    budget = PixelBudget(100)
    cond = budget._cond = _WatchedCondition()
    release = {name: threading.Event() for name in ("a", "b", "c", "huge")}
    inside: dict[str, int] = {}

    def hold(name: str, n: int) -> threading.Thread:
        def go():
            with budget.hold(n):
                with cond:
                    inside[name] = budget.in_use
                    cond.notify_all()
                assert release[name].wait(30)
        t = threading.Thread(target=go, daemon=True)
        t.start()
        return t

    def wait_until(predicate) -> None:
        with cond:
            assert cond.wait_for(predicate, timeout=30), (inside, budget.in_use, cond.waits)

    a = hold("a", 60)
    wait_until(lambda: "a" in inside)
    waits = cond.waits
    b = hold("b", 60)  # 60 + 60 > 100: must wait for a
    wait_until(lambda: cond.waits > waits or "b" in inside)
    assert "b" not in inside and budget.in_use == 60
    c = hold("c", 30)  # 60 + 30 fits beside a: does not queue behind b
    wait_until(lambda: "c" in inside)
    assert inside["c"] == 90 and "b" not in inside
    release["a"].set()
    wait_until(lambda: "b" in inside)  # a's 60 freed: b's 60 fits beside c's 30
    assert inside["b"] == 90
    for name in ("b", "c"):
        release[name].set()
    for t in (a, b, c):
        t.join(30)
    assert budget.in_use == 0
    huge = hold("huge", 500)  # more than the whole budget: held alone, as the whole budget
    wait_until(lambda: "huge" in inside)
    assert inside["huge"] == 100
    release["huge"].set()
    huge.join(30)
    assert budget.in_use == 0 and not any(t.is_alive() for t in (a, b, c, huge))


def test_a_frame_waits_for_the_apps_pixel_budget(tmp_path):
    """The frame route renders inside VOXCAST_RENDER_PIXELS, taking its width*height from it:
    with all but that many pixels less one held here, the frame's render waits for them, and
    is served once they are given back."""
    app = make_app(tmp_path, render_pixels=1000, warmup=False)
    budget = app.state.render_budget
    cond = budget._cond = _WatchedCondition()
    answer: dict[str, httpx.Response] = {}

    def frame() -> None:
        answer["r"] = _frame(app, "teapot", resolution=16)  # 16 x 12 pixels, the default scene
        with cond:
            cond.notify_all()

    with budget.hold(1000 - 16 * 12 + 1):
        thread = threading.Thread(target=frame)
        thread.start()
        with cond:  # the voxelization and build come first: allow for a kernel compile
            assert cond.wait_for(lambda: cond.waits or "r" in answer, timeout=300)
        assert "r" not in answer, f"rendered outside the budget: {answer['r'].status_code}"
    thread.join(120)
    assert answer["r"].status_code == 200 and budget.in_use == 0, answer["r"].text


# -- the store ------------------------------------------------------------------

def test_store_removes_abandoned_temp_files_only(tmp_path):
    """An unlocked temp file goes; one another live process holds (its lock) stays, whatever its
    name: the rule of service.tmpfiles, which survives restarts and other containers."""
    data = tmp_path / "data"
    (data / "tmp").mkdir(parents=True)
    (data / "meshes").mkdir()
    stale = data / "tmp" / "upload-abcd.stl"
    stale.write_bytes(b"half an upload")
    live = data / "tmp" / "upload-live.stl"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from service.tmpfiles import create_owned; "
         "f = create_owned(sys.argv[1]); print('locked', flush=True); time.sleep(60)", str(live)],
        stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[2])
    try:
        assert holder.stdout.readline().strip() == "locked"
        store = MeshStore(data, MODELS, 1000)
        assert [r.id for r in store.list()] == ["bunny", "menger", "teapot"]
        assert not stale.exists() and live.exists()
    finally:
        holder.kill()
        holder.wait(10)


def test_store_commit_and_delete(tmp_path):
    store = MeshStore(tmp_path, tmp_path / "no-models", 1 << 20)
    up = store.open_upload("stl")
    up.write((DATA / "Spider_binary.stl").read_bytes())
    up.close()
    rec, created = store.commit(up, "spider", engine.load_mesh(up.path))
    assert created and rec.triangles == 1368 and rec.degenerate_triangles == 56
    assert not up.path.exists()
    up = store.open_upload("stl")
    up.write((DATA / "Spider_binary.stl").read_bytes())
    up.close()
    rec2, created = store.commit(up, "other", engine.load_mesh(up.path))
    assert not created and rec2 == rec
    assert [r.id for r in MeshStore(tmp_path, tmp_path / "no-models", 1).list()] == [rec.id]  # a fresh process
    assert store.delete(rec.id) == rec and store.get(rec.id) is None and store.delete(rec.id) is None
    assert store.get("../etc/passwd") is None


# -- fuzzing the frame query: a 200 or a 422 naming a field that could be wrong, never a 500 --

from hypothesis import HealthCheck, event, given, settings, strategies as st  # noqa: E402
from service_support import assert_blames_a_suspect  # noqa: E402


def tagged(good, other):
    """(value, known good): values of ``good`` are valid on their own, ``other`` may be or not."""
    return st.one_of(st.sampled_from(good).map(lambda v: (v, True)), other.map(lambda v: (v, False)))


_num = st.one_of(st.integers(-50, 50).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                 st.sampled_from(["", "nan", "inf", "-0", "1e400", "abc", "0x10", " 3 "]))
_vec = st.one_of(st.lists(_num, min_size=0, max_size=4).map(",".join), st.text(max_size=12))
_FIELDS = {
    "structure": tagged(list(engine.KINDS), st.text(max_size=8)),
    "mode": tagged(list(engine.MODES), st.text(max_size=8)),
    "resolution": tagged(["16", "32"], st.one_of(st.sampled_from(["8", "100", "4096", "0", "-16", "16.0", "abc", ""]),
                                                 _num)),
    "width": tagged(["1", "8", "24"], st.one_of(st.sampled_from(["0", "5000", "x"]), _num)),
    "height": tagged(["1", "8", "16"], st.one_of(st.sampled_from(["0", "5000", ""]), _num)),
    "fov": tagged(["60", "1.5", "178.9"], st.one_of(st.sampled_from(["1", "179"]), _num)),
    # each a valid point on its own; eye == target or up along the view is the camera's error
    "eye": tagged(["40,30,50", "0,0,0", "5,5,5"], _vec),
    "target": tagged(["0,0,0", "5,5,5", "0,0,15"], _vec),
    "up": tagged(["0,1,0", "0,0,1", "0,0,0", "1,0,0"], _vec),
    "format": tagged(["png", "npy"], st.text(max_size=5)),
}


@pytest.fixture(scope="module")
def fuzz_app(tmp_path_factory):
    return make_app(tmp_path_factory.mktemp("fuzz"), warmup=False)


async def _both_routes(app, params):
    async with aclient(app) as c:
        return [(route, await c.get(f"/meshes/teapot/{route}", params=params)) for route in ("frame", "stats")]


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.fixed_dictionaries({}, optional=_FIELDS))
def test_fuzz_frame_query(fuzz_app, sent):
    sent.setdefault("width", ("8", True))
    sent.setdefault("height", ("8", True))
    sent.setdefault("resolution", ("16", True))
    # Keep the frames that would render small, so the fuzz stays fast.
    try:
        if int(sent["width"][0]) * int(sent["height"][0]) > 64 * 64:
            sent["width"] = ("bad", False)
    except ValueError:
        pass
    params = {name: value for name, (value, _) in sent.items()}
    for route, r in anyio.run(_both_routes, fuzz_app, params):
        event(f"{route} {r.status_code}")
        assert r.status_code in (200, 422), (route, params, r.status_code, r.text)
        if r.status_code == 422:
            # stats reads the camera fields only: the others are not its parameters
            assert_blames_a_suspect(r, sent if route == "frame" else
                                    {k: v for k, v in sent.items() if k != "format"}, "query")


# -- seams: the load test reads the engine's names; the service's modules import without a cycle --

def test_loadtest_runs_every_structure_and_mode_the_engine_registers():
    """A structure the engine registers is one the load test asks for and warms: the script
    reads ``engine.KINDS`` and ``engine.MODES`` when it is loaded, it does not spell them."""
    import importlib

    from engine.structures.base import unregister
    from service import loadtest

    toy = type("LoadToy", (engine.Structure,), {"kind": "loadtoy"})
    engine.register(toy)
    try:
        fresh = importlib.reload(loadtest)
        assert fresh.STRUCTURES == tuple(engine.KINDS) and fresh.STRUCTURES[-1] == "loadtoy"
        assert fresh.MODES == tuple(engine.MODES)
    finally:
        unregister("loadtoy")
        importlib.reload(loadtest)
    assert "loadtoy" not in loadtest.STRUCTURES


def _service_imports() -> dict[str, set[str]]:
    """module -> the service modules it imports anywhere in its text (a function's import too:
    a cycle hidden in a function is still one), from the source, without importing anything."""
    import ast

    root = Path(__file__).resolve().parents[2]
    files = {".".join(p.relative_to(root).with_suffix("").parts).removesuffix(".__init__"): p
             for p in (root / "service").rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package.split(".")
                base = base[:len(base) - node.level + 1] if node.level else []
                target = ".".join(base + ([node.module] if node.module else []))
                # "from . import meshes" names a module; "from .store import X" names the module itself
                names = [f"{target}.{a.name}" if f"{target}.{a.name}" in files else target for a in node.names]
            else:
                continue
            edges |= {n for n in names if n in files and n != mod}
        graph[mod] = edges
    return graph


def test_the_service_modules_import_each_other_without_a_cycle():
    graph = _service_imports()
    # the parser sees relative imports of modules and of names, from a package and from a module
    assert {"service.store", "service.routes"} <= graph["service.app"]
    assert {"service.routes.meshes", "service.schemas"} <= graph["service.routes"]
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(mod: str, path: list[str]) -> None:
        state[mod] = 1
        for dep in sorted(graph[mod]):
            assert state.get(dep) != 1, "import cycle: " + " -> ".join(path[path.index(dep):] + [dep])
            if dep not in state:
                visit(dep, path + [dep])
        state[mod] = 2

    for mod in sorted(graph):
        if mod not in state:
            visit(mod, [mod])


def test_the_shared_grid_names_have_one_home_and_keep_their_old_one():
    """``GridStore`` and ``StorageFull`` live in ``service.grid_store``; ``service.store``
    still offers them (the S3 backend and the app import them from there)."""
    from service import grid_files, grid_store, store

    assert store.GridStore is grid_files.GridStore is grid_store.GridStore
    assert store.StorageFull is grid_files.StorageFull is grid_store.StorageFull
    assert isinstance(MeshStore(Path("unused"), Path("unused"), 1).grids, grid_store.GridStore)
