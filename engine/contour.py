"""Conservative contours: per occupied voxel, a slab of two parallel planes around its surface.

ESVO's contours (Laine and Karras 2010), made conservative. Voxel (i, j, k) of a grid from
``engine.voxelize`` carries a direction n, its stored normal *exactly as decoded*
(``engine.normals.decode`` of ``engine.normals.encode(grid.normals)``: the bits the shading
uses), and two offsets lo <= hi such that every point x of the mesh inside the voxel's closed
box satisfies ``lo <= n . (x - (i, j, k)) <= hi`` (grid coordinates: the box is
[i, i+1] x [j, j+1] x [k, k+1]). A ray hits the voxel's surface where it enters box ∩ slab.

How: for each (cell, triangle) pair the voxelizer formed (its sorted pairs, not a second
voxelization), the triangle is clipped to the cell's box (Sutherland-Hodgman against the six
planes, float64) and the extremes of n . x over the clipped polygon are at its vertices. A
voxel whose triangles' own vertices already span one quantization level along n skips the
clips (they cannot narrow a level; the same slab).

Rounding only widens. The triangle is moved to the cell's corner and clipped against the box
widened by tau = 2^-36 (1 + m) (m: the largest local coordinate), which bounds the six
stages' rounding (each moves a vertex by a few ulp of m: about 2^-50 m) with room to spare;
the extremes are then widened by tau |n|_1 plus a bound on the dot product's own rounding.
So every point of the exact triangle in the exact box is within the slab: a point of the box
the clipped polygon lost to rounding is within tau of one it kept. At N = 4096 tau is
6e-8 voxel, far below the quantization step (1/255 of the box's extent along n).

Storage: 2 bytes a voxel, uint8 (qlo, qhi), fractions of the box's extent along n: the box's
n . (x - corner) runs over [emin, emin + e], emin = sum of the negative components of n and
e = |n|_1, and the slab is [emin + qlo e / 255, emin + qhi e / 255], rounded outward (floor
lo, ceil hi, then checked against the very float operations :func:`slab` dequantizes with);
qlo = 0 and qhi = 255 leave that side open (the box bounds it: ``slab`` gives -inf and inf,
so no rounding of the box's own extremes can cut a mesh point off). A voxel whose normal is
NONE (``engine.normals``: no direction) gets (0, 255), the whole box; so does a voxel none
of whose triangles keeps a point in its box (the voxelizer adds a cell a triangle touches
within about 1e-9 voxel: nothing of the mesh is inside, any slab holds).

Traversal (``surface="contour"``: ``engine.render``, ``cast_camera``, ``cast``, ``cast_grid``): a
ray hits the first occupied voxel v where it enters box(v) ∩ slab(v), at t = max(the box's
entry, the slab's entry) (:func:`contour_entry`, the one function every structure's trace calls,
through ``engine.structures.base.surface_hit``); a ray that crosses a box but misses its slab
goes on to the next cell within the same walk (the dense array's unit step, a brick's walk
resumed past the cell, a tree's exit of a node of side 1), so every structure returns the same
(t, voxel, attribute, face). A hit's ``face`` is the box's (-1..2, as the voxel answer's) when t
is the box's entry, ``CONTOUR_FACE`` + the box's (3..6) when it is the slab's.
What "conservative" buys: every point of the mesh lies in an occupied voxel's closed box and in
its slab, so a ray that meets the mesh at t_m meets that voxel's box ∩ slab at or before t_m: the
contour hit is never a miss and never later than the mesh (no ray passes through the surface),
and never before the voxel answer. The one exception is a ray lying in the grid's upper boundary
plane of an axis (o = N and d = 0 on it): cells are half-open, so it is in no cell and misses what
of the mesh lies in that plane (as the voxel answer does). What it does not buy: the slab is as
wide as the surface inside the box, rounded out to a level (1 / 255 of the box's extent along n),
so a silhouette can still stand out by the slab and a hit can come up to a slab's width (along
the ray: more at grazing angles) before the mesh's.
Cost of the traversal: at each occupied cell a ray meets, a decode (a lane keeps the slabs it
decoded for its next rays: ``engine.structures.base.cached_slab``), two dot products and two
divisions; the voxel surface runs the same compiled kernels, its flag off (one branch a hit).

Cost: O(pairs) (each pair one clip of at most 9 vertices against 6 planes), parallel over
voxels; no memory beyond the (m, 2) result (and (m, 2) float64 when the float slabs are
asked for). Measured (min of 7, 2 shared cores): a voxelization with contours takes
1.25-1.5x the time of one without (bunny and teapot at 256^3 and 512^3, wall and CPU time).
"""
from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._numba import inline, kernel, local_floats, parallel_kernel, parallel_section, read_only
from .errors import GridError
from .normals import decode, encode

