"""Integration tests against a real uvicorn server (see conftest.py): no mocks."""

from __future__ import annotations

import hashlib
import io
import socket
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from PIL import Image

import engine

from service_support import DATA, MODELS, SAMPLES

STRUCTURES = tuple(engine.KINDS)
MODES = engine.MODES
SMALL = {"resolution": 32, "width": 64, "height": 48}


def upload(client, path, how="raw", name=None):
    body = path.read_bytes()
    if how == "multipart":
        data = {"name": name} if name else None
        return client.post("/meshes", files={"file": (path.name, body, "application/octet-stream")}, data=data)
    params = {"name": name} if name else None
    return client.post("/meshes", content=body, headers={"Content-Type": "model/stl"}, params=params)


def png_size(content: bytes) -> tuple[int, int]:
    assert content[:8] == b"\x89PNG\r\n\x1a\n"
    img = Image.open(io.BytesIO(content))
    img.load()
    return img.size


def test_health(client):
    r = client.get("/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["version"] and body["engine"] in ("warming", "ready")


def test_health_says_ready_once_the_warm_up_is_done(client):
    # the session's server warms up in the background (VOXCAST_WARMUP is on by default)
    deadline = time.monotonic() + 300
    while (state := client.get("/health").json()["engine"]) == "warming":
        assert time.monotonic() < deadline, "the engine's warm-up never finished"
        time.sleep(0.2)
    assert state == "ready"


@pytest.mark.parametrize("path, triangles, degenerate", SAMPLES, ids=[p.name for p, _, _ in SAMPLES])
def test_upload_each_sample(client, path, triangles, degenerate):
    body = path.read_bytes()
    how = "multipart" if path.suffix == ".STL" or "ascii" in path.name else "raw"
    r = upload(client, path, how=how, name=path.stem)
    assert r.status_code in (200, 201), r.text  # 200 if an earlier test already stored it
    info = r.json()
    assert info["sha256"] == hashlib.sha256(body).hexdigest()
    assert info["id"] == info["sha256"][:16]
    assert info["bytes"] == len(body)
    assert info["triangles"] == triangles
    if degenerate is not None:
        assert info["degenerate_triangles"] == degenerate
    assert info["builtin"] is False
    lo, hi = info["bounds"]
    assert len(lo) == len(hi) == 3 and all(a <= b for a, b in zip(lo, hi))
    assert r.headers["location"] == f"/meshes/{info['id']}"

    again = upload(client, path, how="multipart" if how == "raw" else "raw")
    assert again.status_code == 200, again.text
    assert again.json()["id"] == info["id"]
    assert again.json()["name"] == info["name"]

    got = client.get(f"/meshes/{info['id']}")
    assert got.status_code == 200 and got.json() == info
    assert info["id"] in {m["id"] for m in client.get("/meshes").json()}


def test_first_upload_is_201(client):
    # Bytes no other test uploads: a fresh 201, then 200.
    body = (DATA / "sphereWithHole.stl").read_bytes() + b"\n"
    r = client.post("/meshes", content=body, headers={"Content-Type": "application/sla"})
    assert r.status_code == 201, r.text
    r2 = client.post("/meshes", files={"file": ("x.stl", body)})
    assert r2.status_code == 200 and r2.json()["id"] == r.json()["id"]
    assert client.delete(f"/meshes/{r.json()['id']}").status_code == 204


def test_builtins_listed(client):
    listing = {m["id"]: m for m in client.get("/meshes").json()}
    for stem, tris in (("bunny", 16301), ("teapot", 894), ("menger", 36096)):
        assert listing[stem]["builtin"] is True
        assert listing[stem]["triangles"] == tris
        assert listing[stem]["sha256"] == hashlib.sha256((MODELS / f"{stem}.stl").read_bytes()).hexdigest()
    r = client.delete("/meshes/bunny")
    assert r.status_code == 403 and "built-in" in r.json()["detail"]
    assert client.get("/meshes/bunny").status_code == 200


@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("mode", MODES)
def test_frame_every_structure_and_mode(client, spider_id, structure, mode):
    r = client.get(f"/meshes/{spider_id}/frame", params={**SMALL, "structure": structure, "mode": mode})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    assert png_size(r.content) == (64, 48)
    for h in ("x-render-ms", "x-jumps-mean", "x-jumps-max", "x-hit-ratio"):
        assert h in r.headers
    # the whole request's time holds the frame's render and its encoding
    render_ms, encode_ms = float(r.headers["x-render-ms"]), float(r.headers["x-encode-ms"])
    assert 0.0 < encode_ms and float(r.headers["x-total-ms"]) >= render_ms + encode_ms
    assert 0.0 < float(r.headers["x-hit-ratio"]) <= 1.0
    assert int(r.headers["x-jumps-max"]) >= float(r.headers["x-jumps-mean"]) > 0


def test_frame_builtin_and_real_meshes(client):
    # One frame each of meshes of every kind: solid-header binary, CRLF ASCII, built-ins.
    ids = [upload(client, DATA / "octagonal_pocket.stl").json()["id"],
           upload(client, DATA / "ADIS16480.STL").json()["id"], "bunny", "teapot", "menger"]
    for mid in ids:
        r = client.get(f"/meshes/{mid}/frame", params={"resolution": 16, "width": 40, "height": 30})
        assert r.status_code == 200, (mid, r.text)
        assert png_size(r.content) == (40, 30)
        assert float(r.headers["x-hit-ratio"]) > 0, mid


def test_frame_defaults_and_explicit_camera(client, spider_id):
    r = client.get(f"/meshes/{spider_id}/frame", params={"resolution": 16})
    assert r.status_code == 200
    assert png_size(r.content) == (640, 480)
    # The spider spans about [-3.1, 3.1] x [-4, 4] x [-1.6, 1.6].
    params = {**SMALL, "eye": "0,0,20", "target": "0,0,0", "up": "0,1,0", "fov": "45"}
    r = client.get(f"/meshes/{spider_id}/frame", params=params)
    assert r.status_code == 200, r.text
    assert float(r.headers["x-hit-ratio"]) > 0
    # Looking away from the mesh hits nothing.
    r = client.get(f"/meshes/{spider_id}/frame", params={**params, "target": "0,0,40"})
    assert r.status_code == 200 and float(r.headers["x-hit-ratio"]) == 0.0
    # Only the eye given: the target defaults to the framing camera's.
    r = client.get(f"/meshes/{spider_id}/frame", params={**SMALL, "eye": "10,10,10"})
    assert r.status_code == 200 and float(r.headers["x-hit-ratio"]) > 0


def test_structures_render_identical_depth(client, spider_id):
    frames = {s: client.get(f"/meshes/{spider_id}/frame", params={**SMALL, "structure": s, "mode": "depth"}).content
              for s in STRUCTURES}
    assert len(set(frames.values())) == 1, "every structure casts the same depth image"


def test_stats(client, spider_id):
    r = client.get(f"/meshes/{spider_id}/stats", params=SMALL)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["mesh"] == spider_id and body["resolution"] == 32
    assert set(body["structures"]) == set(STRUCTURES)
    assert body["voxels"] > 0
    assert body["grid_source"] in ("memory", "disk", "voxelized")
    for name, st in body["structures"].items():
        assert st["structure"] == name
        assert st["voxels"] == body["voxels"]
        for key in ("memory_bytes", "attribute_bytes", "internal_nodes", "levels", "dimensionality",
                    "bits_per_voxel", "build_ms"):
            assert key in st, (name, key)
        jumps = st["jumps"]
        assert jumps["rays"] == 64 * 48
        assert 0.0 < jumps["p"] <= 1.0
        assert jumps["max"] >= jumps["mean"] > 0
    s = body["structures"]
    assert s["octree"]["internal_nodes"] == s["k3tree"]["internal_nodes"]
    assert s["k3tree"]["memory_bytes"] < s["octree"]["memory_bytes"]
    # The same camera sees the same share of the box through every structure.
    assert len({st["jumps"]["p"] for st in s.values()}) == 1

    one = client.get(f"/meshes/{spider_id}/stats", params={**SMALL, "structure": "octree"})
    assert one.status_code == 200
    assert list(one.json()["structures"]) == ["octree"]
    assert one.json()["structures"]["octree"]["cached"] is True


def test_stats_builtin(client):
    r = client.get("/meshes/teapot/stats", params={"resolution": 16, "width": 32, "height": 24})
    assert r.status_code == 200, r.text
    s = r.json()["structures"]
    assert s["octree"]["internal_nodes"] == s["k3tree"]["internal_nodes"]


def test_delete(client):
    body = (DATA / "sphereWithHole.stl").read_bytes() + b"\n\n"
    mid = client.post("/meshes", content=body, headers={"Content-Type": "model/stl"}).json()["id"]
    assert client.get(f"/meshes/{mid}/frame", params=SMALL).status_code == 200
    assert client.delete(f"/meshes/{mid}").status_code == 204
    for method, url in (("GET", f"/meshes/{mid}"), ("DELETE", f"/meshes/{mid}"),
                        ("GET", f"/meshes/{mid}/frame"), ("GET", f"/meshes/{mid}/stats")):
        r = client.request(method, url)
        assert r.status_code == 404, (method, url, r.text)
        assert mid in r.json()["detail"]
    assert mid not in {m["id"] for m in client.get("/meshes").json()}


def test_concurrent_frames_match_sequential(client):
    """Many renders of different structures at once: no crash, byte-identical PNGs."""
    # Fresh bytes, so the concurrent burst also races the voxelization and the builds.
    body = (DATA / "Spider_ascii.stl").read_bytes() + b"\n"
    mid = client.post("/meshes", content=body, headers={"Content-Type": "model/stl"}).json()["id"]
    jobs = [(s, m) for s in STRUCTURES for m in ("shaded", "depth", "jumps")] * 2
    params = {"resolution": 64, "width": 64, "height": 48}

    def fetch(job):
        s, m = job
        r = client.get(f"/meshes/{mid}/frame", params={**params, "structure": s, "mode": m})
        assert r.status_code == 200, r.text
        return job, r.content, r.headers["x-cache"], r.headers["x-grid-source"]

    with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
        burst = list(pool.map(fetch, jobs))
    sequential = {job: fetch(job)[1] for job in set(jobs)}
    for job, content, _, _ in burst:
        assert content == sequential[job], job
    # Single flight: each structure was built by exactly one of the concurrent requests,
    # and the grid they share was voxelized by exactly one.
    for s in STRUCTURES:
        misses = [c for (st, _), _, c, _ in burst if st == s and c == "miss"]
        assert len(misses) == 1, (s, misses)
    assert [g for *_, g in burst].count("voxelized") == 1
    # Every structure casts the same depth image.
    assert len({sequential[(s, "depth")] for s in STRUCTURES}) == 1


def test_kill_mid_upload_then_restart(server, client):
    """kill -9 while an upload streams: no half file; uploads and grids survive the restart."""
    mid = upload(client, DATA / "octagonal_pocket.stl").json()["id"]
    first = client.get(f"/meshes/{mid}/stats", params={**SMALL, "structure": "k3tree"}).json()
    before = {m["id"] for m in client.get("/meshes").json()}

    body = (DATA / "ADIS16480.STL").read_bytes() + b"\n\n\n"
    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall(b"POST /meshes HTTP/1.1\r\nHost: x\r\nContent-Type: model/stl\r\n"
                     + f"Content-Length: {len(body)}\r\n\r\n".encode() + body[: len(body) // 2])
        tmp = server.data_dir / "tmp"
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not any(tmp.glob("upload-*")):
            time.sleep(0.02)
        assert any(tmp.glob("upload-*")), "the upload should be streaming into the data dir"
        server.kill()
    server.start()

    with server.client() as c:
        after = {m["id"] for m in c.get("/meshes").json()}
        assert before == after
        assert not any((server.data_dir / "tmp").iterdir()), "a stale temp file survived the restart"
        half = hashlib.sha256(body).hexdigest()[:16]
        assert not list((server.data_dir / "meshes").glob(f"{half}*"))
        assert c.get(f"/meshes/{mid}").status_code == 200
        again = c.get(f"/meshes/{mid}/stats", params={**SMALL, "structure": "k3tree"})
        assert again.status_code == 200, again.text
        again = again.json()
        # The grid came from disk: not voxelized again, and its timing is the original one.
        assert again["grid_source"] == "disk"
        assert again["voxelize_ms"] == pytest.approx(first["voxelize_ms"])
        assert again["structures"]["k3tree"]["cached"] is False
        assert again["voxels"] == first["voxels"]
        r = c.get(f"/meshes/{mid}/frame", params=SMALL)
        assert r.status_code == 200 and r.headers["x-grid-source"] == "memory"
