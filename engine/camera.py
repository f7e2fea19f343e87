"""Pinhole camera: primary rays through the pixel's centre, or through fixed sub-pixel points.

Anti-aliasing casts several rays a pixel at the standard multisample positions of Vulkan
and Direct3D (``SAMPLE_PATTERNS``: 4 is the rotated grid, so near-horizontal and
near-vertical edges each get four distinct coverage levels); fixed, so every frame of a
scene is the same.
"""
from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._numba import parallel_kernel, parallel_section
from ._validate import bounded_point, scaled_direction
from .errors import CameraError

MAX_SIDE = 16384

#: samples per pixel -> (x, y) positions inside the pixel, (0, 0) its top-left corner, y down
SAMPLE_PATTERNS: dict[int, tuple[tuple[float, float], ...]] = {
    1: ((0.5, 0.5),),
    2: ((0.75, 0.75), (0.25, 0.25)),
    4: ((0.375, 0.125), (0.875, 0.375), (0.125, 0.625), (0.625, 0.875)),
    8: ((0.5625, 0.3125), (0.4375, 0.6875), (0.8125, 0.5625), (0.3125, 0.1875),
        (0.1875, 0.8125), (0.0625, 0.4375), (0.6875, 0.9375), (0.9375, 0.0625)),
    16: ((0.5625, 0.5625), (0.4375, 0.3125), (0.3125, 0.625), (0.75, 0.4375),
         (0.1875, 0.375), (0.625, 0.8125), (0.8125, 0.6875), (0.6875, 0.1875),
         (0.375, 0.875), (0.5, 0.0625), (0.25, 0.125), (0.125, 0.75),
         (0.0, 0.5), (0.9375, 0.25), (0.875, 0.9375), (0.0625, 0.0)),
}


