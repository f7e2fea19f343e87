"""``surface=voxel|contour`` over HTTP: both frame routes give the engine's contour frame.

The references are the engine's own frames of a grid voxelized here with ``contours=True``
from the same bytes, through the same explicit camera (not the service's code run twice).
The session server serves the HTTP tests, each test with a mesh of its own (a header of its
own: another content key), so no other test's requests change its grids' sources; a grid
stored without contours (an earlier release's) is checked on an in-process app over a data
directory of its own.
"""

from __future__ import annotations

import io
import zipfile

import anyio
import httpx
import numpy as np

import engine
from service.app import create_app
from service.settings import Settings
from service_support import MODELS

TEAPOT = engine.load_mesh(MODELS / "teapot.stl")
EYE, TARGET = (0.9, 0.7, 1.1), (0.0, 0.2, 0.0)
CAMERA = {"width": 40, "height": 30, "eye": "0.9,0.7,1.1", "target": "0,0.2,0"}
BODY = {"width": 40, "height": 30, "eye": list(EYE), "target": list(TARGET)}
#: fog: a shaded pixel's colour then depends on its depth (the headlight's Lambert term alone
#: may not tell the surfaces apart on so small a frame)
FOG = 4.0


def _stl(tag: str) -> bytes:
    """The teapot's triangles (as float32, what an STL holds) under a header of its own."""
    tris = TEAPOT.triangles.astype(np.float32)
    rec = np.zeros(len(tris), dtype=[("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["v"] = tris
    return f"voxcast test_service_surface {tag}".encode().ljust(80, b" ") + np.uint32(len(tris)).tobytes() \
        + rec.tobytes()


def _upload(client, body: bytes) -> str:
    r = client.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
    assert r.status_code in (200, 201), r.text
    return r.json()["id"]


def _reference(body: bytes, tmp_path, resolution: int, kind: str = "k3tree"):
    """(the engine's structure of these bytes, voxelized with contours; the test's camera)."""
    path = tmp_path / "mesh.stl"
    path.write_bytes(body)
    grid = engine.voxelize(engine.load_mesh(path), resolution, contours=True)
    return engine.build(grid, kind), engine.Camera(EYE, TARGET, width=40, height=30)


def _npy(r) -> np.ndarray:
    return np.load(io.BytesIO(r.content), allow_pickle=False)


def test_get_and_post_give_the_engines_contour_frame(client, tmp_path):
    body = _stl("routes")
    mid = _upload(client, body)
    s, cam = _reference(body, tmp_path, 32)
    scene = engine.Scene(fog=FOG)
    want = engine.render(s, cam, scene=scene, surface="contour")
    want_voxel = engine.render(s, cam, scene=scene, surface="voxel")
    assert not np.array_equal(want.depth, want_voxel.depth)  # the scene tells the surfaces apart

    url, p = f"/meshes/{mid}/frame", {**CAMERA, "resolution": 32, "fog": FOG}
    got = client.get(url, params={**p, "surface": "contour"})
    voxel = client.get(url, params=p)
    posted = client.post(url, json={**BODY, "resolution": 32, "fog": FOG, "surface": "contour"})
    for r in (got, voxel, posted):
        assert r.status_code == 200, r.text
    assert got.content == posted.content == want.to_png()
    assert voxel.content == want_voxel.to_png() != got.content
    assert (got.headers["X-Surface"], voxel.headers["X-Surface"]) == ("contour", "voxel")
    # a GET and a POST of the same frame share their tag; a voxel and a contour frame do not
    assert got.headers["ETag"] == posted.headers["ETag"] != voxel.headers["ETag"]
    assert client.get(url, params={**p, "surface": "voxel"}).headers["ETag"] == voxel.headers["ETag"]
    assert client.get(url, params={**p, "surface": "contour"},
                      headers={"If-None-Match": voxel.headers["ETag"]}).status_code == 200

    # the raw depth and mode=depth follow the surface
    depth = client.get(url, params={**p, "surface": "contour", "format": "npy"})
    assert depth.status_code == 200, depth.text
    np.testing.assert_array_equal(_npy(depth), want.depth)
    shown = client.get(url, params={**p, "surface": "contour", "mode": "depth"})
    assert shown.content == engine.render(s, cam, mode="depth", scene=scene, surface="contour").to_png()

    # a batch's frames take it too
    batch = client.post(f"/meshes/{mid}/frames", json={"frames": [
        {**BODY, "resolution": 32, "surface": "contour", "format": "npy"}, {**BODY, "resolution": 32, "fog": FOG}]})
    assert batch.status_code == 200, batch.text
    with zipfile.ZipFile(io.BytesIO(batch.content)) as z:
        np.testing.assert_array_equal(np.load(io.BytesIO(z.read("000.npy"))), want.depth)
        assert z.read("001.png") == want_voxel.to_png()


def test_a_contour_frame_is_never_served_from_a_level(client, tmp_path):
    body = _stl("levels")
    mid = _upload(client, body)
    url, p = f"/meshes/{mid}/frame", {**CAMERA, "structure": "octree"}
    assert client.get(url, params={**p, "resolution": 64}).headers["X-Grid-Source"] == "voxelized"
    level = client.get(url, params={**p, "resolution": 16})
    assert level.headers["X-Grid-Source"] == "level"  # a voxel frame: coarsened, no contours
    got = client.get(url, params={**p, "resolution": 16, "surface": "contour", "format": "npy"})
    assert got.status_code == 200, got.text
    assert got.headers["X-Grid-Source"] == "voxelized"  # the level replaced by a grid with contours
    s, cam = _reference(body, tmp_path, 16, "octree")
    np.testing.assert_array_equal(_npy(got), engine.render(s, cam, surface="contour").depth)
    # the voxel frame of the grid that replaced the level: the same bytes
    again = client.get(url, params={**p, "resolution": 16})
    assert again.headers["X-Grid-Source"] == "memory" and again.content == level.content
    # a contour frame at a resolution coarsened for the stats only: voxelized too
    assert client.get(f"/meshes/{mid}/stats", params={**p, "resolution": 32}).json()["grid_source"] == "level"
    c32 = client.get(url, params={**p, "resolution": 32, "surface": "contour"})
    assert c32.status_code == 200 and c32.headers["X-Grid-Source"] == "voxelized", c32.text


def test_a_grid_stored_without_contours_is_voxelized_again_for_a_contour_frame(tmp_path):
    data = tmp_path / "data"
    app = lambda: create_app(Settings(data=data, models=MODELS, warmup=False))  # noqa: E731

    def get(*requests):
        async def go():
            async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app()), base_url="http://test",
                                         timeout=120) as c:
                return [await c.get(url, params=params) for url, params in requests]
        return anyio.run(go)

    url, p = "/meshes/teapot/frame", {**CAMERA, "resolution": 32, "format": "npy"}
    (first,) = get((url, p))
    assert first.headers["X-Grid-Source"] == "voxelized"
    (stored,) = (data / "grids").rglob("r32.v2.npz")
    grid = engine.VoxelGrid.load(stored)
    assert grid.contours is not None  # the service voxelizes with contours
    want = engine.render(engine.build(grid, "k3tree"), engine.Camera(EYE, TARGET, width=40, height=30),
                         surface="contour").depth
    grid.contours = None  # what an earlier release stored
    grid.save(stored)
    voxel, contour, again = get((url, p), (url, {**p, "surface": "contour"}), (url, {**p, "surface": "contour"}))
    assert voxel.headers["X-Grid-Source"] == "disk"  # a voxel frame needs no contours
    assert contour.status_code == 200, contour.text
    assert contour.headers["X-Grid-Source"] == "voxelized"
    np.testing.assert_array_equal(_npy(contour), want)
    assert again.headers["X-Grid-Source"] == "memory"
    assert engine.VoxelGrid.load(stored).contours is not None  # the file replaced by one with them
    (fresh,) = get((url, {**p, "surface": "contour"}))
    assert fresh.headers["X-Grid-Source"] == "disk" and fresh.content == contour.content


def test_a_bad_surface_is_a_422_naming_it(client):
    url = "/meshes/teapot/frame"
    for r in (client.get(url, params={"surface": "mesh", "width": 8, "height": 8}),
              client.post(url, json={"surface": "Contour", "width": 8, "height": 8}),
              client.post(url, json={"surface": 1, "width": 8, "height": 8})):
        assert r.status_code == 422, r.text
        assert "surface" in str(r.json()["detail"]), r.text


def test_the_openapi_document_lists_the_surface(client):
    doc = client.get("/openapi.json").json()
    names = list(engine.SURFACES)
    params = {q["name"]: q for q in doc["paths"]["/meshes/{mesh_id}/frame"]["get"]["parameters"]}
    assert params["surface"]["schema"]["enum"] == names
    assert params["surface"]["schema"]["default"] == "voxel"
    schemas = doc["components"]["schemas"]
    for model in ("FrameRequest", "BatchFrame"):
        assert schemas[model]["properties"]["surface"]["enum"] == names, model
    stats = {q["name"] for q in doc["paths"]["/meshes/{mesh_id}/stats"]["get"]["parameters"]}
    assert "surface" not in stats
    headers = doc["paths"]["/meshes/{mesh_id}/frame"]["get"]["responses"]["200"]["headers"]
    assert "X-Surface" in headers


def test_a_deadlines_plan_counts_no_level_for_a_contour_frame(tmp_path):
    """What the cost model is told a contour frame's structure costs: a level, or a grid held
    without contours, is a voxelization (``Pipeline.holdings``)."""
    app = create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False))

    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=120) as c:
            for r in (64, 16):
                got = await c.get("/meshes/teapot/frame", params={**CAMERA, "resolution": r, "structure": "octree"})
                assert got.status_code == 200, got.text
    anyio.run(go)
    pipeline, record = app.state.pipeline, app.state.store.get("teapot")
    levels = [64, 32, 16]
    assert pipeline.holdings(record, "octree", levels) == {64: "built", 32: "level", 16: "built"}
    assert pipeline.holdings(record, "octree", levels, contours=True) == {64: "built", 32: "voxelize",
                                                                          16: "voxelize"}
    assert pipeline.holdings(record, "k3tree", levels, contours=True) == {64: "grid", 32: "voxelize",
                                                                          16: "voxelize"}

    # and what a deadline's plan hands the cost model, for each surface
    from service import costmodel, rendering
    from service.schemas import FrameRequest

    class Recorder(costmodel.CostModel):
        def choose(self, key, build_key, levels, variants, remaining_ms, concurrency=1):
            self.asked = (key, list(levels))
            return super().choose(key, build_key, levels, variants, remaining_ms, concurrency)

    asked = {}
    for surface in engine.SURFACES:
        model = Recorder()
        frame = FrameRequest(resolution=64, structure="octree", surface=surface, deadline_ms=1000, **BODY)
        rendering.plan_deadline(model, pipeline, record, frame, "shaded", 1000.0)
        asked[surface] = model.asked
    assert asked["voxel"][1] == [(64, "built"), (32, "level"), (16, "built")]
    assert asked["contour"][1] == [(64, "built"), (32, "voxelize"), (16, "voxelize")]
    assert asked["voxel"][0] != asked["contour"][0]  # each surface's frames measured apart
