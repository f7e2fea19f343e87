"""Images over HTTP: ``background=transparent`` (RGBA, alpha = coverage), ``format=jpeg|webp`` with ``quality``.

The alpha is checked against coverage computed here by brute force (every sample ray of the
service's camera against every occupied cell of the same mesh voxelized in the test), the
lossy formats against the PNG of the same frame.
"""
from __future__ import annotations

import io
import re

import numpy as np
import pytest
from PIL import Image

import engine
from service_support import MODELS

pytestmark = pytest.mark.usefixtures("check_alive")

W, H, RES = 24, 18, 16
FRAME = {"width": W, "height": H, "resolution": RES}


@pytest.fixture(scope="module")
def menger_coverage():
    """(samples -> (h, w) hit samples per pixel) of the service's default camera on the menger."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
    from voxref import first_hits

    mesh = engine.load_mesh(str(MODELS / "menger.stl"))
    grid = engine.voxelize(mesh, RES)
    cam = engine.Camera.framing(mesh.bounds, width=W, height=H)
    org = ((cam.eye - grid.origin) / grid.voxel_size).reshape(1, 3)

    def coverage(samples: int) -> np.ndarray:
        t, _, _ = first_hits(grid.coords, org, cam.directions(1.0 / grid.voxel_size, samples), n=grid.resolution)
        return np.isfinite(t).reshape(samples, H, W).sum(axis=0)

    return coverage


def decode(r) -> Image.Image:
    assert r.status_code == 200, r.text
    return Image.open(io.BytesIO(r.content))


def test_a_transparent_frame_is_rgba_with_its_coverage_as_alpha(client, menger_coverage):
    im = decode(client.get("/meshes/menger/frame", params={**FRAME, "background": "transparent"}))
    assert im.format == "PNG" and im.mode == "RGBA"
    a = np.asarray(im)[..., 3]
    assert np.array_equal(a, np.where(menger_coverage(1) > 0, 255, 0))
    # anti-aliased: the share of the 4 samples that hit (a JSON body: the same field)
    r = client.post("/meshes/menger/frame", json={**FRAME, "samples": 4, "background": "transparent"})
    a4 = np.asarray(decode(r))[..., 3]
    k = menger_coverage(4)
    assert np.array_equal(a4, np.floor(255 * k / 4 + 0.5).astype(np.uint8))
    assert ((a4 > 0) & (a4 < 255)).sum() >= 10
    # the default stays opaque RGB, the same pixels where the transparent frame is opaque
    opaque = decode(client.get("/meshes/menger/frame", params=FRAME))
    assert opaque.mode == "RGB"
    rgb = np.asarray(opaque)
    assert np.array_equal(np.asarray(im)[..., :3][a == 255], rgb[a == 255])


def test_jpeg_and_webp_at_a_quality(client):
    png = np.asarray(decode(client.get("/meshes/menger/frame", params=FRAME))).astype(int)
    for fmt in ("jpeg", "webp"):
        sizes = []
        for q in (5, 95):
            r = client.get("/meshes/menger/frame", params={**FRAME, "format": fmt, "quality": q})
            assert r.headers["content-type"] == f"image/{fmt}"
            im = decode(r)
            assert im.format == fmt.upper() and im.size == (W, H)
            sizes.append(len(r.content))
        assert np.abs(np.asarray(im.convert("RGB")).astype(int) - png).mean() < 12, fmt
        assert sizes[0] < sizes[1], fmt
    r = client.post("/meshes/menger/frame", json={**FRAME, "format": "webp", "background": "transparent"})
    im = decode(r)
    assert im.mode == "RGBA" and r.headers["content-type"] == "image/webp"
    clear = np.asarray(decode(client.get("/meshes/menger/frame", params={**FRAME, "background": "transparent"})))
    assert np.array_equal(np.asarray(im)[..., 3], clear[..., 3])


@pytest.mark.parametrize("params, blamed", [
    ({"format": "jpeg", "background": "transparent"}, "JPEG has no alpha"),
    ({"format": "webp", "quality": 0}, "quality"),
    ({"format": "jpeg", "quality": 101}, "quality"),
    ({"format": "jpeg", "quality": "high"}, "quality"),
    ({"format": "gif"}, "format"),
    ({"background": "clear"}, "background"),
])
def test_bad_image_parameters_are_422_naming_them(client, params, blamed):
    before = client.get("/health").json()["frames_rendered"]
    for r in (client.get("/meshes/menger/frame", params={**FRAME, **params}),
              client.post("/meshes/menger/frame", json={**FRAME, **params})):
        assert r.status_code == 422, r.text
        assert blamed in r.json()["detail"]
        assert r.headers["cache-control"] == "no-store"
    assert client.get("/health").json()["frames_rendered"] == before  # refused before rendering


def test_the_openapi_document_lists_the_image_types_and_parameters(client):
    doc = client.get("/openapi.json").json()
    get = doc["paths"]["/meshes/{mesh_id}/frame"]["get"]
    assert set(get["responses"]["200"]["content"]) == {"image/png", "image/jpeg", "image/webp",
                                                       "application/octet-stream"}
    params = {p["name"]: p["schema"] for p in get["parameters"]}
    assert params["quality"]["minimum"] == 1 and params["quality"]["maximum"] == 100
    assert {"jpeg", "webp", "png", "npy"} <= set(params["format"]["enum"])
    pattern = re.compile(params["background"]["pattern"])
    assert pattern.fullmatch("transparent") and pattern.fullmatch("1,2,3")
    assert not pattern.fullmatch("clear") and not pattern.fullmatch("Transparent")