class Camera:
    """Perspective camera at ``eye`` looking at ``target``; ``fov`` is the vertical field of view.

    ``rays()`` gives (h*w, 3) origins and unit directions, row-major from the top-left pixel.
    """

    def __init__(self, eye, target, up=(0, 1, 0), fov=60.0, width=640, height=480):
        self.eye = bounded_point(eye, "eye", CameraError)
        self.target = bounded_point(target, "target", CameraError)
        self.up = scaled_direction(up, "up", CameraError)
        try:
            fov = float(fov)
        except (TypeError, ValueError):
            raise CameraError(f"fov must be a number of degrees, got {fov!r}") from None
        if not (1.0 < fov < 179.0):
            raise CameraError(f"fov must lie strictly between 1 and 179 degrees, got {fov}")
        for name, v in (("width", width), ("height", height)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 1 <= v <= MAX_SIDE:
                raise CameraError(f"{name} must be an integer in [1, {MAX_SIDE}], got {v!r}")
        self.fov = fov
        self.width = int(width)
        self.height = int(height)
        view = self.target - self.eye
        dist = float(np.linalg.norm(view))
        if not dist > 0.0 or not math.isfinite(dist):
            raise CameraError("eye and target must differ")
        self.forward = view / dist
        upn = float(np.linalg.norm(self.up))
        if not upn > 0:
            raise CameraError("up must not be the zero vector")
        right = np.cross(self.forward, self.up / upn)
        rn = float(np.linalg.norm(right))
        if rn < 1e-9:
            raise CameraError("up must not be parallel to the view direction (target - eye)")
        self.right = right / rn
        self.true_up = np.cross(self.right, self.forward)

    @classmethod
    def framing(cls, bounds, width=640, height=480, fov=60.0, direction=(1.0, 0.8, 1.4),
                margin=0.05):
        """A camera that sees the whole box ``bounds`` from a diagonal, looking at its centre.

        The distance is the smallest at which all eight corners of the box project inside
        the frame, less ``margin`` of it on each side.
        """
        b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        if not np.isfinite(b).all():
            raise CameraError("bounds must be finite")
        center = b.mean(axis=0)
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        probe = cls(center + d, center, (0, 1, 0), fov, width, height)
        tan_v = math.tan(math.radians(float(fov)) / 2) * (1 - 2 * margin)
        tan_h = tan_v * width / height
        corners = np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1)
                            for k in (0, 1)]) - center
        x = corners @ probe.right
        y = corners @ probe.true_up
        z = corners @ d  # towards the eye
        dist = float(np.max(np.maximum(z + np.abs(x) / tan_h, z + np.abs(y) / tan_v)))
        extent = float(np.linalg.norm(b[1] - b[0]))
        if not dist > 0:
            dist = extent or 1.0
        dist = max(dist, 1e-3 * extent) if extent else dist
        return cls(center + d * dist, center, (0, 1, 0), fov, width, height)

    @classmethod
    def framing_with(cls, bounds, eye=None, target=None, up=None, width=640, height=480, fov=60.0):
        """The :meth:`framing` camera of ``bounds`` with whichever of eye, target, up are given
        in place of its own (what the service and the command line do with a request)."""
        framing = cls.framing(bounds, width=width, height=height, fov=fov)
        if eye is None and target is None and up is None:
            return framing
        return cls(eye if eye is not None else framing.eye, target if target is not None else framing.target,
                   up=up if up is not None else framing.up, fov=fov, width=width, height=height)

    def directions(self, scale: float = 1.0, samples: int = 1) -> np.ndarray:
        """(samples*h*w, 3) unit view directions times ``scale``: one row-major frame (from
        the top-left pixel) per position of ``SAMPLE_PATTERNS[samples]``, in pattern order."""
        try:
            pattern = SAMPLE_PATTERNS[samples]
        except (KeyError, TypeError):
            raise CameraError(f"samples must be one of {sorted(SAMPLE_PATTERNS)}, got {samples!r}") from None
        m = self.height * self.width
        out = np.empty((len(pattern) * m, 3))
        for i, (sx, sy) in enumerate(pattern):
            with parallel_section():
                _pixel_directions(self.forward, self.right, self.true_up,
                                  math.tan(math.radians(self.fov) / 2), self.width, self.height,
                                  float(scale), sx, sy, out[i * m:(i + 1) * m])
        return out

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.directions()
        o = np.empty_like(d)
        o[:] = self.eye
        return o, d

    def __repr__(self) -> str:
        return (f"Camera(eye={self.eye.tolist()}, target={self.target.tolist()}, "
                f"up={self.up.tolist()}, fov={self.fov}, width={self.width}, height={self.height})")


@parallel_kernel
def _pixel_directions(f, r, u, tan_half, w, h, scale, sx, sy, out):
    """Rays through the point (sx, sy) of every pixel (0.5, 0.5: its centre). O(pixels).

    A row is computed into three contiguous arrays, then interleaved into ``out``: the
    first loop vectorises (the strided stores into ``out`` kept it scalar: 2x slower, the
    same values)."""
    aspect = w / h
    f0 = f[0]; f1 = f[1]; f2 = f[2]
    r0 = r[0]; r1 = r[1]; r2 = r[2]
    u0 = u[0]; u1 = u[1]; u2 = u[2]
    for row in prange(h):
        y = (1.0 - 2.0 * (row + sy) / h) * tan_half
        yu0 = y * u0; yu1 = y * u1; yu2 = y * u2
        ox = np.empty(w); oy = np.empty(w); oz = np.empty(w)
        for col in range(w):
            x = (2.0 * (col + sx) / w - 1.0) * tan_half * aspect
            dx = f0 + x * r0 + yu0
            dy = f1 + x * r1 + yu1
            dz = f2 + x * r2 + yu2
            k = scale / math.sqrt(dx * dx + dy * dy + dz * dz)
            ox[col] = dx * k; oy[col] = dy * k; oz[col] = dz * k
        base = row * w
        for col in range(w):
            out[base + col, 0] = ox[col]; out[base + col, 1] = oy[col]; out[base + col, 2] = oz[col]
