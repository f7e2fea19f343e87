"""Named views and projections over HTTP (issue 30): ``view``, ``projection`` and ``ortho_height``
on ``GET`` and ``POST /meshes/{id}/frame``; thumbnails, turntables and batches (``POST /frames``).

Every frame is compared pixel for pixel with ``engine.render`` of the camera the engine's own
``Camera.view`` / ``Camera.framing_with`` make for the same request, on the teapot at 32^3
through the ASGI transport (small frames: a few milliseconds each once compiled).
"""

from __future__ import annotations

import io
import re

import anyio
import httpx
import numpy as np
import pytest
from PIL import Image
import trimesh

import engine

from service.app import create_app
from service.caching import MAX_AGE
from service.settings import Settings
from service_support import MODELS

MESH = "teapot"
RES = 32
W, H = 40, 30
BASE = {"resolution": RES, "width": W, "height": H}


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    settings = Settings(data=tmp_path_factory.mktemp("views") / "data", models=MODELS, warmup=False)
    return create_app(settings)


@pytest.fixture(scope="module")
def teapot():
    mesh = engine.load_mesh(MODELS / f"{MESH}.stl")
    return mesh, engine.build(engine.voxelize(mesh, RES), "k3tree")


def send(app, *requests):
    """(method, path, params-or-body[, headers]) through the ASGI transport; the responses in order.
    A GET's third item is its query, a POST's its JSON body (raw bytes: the body as it is)."""

    async def go():
        out = []
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=300) as c:
            for method, path, arg, *headers in requests:
                h = headers[0] if headers else None
                if method in ("GET", "DELETE"):
                    out.append(await c.request(method, path, params=arg, headers=h))
                elif isinstance(arg, bytes):
                    out.append(await c.post(path, content=arg, headers=h))
                else:
                    out.append(await c.post(path, json=arg, headers=h))
        return out

    return anyio.run(go)


def frame(app, **params):
    (r,) = send(app, ("GET", f"/meshes/{MESH}/frame", {**BASE, **params}))
    return r


def rgb(r: httpx.Response) -> np.ndarray:
    assert r.status_code == 200, r.text
    return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGB"))


# -- views and projections on /frame ------------------------------------------------------

@pytest.mark.parametrize("view, projection", [("iso", "perspective"), ("front", "orthographic"),
                                              ("top", "perspective"), ("left", "orthographic"),
                                              ("bottom", "orthographic")])
def test_view_frame_is_the_engines_view(app, teapot, view, projection):
    mesh, structure = teapot
    want = engine.render(structure, engine.Camera.view(mesh.bounds, view, W, H, projection=projection))
    got = rgb(frame(app, view=view, projection=projection))
    assert got.shape == (H, W, 3)
    assert np.array_equal(got, want.rgb)
    assert (got != 255).any() and (got == 255).any()  # the teapot and the background both in it


def test_views_differ_from_each_other_and_from_the_default(app):
    frames = [rgb(frame(app, **p)).tobytes() for p in
              ({}, {"view": "front"}, {"view": "back"}, {"view": "top"}, {"view": "front", "projection": "orthographic"})]
    assert len(set(frames)) == len(frames)


def test_explicit_eye_and_up_override_the_view(app, teapot):
    # the view's target (the centre) and its framing stay; the given eye and up replace its own
    mesh, structure = teapot
    eye, up = (60.0, 20.0, 40.0), (0.0, 0.0, 1.0)
    cam = engine.Camera.framing_with(mesh.bounds, eye=eye, up=up, width=W, height=H, view="top")
    assert np.allclose(cam.target, engine.Camera.view(mesh.bounds, "top", W, H).target)
    want = engine.render(structure, cam).rgb
    got = rgb(frame(app, view="top", eye="60,20,40", up="0,0,1"))
    assert np.array_equal(got, want)
    assert not np.array_equal(got, rgb(frame(app, view="top")))


