"""Issue 10: every request's cost bounded before its work starts, backpressure, and no 500
for hostile inputs or a full disk. In-process (httpx's ASGI transport) unless said otherwise;
every hostile file is written here."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import shutil
import socket
import struct
import subprocess
import threading
import time

import anyio
import httpx
import numpy as np
import pytest
import uvicorn
from pydantic import ValidationError

import engine

from service.admission import Busy, ClientGone, RenderGate, Slots
from service.app import create_app
from service.routes.meshes import MULTIPART_SLACK
from service.settings import Settings
from service_support import MODELS, missing

TOKEN = "s3cret"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _app(tmp_path, **kw):
    return create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False, token=TOKEN, **kw))


def _send(app, *requests):
    """(method, url, kwargs) requests through the ASGI transport, one after another; the responses."""

    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=120) as c:
            return [await c.request(m, url, **{"headers": AUTH, **kw}) for m, url, kw in requests]

    return anyio.run(go)


def slanted_stl(count: int = 1000) -> bytes:
    """A binary STL of ``count`` copies of one large triangle slanted across all three axes."""
    tri = np.array([[0, 0, 0], [1, 0, 1], [0, 1, 1]], np.float32)
    rec = np.zeros(count, dtype=[("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["v"] = tri
    return b"\0" * 80 + struct.pack("<I", count) + rec.tobytes()


def instanced_glb(nodes: int = 500, triangles: int = 200, cycle: bool = False) -> bytes:
    """A GLB whose ``nodes`` nodes all instance one mesh of ``triangles`` triangles (with
    ``cycle``, the last node is the first's child and the first the last's)."""
    verts = np.random.default_rng(0).random((triangles * 3, 3), dtype=np.float32)
    blob = verts.tobytes()
    graph = [{"mesh": 0, "translation": [i, 0, 0]} for i in range(nodes)]
    if cycle:
        graph[0]["children"], graph[-1]["children"] = [nodes - 1], [0]
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0] if cycle else list(range(nodes))}],
           "nodes": graph,
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": len(verts), "type": "VEC3",
                          "min": verts.min(0).tolist(), "max": verts.max(0).tolist()}],
           "bufferViews": [{"buffer": 0, "byteLength": len(blob)}], "buffers": [{"byteLength": len(blob)}]}
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(blob), 0x004E4942) + blob
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def polygon_obj(corners: int = 400_002) -> bytes:
    """An OBJ of one polygon line with ``corners`` corners: corners - 2 triangles once fanned."""
    verts = b"".join(b"v %d %d 0\n" % (i % 7, i // 7) for i in range(10))
    return verts + b"f " + b" ".join(b"%d" % (1 + i % 10) for i in range(corners)) + b"\n"


BAD_PLY = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
           b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")


def _upload(body: bytes, ctype: str = "application/octet-stream", name: str | None = None):
    return ("POST", "/meshes", {"content": body, "headers": {**AUTH, "Content-Type": ctype},
                                "params": {"name": name} if name else {}})


def test_the_slanted_triangles_at_2048_are_refused_in_under_a_second(tmp_path):
    app = _app(tmp_path)
    # a running server: the kernels the structure's size check calls are loaded (once a process)
    up, warm = _send(app, _upload(slanted_stl()), ("GET", "/meshes/teapot/frame", {"params": {"resolution": 16}}))
    assert up.status_code == 201 and warm.status_code == 200, (up.text, warm.text)
    t0 = time.perf_counter()
    (r,) = _send(app, ("GET", f"/meshes/{up.json()['id']}/frame", {"params": {"resolution": 2048}}))
    assert time.perf_counter() - t0 < 1.0
    assert r.status_code == 422, r.text
    assert "VOXCAST_MAX_VOXELIZE_PAIRS" in r.json()["detail"] and "8421380000" in r.json()["detail"]


def test_estimate_pairs_bounds_what_voxelizing_visits():
    mesh = engine.load_mesh(MODELS / "teapot.stl")
    for n in (16, 64):
        grid = engine.voxelize(mesh, n)
        assert engine.estimate_pairs(mesh, n) >= len(grid)  # every voxel is at least one pair
    with pytest.raises(engine.GridError, match="over the limit of 10"):
        engine.voxelize(mesh, 16, max_pairs=10)  # the exact count, before the pairs are allocated


def test_a_build_over_the_memory_budget_is_refused(tmp_path):
    app = _app(tmp_path, build_memory_bytes=1 << 20)
    (r,) = _send(app, ("GET", "/meshes/teapot/frame", {"params": {"resolution": 256}}))
    assert r.status_code == 422 and "VOXCAST_BUILD_MEMORY_BYTES" in r.json()["detail"], r.text


@pytest.mark.parametrize("body, counted", [(instanced_glb(), "100000"), (polygon_obj(), "400000")])
def test_triangles_are_counted_before_they_are_expanded(tmp_path, body, counted):
    app = _app(tmp_path, max_triangles=50_000)
    t0 = time.perf_counter()
    (r,) = _send(app, _upload(body))
    assert time.perf_counter() - t0 < 2.0
    assert r.status_code == 413 and "VOXCAST_MAX_TRIANGLES" in r.json()["detail"], r.text
    assert counted in r.json()["detail"]
    assert not list((tmp_path / "data" / "tmp").iterdir())


def test_bad_face_indices_are_422(tmp_path):
    app = _app(tmp_path)
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"
    for r in _send(app, _upload(BAD_PLY, "application/ply"), _upload(obj, "model/obj")):
        assert r.status_code == 422, r.text
        assert "index" in r.json()["detail"]


def test_bodies_are_capped_before_auth_and_chunked_ones_too(tmp_path):
    app = _app(tmp_path, max_upload_bytes=10_000)
    big_json = json.dumps({"width": 64, "pad": "x" * 70_000})

    async def chunks(n: int, size: int = 4096):  # no Content-Length: sent chunked
        for _ in range(n):
            yield b"\0" * size

    no_auth = {"Content-Type": "application/json"}
    answers = _send(
        app,
        ("POST", "/meshes/teapot/frame", {"content": big_json, "headers": no_auth}),  # before the token
        ("POST", "/meshes/nope/frame", {"content": chunks(20), "headers": {**AUTH, **no_auth}}),  # chunked
        ("POST", "/meshes", {"content": chunks(40), "headers": {**AUTH, "Content-Type": "model/stl"}}),
        ("GET", "/meshes", {"content": b"x" * 70_000}),
    )
    for r in answers:
        assert r.status_code == 413, r.text
        assert "limit" in r.json()["detail"] and "VOXCAST_MAX_" in r.json()["detail"]
    assert not list((tmp_path / "data" / "tmp").iterdir())


def test_a_gltf_node_cycle_is_a_422_naming_it(tmp_path):
    (r,) = _send(_app(tmp_path), _upload(instanced_glb(3, 4, cycle=True), "model/gltf-binary"))
    assert r.status_code == 422 and "the glTF node graph has a cycle" in r.json()["detail"], r.text
    assert not list((tmp_path / "data" / "tmp").iterdir())


async def _chunked(body: bytes, size: int = 1000):
    """``body`` in pieces, without a Content-Length: the caps count what arrives."""
    for i in range(0, len(body), size):
        yield body[i:i + size]


def _sized(body: bytes, size: int, filler: bytes = b" ") -> bytes:
    assert len(body) <= size
    return body + filler * (size - len(body))


def test_the_body_cap_at_its_limit_minus_one_the_limit_and_plus_one(tmp_path):
    """A frame's JSON body of VOXCAST_MAX_BODY_BYTES - 1 and VOXCAST_MAX_BODY_BYTES bytes is
    read and served, one more byte is a 413, with a Content-Length and sent chunked."""
    limit = 300
    app = _app(tmp_path, max_body_bytes=limit)
    frame = json.dumps({"resolution": 16, "width": 8, "height": 8})
    json_type = {**AUTH, "Content-Type": "application/json"}
    sizes = (limit - 1, limit, limit + 1)
    answers = _send(app, *(("POST", "/meshes/teapot/frame", {"content": content, "headers": json_type})
                           for size in sizes for body in [_sized(frame.encode(), size)]
                           for content in (body, _chunked(body, 128))))
    for (size, chunked), r in zip([(n, c) for n in sizes for c in (False, True)], answers):
        if size <= limit:
            assert r.status_code == 200 and r.headers["content-type"] == "image/png", (size, chunked, r.text)
        else:
            assert r.status_code == 413, (size, chunked, r.text)
            assert r.json()["detail"] == f"body: over the limit of {limit} bytes (VOXCAST_MAX_BODY_BYTES)"


def _stl_of_size(size: int, tag: int) -> bytes:
    """A binary STL of 2 triangles (its header tagged: every body its own id), zero-padded to
    ``size`` bytes: the parser reads the triangles the header counts and ignores the rest."""
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 1, 0], [0, 0, 1]]], np.float32)
    rec = np.zeros(2, dtype=[("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["v"] = tri
    return _sized((b"tag %d" % tag).ljust(80, b"\0") + struct.pack("<I", 2) + rec.tobytes(), size, b"\0")


def _form(parts: list[tuple[str, bytes]], boundary: str = "voxcast-test-boundary") -> tuple[bytes, dict]:
    """A multipart body of (Content-Disposition parameters, data) parts, and its headers."""
    body = b"".join(f"--{boundary}\r\nContent-Disposition: form-data{params}\r\n\r\n".encode() + data + b"\r\n"
                    for params, data in parts) + f"--{boundary}--\r\n".encode()
    return body, {**AUTH, "Content-Type": f"multipart/form-data; boundary={boundary}"}


def test_the_upload_cap_at_its_limit_minus_one_the_limit_and_plus_one(tmp_path):
    """An upload of VOXCAST_MAX_UPLOAD_BYTES - 1 and VOXCAST_MAX_UPLOAD_BYTES bytes is stored,
    one more byte is a 413: as a raw body with a Content-Length, chunked, and as a form's file."""
    limit = 2000
    app = _app(tmp_path, max_upload_bytes=limit)
    cases, requests = [], []
    for size in (limit - 1, limit, limit + 1):
        for how in ("raw", "chunked", "form"):
            body = _stl_of_size(size, len(cases))
            if how == "form":
                content, headers = _form([('; name="file"; filename="m.stl"', body)])
            else:
                content, headers = (body if how == "raw" else _chunked(body, 512)), {**AUTH, "Content-Type": "model/stl"}
            cases.append((size, how, body))
            requests.append(("POST", "/meshes", {"content": content, "headers": headers}))
    for (size, how, body), r in zip(cases, _send(app, *requests)):
        if size <= limit:
            assert r.status_code == 201, (size, how, r.text)
            assert (r.json()["bytes"], r.json()["triangles"]) == (size, 2), (size, how)
        else:
            assert r.status_code == 413, (size, how, r.text)
            assert r.json()["detail"] == f"file: upload exceeds the limit of {limit} bytes (VOXCAST_MAX_UPLOAD_BYTES)"
    assert len(list((tmp_path / "data" / "meshes").glob("*.json"))) == 6
    assert not list((tmp_path / "data" / "tmp").iterdir())