#: quantization levels of an offset (uint8): the slab's ends are multiples of extent / LEVELS
LEVELS = 255
#: the open ends: qlo == OPEN_LO and qhi == OPEN_HI leave that side to the box
OPEN_LO = 0
OPEN_HI = LEVELS
#: the numpy key of a grid's contours in an ``.npz`` (``VoxelGrid.save``); a later layout takes
#: a new key, and a file with neither loads without contours
NPZ_KEY = "contours_v1"
#: bytes a voxel the contours add
BYTES_PER_VOXEL = 2
#: the surfaces a cast or frame can ask for (``engine.render(surface=...)``): "voxel", the exact
#: voxel answer (the first occupied cell's box), and "contour", the first box ∩ slab
SURFACES = ("voxel", "contour")
#: a hit's ``face`` when the ray entered the voxel's slab after its box: CONTOUR_FACE + the
#: box's entry face (3: the ray started inside the voxel; 4, 5, 6: it entered the box through
#: the face of axis x, y, z), so ``face >= CONTOUR_FACE - 1`` reads "on the contour plane" and
#: ``face - CONTOUR_FACE`` is the box's face the voxel answer gives for the same voxel
CONTOUR_FACE = 4

_TAU = 2.0 ** -36   # clip widening, relative to 1 + the largest local coordinate
_DOT = 2.0 ** -40   # f's own rounding (the dot product, its interpolation), relative to 1 + m
_MAXV = 12          # a triangle clipped by 6 planes has at most 9 vertices


@inline
def slab(code, qlo, qhi):
    """(nx, ny, nz, lo, hi) of a voxel's contour: its decoded normal and the slab's offsets
    along it from the voxel's lower corner (grid units); lo = -inf for qlo == 0 and hi = inf
    for qhi == 255 (that side bounded by the box only). The float operations every user of a
    contour must dequantize with (the quantizer checks its rounding against them). O(1)."""
    nx, ny, nz = decode(code)
    lo, hi = levels(nx, ny, nz, qlo, qhi)
    return nx, ny, nz, lo, hi


@inline
def levels(nx, ny, nz, qlo, qhi):
    """(lo, hi) of :func:`slab` for a normal already decoded."""
    emin = min(nx, 0.0) + min(ny, 0.0) + min(nz, 0.0)
    step = (abs(nx) + abs(ny) + abs(nz)) / LEVELS
    lo = -np.inf if qlo == OPEN_LO else emin + qlo * step
    hi = np.inf if qhi == OPEN_HI else emin + qhi * step
    return lo, hi