def test_ortho_height_sets_the_frames_height(app, teapot):
    mesh, structure = teapot
    cam = engine.Camera.framing_with(mesh.bounds, width=W, height=H, projection="orthographic", ortho_height=80.0,
                                     view="front")
    assert cam.ortho_height == 80.0
    got = rgb(frame(app, view="front", projection="orthographic", ortho_height=80))
    assert np.array_equal(got, engine.render(structure, cam).rgb)
    # twice the height: the teapot covers fewer pixels
    auto = rgb(frame(app, view="front", projection="orthographic"))
    assert (got != 255).any(axis=2).sum() < (auto != 255).any(axis=2).sum()


def test_depth_of_an_orthographic_view_is_the_engines(app, teapot):
    mesh, structure = teapot
    cam = engine.Camera.view(mesh.bounds, "right", W, H, projection="orthographic")
    r = frame(app, view="right", projection="orthographic", format="npy")
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(np.load(io.BytesIO(r.content)), engine.render(structure, cam, "depth").depth)


@pytest.mark.parametrize("extra", [{"view": "iso"}, {"view": "right", "projection": "orthographic"},
                                   {"view": "top", "projection": "orthographic", "ortho_height": 50.5},
                                   {"projection": "orthographic", "eye": [40, 30, 50]}])
def test_post_is_the_get_frame(app, extra):
    query = {k: ",".join(map(str, v)) if isinstance(v, list) else v for k, v in extra.items()}
    g, p = send(app, ("GET", f"/meshes/{MESH}/frame", {**BASE, **query}),
                ("POST", f"/meshes/{MESH}/frame", {**BASE, **extra}))
    assert g.status_code == p.status_code == 200, (g.text, p.text)
    assert g.content == p.content


BAD = [
    ({"view": "diagonal"}, "view"),
    ({"view": "ISO"}, "view"),
    ({"projection": "fisheye"}, "projection"),
    ({"projection": "orthographic", "ortho_height": 0}, "ortho_height"),
    ({"projection": "orthographic", "ortho_height": -2}, "ortho_height"),
    ({"projection": "orthographic", "ortho_height": "nan"}, "ortho_height"),
    ({"projection": "orthographic", "ortho_height": "inf"}, "ortho_height"),
    ({"ortho_height": 10}, "ortho_height"),  # a perspective frame has no height
    ({"view": "top", "up": [0, 1, 0]}, "camera"),  # up along the top view's direction
]


@pytest.mark.parametrize("params, field", BAD, ids=[str(p) for p, _ in BAD])
def test_bad_view_values_are_422(app, params, field):
    r = frame(app, **{k: ",".join(map(str, v)) if isinstance(v, list) else v for k, v in params.items()})
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith(field), r.json()
    if not any(isinstance(v, str) and v in ("nan", "inf") for v in params.values()):  # JSON has no nan
        (p,) = send(app, ("POST", f"/meshes/{MESH}/frame", {**BASE, **params}))
        assert p.status_code == 422 and p.json()["detail"].startswith(field), p.json()


def test_openapi_takes_the_views_and_projections_from_the_engine(app):
    (r,) = send(app, ("GET", "/openapi.json", None))
    doc = r.json()
    params = {p["name"]: p for p in doc["paths"]["/meshes/{mesh_id}/frame"]["get"]["parameters"]}
    body = doc["components"]["schemas"]["FrameRequest"]["properties"]

    def enum(schema):
        return next(s["enum"] for s in schema.get("anyOf", [schema]) if "enum" in s)

    for where in (params["view"]["schema"], body["view"]):
        assert enum(where) == list(engine.camera.VIEWS)
    for where in (params["projection"]["schema"], body["projection"]):
        assert enum(where) == list(engine.camera.PROJECTIONS)
    for where in (params["ortho_height"]["schema"], body["ortho_height"]):
        number = next(s for s in where["anyOf"] if s.get("type") == "number")
        assert number["exclusiveMinimum"] == 0 and number["maximum"] == engine.camera.MAX_COORDINATE
    stats = {p["name"] for p in doc["paths"]["/meshes/{mesh_id}/stats"]["get"]["parameters"]}
    assert {"view", "projection", "ortho_height"} <= stats


