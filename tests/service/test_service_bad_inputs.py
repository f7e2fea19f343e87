"""Bad input against the real server: each gets its 4xx with a JSON detail, and the server keeps serving."""

from __future__ import annotations

import random
import struct

import pytest

from service_support import DATA, Server

pytestmark = pytest.mark.usefixtures("check_alive")


def binary_stl(triangles: list[list[float]], header: bytes = b"voxcast test") -> bytes:
    out = [header.ljust(80, b" "), struct.pack("<I", len(triangles))]
    for t in triangles:
        out.append(struct.pack("<12fH", 0, 0, 0, *t, 0))
    return b"".join(out)


GOOD_TRI = [0, 0, 0, 1, 0, 0, 0, 1, 0]
NAN_TRI = [0, 0, 0, float("nan"), 0, 0, 0, 1, 0]
ZERO_TRI = [0, 0, 0, 0, 0, 0, 0, 0, 0]

BAD_FILES = {
    "random": random.Random(1234).randbytes(5000),
    "empty": b"",
    "whitespace": b"   \n\n  ",
    "truncated": (DATA / "Spider_binary.stl").read_bytes()[:-777],
    "short": b"\x00" * 40,
    "nan": binary_stl([GOOD_TRI, NAN_TRI]),
    "inf": binary_stl([GOOD_TRI, [0, 0, float("inf"), 1, 0, 0, 0, 1, 0]]),
    "zero_triangles": binary_stl([]),
    "all_degenerate": binary_stl([ZERO_TRI, ZERO_TRI]),
    "ascii_no_facets": b"solid empty\nendsolid empty\n",
    "ascii_garbage": b"solid x\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 zz\n endsolid\n",
}


