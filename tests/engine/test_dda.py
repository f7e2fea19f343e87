"""The DDA's fast formulations against the definitions they replace, value for value.

- ``leave_empty`` (an empty node left by walking each axis's crossings from the current
  cell, the face left to ``entry_face`` at the hit) against ``exit_node`` (a guess from the
  position, then ``index_at``) followed by ``cell_exit_time``: the same cell, exit times
  and face for nodes of side 2..64, rays from integer and half-integer origins (planes,
  edges and corners at every step), zero and tiny components, both signs;
- ``prepare_direction``'s scale read off the exponent bits against math.frexp / ldexp.
"""
import math

import numpy as np
import pytest

from engine._numba import kernel  # the engine's options (error_model numpy), cached on disk as its kernels are
from engine.dda import (PENDING_FACE, cell_exit_time, entry_face, exit_node, inside, leave_empty,
                        prepare_direction, start_ray)


@kernel
def _walk_both(org, dirs, side, n, exclusive, out):
    """Per ray, every node exit both ways; out[k] = 1 where they differ (k-th exit), 0 where
    they agree; returns the number of exits compared. ``exclusive`` is an argument, a bool at
    run time as the casts pass it: a constant False here would compile start_ray (and
    enter_grid in it) again for the literal, their only signatures nothing else needs."""
    k = 0
    for r in range(dirs.shape[0]):
        ox = org[r, 0]; oy = org[r, 1]; oz = org[r, 2]
        (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, ts, tbx, tby, tbz) = start_ray(
            ox, oy, oz, dirs[r, 0], dirs[r, 1], dirs[r, 2], n, exclusive, 0.0)
        steps = 0
        while ok and inside(ix, iy, iz, n) and steps < 4 * n and k < out.shape[0]:
            s = side
            # the node of side s must hold the cell and lie in the grid: the cell's aligned node
            t1, jx, jy, jz, ux, uy, uz, f1 = leave_empty(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                          ix, iy, iz, tbx, tby, tbz, s, n)
            f1 = entry_face(ox, oy, oz, dx, dy, dz, vx, vy, vz, jx, jy, jz, t1, f1)
            t2, kx, ky, kz, f2 = exit_node(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, s, n)
            same = (t1 == t2 and jx == kx and jy == ky and jz == kz and f1 == f2
                    and ux == cell_exit_time(ox, dx, vx, kx) and uy == cell_exit_time(oy, dy, vy, ky)
                    and uz == cell_exit_time(oz, dz, vz, kz))
            out[k] = 0 if same else 1
            k += 1
            steps += 1
            ix = jx; iy = jy; iz = jz; tbx = ux; tby = uy; tbz = uz
    return k


def _rays(n, m, seed):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(m, 3))
    q = m // 6
    d[:q, 0] = 0.0                                  # one zero component
    d[q:2 * q, :2] = 0.0                            # two zero components (along z)
    d[q:2 * q, 2] = np.where(rng.random(q) < 0.5, -1.0, 1.0)
    d[2 * q:3 * q] = rng.integers(-2, 3, (q, 3))    # diagonals through edges and corners
    d[2 * q:3 * q][np.all(d[2 * q:3 * q] == 0, axis=1)] = [1.0, 1.0, 1.0]
    d[3 * q:4 * q, 1] *= 1e-12                      # a tiny component
    o = rng.uniform(0.0, n, (m, 3))
    o[: 3 * q] = np.floor(o[: 3 * q] * 2) / 2       # integer and half-integer origins
    o[4 * q:5 * q] = np.floor(o[4 * q:5 * q])       # cell corners
    return o, d


@pytest.mark.parametrize("side", [2, 4, 8, 16, 32, 64])
def test_leave_empty_is_exit_node_for_every_node_side(side):
    n = 128
    o, d = _rays(n, 3000, side)
    out = np.zeros(400_000, np.int64)
    k = _walk_both(o, d, side, n, False, out)
    assert k > 2_000
    assert out[:k].sum() == 0, f"{out[:k].sum()} of {k} exits differ"


def test_pending_face_is_resolved_only_for_larger_nodes():
    # a unit step reports its face at once; a larger node's exit leaves it pending
    o = np.array([0.5, 0.5, 0.5]); d = np.array([1.0, 0.3, 0.2])
    (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, ts, tbx, tby, tbz) = start_ray(*o, *d, 8, False, 0.0)
    one = leave_empty(*o, dx, dy, dz, vx, vy, vz, ix, iy, iz, tbx, tby, tbz, 1, 8)
    two = leave_empty(*o, dx, dy, dz, vx, vy, vz, ix, iy, iz, tbx, tby, tbz, 2, 8)
    assert one[-1] == 0 and two[-1] in (PENDING_FACE, PENDING_FACE - 1)
    assert entry_face(*o, dx, dy, dz, vx, vy, vz, two[1], two[2], two[3], two[0], two[-1]) == 0


@kernel
def _scales(d, out):
    for r in range(d.shape[0]):
        out[r] = prepare_direction(d[r, 0], d[r, 1], d[r, 2])[6]


def test_direction_scale_from_the_exponent_bits_is_frexp_ldexp():
    rng = np.random.default_rng(1)
    e = rng.integers(-1074, 1024, (100_000, 3)).astype(float)
    d = rng.uniform(-1, 1, (100_000, 3)) * 2.0 ** e
    edge = np.array([[2.0 ** -1022, 0, 0], [np.finfo(float).max, 1, 1], [2.0 ** 1023, 0, 0],
                     [1.5 * 2.0 ** 1022, 0, 0], [5e-324, 2.0 ** -1021, 0], [1.0, 0, 0], [-1.999, 0, 0],
                     [0.0, -0.0, 3.0], [np.nextafter(2.0, 0), 0, 0]])
    d = np.concatenate([d, edge])
    big = np.abs(d).max(axis=1)
    d = d[big >= 2.0 ** -1022]  # all-subnormal directions are refused before (cast.check_rays)
    big = np.abs(d).max(axis=1)
    out = np.empty(len(d))
    _scales(d, out)
    want = np.array([math.ldexp(1.0, 1 - math.frexp(b)[1]) for b in big])
    np.testing.assert_array_equal(out, want)