# -- thumbnails ----------------------------------------------------------------------------

def test_resolution_for_the_size():
    from service.routes.views import resolution_for

    assert [resolution_for(s, 2048) for s in (1, 16, 17, 24, 256, 257, 1000)] == [16, 16, 32, 32, 256, 512, 512]
    assert resolution_for(256, 64) == 64  # never over the app's VOXCAST_MAX_RESOLUTION


@pytest.mark.parametrize("query, res, view, projection", [
    ({"size": 24}, 32, "iso", "perspective"),
    ({"size": 20, "view": "front", "projection": "orthographic", "structure": "octree"}, 32, "front", "orthographic"),
    ({"size": 20, "transparent": "false"}, 32, "iso", "perspective"),
])
def test_thumbnail_is_the_engines_view_at_the_resolution_for_its_size(app, teapot, query, res, view, projection):
    mesh, _ = teapot
    size = query["size"]
    transparent = query.get("transparent") != "false"  # transparent by default
    structure = engine.build(engine.voxelize(mesh, res), query.get("structure", "k3tree"))
    frame = engine.render(structure, engine.Camera.view(mesh.bounds, view, size, size, projection=projection),
                          alpha=transparent)
    want = frame.rgba() if transparent else frame.rgb
    first, again = send(app, ("GET", f"/meshes/{MESH}/thumbnail", query), ("GET", f"/meshes/{MESH}/thumbnail", query))
    for r in (first, again):
        assert r.headers["content-type"] == "image/png" and r.headers["x-resolution"] == str(res)
        im = Image.open(io.BytesIO(r.content))
        assert im.mode == ("RGBA" if transparent else "RGB")
        assert np.array_equal(np.asarray(im), want)
    if transparent:
        assert (want[..., 3] == 0).any() and (want[..., 3] == 255).any()  # misses clear, hits opaque
    assert again.headers["x-cache"] == "hit"  # the second comes from the cached structure


def test_thumbnail_default_is_a_256_square_at_256(app, teapot):
    mesh, _ = teapot
    (r,) = send(app, ("GET", f"/meshes/{MESH}/thumbnail", None))
    assert r.headers["x-resolution"] == "256"
    assert np.asarray(Image.open(io.BytesIO(r.content))).shape == (256, 256, 4)


@pytest.mark.parametrize("query, field", [({"size": 0}, "size"), ({"size": 1025}, "size"), ({"size": "x"}, "size"),
                                          ({"view": "diagonal"}, "view"), ({"projection": "x"}, "projection"),
                                          ({"size": "1.5"}, "size")])
def test_bad_thumbnail_query_is_422(app, query, field):
    (r,) = send(app, ("GET", f"/meshes/{MESH}/thumbnail", query))
    assert r.status_code == 422 and r.json()["detail"].startswith(field), r.status_code


def test_thumbnail_of_no_mesh_is_404(app):
    (r,) = send(app, ("GET", "/meshes/nosuchmesh/thumbnail", {"size": 16}))
    assert r.status_code == 404 and r.json()["detail"].startswith("mesh_id"), r.text


# -- turntables ----------------------------------------------------------------------------

