"""Uploading a 3MF and a zipped multi-part glTF (``.gltf`` + ``.bin``), and bad ones: a clear 4xx.

Before, a 3MF upload was taken for a binary STL and refused with a message about its
triangle count.
"""
from __future__ import annotations

import io
import zipfile

import pytest
import trimesh

pytestmark = pytest.mark.usefixtures("check_alive")


def zip_of(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def box(tag: float) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(1.0, 2.0, 1.0 + tag))  # other extents: other bytes, a fresh id


def upload(client, body: bytes, ctype: str = "application/octet-stream", name: str | None = None):
    return client.post("/meshes", content=body, headers={"Content-Type": ctype},
                       params={"name": name} if name else None)


@pytest.mark.parametrize("ctype, name", [("application/octet-stream", None), ("model/3mf", None),
                                         ("application/octet-stream", "part.3mf")])
def test_a_3mf_upload_is_read_and_renders(client, ctype, name):
    body = trimesh.exchange.threemf.export_3MF(box(0.25 + 0.25 * len(ctype + (name or ""))))
    r = upload(client, body, ctype, name)
    assert r.status_code in (200, 201), r.text
    info = r.json()
    assert info["triangles"] == 12
    assert info["format"] == (None if ctype == "application/octet-stream" and name is None else "3mf")
    f = client.get(f"/meshes/{info['id']}/frame", params={"width": 16, "height": 12, "resolution": 16})
    assert f.status_code == 200 and f.headers["content-type"] == "image/png"
    assert float(f.headers["x-hit-ratio"]) > 0.1


def test_a_zipped_gltf_upload_is_read(client):
    files = box(0.5).export(file_type="gltf")
    r = upload(client, zip_of({f"part/{k}": v for k, v in files.items()}), "application/zip")
    assert r.status_code in (200, 201), r.text
    assert r.json()["triangles"] == 12 and r.json()["format"] == "zip"


def test_bad_archives_are_422_saying_why(client):
    files = box(0.75).export(file_type="gltf")
    no_bin = zip_of({k: v for k, v in files.items() if not k.endswith(".bin")})
    empty_3mf = zip_of({"3D/3dmodel.model": b'<model xmlns="http://schemas.microsoft.com/3dmanufacturing/core/'
                                            b'2015/02"><resources/><build/></model>'})
    three_mf = trimesh.exchange.threemf.export_3MF(box(0.8))
    for body, said in ((no_bin, "missing from the ZIP"), (empty_3mf, "no triangles"),
                       (three_mf[:-30], "not a readable ZIP"), (zip_of({"a.txt": b"x"}), "neither a 3MF")):
        r = upload(client, body)
        assert r.status_code == 422, r.text
        assert said in r.json()["detail"], r.json()
        assert "STL" not in r.json()["detail"]