def test_the_upload_routes_body_cap_is_the_upload_limit_plus_the_form_slack(tmp_path):
    """The whole body of an upload may be VOXCAST_MAX_UPLOAD_BYTES plus MULTIPART_SLACK bytes
    (a small file and a large part the route skips), not one byte more, with a Content-Length
    (refused unread) and chunked (counted as it arrives)."""
    limit = 2000
    app = _app(tmp_path, max_upload_bytes=limit)
    cap = limit + MULTIPART_SLACK
    stl = _stl_of_size(200, 0)
    overhead = len(_form([('; name="file"; filename="m.stl"', stl), ("", b"")])[0])
    cases, requests = [], []
    for size in (cap - 1, cap, cap + 1):
        for chunked in (False, True):
            body, headers = _form([('; name="file"; filename="m.stl"', _stl_of_size(200, len(cases))),
                                   ("", b"x" * (size - overhead))])  # a part without a name: skipped
            assert len(body) == size
            cases.append((size, chunked))
            requests.append(("POST", "/meshes", {"content": _chunked(body, 8192) if chunked else body,
                                                 "headers": headers}))
    for (size, chunked), r in zip(cases, _send(app, *requests)):
        if size <= cap:
            assert r.status_code == 201 and r.json()["bytes"] == 200, (size, chunked, r.text)
        else:
            assert r.status_code == 413, (size, chunked, r.text)
            assert r.json()["detail"].startswith(f"body: over the limit of {cap} bytes"), r.text
    assert not list((tmp_path / "data" / "tmp").iterdir())


