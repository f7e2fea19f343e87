"""Unit normals in 32 bits: octahedral encoding, two 16-bit signed fixed-point coordinates.

A normal n is projected onto the octahedron |x| + |y| + |z| = 1, the lower half folded over
the upper (Cigolle et al., "A Survey of Efficient Representations for Independent Unit
Vectors", JCGT 2014); the two coordinates are stored as int16 in [-32767, 32767]. Decoding
is a handful of flops and one normalisation; the angular error is below 0.04 degrees
(measured: 0.031 over 200,000 random directions),
far under what a grey level of Lambert shading can show. The zero vector (a voxel with no
normal, shaded by its face instead) has its own code, NONE, that no unit vector encodes to.
Space: 4 bytes a voxel (12 as float32).
"""
from __future__ import annotations

import math

import numpy as np

from ._numba import SHARE_PART, inline, kernel, run_lanes, take_run

SCALE = 32767.0
NONE = np.uint32(0x80008000)  # both halves -32768: never produced by an encoding


#: the fewest normals a lane of _encode takes at a time (``take_run``)
_ENCODE_RUN = 8192


@kernel
def _encode(normals, out, taken):
    """out[i] = the code of normals[i]: run by ``run_lanes``, each lane taking runs of rows
    (``take_run``), where it was a prange (0.4 s more cold compile). O(rows)."""
    rows = normals.shape[0]
    end = 0
    while True:
        first, end = take_run(taken, rows, _ENCODE_RUN, SHARE_PART, end)
        if first >= end:
            break
        for i in range(first, end):
            x = np.float64(normals[i, 0]); y = np.float64(normals[i, 1]); z = np.float64(normals[i, 2])
            s = abs(x) + abs(y) + abs(z)
            # a zero, NaN or infinite length has no direction (inf / inf would round as a NaN to
            # an arbitrary code: (inf, 0, 0) came out as -x)
            if not (s > 0.0 and s < np.inf):
                out[i] = 0x80008000
                continue
            u = x / s
            v = y / s
            if z < 0.0:
                fu = (1.0 - abs(v)) * (1.0 if u >= 0.0 else -1.0)
                v = (1.0 - abs(u)) * (1.0 if v >= 0.0 else -1.0)
                u = fu
            a = np.int64(round(min(1.0, max(-1.0, u)) * SCALE))
            b = np.int64(round(min(1.0, max(-1.0, v)) * SCALE))
            out[i] = np.uint32(((a & 0xFFFF) << 16) | (b & 0xFFFF))


def encode(normals: np.ndarray) -> np.ndarray:
    """(m,) uint32 codes of (m, 3) normals (any length; rows of zero or non-finite length, as
    float32 (a float64 beyond float32's range is infinite there), get NONE). O(m)."""
    with np.errstate(over="ignore"):  # such a row becomes inf, and NONE below
        n = np.ascontiguousarray(normals, dtype=np.float32).reshape(-1, 3)
    out = np.empty(len(n), np.uint32)
    if len(n):
        run_lanes(_encode, n, out)
    return out


@inline
def decode(code):
    """(x, y, z) unit normal of a code; (0, 0, 0) for NONE.

    Selects only, no branches (NONE decodes as a finite vector, then is replaced), so that a
    loop over codes vectorises: the frame's shading loop (``engine.effects``) runs 4 or 8
    pixels an instruction. The same float64 operations as the branching form it replaced."""
    c = np.int64(code)
    a = (c >> 16) & 0xFFFF
    b = c & 0xFFFF
    none = (a == 0x8000) & (b == 0x8000)
    a = a - 0x10000 if a >= 0x8000 else a
    b = b - 0x10000 if b >= 0x8000 else b
    u = a / SCALE
    v = b / SCALE
    z = 1.0 - abs(u) - abs(v)
    # the lower half was folded over the upper: unfold it
    low = z < 0.0
    fu = (1.0 - abs(v)) * (1.0 if u >= 0.0 else -1.0)
    fv = (1.0 - abs(u)) * (1.0 if v >= 0.0 else -1.0)
    u = fu if low else u
    v = fv if low else v
    k = 1.0 / math.sqrt(u * u + v * v + z * z)
    return (0.0 if none else u * k), (0.0 if none else v * k), (0.0 if none else z * k)


@kernel  # serial: no request decodes them all (Structure.normals: tests, studies), and a prange
def _decode_all(codes, out):  # compiled 0.3 s slower for a loop of a few ns a voxel
    for i in range(codes.shape[0]):
        x, y, z = decode(codes[i])
        out[i, 0] = x; out[i, 1] = y; out[i, 2] = z


def decode_all(codes: np.ndarray) -> np.ndarray:
    """(m, 3) float32 normals of (m,) codes. O(m) time and 12 bytes a code."""
    out = np.empty((len(codes), 3), np.float32)
    if len(codes):
        _decode_all(np.ascontiguousarray(codes, dtype=np.uint32), out)
    return out
