"""Mesh loading: every format trimesh reads, and clear errors for broken input."""
import io
import struct

import numpy as np
import pytest
import trimesh

import engine


def binary_stl(tris, header=b"binary"):
    tris = np.asarray(tris, np.float32)
    out = io.BytesIO()
    out.write(header.ljust(80, b" ")[:80])
    out.write(struct.pack("<I", len(tris)))
    for t in tris:
        out.write(struct.pack("<3f", 0, 0, 0))
        out.write(t.astype("<f4").tobytes())
        out.write(b"\0\0")
    return out.getvalue()


TRI = [[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 1, 0], [0, 0, 1]]]


def test_real_samples(data_dir, models_dir):
    spider_b = engine.load_mesh(data_dir / "Spider_binary.stl")
    spider_a = engine.load_mesh(data_dir / "Spider_ascii.stl")
    assert len(spider_b) == len(spider_a) == 1368
    assert spider_b.degenerate_triangles == spider_a.degenerate_triangles == 56
    np.testing.assert_allclose(spider_a.bounds, spider_b.bounds, atol=1e-4)
    assert len(engine.load_mesh(data_dir / "ADIS16480.STL")) == 7436          # ASCII, CRLF
    assert len(engine.load_mesh(data_dir / "octagonal_pocket.stl")) == 3262   # binary, "solid" header
    assert len(engine.load_mesh(data_dir / "sphereWithHole.stl")) == 285
    assert len(engine.load_mesh(models_dir / "bunny.stl")) == 16301
    m = engine.load_mesh(models_dir / "teapot.stl")
    assert m.triangles.dtype == np.float64 and m.triangles.shape == (894, 3, 3)
    assert m.bounds.shape == (2, 3) and m.name == "teapot"


def test_sources_bytes_path_fileobj(data_dir):
    path = data_dir / "Spider_binary.stl"
    data = path.read_bytes()
    a = engine.load_mesh(path)
    b = engine.load_mesh(data)
    with open(path, "rb") as fh:
        c = engine.load_mesh(fh)
    np.testing.assert_array_equal(a.triangles, b.triangles)
    np.testing.assert_array_equal(a.triangles, c.triangles)


def test_solid_header_binary_is_binary():
    data = binary_stl(TRI, header=b"solid but binary")
    assert len(engine.load_mesh(data)) == 2


@pytest.mark.parametrize("ftype", ["obj", "ply", "off", "glb", "stl"])
def test_other_formats(ftype):
    mesh = trimesh.creation.box()
    data = mesh.export(file_type=ftype)
    if isinstance(data, str):
        data = data.encode()
    m = engine.load_mesh(data)
    assert len(m) == 12
    np.testing.assert_allclose(m.bounds, [[-0.5] * 3, [0.5] * 3])


def test_degenerate_triangles_kept_and_counted():
    tris = TRI + [[[0, 0, 0], [1, 1, 1], [2, 2, 2]]]
    m = engine.load_mesh(binary_stl(tris))
    assert len(m) == 3 and m.degenerate_triangles == 1


@pytest.mark.parametrize("data,msg", [
    (b"", "empty"),
    (b"   \n", "empty"),
    (binary_stl([])[:84], "no triangles"),
    (binary_stl(TRI)[:-10], "truncated binary STL: the header says 2 triangles"),
    (binary_stl([[[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]]]), "NaN or infinite"),
    (binary_stl([[[0, 0, 0], [np.inf, 0, 0], [0, 1, 0]]]), "NaN or infinite"),
    (binary_stl([[[0, 0, 0], [0, 0, 0], [0, 0, 0]]]), "zero area"),
    (b"solid x\nfacet normal 0 0 0\nouter loop\nvertex 0 0\nendsolid", "could not parse|no triangles"),
    (b"\x01\x02garbage", "too short"),
])
def test_bad_input_is_a_mesh_error(data, msg):
    with pytest.raises(engine.MeshError, match=msg):
        engine.load_mesh(data)


def test_random_bytes_never_crash():
    rng = np.random.default_rng(0)
    for size in [1, 50, 84, 200, 5000]:
        data = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        try:
            engine.load_mesh(data)
        except engine.MeshError:
            pass


def test_missing_file_and_wrong_type(tmp_path):
    with pytest.raises(engine.MeshError, match="cannot read"):
        engine.load_mesh(tmp_path / "nope.stl")
    with pytest.raises(engine.MeshError):
        engine.load_mesh(12345)