@inline
def contour_entry(code, qlo, qhi, ox, oy, oz, dx, dy, dz, ix, iy, iz, t_in, t_out):
    """(hit, t, later): where the ray o + t d, in voxel (ix, iy, iz) from t_in to t_out (its
    box's entry and exit, the DDA's times), enters the voxel's slab (:func:`slab` of the code
    and the contour (qlo, qhi)). The ray is in the slab where lo <= w + t s <= hi, w = n . (o -
    corner), s = n . d: for s != 0 between (lo - w) / s and (hi - w) / s (an open end, lo = -inf
    or hi = inf, gives an infinite bound: no special case); for s == 0 (the ray parallel to the
    planes, n . d computed exactly zero) for ever if lo <= w <= hi, else never. t = max(t_in,
    slab entry); a hit when t <= min(t_out, slab exit) (closed: a slab of no width, or one
    touched at the box's exit, still holds a point); ``later`` when t is the slab's entry, after
    the box's. float64 throughout, one formula shared by every structure (so they all return
    the same t). O(1): a decode and two divisions."""
    nx, ny, nz, lo, hi = slab(code, qlo, qhi)
    return slab_entry(nx, ny, nz, lo, hi, ox, oy, oz, dx, dy, dz, ix, iy, iz, t_in, t_out)


@inline
def slab_entry(nx, ny, nz, lo, hi, ox, oy, oz, dx, dy, dz, ix, iy, iz, t_in, t_out):
    """:func:`contour_entry` for a slab already dequantized (:func:`slab`'s (nx, ny, nz, lo,
    hi), e.g. from a trace's cache of them): the same float operations on the same values, so
    the same (hit, t, later). O(1): two divisions."""
    w = nx * (ox - ix) + ny * (oy - iy) + nz * (oz - iz)
    s = nx * dx + ny * dy + nz * dz
    if s > 0.0:
        a = (lo - w) / s
        b = (hi - w) / s
    elif s < 0.0:
        a = (hi - w) / s
        b = (lo - w) / s
    elif lo <= w and w <= hi:
        a = -np.inf
        b = np.inf
    else:
        return False, t_in, False
    t = max(t_in, a)
    return t <= min(t_out, b), t, a > t_in


def check_surface(surface) -> str:
    """``surface`` if it names one of :data:`SURFACES`, else a SurfaceError."""
    from .errors import SurfaceError
    if not isinstance(surface, str) or surface not in SURFACES:
        raise SurfaceError(f"surface must be one of {', '.join(SURFACES)}, got {surface!r}")
    return surface


@inline
def _clip_stage(k, a, b, f, src, dst, count, s, upper, carry_a, carry_b):
    """One Sutherland-Hodgman step: the polygon at ``src`` (``count`` vertices; coordinate k,
    the others a and b where still needed, and f = n . x) clipped to k <= s (``upper``) or
    k >= s, written at ``dst``; the crossing points interpolate every carried value along
    their edge, k snapped to s. Returns (count, src, dst) of the result: unchanged, with no
    copy, when no vertex is outside."""
    crossed = False
    for i in range(count):
        x = k[src + i]
        crossed = crossed | ((x > s) if upper else (x < s))
    if not crossed:
        return count, src, dst
    out = 0
    p = src + count - 1  # each edge (p, q), q the vertex, p the one before it
    for i in range(count):
        q = src + i
        pk = k[p]; qk = k[q]
        p_in = pk <= s if upper else pk >= s
        q_in = qk <= s if upper else qk >= s
        if p_in != q_in:  # the edge crosses the plane (so pk != qk)
            t = (s - pk) / (qk - pk)
            o = dst + out
            k[o] = s
            if carry_a:
                a[o] = a[p] + t * (a[q] - a[p])
            if carry_b:
                b[o] = b[p] + t * (b[q] - b[p])
            f[o] = f[p] + t * (f[q] - f[p])
            out += 1
        if q_in:
            o = dst + out
            k[o] = qk
            if carry_a:
                a[o] = a[q]
            if carry_b:
                b[o] = b[q]
            f[o] = f[q]
            out += 1
        p = q
    return out, dst, src


