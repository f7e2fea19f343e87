"""Pictures of a whole mesh: the grid resolution for a picture's size, and animated images of
a series of frames (a turntable): APNG, GIF or WebP, through Pillow.

Pillow is imported when an animation is encoded, not with the engine. APNG is lossless (every
frame's pixels come back exactly); GIF quantizes each frame to 256 colours; WebP is lossy at
``quality`` (lossless with ``quality=None``). Pillow merges a frame identical to the one before
it into that one (its duration doubled), so a decoder may see fewer frames of a still scene.
"""

from __future__ import annotations

import io
from typing import Sequence

import numpy as np

ANIMATION_FORMATS = ("webp", "apng", "gif")
#: the finest grid a picture of a whole mesh (a thumbnail, a turntable) is voxelized at by
#: default: finer shows nothing more at those sizes
MAX_PICTURE_RESOLUTION = 512
_MIN_PICTURE_RESOLUTION = 16


def picture_resolution(size: int, max_resolution: int = MAX_PICTURE_RESOLUTION) -> int:
    """The grid resolution of a ``size``-pixel picture of a whole mesh: the next power of two
    >= size (about a voxel a pixel), at least 16, at most MAX_PICTURE_RESOLUTION and
    ``max_resolution``."""
    r = _MIN_PICTURE_RESOLUTION
    while r < size:
        r *= 2
    return min(r, MAX_PICTURE_RESOLUTION, max_resolution)
MEDIA_TYPES = {"webp": "image/webp", "apng": "image/apng", "gif": "image/gif"}


def encode_animation(rgbs: Sequence[np.ndarray], fmt: str, fps: float = 12.0, quality: int | None = 80) -> bytes:
    """The (h, w, 3) uint8 frames ``rgbs`` as one looping animated image of format ``fmt``
    (``ANIMATION_FORMATS``), ``fps`` frames a second. O(frames * pixels)."""
    from PIL import Image  # an optional dependency of the engine: only animations need it

    if fmt not in ANIMATION_FORMATS:
        raise ValueError(f"format must be one of {', '.join(ANIMATION_FORMATS)}, got {fmt!r}")
    if not rgbs:
        raise ValueError("an animation needs at least one frame")
    images = [Image.fromarray(np.ascontiguousarray(f, dtype=np.uint8), "RGB") for f in rgbs]
    duration = max(1, round(1000.0 / fps))
    buf = io.BytesIO()
    options = {"save_all": True, "append_images": images[1:], "duration": duration, "loop": 0}
    if fmt == "apng":
        images[0].save(buf, format="PNG", **options)
    elif fmt == "gif":
        images[0].save(buf, format="GIF", **options)
    else:
        extra = {"lossless": True} if quality is None else {"quality": int(quality)}
        images[0].save(buf, format="WEBP", **options, **extra)
    return buf.getvalue()
