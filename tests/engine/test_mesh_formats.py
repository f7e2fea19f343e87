"""3MF and a zipped multi-part glTF (``.gltf`` + ``.bin``): read, counted before expansion, refused clearly.

The meshes are made here (a trimesh box, hand-written 3MF XML with components and build
items), so the expected triangles are known without the engine.
"""
from __future__ import annotations

import io
import json
import struct
import zipfile

import numpy as np
import pytest
import trimesh

import engine
import engine.mesh as mesh_mod
from engine.errors import MeshError, MeshTooLarge

BOX = trimesh.creation.box(extents=(1.0, 2.0, 3.0))


def zip_of(files: dict[str, bytes], compression=zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def sorted_triangles(tri: np.ndarray) -> np.ndarray:
    """Triangles in a canonical order (each one's corners rotated to start at its least, then all sorted)."""
    tri = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 3)
    out = []
    for t in tri:
        k = min(range(3), key=lambda i: tuple(t[i]))
        out.append(np.roll(t, -k, axis=0).reshape(-1))
    return np.array(sorted(map(tuple, out)))


_NS = "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"
_TYPES = (b'<?xml version="1.0" encoding="UTF-8"?><Types xmlns="http://schemas.openxmlformats.org/package/2006/'
          b'content-types"><Default Extension="rels" ContentType="application/vnd.openxmlformats-package.'
          b'relationships+xml"/><Default Extension="model" ContentType="application/vnd.ms-package.'
          b'3dmanufacturing-3dmodel+xml"/></Types>')
_RELS = (b'<?xml version="1.0" encoding="UTF-8"?><Relationships xmlns="http://schemas.openxmlformats.org/package/'
         b'2006/relationships"><Relationship Target="/3D/3dmodel.model" Id="rel0" Type="http://schemas.'
         b'microsoft.com/3dmanufacturing/2013/01/3dmodel"/></Relationships>')


def three_mf(model_xml: str) -> bytes:
    return zip_of({"[Content_Types].xml": _TYPES, "_rels/.rels": _RELS, "3D/3dmodel.model": model_xml.encode()})


def tetra_object(oid: int, triangles: int = 4) -> str:
    verts = "".join(f'<vertex x="{x}" y="{y}" z="{z}"/>' for x, y, z in ((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)))
    tris = "".join(f'<triangle v1="{a}" v2="{b}" v3="{c}"/>'
                   for a, b, c in ((0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3))[:triangles])
    return f'<object id="{oid}" type="model"><mesh><vertices>{verts}</vertices><triangles>{tris}</triangles></mesh></object>'


def instanced_3mf() -> bytes:
    """Object 1: a tetrahedron (4 triangles); object 2: three translated components of it;
    the build: object 2 twice and object 1 once = 4 * (3 * 2 + 1) = 28 triangles."""
    comps = "".join(f'<component objectid="1" transform="1 0 0 0 1 0 0 0 1 {2 * i} 0 0"/>' for i in range(3))
    return three_mf(
        f'<?xml version="1.0" encoding="UTF-8"?><model unit="millimeter" xmlns="{_NS}"><resources>'
        f'{tetra_object(1)}<object id="2" type="model"><components>{comps}</components></object></resources>'
        '<build><item objectid="2"/><item objectid="2" transform="1 0 0 0 1 0 0 0 1 0 5 0"/>'
        '<item objectid="1" transform="1 0 0 0 1 0 0 0 1 0 0 9"/></build></model>')


def test_a_3mf_is_told_from_its_bytes_and_read_whole():
    data = trimesh.exchange.threemf.export_3MF(BOX)
    assert data[:4] == b"PK\x03\x04"
    for source in (data, io.BytesIO(data)):
        m = engine.load_mesh(source)
        assert len(m) == 12
        assert np.allclose(sorted_triangles(m.triangles), sorted_triangles(BOX.triangles))
    assert np.allclose(m.bounds, [[-0.5, -1.0, -1.5], [0.5, 1.0, 1.5]])


def test_a_3mf_s_instances_are_counted_from_the_xml_before_the_mesh_is_built(monkeypatch):
    data = instanced_3mf()
    assert len(engine.load_mesh(data)) == 28  # trimesh instances the build as the count says
    assert len(engine.load_mesh(data, max_triangles=28)) == 28

    def no_build(*a, **kw):
        raise AssertionError("trimesh was asked to build the mesh")

    monkeypatch.setattr(trimesh, "load", no_build)
    with pytest.raises(MeshTooLarge, match="28.*3MF build items"):
        engine.load_mesh(data, max_triangles=27)


