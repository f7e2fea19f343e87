"""Cameras: a pinhole (perspective) camera or an orthographic one, primary rays through the
pixel's centre, or through fixed sub-pixel points; auto-framed and named views of a box.

A perspective camera's rays share one origin, the eye. An orthographic camera's rays are
parallel, all along ``forward``, each from its own point on the image plane through the
eye (perpendicular to ``forward``): the plane spans ``ortho_height`` world units vertically
and ``ortho_height * width / height`` horizontally, pixel centres as for the perspective
camera. Its depth (the rays' t) is the distance along the unit ray from that point.

Anti-aliasing casts several rays a pixel at the standard multisample positions of Vulkan
and Direct3D (``SAMPLE_PATTERNS``: 4 is the rotated grid, so near-horizontal and
near-vertical edges each get four distinct coverage levels); fixed, so every frame of a
scene is the same.
"""
from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._numba import SHARE_PART, kernel, local_floats, parallel_kernel, parallel_section, run_lanes, take_run
from ._validate import MAX_COORDINATE, bounded_point, scaled_direction
from .errors import CameraError

MAX_SIDE = 16384

PROJECTIONS = ("perspective", "orthographic")

#: named views, for a world whose up is +y (the Stanford bunny's, glTF's and the default
#: framing camera's): view -> (direction from the box's centre towards the eye, up). front
#: looks along -z with +y up (+x to the right); back along +z; right (eye at +x) along -x,
#: so the front is on the left, as in a third-angle drawing; left along +x; top looks down
#: (-y) with -z up, so the front is at the bottom of the image and +x to the right;
#: bottom looks up (+y) with +z up, +x to the right; iso from (1, 1, 1), +y up.
#: ``up_axis="z"`` (CAD parts, the Utah teapot) turns the table by 90 degrees about x
#: (y -> z, z -> -y): front then looks along +y with +z up, top down -z with +y up, iso from
#: (1, -1, 1).
VIEWS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "iso": ((1.0, 1.0, 1.0), (0.0, 1.0, 0.0)),
    "front": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "back": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "right": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "left": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "top": ((0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
    "bottom": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
}
UP_AXES = ("y", "z")


def view_vectors(name: str, up_axis: str = "y") -> tuple[np.ndarray, np.ndarray]:
    """(direction from the box's centre towards the eye, up) of named view ``name``
    (``VIEWS``) for a world whose up is ``up_axis``; CameraError for an unknown name."""
    if name not in VIEWS:
        raise CameraError(f"view must be one of {', '.join(VIEWS)}, got {name!r}")
    if up_axis not in UP_AXES:
        raise CameraError(f"up_axis must be one of {', '.join(UP_AXES)}, got {up_axis!r}")
    d, up = (np.array(v, dtype=np.float64) for v in VIEWS[name])
    if up_axis == "z":  # (x, y, z) -> (x, -z, y): +y becomes +z, +z becomes -y
        d = np.array([d[0], -d[2], d[1]]) + 0.0  # + 0.0: no negative zeros
        up = np.array([up[0], -up[2], up[1]]) + 0.0
    return d, up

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


def cross3(a, b) -> np.ndarray:
    """``np.cross`` of two 3-vectors, the same products and differences in the same order (so
    the same bits), without its general-shape machinery: 1 us where ``np.cross`` takes 17. A
    camera takes two and ``framing_with`` (a request's camera) builds three: 192 -> 89 us a
    call, CPU, the bunny with an eye given."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


class Camera:
    """Camera at ``eye`` looking at ``target``: ``projection`` "perspective" (``fov`` is the
    vertical field of view) or "orthographic" (parallel rays along the view direction from
    the image plane through ``eye``, ``ortho_height`` world units high; by default the
    height of the perspective view at the target, 2 |target - eye| tan(fov / 2)).

    ``rays()`` gives (h*w, 3) origins and unit directions, row-major from the top-left pixel.
    """

    def __init__(self, eye, target, up=(0, 1, 0), fov=60.0, width=640, height=480,
                 projection="perspective", ortho_height=None):
        if projection not in PROJECTIONS:
            raise CameraError(f"projection must be one of {', '.join(PROJECTIONS)}, got {projection!r}")
        self.projection = projection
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
        right = cross3(self.forward, self.up / upn)
        rn = float(np.linalg.norm(right))
        if rn < 1e-9:
            raise CameraError("up must not be parallel to the view direction (target - eye)")
        self.right = right / rn
        self.true_up = cross3(self.right, self.forward)
        self.ortho_height = None
        if projection == "orthographic":
            if ortho_height is None:
                ortho_height = 2.0 * dist * math.tan(math.radians(fov) / 2)
            try:
                ortho_height = float(ortho_height)
            except (TypeError, ValueError):
                raise CameraError(f"ortho_height must be a number of world units, got {ortho_height!r}") from None
            # the image plane's half-extents stay far inside float64 (as the eye's coordinates)
            if not (math.isfinite(ortho_height) and 0.0 < ortho_height <= MAX_COORDINATE):
                raise CameraError(f"ortho_height must be finite, > 0 and at most {MAX_COORDINATE:g}, "
                                  f"got {ortho_height!r}")
            self.ortho_height = ortho_height
        elif ortho_height is not None:
            raise CameraError("ortho_height applies to orthographic cameras only (projection='orthographic')")

    @property
    def orthographic(self) -> bool:
        return self.projection == "orthographic"

    def half_extents(self) -> tuple[float, float]:
        """(half width, half height) of an orthographic camera's image plane, world units."""
        half_h = 0.5 * self.ortho_height
        return half_h * self.width / self.height, half_h

    @classmethod
    def framing(cls, bounds, width=640, height=480, fov=60.0, direction=(1.0, 0.8, 1.4),
                margin=0.05, projection="perspective", view=None, up=(0, 1, 0), up_axis="y"):
        """A camera that sees the whole box ``bounds`` from ``direction`` (from the box's
        centre towards the eye), looking at its centre, ``up`` up; ``view`` (a name of
        ``VIEWS``) sets both for a world whose up is ``up_axis``.

        Perspective: the distance is the smallest at which all eight corners of the box
        project inside the frame, less ``margin`` of it on each side. Orthographic: the
        smallest ``ortho_height`` that holds the eight corners' images inside the frame less
        that margin, the eye (the image plane) half the box's diagonal in front of its
        nearest corner. O(1).
        """
        if projection not in PROJECTIONS:
            raise CameraError(f"projection must be one of {', '.join(PROJECTIONS)}, got {projection!r}")
        if view is not None:
            direction, up = view_vectors(view, up_axis)
        b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        if not np.isfinite(b).all():
            raise CameraError("bounds must be finite")
        center = b.mean(axis=0)
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        probe = cls(center + d, center, up, fov, width, height)
        corners = np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1)
                            for k in (0, 1)]) - center
        x = corners @ probe.right
        y = corners @ probe.true_up
        z = corners @ d  # towards the eye
        extent = float(np.linalg.norm(b[1] - b[0]))
        if projection == "orthographic":
            half = max(float(np.max(np.abs(y))), float(np.max(np.abs(x))) * height / width) / (1 - 2 * margin)
            size = extent or 1.0
            ortho_height = 2.0 * half if half > 0 else size
            dist = float(np.max(z)) + 0.5 * size
            return cls(center + d * dist, center, up, fov, width, height, projection, ortho_height)
        tan_v = math.tan(math.radians(float(fov)) / 2) * (1 - 2 * margin)
        tan_h = tan_v * width / height
        dist = float(np.max(np.maximum(z + np.abs(x) / tan_h, z + np.abs(y) / tan_v)))
        if not dist > 0:
            dist = extent or 1.0
        dist = max(dist, 1e-3 * extent) if extent else dist
        return cls(center + d * dist, center, up, fov, width, height)

    @classmethod
    def view(cls, bounds, name, width=640, height=480, projection="perspective", margin=0.05, fov=60.0,
             up_axis="y"):
        """The named view ``name`` of box ``bounds`` (``VIEWS``: iso, front, back, left,
        right, top, bottom), framed as :meth:`framing` frames a box."""
        return cls.framing(bounds, width=width, height=height, fov=fov, margin=margin, projection=projection,
                           view=name, up_axis=up_axis)

    @classmethod
    def framing_with(cls, bounds, eye=None, target=None, up=None, width=640, height=480, fov=60.0,
                     projection="perspective", ortho_height=None, view=None, up_axis="y"):
        """The :meth:`framing` camera of ``bounds`` (of named view ``view`` if given) with
        whichever of eye, target, up and ortho_height are given in place of its own (what
        the service and the command line do with a request)."""
        framing = cls.framing(bounds, width=width, height=height, fov=fov, projection=projection, view=view,
                              up_axis=up_axis)
        if eye is None and target is None and up is None and ortho_height is None:
            return framing
        return cls(eye if eye is not None else framing.eye, target if target is not None else framing.target,
                   up=up if up is not None else framing.up, fov=fov, width=width, height=height,
                   projection=projection,
                   ortho_height=ortho_height if ortho_height is not None else framing.ortho_height)

    @classmethod
    def orbit(cls, bounds, frames, width=256, height=256, fov=60.0, view="iso", up_axis="y", margin=0.05):
        """``frames`` perspective cameras on one circle about the up axis (``up_axis``) through
        the centre of box ``bounds``: camera i looks from named view ``view``'s direction turned
        by 360 i / frames degrees about that axis (counter-clockwise seen from above), all at the
        one distance, the largest of :meth:`framing`'s over the frames, so that the box stays
        whole in every frame and does not zoom as it turns. A turntable's cameras. O(frames).
        """
        if not isinstance(frames, (int, np.integer)) or isinstance(frames, bool) or frames < 1:
            raise CameraError(f"frames must be an integer >= 1, got {frames!r}")
        d0, up = view_vectors(view, up_axis)
        axis = 1 if up_axis == "y" else 2
        # the plane's two other axes, ordered so that a positive angle turns counter-clockwise
        # seen from +axis: (z, x) about y, (x, y) about z
        a, b = (2, 0) if axis == 1 else (0, 1)
        dirs = []
        for i in range(int(frames)):
            theta = 2.0 * math.pi * i / frames
            c, s = math.cos(theta), math.sin(theta)
            d = d0.copy()
            d[a], d[b] = c * d0[a] - s * d0[b], s * d0[a] + c * d0[b]
            dirs.append(d / np.linalg.norm(d))
        framings = [cls.framing(bounds, width=width, height=height, fov=fov, direction=d, up=up, margin=margin)
                    for d in dirs]
        dist = max(float(np.linalg.norm(f.eye - f.target)) for f in framings)
        return [cls(f.target + d * dist, f.target, up, fov, width, height) for f, d in zip(framings, dirs)]

    def _pattern(self, samples):
        try:
            return SAMPLE_PATTERNS[samples]
        except (KeyError, TypeError):
            raise CameraError(f"samples must be one of {sorted(SAMPLE_PATTERNS)}, got {samples!r}") from None

    def directions(self, scale: float = 1.0, samples: int = 1) -> np.ndarray:
        """(samples*h*w, 3) unit view directions times ``scale``: one row-major frame (from
        the top-left pixel) per position of ``SAMPLE_PATTERNS[samples]``, in pattern order.
        Orthographic: ``forward * scale`` in every row."""
        pattern = self._pattern(samples)
        m = self.height * self.width
        out = np.empty((len(pattern) * m, 3))
        if self.orthographic:
            out[:] = self.forward * float(scale)
            return out
        for i, (sx, sy) in enumerate(pattern):
            with parallel_section():
                _pixel_directions(self.forward, self.right, self.true_up,
                                  math.tan(math.radians(self.fov) / 2), self.width, self.height,
                                  float(scale), sx, sy, out[i * m:(i + 1) * m])
        return out

    def origins(self, offset=(0.0, 0.0, 0.0), size: float = 1.0, samples: int = 1) -> np.ndarray:
        """(samples*h*w, 3) ray origins of an orthographic camera, in the rows of
        :meth:`directions`: each pixel's point (sub-pixel position) p on the image plane,
        as (p - offset) / size (a grid's origin and voxel size: grid coordinates, exactly
        what ``engine.cast`` makes of the world point p). O(rays), 24 bytes a ray."""
        if not self.orthographic:
            raise CameraError("origins are per ray for orthographic cameras only: a perspective camera's is its eye")
        pattern = self._pattern(samples)
        m = self.height * self.width
        out = np.empty((len(pattern) * m, 3))
        half_w, half_h = self.half_extents()
        offset = np.asarray(offset, dtype=np.float64).reshape(3)
        for i, (sx, sy) in enumerate(pattern):
            with parallel_section():
                _pixel_origins(self.eye, self.right, self.true_up, half_w, half_h, self.width, self.height,
                               sx, sy, offset, float(size), out[i * m:(i + 1) * m])
        return out

    def listed_rays(self, rays: np.ndarray, offset=(0.0, 0.0, 0.0), size: float = 1.0, samples: int = 1,
                    scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(origins, directions) of the rays listed in ``rays`` (int64 indices into the rows of
        :meth:`directions`, each listed at most once), in grid coordinates of ``offset`` and
        ``size``: a perspective camera's one shared (1, 3) origin, its eye as
        (eye - offset) / size, and its directions times ``scale`` (1 / size by default); an
        orthographic camera's rows of :meth:`origins` and ``forward / size``. Only the listed
        rows of the (samples*h*w, 3) arrays are written, with the same float64 operations in the
        same order as :meth:`directions` and :meth:`origins` (the same bits); the other rows
        are left as ``np.empty`` gives them, for a caller that reads only the listed rays (a
        frame's coarse pass lists the rays of the tiles it keeps). O(listed rays), one pass
        shared by the threads; 24 bytes a ray of each array allocated."""
        pattern = np.array(self._pattern(samples), dtype=np.float64)
        m = self.height * self.width
        rays = np.ascontiguousarray(rays, dtype=np.int64)
        offset = np.asarray(offset, dtype=np.float64).reshape(3)
        size = float(size)
        scale = 1.0 / size if scale is None else float(scale)
        dirs = np.empty((len(pattern) * m, 3))
        vec = [np.ascontiguousarray(v, dtype=np.float64).reshape(3)
               for v in (self.forward, self.right, self.true_up, self.eye)]
        if self.orthographic:
            half_w, half_h = self.half_extents()
            org = np.empty((len(pattern) * m, 3))
            step = np.ascontiguousarray(self.forward / size, dtype=np.float64)  # as ``dirs[:] = forward / size``
            tan_half = 0.0
        else:
            half_w = half_h = 0.0
            org = ((self.eye - offset) / size).reshape(1, 3)
            step = np.zeros(3)
            tan_half = math.tan(math.radians(self.fov) / 2)
        run_lanes(_listed_rays, rays, self.width, self.height, pattern, self.orthographic, *vec, tan_half, scale,
                  float(half_w), float(half_h), offset, size, step, org, dirs)
        return org, dirs

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.directions()
        if self.orthographic:
            return self.origins(), d
        o = np.empty_like(d)
        o[:] = self.eye
        return o, d

    def __repr__(self) -> str:
        ortho = (f", projection='orthographic', ortho_height={self.ortho_height}" if self.orthographic else "")
        return (f"Camera(eye={self.eye.tolist()}, target={self.target.tolist()}, "
                f"up={self.up.tolist()}, fov={self.fov}, width={self.width}, height={self.height}{ortho})")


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


@parallel_kernel
def _pixel_origins(eye, r, u, half_w, half_h, w, h, sx, sy, offset, size, out):
    """out = ((eye + x r + y u) - offset) / size for the point (sx, sy) of every pixel, x and
    y its position on the image plane (the perspective rays' formula with the plane's
    half-extents in place of the tangents). O(pixels)."""
    for row in prange(h):
        y = (1.0 - 2.0 * (row + sy) / h) * half_h
        base = row * w
        for col in range(w):
            x = (2.0 * (col + sx) / w - 1.0) * half_w
            for a in range(3):
                out[base + col, a] = ((eye[a] + x * r[a] + y * u[a]) - offset[a]) / size


#: listed rays a work item of ``_listed_rays`` (a lane takes runs of at least 4)
LISTED_RAYS_ITEM = 256


@kernel
def _listed_rays(rays, w, h, pattern, ortho, f, r, u, eye, tan_half, scale, half_w, half_h, offset, size, step,
                 org, dirs, taken):
    """The rows ``rays`` of ``Camera.directions`` (times ``scale``) into ``dirs`` and, for an
    orthographic camera (``ortho``), of ``Camera.origins`` (of ``offset``, ``size``) into
    ``org`` with ``step`` in every listed row of ``dirs``: ray q is sample q // (w h) (its
    position ``pattern[sample]``) of pixel q % (w h). The same float64 operations, in the
    same order, as ``_pixel_directions`` and ``_pixel_origins`` (the same bits). One lane of
    ``run_lanes``: work items of LISTED_RAYS_ITEM rays from ``taken``, each in three loops: the
    pixels' image-plane positions, then the rays (no branches: the loop vectorises, as
    ``_pixel_directions``'s does), then their rows written. O(listed rays)."""
    m = w * h
    n = rays.shape[0]
    items = (n + LISTED_RAYS_ITEM - 1) // LISTED_RAYS_ITEM
    aspect = w / h
    # each column's and row's image-plane position per sample, made once (as the pixel
    # kernels make them per row and column): no division a ray
    col_x = np.empty((pattern.shape[0], w))
    row_y = np.empty((pattern.shape[0], h))
    for smp in range(pattern.shape[0]):
        for c in range(w):
            col_x[smp, c] = 2.0 * (c + pattern[smp, 0]) / w - 1.0
        for c in range(h):
            row_y[smp, c] = 1.0 - 2.0 * (c + pattern[smp, 1]) / h
    xs = local_floats(LISTED_RAYS_ITEM); ys = local_floats(LISTED_RAYS_ITEM)
    ox = local_floats(LISTED_RAYS_ITEM); oy = local_floats(LISTED_RAYS_ITEM); oz = local_floats(LISTED_RAYS_ITEM)
    end = 0  # where this lane's last run ended
    while True:
        first, end = take_run(taken, items, 4, SHARE_PART, end)
        if first >= end:  # none left
            break
        for item in range(first, end):
            lo = item * LISTED_RAYS_ITEM
            count = min(n, lo + LISTED_RAYS_ITEM) - lo
            last = np.int64(-1)  # the ray before: its sample, row and column
            sample = np.int64(0); row = np.int64(0); col = np.int64(0)
            for i in range(count):
                q = rays[lo + i]
                ahead = q - last
                if last >= 0 and 0 < ahead < w:
                    # a few pixels on from the last ray (along a tile's row, or to its next
                    # row): no division (two 64-bit divisions a ray took 4x the formula's time)
                    col += ahead
                    if col >= w:
                        col -= w
                        row += 1
                        if row >= h:
                            row = 0
                            sample += 1
                else:
                    sample = q // m
                    p = q - sample * m
                    row = p // w
                    col = p - row * w
                last = q
                xs[i] = col_x[sample, col]
                ys[i] = row_y[sample, row]
            if ortho:
                for i in range(count):
                    x = xs[i] * half_w
                    y = ys[i] * half_h
                    ox[i] = ((eye[0] + x * r[0] + y * u[0]) - offset[0]) / size
                    oy[i] = ((eye[1] + x * r[1] + y * u[1]) - offset[1]) / size
                    oz[i] = ((eye[2] + x * r[2] + y * u[2]) - offset[2]) / size
                for i in range(count):
                    q = rays[lo + i]
                    org[q, 0] = ox[i]; org[q, 1] = oy[i]; org[q, 2] = oz[i]
                    dirs[q, 0] = step[0]; dirs[q, 1] = step[1]; dirs[q, 2] = step[2]
            else:
                for i in range(count):
                    x = xs[i] * tan_half * aspect
                    y = ys[i] * tan_half
                    dx = f[0] + x * r[0] + y * u[0]
                    dy = f[1] + x * r[1] + y * u[1]
                    dz = f[2] + x * r[2] + y * u[2]
                    k = scale / math.sqrt(dx * dx + dy * dy + dz * dz)
                    ox[i] = dx * k; oy[i] = dy * k; oz[i] = dz * k
                for i in range(count):
                    q = rays[lo + i]
                    dirs[q, 0] = ox[i]; dirs[q, 1] = oy[i]; dirs[q, 2] = oz[i]