@pytest.mark.parametrize("kind", list(BAD_FILES))
@pytest.mark.parametrize("how", ["raw", "multipart"])
def test_bad_files(client, kind, how):
    body = BAD_FILES[kind]
    if how == "raw":
        r = client.post("/meshes", content=body, headers={"Content-Type": "application/octet-stream"})
    else:
        r = client.post("/meshes", files={"file": ("bad.stl", body)})
    assert r.status_code in (400, 422), (kind, r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/json")
    assert r.json()["detail"].startswith("file:"), r.json()


def test_nan_and_truncated_say_why(client):
    r = client.post("/meshes", content=BAD_FILES["nan"], headers={"Content-Type": "model/stl"})
    assert "nan" in r.json()["detail"].lower()
    r = client.post("/meshes", content=BAD_FILES["truncated"], headers={"Content-Type": "model/stl"})
    assert "truncated" in r.json()["detail"].lower()


def test_bad_files_leave_nothing(server, client):
    before = sorted(p.name for p in (server.data_dir / "meshes").iterdir())
    for body in BAD_FILES.values():
        client.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
    assert sorted(p.name for p in (server.data_dir / "meshes").iterdir()) == before
    assert not list((server.data_dir / "tmp").iterdir())


@pytest.mark.parametrize("ctype", [None, "image/png", "text/html", "application/json",
                                   "application/x-www-form-urlencoded"])
def test_wrong_content_type(client, ctype):
    body = (DATA / "Spider_binary.stl").read_bytes()
    headers = {"Content-Type": ctype} if ctype else {}
    r = client.post("/meshes", content=body, headers=headers)
    assert r.status_code == 415, r.text
    assert r.json()["detail"].startswith("Content-Type")


def test_multipart_problems(client):
    r = client.post("/meshes", files={"other": ("x.stl", b"abc")})
    assert r.status_code == 422 and r.json()["detail"].startswith("file:")
    r = client.post("/meshes", content=b"--x\r\n", headers={"Content-Type": "multipart/form-data"})
    assert r.status_code == 400 and "boundary" in r.json()["detail"]
    r = client.post("/meshes", content=b"garbage without boundaries",
                    headers={"Content-Type": "multipart/form-data; boundary=zzz"})
    assert r.status_code in (400, 422), r.text


BAD_PARAMS = [
    ({"resolution": 100}, "resolution"),
    ({"resolution": 4096}, "resolution"),
    ({"resolution": 8}, "resolution"),
    ({"resolution": 0}, "resolution"),
    ({"resolution": -16}, "resolution"),
    ({"resolution": "abc"}, "resolution"),
    ({"width": 0}, "width"),
    ({"width": 5000}, "width"),
    ({"height": 0}, "height"),
    ({"height": -3}, "height"),
    ({"width": 3000, "height": 3000}, "width"),
    ({"fov": 0}, "fov"),
    ({"fov": 1}, "fov"),
    ({"fov": 179}, "fov"),
    ({"fov": "abc"}, "fov"),
    ({"fov": "nan"}, "fov"),
    ({"eye": "1,2"}, "eye"),
    ({"eye": "1,2,3,4"}, "eye"),
    ({"eye": "a,b,c"}, "eye"),
    ({"eye": "nan,0,0"}, "eye"),
    ({"target": "0,inf,0"}, "target"),
    ({"up": ""}, "up"),
    ({"eye": "5,5,5", "target": "5,5,5"}, "camera"),
    ({"eye": "0,10,0", "target": "0,0,0", "up": "0,1,0"}, "camera"),
    ({"up": "0,0,0"}, "camera"),
    ({"structure": "bvh"}, "structure"),
    ({"mode": "xray"}, "mode"),
]


@pytest.mark.parametrize("route", ["frame", "stats"])
@pytest.mark.parametrize("params, field", BAD_PARAMS, ids=[f"{p}" for p, _ in BAD_PARAMS])
def test_bad_query_params(client, spider_id, route, params, field):
    r = client.get(f"/meshes/{spider_id}/{route}", params={"resolution": 16, "width": 32, "height": 24, **params})
    assert r.status_code == 422, (params, r.status_code, r.text)
    detail = r.json()["detail"]
    assert isinstance(detail, str) and field in detail, detail


def test_dense_array_2048_is_refused(client, spider_id):
    r = client.get(f"/meshes/{spider_id}/frame", params={"structure": "array", "resolution": 2048,
                                                        "width": 32, "height": 24})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert "array" in detail and "bytes" in detail and "limit" in detail, detail
    r = client.get(f"/meshes/{spider_id}/stats", params={"resolution": 2048, "width": 32, "height": 24})
    assert r.status_code == 422 and "array" in r.json()["detail"]


@pytest.mark.parametrize("url", ["/meshes/nope", "/meshes/nope/frame", "/meshes/nope/stats",
                                 "/meshes/0123456789abcdef", "/meshes/..%2F..%2Fetc"])
def test_unknown_id(client, url):
    r = client.get(url)
    assert r.status_code == 404, r.text
    assert "detail" in r.json()
    assert client.delete("/meshes/nope").status_code == 404


@pytest.fixture(scope="module")
def locked_server(tmp_path_factory):
    """A second server with a token and a tiny upload limit. Without the background warm-up
    (as the browser tests' token server): the session's ``server`` has filled Numba's cache,
    and this module's one small frame loads its kernels from it when it needs them."""
    base = tmp_path_factory.mktemp("voxcast-locked")
    srv = Server(base / "data", base / "server.log",
                 env={"VOXCAST_TOKEN": "s3cret", "VOXCAST_MAX_UPLOAD_BYTES": "100000", "VOXCAST_WARMUP": "false"})
    srv.start()
    yield srv
    srv.stop()


def test_token_and_upload_limit(locked_server):
    auth = {"Authorization": "Bearer s3cret"}
    with locked_server.client() as c:
        assert c.get("/health").status_code == 200
        for method, url in (("GET", "/meshes"), ("GET", "/meshes/bunny"), ("GET", "/meshes/bunny/frame"),
                            ("GET", "/meshes/bunny/stats"), ("DELETE", "/meshes/bunny"), ("POST", "/meshes")):
            for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic czNjcmV0"}):
                r = c.request(method, url, headers=headers)
                assert r.status_code == 401, (method, url, headers, r.text)
                assert r.headers["www-authenticate"] == "Bearer"
                assert "token" in r.json()["detail"]
        assert c.get("/meshes", headers=auth).status_code == 200
        assert c.get("/meshes/bunny/frame", headers=auth,
                     params={"resolution": 16, "width": 16, "height": 16}).status_code == 200

        small = (DATA / "sphereWithHole.stl").read_bytes()  # 51,905 bytes: under the limit
        big = (DATA / "octagonal_pocket.stl").read_bytes()  # 163,184 bytes: over it
        r = c.post("/meshes", content=small, headers={**auth, "Content-Type": "model/stl"})
        assert r.status_code == 201, r.text
        for kw in ({"content": big, "headers": {**auth, "Content-Type": "model/stl"}},
                   {"files": {"file": ("big.stl", big)}, "headers": auth}):
            r = c.post("/meshes", **kw)
            assert r.status_code == 413, r.text
            assert "limit" in r.json()["detail"]
        assert c.get("/meshes", headers=auth).status_code == 200
        assert not list((locked_server.data_dir / "tmp").iterdir())
