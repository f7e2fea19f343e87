"""Pinhole camera: one primary ray per pixel through the pixel's centre."""
from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._numba import parallel_kernel
from ._validate import finite_vector
from .errors import CameraError

MAX_SIDE = 16384


def _vec3(v, what: str) -> np.ndarray:
    return finite_vector(v, what, CameraError)


class Camera:
    """Perspective camera at ``eye`` looking at ``target``; ``fov`` is the vertical field of view.

    ``rays()`` gives (h*w, 3) origins and unit directions, row-major from the top-left pixel.
    """

    def __init__(self, eye, target, up=(0, 1, 0), fov=60.0, width=640, height=480):
        self.eye = _vec3(eye, "eye")
        self.target = _vec3(target, "target")
        self.up = _vec3(up, "up")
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

    def directions(self, scale: float = 1.0) -> np.ndarray:
        """(h*w, 3) unit view directions, row-major from the top-left pixel, times ``scale``."""
        out = np.empty((self.height * self.width, 3))
        _pixel_directions(self.forward, self.right, self.true_up,
                          math.tan(math.radians(self.fov) / 2), self.width, self.height,
                          float(scale), out)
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
def _pixel_directions(f, r, u, tan_half, w, h, scale, out):
    aspect = w / h
    for row in prange(h):
        y = (1.0 - 2.0 * (row + 0.5) / h) * tan_half
        for col in range(w):
            x = (2.0 * (col + 0.5) / w - 1.0) * tan_half * aspect
            dx = f[0] + x * r[0] + y * u[0]
            dy = f[1] + x * r[1] + y * u[1]
            dz = f[2] + x * r[2] + y * u[2]
            k = scale / math.sqrt(dx * dx + dy * dy + dz * dz)
            i = row * w + col
            out[i, 0] = dx * k
            out[i, 1] = dy * k
            out[i, 2] = dz * k
