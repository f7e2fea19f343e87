"""The engine's bounds on hostile inputs (issue 10): triangles counted before they are
expanded, indices outside the vertices, damaged grid files, huge vectors, pair estimates."""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import numpy as np
import pytest

import engine
import engine.mesh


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


# -- every format's count at its boundary: refused at count - 1 before parsing, loaded at count --

def _polygon_corners(corners: int) -> str:
    return "".join(f"{np.cos(2 * np.pi * i / corners):.6f} {np.sin(2 * np.pi * i / corners):.6f} {i % 2}\n"
                   for i in range(corners))


def ascii_stl(facets: int, keywords: bool = True) -> bytes:
    """``facets`` distinct triangles; without ``keywords`` only their vertex lines (no facet,
    outer loop, endloop, endfacet), which the parser reads all the same."""
    out = ["solid t\n"]
    for i in range(facets):
        verts = [f"  vertex {i} 0 0\n", f"  vertex {i + 1} 0 {i}\n", f"  vertex {i} 1 0\n"]
        out += (["facet normal 0 0 1\n outer loop\n", *verts, " endloop\nendfacet\n"] if keywords else verts)
    return ("".join(out) + "endsolid t\n").encode()


def ply(faces: int, corners: int = 3, comments: str = "") -> bytes:
    """``faces`` polygons of ``corners`` corners (``corners - 2`` triangles each)."""
    return (f"ply\nformat ascii 1.0\n{comments}element vertex {corners}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {faces}\nproperty list uchar int vertex_indices\nend_header\n"
            + _polygon_corners(corners)
            + "".join(f"{corners} " + " ".join(map(str, range(corners))) + "\n" for _ in range(faces))).encode()


def off(faces: int, corners: int = 3, after_keyword: str = "\n") -> bytes:
    """``faces`` polygons of ``corners`` corners on ``corners`` vertices (a count unlike ``faces``)."""
    return (f"OFF{after_keyword}{corners} {faces} 0\n" + _polygon_corners(corners)
            + "".join(f"{corners} " + " ".join(map(str, range(corners))) + "\n" for _ in range(faces))).encode()


def glb(nodes: list[dict], roots: list[int] | None, triangles: int = 4) -> bytes:
    """A GLB of one mesh of ``triangles`` triangles instanced by ``nodes`` (scene roots
    ``roots``; None: no scenes, the nodes no node names as a child are the roots)."""
    verts = np.random.default_rng(1).random((triangles * 3, 3), dtype=np.float32)
    blob = verts.tobytes()
    doc = {"asset": {"version": "2.0"}, "nodes": nodes,
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": len(verts), "type": "VEC3",
                          "min": verts.min(0).tolist(), "max": verts.max(0).tolist()}],
           "bufferViews": [{"buffer": 0, "byteLength": len(blob)}], "buffers": [{"byteLength": len(blob)}]}
    if roots is not None:
        doc.update(scene=0, scenes=[{"nodes": roots}])
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(blob), 0x004E4942) + blob
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


#: a root instancing the mesh with two children that do too, one of them twice over: 4 instances
_INSTANCED = [{"mesh": 0, "children": [1, 2]}, {"mesh": 0, "translation": [2, 0, 0]},
              {"children": [3, 4], "translation": [0, 2, 0]}, {"mesh": 0}, {"mesh": 0, "translation": [0, 0, 2]}]

COUNTED = {  # name: (bytes, triangles, how the header or the text counts them)
    "ascii stl": (ascii_stl(7), 7, "ASCII STL facets"),
    "ascii stl, vertex lines only": (ascii_stl(7, keywords=False), 7, "ASCII STL facets"),
    "ply": (ply(6, comments="comment element face 99\n"), 6, "the PLY header's face count"),
    "ply, a long header": (ply(6, comments="comment padding\n" * 400), 6, "the PLY header's face count"),
    "off": (off(6), 6, "the OFF header's face count"),
    "off, counts on the keyword's line": (off(6, after_keyword=" "), 6, "the OFF header's face count"),
    "off, a comment before the counts": (off(6, after_keyword="\n# made by hand: 1 2 3\n"), 6,
                                         "the OFF header's face count"),
    "glb, nested instances": (glb(_INSTANCED, [0]), 16, "glTF nodes instancing their meshes"),
}