@kernel
def _clip_extent(ax, ay, az, bx, by, bz, cx, cy, cz, c0, c1, c2, nx, ny, nz, clip):
    """(min, max) of n . (x - c) over the triangle (a, b, c) clipped to the closed box
    [c, c + 1]^3 (widened by tau, see the module), widened for rounding; (inf, -inf) when
    nothing is left. ``clip=False``: over the whole triangle (its three vertices), widened
    alike, which holds the clipped part's. Scalars only: an array argument costs two atomic reference counts a
    call on a line every thread shares (``engine._numba.borrow``), 4x the clip itself.

    f = n . x rides along as a fourth coordinate (linear, so interpolating it along an edge
    is exact but for rounding: a few ulp of |f| <= |n|_1 m a stage, far inside tau |n|_1), and
    a coordinate is dropped once its two planes are done: the last stages move only z and f.
    """
    x = local_floats(24)  # two polygons of _MAXV vertices: x, y, z and f
    y = local_floats(24)
    z = local_floats(24)
    f = local_floats(24)
    x[0] = ax - c0; y[0] = ay - c1; z[0] = az - c2
    x[1] = bx - c0; y[1] = by - c1; z[1] = bz - c2
    x[2] = cx - c0; y[2] = cy - c1; z[2] = cz - c2
    m = 0.0
    for i in range(3):
        m = max(m, abs(x[i]), abs(y[i]), abs(z[i]))
        f[i] = nx * x[i] + ny * y[i] + nz * z[i]
    tau = _TAU * (1.0 + m)
    widen = tau * (abs(nx) + abs(ny) + abs(nz)) + _DOT * (1.0 + m)
    if not clip:
        return min(f[0], f[1], f[2]) - widen, max(f[0], f[1], f[2]) + widen
    lo = -tau
    hi = 1.0 + tau
    count = 3
    src = 0
    dst = _MAXV
    count, src, dst = _clip_stage(x, y, z, f, src, dst, count, lo, False, True, True)
    count, src, dst = _clip_stage(x, y, z, f, src, dst, count, hi, True, True, True)
    count, src, dst = _clip_stage(y, z, x, f, src, dst, count, lo, False, True, False)
    count, src, dst = _clip_stage(y, z, x, f, src, dst, count, hi, True, True, False)
    count, src, dst = _clip_stage(z, x, y, f, src, dst, count, lo, False, False, False)
    count, src, dst = _clip_stage(z, x, y, f, src, dst, count, hi, True, False, False)
    if count == 0:
        return np.inf, -np.inf
    fmin = np.inf
    fmax = -np.inf
    for i in range(count):
        fmin = min(fmin, f[src + i])
        fmax = max(fmax, f[src + i])
    return fmin - widen, fmax + widen


@kernel
def _quantize(nx, ny, nz, lo, hi):
    """(qlo, qhi): the smallest quantized slab whose :func:`slab` (for the decoded normal n)
    holds [lo, hi]."""
    ext = abs(nx) + abs(ny) + abs(nz)
    if not (ext > 0.0) or not (lo <= hi):
        return OPEN_LO, OPEN_HI
    emin = min(nx, 0.0) + min(ny, 0.0) + min(nz, 0.0)
    step = ext / LEVELS
    qlo = int(min(max(math.floor((lo - emin) / step), OPEN_LO), OPEN_HI))
    qhi = int(min(max(math.ceil((hi - emin) / step), OPEN_LO), OPEN_HI))
    # the division above rounds: step to the first level the dequantized slab really holds
    while qlo > OPEN_LO and levels(nx, ny, nz, qlo, OPEN_HI)[0] > lo:
        qlo -= 1
    while qhi < OPEN_HI and levels(nx, ny, nz, OPEN_LO, qhi)[1] < hi:
        qhi += 1
    return qlo, qhi


