"""A frame's alpha (coverage) and its encodings: RGBA PNG, JPEG, WebP.

The coverage is checked against the brute-force reference (``voxref.first_hits``: every
sample ray against every occupied cell), not against the engine's own traversal.
"""
from __future__ import annotations

import io
import pathlib

import numpy as np
import pytest
from PIL import Image

import engine
from engine.errors import SceneError
from voxref import first_hits

MODELS = pathlib.Path(__file__).resolve().parents[2] / "models"

W, H = 24, 18


@pytest.fixture(scope="module")
def menger():
    mesh = engine.load_mesh(str(MODELS / "menger.stl"))
    grid = engine.voxelize(mesh, 16)
    cam = engine.Camera.framing(mesh.bounds, width=W, height=H)
    return grid, engine.build(grid, "k3tree"), cam


def reference_coverage(grid, cam, samples):
    """(h, w) hits among each pixel's samples, by brute force over the grid's cells."""
    org = ((cam.eye - grid.origin) / grid.voxel_size).reshape(1, 3)
    dirs = cam.directions(1.0 / grid.voxel_size, samples)
    t, _, _ = first_hits(grid.coords, org, dirs, n=grid.resolution)
    return np.isfinite(t).reshape(samples, H, W).sum(axis=0)


@pytest.mark.parametrize("samples", [1, 4])
def test_alpha_is_the_share_of_the_pixel_s_samples_that_hit(menger, samples):
    grid, s, cam = menger
    frame = engine.render(s, cam, "shaded", engine.Scene(samples=samples), alpha=True)
    k = reference_coverage(grid, cam, samples)
    expected = np.floor(255 * k / samples + 0.5).astype(np.uint8)
    assert np.array_equal(frame.alpha, expected)
    if samples > 1:  # the edges' fractional coverage is really there, not only 0 and 255
        assert ((expected > 0) & (expected < 255)).sum() >= 10


def test_without_alpha_the_frame_is_unchanged_and_partial_pixels_are_straight(menger):
    grid, s, cam = menger
    # a flat scene: every hit sample has the same colour, so a partly covered pixel's straight
    # colour is exactly that colour, while the opaque frame blends it with the background
    scene = engine.Scene(samples=4, lights=(), ambient=1.0, color=(200, 40, 10), background=(0, 0, 255))
    opaque = engine.render(s, cam, "shaded", scene)
    clear = engine.render(s, cam, "shaded", scene, alpha=True)
    assert opaque.alpha is None
    k = reference_coverage(grid, cam, 4)
    full_or_none = (k == 0) | (k == 4)
    assert np.array_equal(clear.rgb[full_or_none], opaque.rgb[full_or_none])
    part = ~full_or_none
    assert part.sum() >= 10
    assert (clear.rgb[part] == (200, 40, 10)).all()
    assert (opaque.rgb[part] != (200, 40, 10)).any(axis=1).all()


def test_rgba_png_round_trips_and_an_opaque_frame_stays_rgb(menger):
    _, s, cam = menger
    frame = engine.render(s, cam, "shaded", engine.Scene(samples=4), alpha=True)
    im = Image.open(io.BytesIO(frame.to_png()))
    assert im.mode == "RGBA"
    assert np.array_equal(np.asarray(im), frame.rgba())
    assert np.array_equal(frame.rgba()[..., 3], frame.alpha)
    opaque = engine.render(s, cam, "shaded", engine.Scene(samples=4))
    im = Image.open(io.BytesIO(opaque.to_png()))
    assert im.mode == "RGB" and np.array_equal(np.asarray(im), opaque.rgb)
    assert opaque.encode("png") == opaque.to_png()


def test_jpeg_and_webp_follow_the_pixels_and_the_quality(menger):
    _, s, cam = menger
    frame = engine.render(s, cam, "shaded", engine.Scene(samples=4), alpha=True)
    opaque = engine.render(s, cam, "shaded", engine.Scene(samples=4))
    for fmt, src in (("jpeg", opaque), ("webp", frame)):
        hi, lo = src.encode(fmt, 95), src.encode(fmt, 5)
        assert len(lo) < len(hi), fmt
        im = Image.open(io.BytesIO(hi))
        assert im.format == fmt.upper()
        got = np.asarray(im)[..., :3].astype(int)
        seen = slice(None) if src.alpha is None else src.alpha == 255  # webp drops a clear pixel's colour
        assert np.abs(got[seen] - src.rgb[seen].astype(int)).mean() < 12, fmt  # lossy, the same picture
    im = Image.open(io.BytesIO(frame.encode("webp", 5)))
    assert im.mode == "RGBA" and np.array_equal(np.asarray(im)[..., 3], frame.alpha)  # alpha kept exactly
    with pytest.raises(SceneError, match="alpha"):
        frame.encode("jpeg", 90)
    for bad in (0, 101, 2.5, True):
        with pytest.raises(SceneError, match="quality"):
            opaque.encode("jpeg", bad)
    with pytest.raises(SceneError, match="format"):
        opaque.encode("gif")