@pytest.mark.parametrize("name", list(COUNTED))
def test_max_triangles_counts_each_format_before_parsing_at_the_boundary(monkeypatch, name):
    data, triangles, how = COUNTED[name]
    assert len(engine.load_mesh(data, max_triangles=triangles)) == triangles  # the count is exact
    assert len(engine.load_mesh(data)) == triangles
    monkeypatch.setattr(engine.mesh, "_parse_with_trimesh", lambda *a: pytest.fail("parsed before counting"))
    with pytest.raises(engine.MeshTooLarge, match=f"{triangles} triangles .{how}., over the limit of") as e:
        engine.load_mesh(data, max_triangles=triangles - 1)
    assert (e.value.triangles, e.value.limit) == (triangles, triangles - 1)


def _packed_ascii_stl() -> bytes:
    """One facet whose three vertex lines hold three vertices each: 9 vertices, 3 triangles,
    where the text has one facet and three vertex keywords."""
    lines = [" ".join(f"{v}" for v in np.random.default_rng(i).integers(0, 9, 9)) for i in range(3)]
    return ("solid p\nfacet normal 0 0 1\n outer loop\n" + "".join(f"  vertex {l}\n" for l in lines)
            + " endloop\nendfacet\nendsolid p\n").encode()


GROWN = {  # name: (bytes, triangles the text declares, triangles parsing gives)
    "ply quads": (ply(3, corners=4), 3, 6),
    "ply hexagons": (ply(2, corners=6), 2, 8),
    "off quads": (off(3, corners=4), 3, 6),
    "ascii stl, vertex lines of 9 numbers": (_packed_ascii_stl(), 1, 3),
}


@pytest.mark.parametrize("name", list(GROWN))
def test_max_triangles_checks_again_what_parsing_gives(name):
    """Where a file's own count is a lower bound (polygons fan into more triangles, a vertex
    line holds more vertices), the triangles parsed are checked against the limit once more."""
    data, declared, parsed = GROWN[name]
    assert engine.mesh._declared_triangles(data, engine.mesh._sniff_type(data))[0] == declared
    assert len(engine.load_mesh(data, max_triangles=parsed)) == parsed
    with pytest.raises(engine.MeshTooLarge) as e:
        engine.load_mesh(data, max_triangles=parsed - 1)  # over what the file declares: counted after
    assert (e.value.triangles, e.value.limit) == (parsed, parsed - 1) and "(" not in str(e.value)


@pytest.mark.parametrize("nodes, roots", [
    ([{"mesh": 0, "children": [0]}], [0]),                                          # its own child
    ([{"mesh": 0, "children": [1]}, {"mesh": 0, "children": [0]}], [0]),            # two nodes
    ([{"mesh": 0, "children": [1]}, {"children": [2]}, {"mesh": 0, "children": [1]}], [0]),  # below a root
    ([{"children": [1]}, {"mesh": 0, "children": [2]}, {"children": [1]}], None),   # no scene
], ids=["self", "pair", "below a root", "no scene"])
def test_a_gltf_node_cycle_is_a_mesh_error_naming_it(nodes, roots):
    with pytest.raises(engine.MeshError, match="the glTF node graph has a cycle") as e:
        engine.load_mesh(glb(nodes, roots), max_triangles=1000)
    assert not isinstance(e.value, engine.MeshTooLarge)


def test_face_index_outside_the_vertices_is_a_mesh_error():
    ply = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
           b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    with pytest.raises(engine.MeshError, match="index 7"):
        engine.load_mesh(ply)