def test_orbit_cameras_turn_about_y_at_one_distance(teapot):
    mesh, _ = teapot
    b = np.asarray(mesh.bounds, dtype=np.float64).reshape(2, 3)
    centre = b.mean(axis=0)
    cams = engine.Camera.orbit(mesh.bounds, 8, 30, 20)
    offsets = np.array([c.eye - centre for c in cams])
    assert len(cams) == 8 and all(np.allclose(c.target, centre) for c in cams)
    dist = np.linalg.norm(offsets, axis=1)
    assert np.allclose(dist, dist[0]) and np.allclose(offsets[:, 1], offsets[0, 1])  # a circle about +y
    assert np.allclose(offsets[0] / dist[0], np.ones(3) / np.sqrt(3))  # starts at the iso view
    angles = np.degrees(np.arctan2(offsets[:, 0], offsets[:, 2]))  # counter-clockwise seen from +y
    assert np.allclose(np.diff(np.unwrap(np.radians(angles))), np.radians(45.0))
    # the whole box in every frame: every corner projects inside the image
    corners = np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    for c in cams:
        v = corners - c.eye
        z = v @ c.forward
        tan_v = np.tan(np.radians(c.fov) / 2)
        assert (np.abs(v @ c.true_up / z) <= tan_v + 1e-12).all()
        assert (np.abs(v @ c.right / z) <= tan_v * 30 / 20 + 1e-12).all()
    # and no farther than it must: some frame's corner touches its margin
    assert any(np.isclose(np.max(np.abs(np.c_[(corners - c.eye) @ c.right / 1.5, (corners - c.eye) @ c.true_up]
                                        / ((corners - c.eye) @ c.forward)[:, None])),
                          np.tan(np.radians(c.fov) / 2) * 0.9) for c in cams)


def turntable(app, **query):
    (r,) = send(app, ("GET", f"/meshes/{MESH}/turntable", query))
    return r


def decoded(r: httpx.Response) -> list[np.ndarray]:
    im = Image.open(io.BytesIO(r.content))
    out = []
    for i in range(getattr(im, "n_frames", 1)):
        im.seek(i)
        out.append(np.asarray(im.convert("RGB")))
    return out


def test_apng_turntable_frames_are_the_engines_orbit(app, teapot):
    mesh, structure = teapot  # 24 pixels: the grid at 32, the fixture's
    r = turntable(app, frames=5, size=24, format="apng")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/apng" and r.headers["x-frames"] == "5"
    assert r.headers["x-resolution"] == "32"
    assert Image.open(io.BytesIO(r.content)).format == "PNG"
    frames = decoded(r)
    assert len(frames) == 5
    for got, cam in zip(frames, engine.Camera.orbit(mesh.bounds, 5, 24, 24)):
        assert np.array_equal(got, engine.render(structure, cam).rgb)
    assert len({f.tobytes() for f in frames}) == 5  # it turns


@pytest.mark.parametrize("fmt, media", [("gif", "image/gif"), ("webp", "image/webp")])
def test_gif_and_webp_turntables_have_every_frame(app, fmt, media):
    r = turntable(app, frames=4, size=20, format=fmt, fps=10)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == media
    im = Image.open(io.BytesIO(r.content))
    assert im.format == fmt.upper() and im.size == (20, 20) and im.n_frames == 4


def test_turntable_rays_are_bounded_before_rendering(tmp_path):
    small = create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False, max_rays=1000))
    over = turntable(small, frames=2, size=24, format="gif")  # 1152 rays
    assert over.status_code == 422 and over.json()["detail"].startswith("rays"), over.text
    assert "VOXCAST_MAX_RAYS" in over.json()["detail"]
    assert not list((tmp_path / "data").rglob("*.npz"))  # refused before any grid was voxelized or kept
    assert turntable(small, frames=1, size=24, format="gif").status_code == 200  # 576 rays
    assert list((tmp_path / "data").rglob("*.npz"))  # which did voxelize and keep its grid


@pytest.mark.parametrize("query, field", [({"frames": 0}, "frames"), ({"frames": 121}, "frames"),
                                          ({"size": 513}, "size"), ({"format": "tiff"}, "format"),
                                          ({"fps": 0}, "fps"), ({"view": "x"}, "view")])
def test_bad_turntable_query_is_422(app, query, field):
    r = turntable(app, **query)
    assert r.status_code == 422 and r.json()["detail"].startswith(field), r.status_code


# -- batches -------------------------------------------------------------------------------

BATCH = [{**BASE, "view": "iso"}, {**BASE, "view": "front", "projection": "orthographic"},
         {**BASE, "eye": [60, 20, 40], "width": 24, "height": 20, "mode": "normals"},
         {**BASE, "view": "top", "format": "npy"},
         {**BASE, "view": "left", "format": "webp", "background": "transparent", "quality": 50},
         {**BASE, "view": "right", "format": "jpeg"}]


