"""PNG encoding of a frame's RGB or RGBA pixels (one zlib stream); JPEG and WebP through Pillow.

A render service sends a PNG with every frame, so its encoding is part of the frame's time.
Pillow's encoder tries the five PNG row filters on every row and keeps the best (adaptive
filtering), which costs more than the deflate itself on our frames. Here every row takes
filter 0 (none) and the image is deflated whole; frames of more than ``SPLIT_ROWS`` rows
(at level >= 1) deflate in two halves on two threads (zlib releases the GIL), joined as
one stream the way pigz joins its blocks: the first half ends on a full flush (a byte
boundary, no final block), the second finishes the stream, and the Adler-32 of the whole
is combined from the halves'. Measured on 640x480 shaded frames of the bunny at 512^3
(framing and 3 thesis poses, level 1): Pillow 6.9-10.4 ms, one stream 2.7-4.5 ms, two
halves 1.3-2.5 ms, 4.1-5.7x faster than Pillow; 1920x1080: 40.3 -> 8.8 ms. The files came
out 13 % smaller to 5 % larger than Pillow's (the flat background deflates well unfiltered;
the "sub" and "up" filters, tried on every row, made them larger and slower).

Level 1, the default (every frame the service and the CLI send), deflates through ISA-L's
igzip instead (``isal``, a dependency; zlib's level 1 where it is missing), at igzip's level
2, as one stream: hand-written SIMD, no second thread needed. Measured against the two zlib
halves above (bunny at 512^3, framing camera, process CPU, medians of 25): 640x480 3.25 ->
0.38 ms (8.6x), 1920x1080 15.1 -> 2.65 ms (5.7x), 2048x2048 35.9 -> 6.5 ms (5.5x); the
files 9-12 % larger (56.2 -> 62.9 KB at 640x480). igzip's level 1 was as fast and 1 %
larger, its level 3 five times slower. The bytes differ from zlib's, the pixels never do:
what :func:`png_encoder` names (the library, its version and the machine's architecture,
since igzip picks its code by CPU) is part of a frame's ETag. Every other level is zlib's.
Cost: O(pixels) time; the filtered rows (h * (3 w + 1) bytes) plus the output in memory.
"""
from __future__ import annotations

import io
import os
import platform
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .errors import SceneError

try:  # ISA-L's deflate (wheels for Linux, macOS and Windows on x86-64 and arm64)
    import isal
    from isal import isal_zlib as _isal
except ImportError:  # zlib's level 1 then: the same pixels, slower, other bytes
    isal = _isal = None

SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: the level that deflates through ISA-L (the default of ``encode_png``), at ISA-L's own
#: ``_ISAL_LEVEL`` (its level 1 was as fast, the files 1 % larger)
FAST_LEVEL = 1
_ISAL_LEVEL = 2
#: frames of more rows than this deflate in two halves at once (zlib, level >= 1)
SPLIT_ROWS = 128
_POOL: list = []  # [(pid, the thread that deflates second halves)], made on first use in each process
_ADLER_BASE = 65521


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(tag)))


def _rows(rgb: np.ndarray) -> memoryview:
    """The image's scanlines, each led by its filter byte 0 (none), as bytes zlib reads in place."""
    h, w, c = rgb.shape
    raw = np.empty((h, c * w + 1), np.uint8)
    raw[:, 0] = 0
    raw[:, 1:] = rgb.reshape(h, c * w)
    return memoryview(raw.reshape(-1))


def _adler32_combine(a: int, b: int, length_b: int) -> int:
    """Adler-32 of x + y from adler32(x) = a, adler32(y) = b and len(y) (zlib's adler32_combine)."""
    rem = length_b % _ADLER_BASE
    s1a, s2a = a & 0xFFFF, a >> 16
    s1b, s2b = b & 0xFFFF, b >> 16
    s1 = (s1a + s1b - 1) % _ADLER_BASE
    s2 = (s2a + s2b + rem * (s1a - 1)) % _ADLER_BASE  # y's sums, shifted by x's first sum
    return (s2 << 16) | s1


def _deflate_part(data: memoryview, level: int, last: bool) -> tuple[bytes, int]:
    """(raw deflate of data, its Adler-32): the stream's last part finishes it, another ends on
    a full flush, so that the next part's blocks can follow it."""
    c = zlib.compressobj(level, zlib.DEFLATED, -15)
    out = c.compress(data) + c.flush(zlib.Z_FINISH if last else zlib.Z_FULL_FLUSH)
    return out, zlib.adler32(data)


def _pool() -> ThreadPoolExecutor:
    """This process's deflating thread: a fork's child makes its own (a pool's threads do not
    survive a fork, and one inherited would never run what it is given)."""
    if not _POOL or _POOL[0][0] != os.getpid():
        _POOL[:] = [(os.getpid(), ThreadPoolExecutor(max_workers=1, thread_name_prefix="voxcast-png"))]
    return _POOL[0][1]


