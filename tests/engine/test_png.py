"""``engine.png.encode_png`` against decoders: Pillow's, and the file's own chunks read back by hand.

Every pixel must come back, at every zlib level, for images that take the one-stream path
and the two-halves path (more than ``SPLIT_ROWS`` rows), and at the default level through
ISA-L and through zlib where ISA-L is missing; the joined stream's Adler-32 is checked
against zlib's own over many splits.
"""
from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

import engine
from engine.errors import SceneError
import engine.png as png_module
from engine.png import FAST_LEVEL, SIGNATURE, SPLIT_ROWS, _adler32_combine, encode_png, png_encoder


def chunks(png: bytes) -> list[tuple[bytes, bytes]]:
    """(tag, data) of each chunk, every CRC checked."""
    assert png[:8] == SIGNATURE
    out, at = [], 8
    while at < len(png):
        (n,) = struct.unpack(">I", png[at:at + 4])
        tag, data = png[at + 4:at + 8], png[at + 8:at + 8 + n]
        (crc,) = struct.unpack(">I", png[at + 8 + n:at + 12 + n])
        assert crc == zlib.crc32(tag + data), tag
        out.append((tag, data))
        at += 12 + n
    assert at == len(png)
    return out


def image(h, w, seed):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    rgb[: h // 3] = (200, 210, 220)  # a flat band, as a frame's background
    return rgb


@pytest.fixture(params=["isal", "zlib"])
def deflater(request, monkeypatch):
    """The default level's deflater: ISA-L as installed, or zlib as where it is missing."""
    if request.param == "zlib":
        monkeypatch.setattr(png_module, "_isal", None)
    return request.param


@pytest.mark.parametrize("h, w", [(1, 1), (1, 7), (SPLIT_ROWS, 5), (SPLIT_ROWS + 1, 3), (300, 301), (480, 640)])
@pytest.mark.parametrize("level", [0, 1, 6, 9])
def test_every_pixel_comes_back(h, w, level, deflater):
    rgb = image(h, w, h * 1000 + w)
    png = encode_png(rgb, level)
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")), rgb)
    parts = chunks(png)
    assert [t for t, _ in parts] == [b"IHDR", b"IDAT", b"IEND"]
    assert struct.unpack(">IIBBBBB", parts[0][1]) == (w, h, 8, 2, 0, 0, 0)
    rows = np.frombuffer(zlib.decompress(parts[1][1]), np.uint8).reshape(h, 3 * w + 1)
    assert (rows[:, 0] == 0).all()  # every row unfiltered
    np.testing.assert_array_equal(rows[:, 1:].reshape(h, w, 3), rgb)


def test_the_default_level_is_isal_and_says_so(deflater):
    """ISA-L is a dependency: installed, the default level is its stream (other bytes than zlib's
    level 1, the same pixels), and ``png_encoder`` names it, with the machine it ran on; without
    it zlib writes them and is named. Other levels are zlib's either way."""
    rgb = image(480, 640, 3)
    if deflater == "isal":
        assert png_module._isal is not None, "isal is a dependency of voxcast (pyproject.toml)"
        assert png_encoder().startswith("isal ") and png_encoder().endswith(png_module.platform.machine())
    else:
        assert png_encoder().startswith("zlib ")
    assert png_encoder(6).startswith("zlib ")
    idat = dict(chunks(encode_png(rgb)))[b"IDAT"]
    with pytest.MonkeyPatch.context() as m:
        m.setattr(png_module, "_isal", None)
        zlib_idat = dict(chunks(encode_png(rgb)))[b"IDAT"]
    assert (idat != zlib_idat) == (deflater == "isal")
    assert zlib.decompress(idat) == zlib.decompress(zlib_idat)
    assert encode_png(rgb, FAST_LEVEL) == encode_png(rgb)


def test_the_joined_streams_checksum_is_zlibs():
    rng = np.random.default_rng(4)
    data = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes() + bytes(70_000) + b"\xff" * 90_000
    for cut in [1, 2, 5551, 5552, 65521, 65522, 131_042, 200_000, len(data) - 1] + list(rng.integers(1, len(data), 20)):
        a, b = zlib.adler32(data[:cut]), zlib.adler32(data[cut:])
        assert _adler32_combine(a, b, len(data) - cut) == zlib.adler32(data), cut


def test_a_frame_is_its_png():
    grid = engine.VoxelGrid.from_coords(np.argwhere(np.ones((4, 4, 4))) + 2, 8)
    f = engine.render(engine.build(grid, "octree"), engine.Camera((4, 4, 20), (4, 4, 0), width=40, height=SPLIT_ROWS + 3))
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(f.to_png())).convert("RGB")), f.rgb)
    assert f.to_png(6) == encode_png(f.rgb, 6)


@pytest.mark.parametrize("rgb, level", [
    (np.zeros((4, 4, 3), np.float64), 1), (np.zeros((4, 4), np.uint8), 1), (np.zeros((4, 4, 2), np.uint8), 1),
    (np.zeros((0, 4, 3), np.uint8), 1), (np.zeros((4, 4, 3), np.uint8), 10), (np.zeros((4, 4, 3), np.uint8), -1),
    (np.zeros((4, 4, 3), np.uint8), 1.5), (np.zeros((4, 4, 3), np.uint8), True),
])
def test_what_is_not_an_rgb_image_or_a_level_is_refused(rgb, level):
    with pytest.raises(SceneError):
        encode_png(rgb, level)


def test_a_forked_child_encodes_with_its_own_thread():
    """A pool inherited through a fork has no thread left to run the second half: the child
    must make its own, or its first big frame would hang. (zlib's levels split; ISA-L's does not.)"""
    import os
    rgb = image(SPLIT_ROWS + 10, 20, 9)
    want = encode_png(rgb, 6)  # the parent's pool now has a thread
    pid = os.fork()
    if pid == 0:  # the child: exit 0 only if the frame comes out whole, within the alarm
        import signal
        signal.alarm(20)
        os._exit(0 if encode_png(rgb, 6) == want else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
