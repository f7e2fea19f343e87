"""``surface=voxel|contour`` over HTTP: the frame routes, thumbnails and turntables give the
engine's contour frame.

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
              client.post(url, json={"surface": 1, "width": 8, "height": 8}),
              client.get("/meshes/teapot/thumbnail", params={"surface": "mesh", "size": 8}),
              client.get("/meshes/teapot/thumbnail", params={"surface": "", "size": 8}),
              client.get("/meshes/teapot/turntable", params={"surface": "Contour", "size": 8, "frames": 2})):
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
    for picture in ("thumbnail", "turntable"):
        route = doc["paths"][f"/meshes/{{mesh_id}}/{picture}"]["get"]
        params = {q["name"]: q for q in route["parameters"]}
        assert params["surface"]["schema"]["enum"] == names, picture
        assert params["surface"]["schema"]["default"] == "voxel", picture
        assert "X-Surface" in route["responses"]["200"]["headers"], picture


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


# -- thumbnails and turntables ---------------------------------------------------------------

def _picture_reference(body: bytes, tmp_path, resolution: int):
    """(the mesh of these bytes; its k3tree, voxelized here with contours at the resolution the
    service chooses for the picture's size)."""
    path = tmp_path / "mesh.stl"
    path.write_bytes(body)
    mesh = engine.load_mesh(path)
    return mesh, engine.build(engine.voxelize(mesh, resolution, contours=True), "k3tree")


def _frames(r) -> list[np.ndarray]:
    from PIL import Image

    im = Image.open(io.BytesIO(r.content))
    out = []
    for i in range(im.n_frames):
        im.seek(i)
        out.append(np.asarray(im.convert("RGB")))
    return out


def test_a_contour_thumbnail_is_the_engines_through_every_structure_and_tagged_apart(client, tmp_path):
    body = _stl("thumbnails")
    mid = _upload(client, body)
    mesh, s = _picture_reference(body, tmp_path, 32)  # 20 pixels: a 32^3 grid
    cam = engine.Camera.view(mesh.bounds, "iso", 20, 20)
    want = {surface: engine.render(s, cam, alpha=True, surface=surface).to_png() for surface in engine.SURFACES}
    assert want["contour"] != want["voxel"]  # the teapot's slabs change its outline and shading at 32^3

    url = f"/meshes/{mid}/thumbnail"
    voxel = client.get(url, params={"size": 20})
    assert voxel.status_code == 200, voxel.text
    assert voxel.content == want["voxel"] and voxel.headers["X-Surface"] == "voxel"
    tags = set()
    for kind in engine.KINDS:  # the same bytes through every structure (their tags differ: another request)
        got = client.get(url, params={"size": 20, "structure": kind, "surface": "contour"})
        assert got.status_code == 200, got.text
        assert got.content == want["contour"], kind
        assert got.headers["X-Surface"] == "contour" and got.headers["X-Resolution"] == "32"
        tags.add(got.headers["ETag"])
    assert len(tags) == 3 and voxel.headers["ETag"] not in tags
    # the voxel thumbnail's tag is the one it had before surfaces (surface=voxel is left out of it)
    assert client.get(url, params={"size": 20, "surface": "voxel"}).headers["ETag"] == voxel.headers["ETag"]
    # a client holding the voxel thumbnail asking for the contour one gets the contour one, not a 304
    asked = {"size": 20, "surface": "contour"}
    contour = client.get(url, params=asked, headers={"If-None-Match": voxel.headers["ETag"]})
    assert contour.status_code == 200 and contour.content == want["contour"]
    held = client.get(url, params=asked, headers={"If-None-Match": contour.headers["ETag"]})
    assert held.status_code == 304


def test_contour_thumbnails_and_turntables_are_never_served_from_a_level(client, tmp_path):
    body = _stl("picture levels")
    mid = _upload(client, body)
    fine = client.get(f"/meshes/{mid}/frame", params={**CAMERA, "resolution": 64})
    assert fine.headers["X-Grid-Source"] == "voxelized", fine.text
    # voxel pictures at 32^3 (a 20-pixel thumbnail) and 16^3 (a 16-pixel turntable): levels, no contours
    thumb = f"/meshes/{mid}/thumbnail"
    spin, sp = f"/meshes/{mid}/turntable", {"frames": 3, "size": 16, "format": "apng"}
    voxel_thumb, voxel_spin = client.get(thumb, params={"size": 20}), client.get(spin, params=sp)
    assert [r.headers["X-Grid-Source"] for r in (voxel_thumb, voxel_spin)] == ["level", "level"]

    got = client.get(thumb, params={"size": 20, "surface": "contour"})
    assert got.status_code == 200, got.text
    assert got.headers["X-Grid-Source"] == "voxelized"  # the level replaced by a grid with contours
    mesh, s32 = _picture_reference(body, tmp_path, 32)
    assert got.content == engine.render(s32, engine.Camera.view(mesh.bounds, "iso", 20, 20), alpha=True,
                                        surface="contour").to_png()

    turned = client.get(spin, params={**sp, "surface": "contour"})
    assert turned.status_code == 200, turned.text
    assert (turned.headers["X-Grid-Source"], turned.headers["X-Surface"]) == ("voxelized", "contour")
    assert turned.headers["ETag"] != voxel_spin.headers["ETag"]
    _, s16 = _picture_reference(body, tmp_path, 16)
    cams = engine.Camera.orbit(mesh.bounds, 3, 16, 16)
    want = [engine.render(s16, cam, surface="contour").rgb for cam in cams]
    frames = _frames(turned)
    assert len(frames) == 3 and all(np.array_equal(f, w) for f, w in zip(frames, want))
    voxel_frames = _frames(voxel_spin)
    assert any(not np.array_equal(f, v) for f, v in zip(frames, voxel_frames))
    assert all(np.array_equal(f, engine.render(s16, cam).rgb) for f, cam in zip(voxel_frames, cams))
