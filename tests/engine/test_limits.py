"""The engine's bounds on hostile inputs (issue 10): triangles counted before they are
expanded, indices outside the vertices, damaged grid files, huge vectors, pair estimates."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

import engine


def _obj_polygon(corners: int) -> bytes:
    verts = b"".join(b"v %d %d 0\n" % (i % 7, i // 7) for i in range(10))
    return verts + b"f " + b" ".join(b"%d" % (1 + i % 10) for i in range(corners)) + b"\n"


def test_max_triangles_counts_obj_polygons_before_fanning():
    with pytest.raises(engine.MeshTooLarge, match="400000 triangles .OBJ polygons fanned"):
        engine.load_mesh(_obj_polygon(400_002), max_triangles=1000)
    assert len(engine.load_mesh(_obj_polygon(12), max_triangles=10)) == 10


def test_max_triangles_counts_stl_before_parsing():
    rec = np.zeros(50, dtype=[("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["v"] = np.random.default_rng(0).random((50, 3, 3))
    data = b"\0" * 80 + np.uint32(50).tobytes() + rec.tobytes()
    with pytest.raises(engine.MeshTooLarge) as e:
        engine.load_mesh(data, max_triangles=49)
    assert (e.value.triangles, e.value.limit) == (50, 49)
    assert len(engine.load_mesh(data, max_triangles=50)) == 50


def test_face_index_outside_the_vertices_is_a_mesh_error():
    ply = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
           b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    with pytest.raises(engine.MeshError, match="index 7"):
        engine.load_mesh(ply)


@pytest.mark.parametrize("damage", ["unsorted", "duplicate", "nan", "shape", "float coords", "truncated", "empty"])
def test_voxelgrid_load_refuses_a_damaged_file(tmp_path, damage):
    grid = engine.VoxelGrid.from_coords([[0, 0, 0], [0, 0, 1], [1, 2, 3]], 16)
    path = tmp_path / "g.npz"
    grid.save(path)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    if damage == "unsorted":
        arrays["coords"] = arrays["coords"][::-1].copy()
    elif damage == "duplicate":
        arrays["coords"] = arrays["coords"][[0, 0, 1]]
    elif damage == "nan":
        arrays["normals"][1] = np.nan
    elif damage == "shape":
        arrays["normals"] = arrays["normals"][:2]
    elif damage == "float coords":
        arrays["coords"] = arrays["coords"] + 0.5
    np.savez(path, **arrays)
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    elif damage == "empty":
        path.write_bytes(b"")
    with pytest.raises(engine.GridError):
        engine.VoxelGrid.load(path)


def test_a_saved_grid_loads_back():
    mesh = engine.load_mesh(Path(__file__).resolve().parents[2] / "models" / "teapot.stl")
    grid = engine.voxelize(mesh, 32)
    buf = io.BytesIO()
    grid.save(buf)
    buf.seek(0)
    back = engine.VoxelGrid.load(buf)
    assert np.array_equal(back.coords, grid.coords) and np.array_equal(back.normals, grid.normals)


def test_huge_points_are_refused_and_huge_directions_kept():
    with pytest.raises(engine.SceneError, match="light position"):
        engine.Light(position=(1e308, 1e308, 1e308))
    with pytest.raises(engine.CameraError, match="eye"):
        engine.Camera((1e150, 0, 0), (0, 0, 0))
    assert engine.Light(direction=(1e300, 1e300, 0)).direction == (1.0, 1.0, 0.0)
    assert engine.Light(direction=(0, -2, 0)).direction == (0.0, -1.0, 0.0)
    cam = engine.Camera((0, 0, 5), (0, 0, 0), up=(0, 1e300, 0))
    assert np.allclose(cam.true_up, (0, 1, 0))


def test_estimate_pairs_is_linear_in_the_triangles_and_counts_the_slanted_triangle():
    tri = np.array([[0, 0, 0], [1, 0, 1], [0, 1, 1]], float)
    mesh = engine.Mesh(np.repeat(tri[None], 1000, axis=0))
    assert engine.estimate_pairs(mesh, 2048) == 1000 * engine.estimate_pairs(engine.Mesh(tri[None]), 2048)
    assert engine.estimate_pairs(mesh, 2048) > 8e9
    assert engine.estimate_voxelize_bytes(10) == 10 * 28