def batch(app, mesh=MESH, **body):
    (r,) = send(app, ("POST", f"/meshes/{mesh}/frames", body))
    return r


def test_batch_zip_holds_each_frame_as_post_frame_renders_it(app, teapot):
    import zipfile

    r = batch(app, frames=BATCH)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/zip" and r.headers["x-frames"] == "6"
    z = zipfile.ZipFile(io.BytesIO(r.content))
    assert z.namelist() == ["000.png", "001.png", "002.png", "003.npy", "004.webp", "005.jpg"]
    singles = send(app, *[("POST", f"/meshes/{MESH}/frame", f) for f in BATCH])
    for name, single in zip(z.namelist(), singles):
        assert single.status_code == 200 and z.read(name) == single.content, name
    mesh, structure = teapot  # and the first straight from the engine
    want = engine.render(structure, engine.Camera.view(mesh.bounds, "iso", W, H)).rgb
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(z.read("000.png"))).convert("RGB")), want)


def test_batch_sheet_places_the_frames_row_by_row(app):
    frames = BATCH[:3]
    r = batch(app, frames=frames, layout="sheet")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png", r.text
    sheet = rgb(r)
    assert sheet.shape == (2 * H, 2 * W, 3)  # ceil(sqrt(3)) = 2 columns, cells of the largest frame
    singles = [rgb(s) for s in send(app, *[("POST", f"/meshes/{MESH}/frame", f) for f in frames])]
    assert np.array_equal(sheet[:H, :W], singles[0]) and np.array_equal(sheet[:H, W:], singles[1])
    assert np.array_equal(sheet[H:H + 20, :24], singles[2])
    assert (sheet[H + 20:, :] == 255).all() and (sheet[H:, W:] == 255).all()  # the rest is white
    one_row = rgb(batch(app, frames=frames, layout="sheet", columns=3))
    assert one_row.shape == (H, 3 * W, 3) and np.array_equal(one_row[:, 2 * W:2 * W + 24][:20], singles[2])


def test_batch_rays_are_bounded_for_the_whole_batch(tmp_path):
    small = create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False, max_rays=2000))
    frame = {"resolution": RES, "width": 30, "height": 30}  # 900 rays: each alone is under the limit
    over = batch(small, frames=[frame] * 3)
    assert over.status_code == 422 and over.json()["detail"].startswith("rays"), over.text
    assert "whole batch" in over.json()["detail"]
    assert not list((tmp_path / "data").rglob("*.npz"))  # refused before any grid was made
    assert batch(small, frames=[frame] * 2).status_code == 200
    assert list((tmp_path / "data").rglob("*.npz"))


@pytest.mark.parametrize("body, field", [
    ({"frames": []}, "frames"),
    ({"frames": [{"width": 8, "height": 8, "resolution": RES}] * 65}, "frames"),
    ({"frames": [{"view": "diagonal"}]}, "frames.0.view"),
    ({"frames": [{**BASE, "format": "npy"}], "layout": "sheet"}, "layout"),
    ({"frames": [BASE], "layout": "gallery"}, "layout"),
    ({"frames": [BASE], "columns": -1}, "columns"),
    ({"frames": [BASE], "columns": 65}, "columns"),
    ({"frames": [BASE], "extra": 1}, "extra"),
])
def test_bad_batch_is_422(app, body, field):
    r = batch(app, **body)
    assert r.status_code == 422 and r.json()["detail"].startswith(field), r.text


def test_batch_of_no_mesh_is_404(app):
    assert batch(app, mesh="nosuchmesh", frames=[BASE]).status_code == 404