def _deflate(raw: memoryview, level: int, split_at: int) -> bytes:
    """One zlib stream of raw, deflated as two parts at split_at (< len(raw)) on two threads."""
    head, tail = raw[:split_at], raw[split_at:]
    later = _pool().submit(_deflate_part, tail, level, True)
    first, a = _deflate_part(head, level, False)
    second, b = later.result()
    header = b"\x78\x01"  # deflate, 32 KiB window; the level field is advisory
    return header + first + second + struct.pack(">I", _adler32_combine(a, b, len(tail)))


def encode_png(rgb, level: int = 1) -> bytes:
    """A PNG (8-bit RGB, or RGBA for an (h, w, 4) image, no interlace) of an (h, w, 3) uint8
    image at zlib level 0..9: level ``FAST_LEVEL`` through ISA-L where it is installed
    (:func:`png_encoder` says what wrote the bytes), every other level through zlib.

    Raises :class:`SceneError` for anything else. Decoders read it as any PNG (the tests
    decode it with Pillow and compare every pixel)."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise SceneError(f"a PNG needs an (h, w, 3) or (h, w, 4) uint8 image, got {a.dtype} of shape {a.shape}")
    if not isinstance(level, (int, np.integer)) or isinstance(level, bool) or not 0 <= level <= 9:
        raise SceneError(f"level must be an integer in 0..9, got {level!r}")
    h, w, c = a.shape
    raw = _rows(np.ascontiguousarray(a))
    if _through_isal(level):
        data = _isal.compress(raw, _ISAL_LEVEL)  # one zlib stream, its Adler-32 included; the GIL released
    elif level >= 1 and h > SPLIT_ROWS:
        data = _deflate(raw, int(level), (h // 2) * (c * w + 1))
    else:
        data = zlib.compress(raw, int(level))
    colour_type = 2 if c == 3 else 6  # truecolour, truecolour with alpha (straight, not premultiplied)
    return (SIGNATURE + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, colour_type, 0, 0, 0))
            + _chunk(b"IDAT", data) + _chunk(b"IEND", b""))


def _through_isal(level: int) -> bool:
    """Whether ``encode_png`` deflates ``level`` through ISA-L: the one test that both the encoder
    and :func:`png_encoder` (the name in the ETag) ask, so the two cannot disagree."""
    return level == FAST_LEVEL and _isal is not None


def png_encoder(level: int = FAST_LEVEL) -> str:
    """What writes the deflate stream of a PNG at ``level``: "isal <version> <machine>" (igzip
    chooses its code by CPU, and its bytes may differ between CPU families, never the pixels)
    or "zlib <version>" (zlib's bytes differ between its versions too). Part of a frame's
    ETag (``service.caching.frame_etag``): the same request answered with other bytes must
    carry another tag. O(1)."""
    if _through_isal(level):
        return f"isal {isal.__version__} {platform.machine()}"
    return f"zlib {zlib.ZLIB_RUNTIME_VERSION}"


#: lossy formats written through Pillow (imported on first use: PNG needs no Pillow)
LOSSY_FORMATS = ("jpeg", "webp")
DEFAULT_QUALITY = 90


def encode_lossy(pixels, fmt: str, quality: int = DEFAULT_QUALITY) -> bytes:
    """A JPEG or WebP of an (h, w, 3) uint8 image, or for WebP an (h, w, 4) one (its alpha kept
    losslessly), at ``quality`` 1..100, through Pillow. JPEG has no alpha: an RGBA image is a
    :class:`SceneError`. Cost: O(pixels); Pillow's encoder (libjpeg, libwebp) sets the time."""
    if fmt not in LOSSY_FORMATS:
        raise SceneError(f"format must be one of {', '.join(LOSSY_FORMATS)}, got {fmt!r}")
    if not isinstance(quality, (int, np.integer)) or isinstance(quality, bool) or not 1 <= quality <= 100:
        raise SceneError(f"quality must be an integer in 1..100, got {quality!r}")
    a = np.asarray(pixels)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise SceneError(f"an image needs an (h, w, 3) or (h, w, 4) uint8 array, got {a.dtype} of shape {a.shape}")
    if fmt == "jpeg" and a.shape[2] == 4:
        raise SceneError("JPEG has no alpha channel: a transparent frame needs png or webp")
    from PIL import Image

    out = io.BytesIO()
    image = Image.fromarray(np.ascontiguousarray(a), "RGB" if a.shape[2] == 3 else "RGBA")
    if fmt == "jpeg":
        image.save(out, "JPEG", quality=int(quality))
    else:  # method 4 is libwebp's default speed/size trade-off; alpha stays lossless (alpha_quality 100)
        image.save(out, "WEBP", quality=int(quality), method=4, alpha_quality=100)
    return out.getvalue()


def pillow_version() -> str:
    """Pillow's version (its encoders' bytes can change between versions), or "" without Pillow."""
    try:
        import PIL
    except ImportError:
        return ""
    return str(PIL.__version__)
