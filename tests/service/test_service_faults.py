"""Fault injection against a live server (issue 10): kill -9 during an upload and during a
grid's voxelization and save; after a restart nothing half-written is trusted or left behind."""

from __future__ import annotations

import random
import socket
import time

import engine
import httpx
import pytest

from service_support import MODELS, Server


@pytest.fixture
def server(tmp_path):
    srv = Server(tmp_path / "data", tmp_path / "server.log", env={"VOXCAST_WARMUP": "false"})
    srv.start()
    yield srv
    srv.stop()


def test_kill_during_an_upload_leaves_nothing_after_a_restart(server):
    body = (MODELS / "bunny.stl").read_bytes()
    tmp = server.data_dir / "tmp"
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    try:
        sock.sendall(b"POST /meshes HTTP/1.1\r\nHost: x\r\nContent-Type: model/stl\r\n"
                     b"Transfer-Encoding: chunked\r\n\r\n")
        half = body[: len(body) // 2]
        sock.sendall(b"%x\r\n%s\r\n" % (len(half), half))
        deadline = time.monotonic() + 30
        while not (tmp.is_dir() and list(tmp.iterdir())) and time.monotonic() < deadline:
            time.sleep(0.05)
        left = list(tmp.iterdir())
        assert left, server.log()
        server.kill()  # SIGKILL mid-body
    finally:
        sock.close()
    assert all(p.exists() for p in left)
    server.start()
    with server.client() as c:
        assert [m["id"] for m in c.get("/meshes").json()] == ["bunny", "menger", "teapot"]
        assert not list(tmp.iterdir())  # the dead writer's lock is gone: its temp file was removed
        assert [p.name for p in (server.data_dir / "meshes").iterdir()] == []
        r = c.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
        assert r.status_code == 201, r.text


def test_kill_during_a_grid_build_or_save_never_leaves_a_bad_grid(server):
    params = {"resolution": 256, "width": 64, "height": 48, "structure": "octree"}
    rng = random.Random(10)
    with server.client() as c:
        reference = c.get("/meshes/menger/frame", params={**params, "resolution": 128})
    assert reference.status_code == 200
    for _ in range(3):
        delay = rng.uniform(0.1, 1.5)
        with httpx.Client(base_url=server.url, timeout=delay) as c:
            try:
                c.get("/meshes/menger/frame", params=params)
            except Exception:  # the timeout: the build is under way
                pass
        server.kill()
        for p in (server.data_dir / "grids").rglob("*.npz"):  # what sits at a grid's name is whole, or absent
            if p.name.startswith(".tmp-"):
                continue  # a killed save's temp file, not at a grid's name (removed by the next save, below)
            assert len(engine.VoxelGrid.load(p)) > 0
        server.start()
    with server.client() as c:
        r = c.get("/meshes/menger/frame", params=params)
        assert r.status_code == 200 and r.headers["x-grid-source"] in ("disk", "voxelized"), r.text
        again = c.get("/meshes/menger/frame", params={**params, "resolution": 128})
        assert again.content == reference.content
        # the next save in that folder removes what the killed saves left (nobody holds it)
        assert c.get("/meshes/menger/frame", params={**params, "resolution": 32}).status_code == 200
    assert not list((server.data_dir / "grids").rglob(".tmp-*"))