@pytest.mark.parametrize("damage", ["unsorted", "duplicate", "nan", "shape", "float coords", "truncated", "empty"])
def test_voxelgrid_load_refuses_a_damaged_file(tmp_path, damage):
    grid = engine.VoxelGrid.from_coords([[0, 0, 0], [0, 0, 1], [1, 2, 3]], 16)
    path = tmp_path / "g.npz"
    grid.save(path, version=1)  # v1's raw arrays, damaged one by one (v2's own: tests/engine/test_gridfile.py)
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


def _vectorised_bounds(tris: np.ndarray, n: int) -> np.ndarray:
    """Each triangle's bound as the estimate was written before its kernel
    (``voxelize._pair_bounds``): NumPy on (T, 3, 3) arrays, the formula of
    ``estimate_pairs_of``'s docstring. The reference."""
    lo = np.clip(np.floor(tris.min(axis=1)) - 1, 0, n - 1)
    hi = np.clip(np.floor(tris.max(axis=1)) + 1, 0, n - 1)
    box = np.prod(hi - lo + 1, axis=1)
    nrm = np.abs(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]))
    w = np.argmax(nrm, axis=1)
    rows = np.arange(len(tris))
    nw = nrm[rows, w]
    edges = np.abs(np.roll(tris, -1, axis=1) - tris)
    cross_w = edges.sum(axis=(1, 2)) - edges[rows, :, w].sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        columns = nw / 2.0 + cross_w + 1.0
        depth = (nrm.sum(axis=1) - nw) / nw + 2.0
        scan = np.where(nw > 0, columns * depth, np.inf)
    return np.minimum(box, scan)


def _vectorised_pairs(tris: np.ndarray, n: int) -> int:
    return int(_vectorised_bounds(tris, n).sum())


def test_the_pair_estimate_kernel_gives_the_vectorised_formulas_totals(models_dir):
    """``estimate_pairs`` (the service's precheck before every voxelization) against the NumPy
    formula it replaced, total for total: the bundled models at 1..2048, and triangles made to
    tie (equal normal components: the first axis wins), degenerate ones (points, needles,
    collinear), ones on cell planes, far outside the grid, and tiny or huge ones."""
    from engine.voxelize import _grid_triangles, _pair_bounds, estimate_pairs_of

    for name in ("bunny", "teapot", "menger"):
        mesh = engine.load_mesh(models_dir / f"{name}.stl")
        for n in (1, 2, 16, 64, 512, 2048):
            assert engine.estimate_pairs(mesh, n) == _vectorised_pairs(_grid_triangles(mesh, n), n), (name, n)
    rng = np.random.default_rng(29)
    soups = [
        rng.uniform(-5, 70, (3000, 3, 3)),
        np.round(rng.uniform(0, 64, (3000, 3, 3))),  # on cell planes, ties
        np.repeat(rng.uniform(0, 64, (500, 1, 3)), 3, axis=1),  # points
        np.array([[[0, 0, 0], [1, 1, 0], [2, 2, 0]], [[0, 0, 0], [1, 1, 1], [0, 0, 0]],
                  [[1, 1, 1], [2, 1, 2], [1, 2, 2]], [[0, 0, 0], [64, 0, 0], [0, 64, 0]],
                  [[1e6, 0, 0], [0, 1e6, 0], [0, 0, 1e6]], [[-9, -9, -9], [-8, -9, -9], [-9, -8, -9]]], float),
        rng.uniform(0, 64, (2000, 1, 3)) + rng.normal(size=(2000, 3, 3)) * 1e-9,  # slivers
    ]
    for tris in soups:
        for n in (1, 4, 64, 4096):
            assert estimate_pairs_of(tris, n) == _vectorised_pairs(tris, n), n
            bound = np.empty(len(tris))  # and each triangle's bound, bit for bit
            _pair_bounds(np.ascontiguousarray(tris), np.zeros(3), 1.0, np.int64(n), bound)
            np.testing.assert_array_equal(bound, _vectorised_bounds(tris, n))