@parallel_kernel
def _group_contours(tris, n, keys, starts, order, tri_ids, codes, out, slabs, want_slabs):
    for g in prange(starts.shape[0] - 1):
        key = keys[g]
        c2 = key % n
        c1 = (key // n) % n
        c0 = key // (n * n)
        nx, ny, nz = decode(codes[g])
        lo = np.inf
        hi = -np.inf
        qlo, qhi = OPEN_LO, OPEN_HI
        # first the triangles' own spans along n: where they quantize to one level the clip
        # cannot narrow it (its span lies inside theirs and takes a level at least), and the
        # clip is skipped: 45 % of the bunny's pairs at 512^3, 66 % of the teapot's
        clip = False
        while nx != 0.0 or ny != 0.0 or nz != 0.0:
            for j in range(starts[g], starts[g + 1]):
                t = tri_ids[order[j]]
                fmin, fmax = _clip_extent(tris[t, 0, 0], tris[t, 0, 1], tris[t, 0, 2],
                                          tris[t, 1, 0], tris[t, 1, 1], tris[t, 1, 2],
                                          tris[t, 2, 0], tris[t, 2, 1], tris[t, 2, 2],
                                          np.float64(c0), np.float64(c1), np.float64(c2), nx, ny, nz,
                                          clip)
                lo = min(lo, fmin)
                hi = max(hi, fmax)
            qlo, qhi = _quantize(nx, ny, nz, lo, hi)
            if clip or qhi - qlo <= 1:
                break
            clip = True
            lo = np.inf
            hi = -np.inf
        out[g, 0] = qlo
        out[g, 1] = qhi
        if want_slabs:
            slabs[g, 0] = lo
            slabs[g, 1] = hi


def contours_from_pairs(tris, resolution, keys, starts, order, tri_ids, normals, slabs=False):
    """(m, 2) uint8 contours (qlo, qhi) of the m voxels of a voxelization, from its pairs.

    ``tris`` (T, 3, 3) the triangles in grid coordinates; ``keys`` the m sorted unique cell
    keys; the voxelizer's pairs sorted by key: voxel g's triangles are
    ``tri_ids[order[starts[g]:starts[g + 1]]]``; ``normals`` (m, 3) the voxels' normals (as
    the grid stores them: encoded and decoded here as every structure does). With
    ``slabs=True`` also the float slabs (m, 2) float64 (lo, hi) the quantization was made
    from: the clipped triangles' extremes, or their whole vertices' where those already
    quantize to one level (inf, -inf where the voxel has no normal or no point of a triangle
    in its box). Validated: a
    :class:`GridError` for shapes, ranges or an order that does not fit. Cost: O(pairs).
    """
    from .grid import check_resolution

    n = check_resolution(resolution)
    tris = np.ascontiguousarray(tris, dtype=np.float64)
    keys = np.ascontiguousarray(keys, dtype=np.int64)
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    order = np.ascontiguousarray(order, dtype=np.int64)
    tri_ids = np.asarray(tri_ids)
    m = len(keys)
    if tris.ndim != 3 or tris.shape[1:] != (3, 3) or not np.isfinite(tris).all():
        raise GridError(f"triangles must be finite (T, 3, 3), got {tris.shape}")
    if keys.ndim != 1 or (m and (keys.min() < 0 or keys.max() >= n ** 3)):
        raise GridError(f"keys must be cells of the {n}^3 grid")
    if starts.shape != (m + 1,) or starts[0] != 0 or (m and not (np.diff(starts) > 0).all()):
        raise GridError("starts must run from 0 up, one more than the keys")
    pairs = int(starts[-1])
    if order.shape != (pairs,) or tri_ids.shape != (pairs,):
        raise GridError(f"order and tri_ids must have the {pairs} pairs of starts")
    if pairs and (order.min() < 0 or order.max() >= pairs or tri_ids.min() < 0 or tri_ids.max() >= len(tris)):
        raise GridError("order or tri_ids out of range")
    normals = np.asarray(normals)
    if normals.shape != (m, 3):
        raise GridError(f"normals must have shape ({m}, 3), got {normals.shape}")
    return _contours(tris, n, keys, starts, order, tri_ids.astype(np.int32), normals, slabs)


def _contours(tris, n, keys, starts, order, tri_ids, normals, slabs=False):
    """:func:`contours_from_pairs` on arguments known good (the voxelizer's own): no checks."""
    codes = encode(normals)
    m = len(keys)
    out = np.empty((m, 2), np.uint8)
    floats = np.empty((m if slabs else 0, 2), np.float64)
    if m:
        # read-only views of the pairs the kernel reads: a grid that keeps its pairs has them
        # read-only and one that does not writeable, two signatures of one kernel (1.7 s of
        # cold compile) for the same machine code
        keys, starts, order, tri_ids = (read_only(a) for a in (keys, starts, order, tri_ids))
        with parallel_section():
            _group_contours(tris, n, keys, starts, order, tri_ids, codes, out, floats, slabs)
    return (out, floats) if slabs else out


@kernel  # serial: a parallel kernel costs a second of compile more, for a loop of a few ns a voxel
def _dequantize_all(codes, contours, normals, lo, hi):
    for i in range(codes.shape[0]):
        nx, ny, nz, a, b = slab(codes[i], contours[i, 0], contours[i, 1])
        normals[i, 0] = nx; normals[i, 1] = ny; normals[i, 2] = nz
        lo[i] = a; hi[i] = b


def check_contours(contours, m: int) -> np.ndarray:
    """``contours`` as a C-contiguous (m, 2) uint8 array with qlo <= qhi, else a GridError."""
    c = np.asarray(contours)
    if c.shape != (m, 2) or c.dtype != np.uint8:
        raise GridError(f"contours must be ({m}, 2) uint8, got {c.dtype} {c.shape}")
    if m and not (c[:, 0] <= c[:, 1]).all():
        raise GridError("a contour's lo must not exceed its hi")
    return np.ascontiguousarray(c)


def dequantize(normals, contours):
    """(n (m, 3) float64, lo (m,), hi (m,)) of m voxels' contours: :func:`slab` for each (the
    normals decoded from ``engine.normals.encode(normals)``; -inf and inf at open ends). O(m)."""
    codes = encode(np.asarray(normals).reshape(-1, 3))
    contours = check_contours(contours, len(codes))
    m = len(codes)
    out_n = np.empty((m, 3)); lo = np.empty(m); hi = np.empty(m)
    if m:
        _dequantize_all(codes, contours, out_n, lo, hi)
    return out_n, lo, hi


def slab_widths(normals, contours):
    """(width (m,), extent (m,)): each voxel's slab width along its decoded normal (open ends
    at the box's own extremes) and the box's extent along it (|n|_1; 0 without a normal), in
    voxels. Their ratio is the share of the voxel's depth a contour keeps. O(m)."""
    nrm, lo, hi = dequantize(normals, contours)
    ext = np.abs(nrm).sum(axis=1)
    emin = np.minimum(nrm, 0.0).sum(axis=1)
    lo = np.where(np.isinf(lo), emin, lo)
    hi = np.where(np.isinf(hi), emin + ext, hi)
    return hi - lo, ext


def voxel_slabs(tris, resolution):
    """(keys, normals, contours, slabs) of triangles in grid coordinates: the voxelization
    (``engine.voxelize.voxelize_triangles``) with each voxel's quantized contour and its float
    slab (lo, hi) before quantization (:func:`contours_from_pairs`). For tests and studies;
    ``voxelize(mesh, n, contours=True)`` keeps only the contours. Cost: a voxelization."""
    from .grid import check_resolution
    from .voxelize import voxel_pairs

    n = check_resolution(resolution)
    tris = np.asarray(tris, dtype=np.float64)
    if tris.ndim != 3 or tris.shape[1:] != (3, 3) or not np.isfinite(tris).all():
        raise GridError(f"triangles must be finite (T, 3, 3), got {tris.shape}")
    tris, keys, starts, order, tri_ids, normals, _, _ = voxel_pairs(tris, n)
    contours, slabs = _contours(tris, n, keys, starts, order, tri_ids, normals, slabs=True)
    return keys, normals, contours, slabs
