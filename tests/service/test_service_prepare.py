"""``POST /meshes?prepare=r``: the upload starts its first frame's structure as it answers, on
one background thread (service.first_frame); a frame asked meanwhile joins that build (one
voxelization, ``X-Cache: hit``); the grid's save comes after the structure is cached; a third
upload while one such build runs and one waits starts none; bad values are 422s. In process,
through httpx's ASGI transport, on small samples at 16^3."""

from __future__ import annotations

import threading
import time

import anyio
import httpx
import pytest

import engine
from service_support import DATA, MODELS
from service.app import create_app
from service.settings import Settings

SAMPLES = [DATA / "sphereWithHole.stl", DATA / "Spider_binary.stl", DATA / "octagonal_pocket.stl"]


def make_app(tmp_path, **overrides):
    return create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False, **overrides))


def call(app, method: str, path: str, **kw) -> httpx.Response:
    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=120) as c:
            return await c.request(method, path, **kw)
    return anyio.run(go)


def upload(app, path, **params) -> httpx.Response:
    return call(app, "POST", "/meshes", content=path.read_bytes(), headers={"Content-Type": "model/stl"},
                params=params)


def wait_for(condition, what: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {timeout} s"
        time.sleep(0.01)


@pytest.fixture
def held_voxelize(monkeypatch):
    """engine.voxelize held until ``release`` is set; ``started`` counts the calls begun."""
    real = engine.voxelize
    state = {"release": threading.Event(), "started": []}

    def held(mesh, resolution, **kw):
        state["started"].append(resolution)
        assert state["release"].wait(60)
        return real(mesh, resolution, **kw)

    monkeypatch.setattr(engine, "voxelize", held)
    yield state
    state["release"].set()


def test_a_frame_asked_during_the_prepared_build_joins_it_and_the_grid_is_saved_after(tmp_path, held_voxelize):
    app = make_app(tmp_path)
    pipeline = app.state.pipeline
    r = upload(app, SAMPLES[0], prepare=16, prepare_structure="octree")
    assert r.status_code == 201 and r.headers["x-prepare"] == "started", r.text
    mid = r.json()["id"]
    wait_for(lambda: held_voxelize["started"] == [16], "the prepared build's voxelization")
    answer = {}
    frame = threading.Thread(target=lambda: answer.update(r=call(
        app, "GET", f"/meshes/{mid}/frame", params={"resolution": 16, "structure": "octree", "width": 24,
                                                    "height": 16, "surface": "contour"})))
    frame.start()
    held_voxelize["release"].set()
    frame.join(120)
    f = answer["r"]
    assert f.status_code == 200, f.text
    # one voxelization: the frame waited for the upload's build instead of starting its own
    assert held_voxelize["started"] == [16] and f.headers["x-cache"] == "hit"
    assert f.headers["x-surface"] == "contour"
    key = ("structure", mid, 16, "octree")
    assert pipeline.cache.peek(key) and pipeline.cache.peek(("grid", mid, 16))
    wait_for(lambda: pipeline.grid_files.path(mid, 16).exists(), "the grid's save")
    # the same frame from a fresh voxelization: the same bytes
    fresh = make_app(tmp_path / "fresh")
    g = call(fresh, "POST", "/meshes", content=SAMPLES[0].read_bytes(), headers={"Content-Type": "model/stl"})
    assert g.status_code == 201
    again = call(fresh, "GET", f"/meshes/{mid}/frame", params={"resolution": 16, "structure": "octree",
                                                               "width": 24, "height": 16, "surface": "contour"})
    assert again.headers["x-cache"] == "miss" and again.content == f.content
    # the same bytes uploaded again: built already
    assert upload(app, SAMPLES[0], prepare=16, prepare_structure="octree").headers["x-prepare"] == "cached"


def test_the_save_of_a_prepared_grid_waits_for_the_structure_and_a_delete_stops_it(tmp_path):
    app = make_app(tmp_path)
    pipeline = app.state.pipeline
    mid = upload(app, SAMPLES[0]).json()["id"]
    record = app.state.store.get(mid)
    saves: list = []
    info = pipeline.structure(record, 16, "k3tree", contours=True, saves=saves)
    assert info.structure.contours is not None and pipeline.cache.peek(("structure", mid, 16, "k3tree"))
    assert len(saves) == 1 and not pipeline.grid_files.path(mid, 16).exists()
    saves[0]()
    assert pipeline.grid_files.load(mid, 16)[0].coords.tolist() == info.structure.grid.coords.tolist()
    # a delete between the build and its save: nothing is written
    mid = upload(app, SAMPLES[1]).json()["id"]
    record = app.state.store.get(mid)
    saves = []
    pipeline.structure(record, 16, "k3tree", saves=saves)
    assert call(app, "DELETE", f"/meshes/{mid}").status_code == 204
    saves[0]()
    assert not pipeline.grid_files.path(mid, 16).exists()


def test_one_prepared_build_runs_and_one_waits_the_next_upload_starts_none(tmp_path, held_voxelize):
    app = make_app(tmp_path)
    said = [upload(app, path, prepare=16).headers["x-prepare"] for path in SAMPLES]
    assert said == ["started", "started", "busy"]
    wait_for(lambda: held_voxelize["started"], "the first build")
    assert held_voxelize["started"] == [16]  # one at a time: the second waits for the first's thread
    held_voxelize["release"].set()
    wait_for(lambda: len(held_voxelize["started"]) == 2, "the waiting build")
    assert upload(app, MODELS / "teapot.stl").headers.get("x-prepare") is None  # not asked, not started


@pytest.mark.parametrize("params", [{"prepare": 24}, {"prepare": 8}, {"prepare": 64},
                                    {"prepare": 16, "prepare_structure": "bvh"}, {"prepare": "x"}])
def test_a_bad_prepare_is_a_422_and_stores_nothing(tmp_path, params):
    app = make_app(tmp_path, max_resolution=32)
    r = upload(app, SAMPLES[0], **params)
    assert r.status_code == 422 and "prepare" in r.text, r.text
    assert [m["id"] for m in call(app, "GET", "/meshes").json() if not m["builtin"]] == []


def test_the_headers_an_upload_answers_with_are_in_the_openapi_document(tmp_path):
    app = make_app(tmp_path)
    first = upload(app, SAMPLES[2], prepare=16)
    again = upload(app, SAMPLES[2], prepare=16)
    assert (first.status_code, again.status_code) == (201, 200)
    post = call(app, "GET", "/openapi.json").json()["paths"]["/meshes"]["post"]["responses"]
    for answer in (first, again):
        custom = {k for k in answer.headers if k.startswith("x-") or k == "location"}
        assert custom >= {"x-prepare", "location"}, answer.headers
        documented = {k.lower() for k in post[str(answer.status_code)].get("headers", {})}
        assert custom <= documented, (answer.status_code, custom - documented)