def test_a_3mf_without_triangles_or_with_a_broken_model_is_a_clear_error():
    empty = three_mf(f'<model xmlns="{_NS}"><resources>{tetra_object(1, 0)}</resources>'
                     '<build><item objectid="1"/></build></model>')
    with pytest.raises(MeshError, match="3MF file has no triangles"):
        engine.load_mesh(empty)
    with pytest.raises(MeshError, match="malformed 3MF model XML"):
        engine.load_mesh(three_mf(f'<model xmlns="{_NS}"><resources>{tetra_object(1)}'))
    dangling = three_mf(f'<model xmlns="{_NS}"><resources>{tetra_object(1)}</resources>'
                        '<build><item objectid="7"/></build></model>')
    with pytest.raises(MeshError, match="object '7'"):
        engine.load_mesh(dangling, max_triangles=100)


def test_a_corrupt_zip_is_a_clear_error():
    data = trimesh.exchange.threemf.export_3MF(BOX)
    with pytest.raises(MeshError, match="not a readable ZIP"):
        engine.load_mesh(data[:-40])  # its central directory cut off
    damaged = bytearray(data)
    # the first entry's compressed (or stored) bytes start after its local header: 30 bytes, then
    # its name and extra field (a search for b"<" there found none when the zip's timestamp made
    # the deflated bytes lack one)
    name_len, extra_len = struct.unpack("<HH", data[26:30])
    start = 30 + name_len + extra_len
    damaged[start:start + 64] = bytes(64)
    with pytest.raises(MeshError):
        engine.load_mesh(bytes(damaged))


def test_a_zip_bomb_is_refused_from_its_directory_before_anything_is_inflated(monkeypatch):
    bomb = three_mf(f'<model xmlns="{_NS}"><resources>{tetra_object(1)}</resources>'
                    '<build><item objectid="1"/></build></model>' + " " * 200_000)
    assert len(bomb) < 5_000  # 200 KB of model in a few KB of archive
    monkeypatch.setattr(mesh_mod, "MAX_UNZIPPED_BYTES", 100_000)

    def no_inflate(*a, **kw):
        raise AssertionError("an entry was opened")

    monkeypatch.setattr(zipfile.ZipFile, "open", no_inflate)
    for cap in (None, 1000):
        with pytest.raises(MeshError, match="unpacks to .* over the limit of 100000"):
            engine.load_mesh(bomb, max_triangles=cap)


def gltf_files(box=BOX) -> dict[str, bytes]:
    files = box.export(file_type="gltf")
    assert any(k.endswith(".bin") for k in files) and "model.gltf" in files
    return files


def test_a_zipped_gltf_with_its_bin_files_is_read(tmp_path):
    files = gltf_files()
    data = zip_of({f"part/{k}": v for k, v in files.items()})
    m = engine.load_mesh(data)
    assert np.allclose(sorted_triangles(m.triangles), sorted_triangles(BOX.triangles))
    path = tmp_path / "part.zip"
    path.write_bytes(data)
    assert len(engine.load_mesh(path)) == 12


def test_a_zipped_gltf_s_nodes_are_counted_before_expansion(monkeypatch):
    files = gltf_files()
    doc = json.loads(files["model.gltf"])
    mesh_index = next(n["mesh"] for n in doc["nodes"] if "mesh" in n)
    doc["nodes"] = [{"mesh": mesh_index, "translation": [3.0 * i, 0, 0]} for i in range(5)]
    doc["scenes"] = [{"nodes": list(range(5))}]
    doc["scene"] = 0
    data = zip_of({**files, "model.gltf": json.dumps(doc).encode()})
    assert len(engine.load_mesh(data)) == 60
    monkeypatch.setattr(trimesh, "load", lambda *a, **kw: pytest.fail("trimesh was asked to build the mesh"))
    with pytest.raises(MeshTooLarge, match="60.*glTF nodes"):
        engine.load_mesh(data, max_triangles=59)


def test_a_zipped_gltf_without_its_bin_or_with_two_gltf_files_is_a_clear_error():
    files = gltf_files()
    missing = next(k for k in files if k.endswith(".bin"))
    for cap in (None, 1000):
        with pytest.raises(MeshError, match=f"buffer .*{missing}.* missing from the ZIP"):
            engine.load_mesh(zip_of({k: v for k, v in files.items() if k != missing}), max_triangles=cap)
    with pytest.raises(MeshError, match="2 .gltf files"):
        engine.load_mesh(zip_of({**files, "other.gltf": files["model.gltf"]}))
    with pytest.raises(MeshError, match="neither a 3MF model"):
        engine.load_mesh(zip_of({"readme.txt": b"hello"}))
