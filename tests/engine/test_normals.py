"""32-bit octahedral normals (engine.normals): every direction within 0.04 degrees, the zero
vector kept as 'no normal', and every structure's hits reading their voxel's normal."""
import numpy as np
import pytest

import engine
from engine.normals import NONE, decode_all, encode
from voxref import decode_normals


def angles_deg(a, b):
    a = a.astype(np.float64) / np.linalg.norm(a, axis=1)[:, None]
    b = b.astype(np.float64) / np.linalg.norm(b, axis=1)[:, None]
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def test_round_trip_is_within_four_hundredths_of_a_degree():
    rng = np.random.default_rng(7)
    v = rng.normal(size=(100_000, 3))
    # the octahedron's seams and folds: axes, diagonals, the equator, near the poles
    special = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                        [1, 1, 0], [-1, 1, 0], [1, -1, -1e-9], [1e-9, 1e-9, -1], [1, 1, 1], [-1, -1, -1],
                        [3e-5, -2e-5, -1], [0.5, -0.5, 1e-12]], float)
    v = np.vstack([v, special])
    d = decode_all(encode(v))
    assert d.dtype == np.float32 and d.shape == v.shape
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    assert angles_deg(d, v).max() < 0.04


def test_zero_and_non_finite_length_mean_no_normal():
    codes = encode(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2.0]]))
    assert codes[0] == NONE and codes[1] != NONE
    np.testing.assert_array_equal(decode_all(codes)[0], 0.0)
    # a NaN or infinite component, or a float64 beyond float32's range (infinite once stored):
    # no direction, so no normal (not an arbitrary code: (inf, 0, 0) used to decode as -x)
    nan, inf = np.nan, np.inf
    bad = np.array([[nan, 0, 0], [0, nan, 1], [0, 0, nan], [inf, 0, 0], [0, -inf, 0], [0, 0, -inf], [inf, inf, 0],
                    [-inf, nan, 1], [1e300, 0, 0], [0, 1e39, 1], [-1e-46, 0, 0]])
    codes = encode(bad)
    assert (codes == NONE).all(), [hex(c) for c in codes]
    np.testing.assert_array_equal(decode_all(codes), 0.0)
    # the largest float32 components keep their direction; so do the smallest normal ones
    big = np.array([[3e38, 0, 0], [0, -3e38, 3e38], [3e38, 3e38, -3e38], [1e-37, 0, 0], [0, 0, -1e-37]])
    assert angles_deg(decode_all(encode(big)), big).max() < 0.04
    # the code of a direction does not depend on its length
    assert encode(np.array([[0.0, 0.0, 2.0]]))[0] == encode(np.array([[0.0, 0.0, 1.0]]))[0]


def test_every_structure_hits_read_their_voxels_normal(variant):
    mesh = engine.load_mesh(engine.__file__.rsplit("/", 2)[0] + "/models/teapot.stl")
    grid = engine.voxelize(mesh, 64)
    s = variant.build(grid)
    h = engine.cast_camera(s, engine.Camera.framing(mesh.bounds, 96, 72))
    hit = np.flatnonzero(h.attribute >= 0)
    assert hit.size > 300
    index = np.searchsorted(grid.keys(), (h.voxel[hit, 0].astype(np.int64) * 64 + h.voxel[hit, 1]) * 64 + h.voxel[hit, 2])
    want = grid.normals[index]
    got = s.normals[h.attribute[hit]]
    nonzero = np.linalg.norm(want, axis=1) > 0
    assert nonzero.mean() > 0.99
    assert angles_deg(got[nonzero], want[nonzero]).max() < 0.04
    assert s.stats()["attribute_bytes"] <= (12.5 if variant.kind == "array" else 4.5) * len(grid)


def test_the_branch_free_decode_is_the_branching_formula_bit_for_bit():
    from engine.normals import _decode_all

    rng = np.random.default_rng(11)
    halves = np.array([0, 1, 2, 0x7FFE, 0x7FFF, 0x8000, 0x8001, 0x8002, 0xFFFE, 0xFFFF, 16383, 16384, 49152],
                      np.uint32)
    edges = (halves[:, None] << np.uint32(16)) | halves[None, :]  # every pair: seams, folds, NONE
    codes = np.concatenate([edges.ravel(), rng.integers(0, 2**32, 20_000, dtype=np.uint64).astype(np.uint32),
                            encode(rng.normal(size=(5_000, 3)))])
    got = np.empty((len(codes), 3))
    _decode_all(codes, got)
    want = decode_normals(codes)
    assert np.array_equal(got.view(np.int64), want.view(np.int64))  # the same bits, signed zeros too
    assert (codes == NONE).any() and not got[codes == NONE].any()