@contextlib.contextmanager
def _loopback(app):
    """``app`` served by uvicorn on a loopback port bound here (held from bind to close: no
    window for another process to take it), in a thread of this process; its base URL."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 60
        while not server.started:
            assert thread.is_alive() and time.monotonic() < deadline, "the loopback server did not start"
            time.sleep(0.01)
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(30)
        sock.close()


def test_a_build_past_the_build_queue_is_a_503_with_retry_after_over_http(tmp_path, monkeypatch):
    """VOXCAST_MAX_BUILDS=1, VOXCAST_BUILD_QUEUE=0, over a real loopback connection: while one
    voxelization runs (held here), a frame needing another build is answered 503 with
    Retry-After at once, the first is served, and then the same frame is served too."""
    app = _app(tmp_path, max_builds=1, build_queue=0, max_renders=2)
    builds = app.state.pipeline.builds
    started, release = threading.Event(), threading.Event()
    voxelize, calls = engine.voxelize, []

    def held_voxelize(mesh, resolution, **limits):
        calls.append(resolution)
        if len(calls) == 1:
            started.set()
            assert release.wait(60)
        return voxelize(mesh, resolution, **limits)

    monkeypatch.setattr(engine, "voxelize", held_voxelize)
    answers: dict[str, httpx.Response] = {}

    def get(name: str, resolution: int) -> threading.Thread:
        def go():
            with httpx.Client(base_url=url, headers=AUTH, timeout=120) as c:
                answers[name] = c.get("/meshes/teapot/frame",
                                      params={"resolution": resolution, "width": 8, "height": 8})
        t = threading.Thread(target=go)
        t.start()
        return t

    with _loopback(app) as url:
        first = get("first", 16)
        assert started.wait(60)
        try:
            second = get("second", 32)  # another grid: a build of its own, past the slot and the queue
            deadline = time.monotonic() + 60  # until it is answered, or waits, or builds: each ends the wait
            while second.is_alive() and builds.waiting == 0 and len(calls) == 1:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            answered_while_held, seen = not second.is_alive(), (builds.waiting, list(calls))
        finally:
            release.set()
        for t in (first, second):
            t.join(120)
        assert answered_while_held, ("waiting, voxelized:", seen)
        busy = answers["second"]
        assert busy.status_code == 503, (busy.status_code, busy.headers.get("content-type"))
        assert busy.headers["retry-after"] == "1" and busy.headers["content-type"] == "application/json"
        assert busy.json()["detail"] == "busy: 0 builds already waiting, the limit of 0 (VOXCAST_BUILD_QUEUE); retry later"
        assert answers["first"].status_code == 200, answers["first"].text
        get("again", 32).join(120)  # the slot is free again: the build the 503 refused runs now
        assert answers["again"].status_code == 200 and calls == [16, 32], answers["again"].text
    assert builds.running == builds.waiting == builds.units == 0


def test_empty_token_is_a_startup_error(tmp_path, monkeypatch):
    monkeypatch.setenv("VOXCAST_TOKEN", "")
    with pytest.raises(ValidationError, match="VOXCAST_TOKEN"):
        Settings()


def test_slots_beyond_the_queue_are_busy():
    slots = Slots("builds", 1, 1, 100, "VOXCAST_BUILD_QUEUE")
    entered, release = threading.Event(), threading.Event()
    waited = []

    def holder():
        with slots.hold(60):
            entered.set()
            release.wait(10)

    def waiter():
        with slots.hold(60):
            waited.append(True)

    threads = [threading.Thread(target=holder)]
    threads[0].start()
    entered.wait(10)
    threads.append(threading.Thread(target=waiter))
    threads[1].start()
    deadline = time.monotonic() + 10
    while slots.waiting == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(Busy, match="VOXCAST_BUILD_QUEUE"):
        with slots.hold(1):
            pass
    release.set()
    for t in threads:
        t.join(10)
    assert waited == [True] and slots.running == 0 and slots.units == 0


def test_renders_past_the_queue_get_503_and_a_waiter_that_leaves_gives_up(tmp_path):
    gate = RenderGate(1, 1)
    release = threading.Event()

    class Req:  # what the gate asks of a request: whether its client is still there
        def __init__(self, gone: bool):
            self.gone = gone

        async def is_disconnected(self) -> bool:
            return self.gone

    async def go():
        first = asyncio.create_task(gate.run(Req(False), lambda: release.wait(10)))
        while gate.running == 0:
            await asyncio.sleep(0.01)
        leaving = asyncio.create_task(gate.run(Req(True), lambda: pytest.fail("ran for a client that left")))
        while gate.waiting == 0:
            await asyncio.sleep(0.01)
        with pytest.raises(Busy) as busy:
            await gate.run(Req(False), lambda: None)
        assert busy.value.retry_after >= 1
        with pytest.raises(ClientGone):
            await leaving
        release.set()
        assert await first is True

    anyio.run(go)
    gate.close()


def test_busy_is_a_503_with_retry_after(tmp_path):
    app = _app(tmp_path, max_renders=1, render_queue=0)
    params = {"resolution": 128, "width": 256, "height": 256}

    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=120, headers=AUTH) as c:
            return await asyncio.gather(*(c.get("/meshes/menger/frame", params=params) for _ in range(3)))

    answers = anyio.run(go)
    codes = sorted(r.status_code for r in answers)
    assert 200 in codes and 503 in codes, codes
    busy = next(r for r in answers if r.status_code == 503)
    assert int(busy.headers["retry-after"]) >= 1 and "VOXCAST_RENDER_QUEUE" in busy.json()["detail"]


def _small_tmpfs(path, size: str) -> None:
    """Mount a tmpfs of ``size`` at ``path``, or skip naming what is missing (root, mount, or
    a kernel that lets this sandbox mount one)."""
    if os.geteuid() != 0:
        missing("root (mounting a tmpfs needs it)", "run the suite as root, as .ci/run does")
    if shutil.which("mount") is None:
        missing("the mount command", "apt-get install --no-install-recommends mount")
    path.mkdir(parents=True, exist_ok=True)
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                              capture_output=True, timeout=10)
    except subprocess.TimeoutExpired:
        missing("a tmpfs mount (mount timed out)", "a machine whose kernel lets root mount tmpfs")
    if done.returncode != 0:
        missing(f"a tmpfs mount ({done.stderr.decode(errors='replace').strip()})",
                "a machine whose kernel lets root mount tmpfs")


def test_a_full_disk_is_507_and_leaves_nothing(tmp_path):
    data = tmp_path / "data"
    _small_tmpfs(data, "256k")
    try:
        app = _app(tmp_path)
        big = (MODELS / "bunny.stl").read_bytes()  # 815 KB: does not fit
        (r,) = _send(app, _upload(big, "model/stl"))
        assert r.status_code == 507, r.text
        assert "storage" in r.json()["detail"]
        leftovers = [p for p in data.rglob("*") if p.is_file()]
        assert leftovers == [], leftovers
        (ok,) = _send(app, _upload((MODELS / "teapot.stl").read_bytes(), "model/stl"))  # 45 KB still fits
        assert ok.status_code == 201, ok.text
    finally:
        subprocess.run(["umount", "-l", str(data)], capture_output=True, timeout=10)


def test_a_full_disk_when_a_grid_is_saved_is_507_and_leaves_nothing(tmp_path):
    data = tmp_path / "data"
    _small_tmpfs(data, "64k")
    try:
        app = _app(tmp_path)
        frame = ("GET", "/meshes/bunny/frame", {"params": {"resolution": 128, "width": 32, "height": 24}})
        (r,) = _send(app, frame)  # the bunny's grid at 128 (0.68 MB as v2, 2.9 MB as v1) cannot be saved in 64 KiB
        assert r.status_code == 507, r.text
        assert r.json()["detail"].startswith("storage: the voxel grid could not be saved")
        leftovers = [p for p in data.rglob("*") if p.is_file() and p.stat().st_size]
        assert leftovers == [], leftovers
        (small,) = _send(app, ("GET", "/meshes/teapot/frame", {"params": {"resolution": 16, "width": 32,
                                                                          "height": 24}}))
        assert small.status_code == 200, small.text  # a grid that fits is saved and served
        assert any(data.rglob("r16.v2.npz"))
    finally:
        subprocess.run(["umount", "-l", str(data)], capture_output=True, timeout=10)


def _pixels(r: httpx.Response) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(r.content)))


def test_huge_vectors_give_422_or_the_image_they_mean(tmp_path):
    app = _app(tmp_path)
    base = {"resolution": 32, "width": 32, "height": 32, "mode": "shaded"}
    url = "/meshes/teapot/frame"
    far_light, far_eye, sun, huge_sun, huge_up = _send(
        app, *(("GET", url, {"params": {**base, **q}}) for q in (
            {"point_light": "1e308,1e308,1e308"}, {"eye": "1e150,1e150,1e150"},
            {"light": "1,1,0"}, {"light": "1e300,1e300,0"}, {"up": "0,1e300,0"})))
    assert far_light.status_code == 422 and "light position" in far_light.json()["detail"], far_light.text
    assert far_eye.status_code == 422 and "eye" in far_eye.json()["detail"], far_eye.text
    # a direction whose norm overflows is the same direction, not a light that does nothing
    assert sun.status_code == huge_sun.status_code == huge_up.status_code == 200
    assert np.array_equal(_pixels(sun), _pixels(huge_sun))
    (plain,) = _send(app, ("GET", url, {"params": base}))
    assert np.array_equal(_pixels(plain), _pixels(huge_up))


def _tampered(path, how: str) -> None:
    """Damage the stored grid ``path`` (a v2 file), as a bad disk or copy would: the v2 file
    itself, or a v1 file (an earlier release's raw arrays) put in its place and damaged."""
    if how == "v2 flipped byte":  # inside a blob: the zip's CRC-32 no longer matches
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0x40
        path.write_bytes(bytes(data))
        return
    if how == "v2 miscounted":  # one voxel more than its cells' blob holds
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["voxels"] = arrays["voxels"] + 1
        np.savez(path, **arrays)
        return
    engine.VoxelGrid.load(path).save(path.with_name(path.name.replace(".v2.npz", ".npz")), version=1)
    path.unlink()
    path = path.with_name(path.name.replace(".v2.npz", ".npz"))
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    coords, normals = arrays["coords"], arrays["normals"]
    if how == "unsorted":
        arrays["coords"] = coords[::-1].copy()
    elif how == "duplicate":
        arrays["coords"] = np.concatenate([coords[:1], coords[:-1]])
    elif how == "nan normals":
        normals[0] = np.nan
    elif how == "wrong shapes":
        arrays["normals"] = normals[:-1]
    np.savez(path, **arrays)


@pytest.mark.parametrize("how", ["unsorted", "duplicate", "nan normals", "wrong shapes", "truncated", "empty",
                                 "v2 flipped byte", "v2 miscounted"])
def test_a_damaged_grid_file_is_rebuilt_not_trusted(tmp_path, how):
    params = {"params": {"resolution": 32, "width": 48, "height": 32, "structure": "octree"}}
    (first,) = _send(_app(tmp_path), ("GET", "/meshes/teapot/frame", params))
    assert first.headers["x-grid-source"] == "voxelized"
    (path,) = (tmp_path / "data" / "grids").rglob("r32.v2.npz")
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif how == "empty":
        path.write_bytes(b"")
    else:
        _tampered(path, how)
    (again,) = _send(_app(tmp_path), ("GET", "/meshes/teapot/frame", params))  # a fresh process: no cache
    assert again.status_code == 200 and again.headers["x-grid-source"] == "voxelized", how
    assert again.content == first.content
    assert not path.with_name("r32.npz").exists()  # a damaged v1 file is removed, as a v2 one
    (third,) = _send(_app(tmp_path), ("GET", "/meshes/teapot/frame", params))
    assert third.headers["x-grid-source"] == "disk"  # the rebuilt grid was saved in its place
    assert path.exists()


def test_openapi_documents_patterns_bearer_auth_and_every_status(tmp_path):
    doc = _app(tmp_path).openapi()
    assert doc["components"]["securitySchemes"]["HTTPBearer"] == {
        **doc["components"]["securitySchemes"]["HTTPBearer"], "type": "http", "scheme": "bearer"}
    frame = doc["paths"]["/meshes/{mesh_id}/frame"]
    params = {p["name"]: p for p in frame["get"]["parameters"]}
    assert "Authorization" not in params
    for name in ("eye", "target", "up", "light", "point_light", "background", "color"):
        assert '"pattern"' in json.dumps(params[name]["schema"]), name
    assert {"400", "413", "503"} <= set(frame["post"]["responses"])
    assert "507" in doc["paths"]["/meshes"]["post"]["responses"]
    for path in doc["paths"].values():
        for op in path.values():
            assert "413" in op["responses"]
            assert op["responses"]["413"]["content"]["application/json"]["schema"] == {
                "$ref": "#/components/schemas/ErrorResponse"}


def test_405_lists_every_method_of_the_path(tmp_path):
    app = _app(tmp_path)
    frame, mesh, meshes = _send(app, ("PUT", "/meshes/teapot/frame", {}), ("PATCH", "/meshes/teapot", {}),
                                ("DELETE", "/meshes", {}))
    assert frame.status_code == mesh.status_code == meshes.status_code == 405
    assert frame.headers["allow"] == "GET, POST"  # FastAPI routes answer no HEAD: not listed
    assert mesh.headers["allow"] == "DELETE, GET"
    assert meshes.headers["allow"] == "GET, POST"


def test_a_temp_file_removed_before_its_lock_is_created_again(tmp_path, monkeypatch):
    from service import tmpfiles

    path = tmp_path / "upload-x.stl"
    real_flock = tmpfiles.fcntl.flock
    raced = []

    def flock_after_a_cleanup(fd, op):
        if not raced:  # a cleanup comes between the writer's open and its lock
            raced.append(None)
            raced[0] = tmpfiles.remove_if_abandoned(path)
        return real_flock(fd, op)

    monkeypatch.setattr(tmpfiles.fcntl, "flock", flock_after_a_cleanup)
    with tmpfiles.create_owned(path) as f:
        f.write(b"mine")
        f.flush()
        assert raced == [True] and path.read_bytes() == b"mine"
        assert not tmpfiles.remove_if_abandoned(path)  # locked: live