def test_batch_sheet_over_its_pixels_is_refused_before_rendering(tmp_path):
    from service.routes.views import MAX_SHEET_PIXELS

    fresh = create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False))
    big = {"resolution": RES, "width": 4096, "height": 1024, "mode": "depth"}  # 4 Mpixel
    n = MAX_SHEET_PIXELS // (4096 * 1024) + 1  # cells of 4 Mpixel in one row: over the sheet's pixels
    r = batch(fresh, frames=[big] + [{**BASE, "mode": "depth"}] * (n - 1), layout="sheet", columns=n)
    assert r.status_code == 422 and r.json()["detail"].startswith("layout"), r.text
    assert not list((tmp_path / "data").rglob("*.npz"))  # nothing voxelized


# -- HTTP caching of thumbnails, turntables and batches --------------------------------------
# "Unrendered" is read from the app's own count of frames rendered (/health), not from a time.

SMALL = {"resolution": 16, "width": 12, "height": 10}
#: (method, path, query or body, the frames one answer renders)
VIEWS = {
    "thumbnail": ("GET", f"/meshes/{MESH}/thumbnail", {"size": 16}, 1),
    "turntable": ("GET", f"/meshes/{MESH}/turntable", {"frames": 3, "size": 16, "format": "apng"}, 3),
    "batch": ("POST", f"/meshes/{MESH}/frames", {"frames": [SMALL, {**SMALL, "view": "front"}]}, 2),
}


def rendered(app) -> int:
    (r,) = send(app, ("GET", "/health", None))
    return r.json()["frames_rendered"]


def etag_of(r: httpx.Response) -> str:
    assert r.status_code == 200, r.text
    tag = r.headers["etag"]
    assert re.fullmatch(r'"[0-9a-f]{32}"', tag), tag  # strong: no W/
    return tag


def call(app, view: str, arg=None, headers=None, path=None) -> httpx.Response:
    method, default_path, default_arg, _ = VIEWS[view]
    (r,) = send(app, (method, path or default_path, default_arg if arg is None else arg, headers))
    return r


@pytest.mark.parametrize("view", VIEWS)
def test_views_carry_a_strong_etag_and_are_cacheable_for_ever(app, view):
    n = VIEWS[view][3]
    before = rendered(app)
    first, again = call(app, view), call(app, view)
    assert etag_of(first) == etag_of(again) and first.content == again.content  # strong: the same bytes
    cc = [p.strip() for p in first.headers["cache-control"].split(",")]
    assert "public" in cc and "immutable" in cc and f"max-age={MAX_AGE}" in cc
    assert rendered(app) == before + 2 * n  # /health counts every frame of the answers


@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("header", ["{etag}", 'W/{etag}', '"0000", {etag}', "*"])
def test_a_matching_if_none_match_is_answered_unrendered(app, view, header):
    etag = etag_of(call(app, view))
    before = rendered(app)
    r = call(app, view, headers={"If-None-Match": header.format(etag=etag)})
    if VIEWS[view][0] == "GET":
        assert r.status_code == 304 and r.content == b"", r.text
        assert r.headers["etag"] == etag and "immutable" in r.headers["cache-control"]
    else:  # a POST: 412 (RFC 9110), like POST /frame's
        assert r.status_code == 412 and "If-None-Match" in r.json()["detail"], r.text
        assert r.headers["etag"] == etag and r.headers["cache-control"] == "no-store"
    assert rendered(app) == before


@pytest.mark.parametrize("view", VIEWS)
def test_a_non_matching_if_none_match_renders(app, view):
    etag = etag_of(call(app, view))
    before = rendered(app)
    r = call(app, view, headers={"If-None-Match": f'"0000", W/{etag}x'})
    assert etag_of(r) == etag
    assert rendered(app) == before + VIEWS[view][3]


def test_the_same_answer_has_the_same_etag_and_another_answer_another(app):
    thumb = etag_of(call(app, "thumbnail"))
    same = [call(app, "thumbnail", {"size": 16, "view": "iso", "transparent": "true", "structure": "k3tree"}),
            call(app, "thumbnail", {"projection": "perspective", "size": 16})]
    assert [etag_of(r) for r in same] == [thumb] * 2
    others = [
        call(app, "thumbnail", {"size": 17}),
        call(app, "thumbnail", {"size": 16, "transparent": "false"}),
        call(app, "thumbnail", {"size": 16, "view": "front"}),
        call(app, "thumbnail", {"size": 16, "structure": "octree"}),  # the same pixels, another request
        call(app, "turntable"),
        call(app, "turntable", {**VIEWS["turntable"][2], "format": "gif"}),
        call(app, "turntable", {**VIEWS["turntable"][2], "fps": 5}),
        call(app, "batch"),
        call(app, "batch", {**VIEWS["batch"][2], "layout": "sheet"}),
        call(app, "batch", {"frames": [SMALL]}),
        call(app, "thumbnail", path="/meshes/menger/thumbnail"),
    ]
    tags = [etag_of(r) for r in others]
    assert thumb not in tags and len(set(tags)) == len(tags)
    # a batch's png frames ignore quality, as a frame's ETag does; a batch of one frame is no frame
    png = {"frames": [{**SMALL, "quality": 7}, {**SMALL, "view": "front"}]}
    assert etag_of(call(app, "batch", png)) == etag_of(call(app, "batch"))
    (single,) = send(app, ("POST", f"/meshes/{MESH}/frame", SMALL))
    assert etag_of(single) != tags[-2]


def test_a_thumbnail_s_etag_follows_the_resolution_the_server_chooses(app, tmp_path):
    capped = create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False, max_resolution=16))
    mine, theirs = call(app, "thumbnail", {"size": 24}), call(capped, "thumbnail", {"size": 24})
    assert (mine.headers["x-resolution"], theirs.headers["x-resolution"]) == ("32", "16")
    assert mine.content != theirs.content and etag_of(mine) != etag_of(theirs)


@pytest.mark.parametrize("view, layout", [("turntable", None), ("batch", "sheet"), ("thumbnail", None)])
def test_an_etag_follows_pillow_where_pillow_encodes_the_answer(app, monkeypatch, view, layout):
    import service.caching

    arg = {**VIEWS[view][2], "layout": layout} if layout else None
    before = etag_of(call(app, view, arg))
    monkeypatch.setattr(service.caching, "pillow_version", lambda: "another Pillow")
    after = etag_of(call(app, view, arg))
    assert (after != before) == (view != "thumbnail")  # a thumbnail is the engine's own PNG


def test_a_batch_zip_is_the_same_bytes_whatever_the_clock(app, monkeypatch):
    import time
    import types
    import zipfile

    first = call(app, "batch")
    later = types.SimpleNamespace(time=lambda: time.time() + 3 * 86400, localtime=time.localtime)
    monkeypatch.setattr(zipfile, "time", later)  # zipfile stamps an entry with its clock unless told a time
    again = call(app, "batch")
    assert etag_of(first) == etag_of(again) and first.content == again.content


def test_a_deleted_mesh_s_views_are_404_not_a_stale_304(app):
    box = trimesh.creation.box(extents=(1.0, 1.5, 2.0)).export(file_type="stl")
    body = b"test_service_views delete".ljust(80, b" ") + box[80:]
    (up,) = send(app, ("POST", "/meshes", body, {"Content-Type": "model/stl"}))
    assert up.status_code in (200, 201), up.text
    mid = up.json()["id"]
    paths = {view: VIEWS[view][1].replace(MESH, mid) for view in VIEWS}
    etags = {view: etag_of(call(app, view, path=paths[view])) for view in VIEWS}
    (gone,) = send(app, ("DELETE", f"/meshes/{mid}", None))
    assert gone.status_code in (200, 204), gone.text
    before = rendered(app)
    for view in VIEWS:
        for header in (etags[view], "*"):
            r = call(app, view, headers={"If-None-Match": header}, path=paths[view])
            assert r.status_code == 404, (view, r.status_code)
            assert r.headers["cache-control"] == "no-store" and "etag" not in r.headers
    assert rendered(app) == before
