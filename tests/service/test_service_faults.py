"""Fault injection against a live server (issue 10): kill -9 during an upload and in the middle
of a grid's save; after a restart nothing half-written is trusted or left behind."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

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


def _received(tmp) -> int:
    """The bytes on disk of the largest upload in progress."""
    return max((p.stat().st_size for p in tmp.glob("upload-*")), default=0) if tmp.is_dir() else 0


def test_kill_during_an_upload_leaves_nothing_after_a_restart(server):
    body = (MODELS / "bunny.stl").read_bytes()
    tmp = server.data_dir / "tmp"
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    try:
        sock.sendall(b"POST /meshes HTTP/1.1\r\nHost: x\r\nContent-Type: model/stl\r\n"
                     b"Transfer-Encoding: chunked\r\n\r\n")
        half = body[: len(body) // 2]
        sock.sendall(b"%x\r\n%s\r\n" % (len(half), half))
        # the server has written the half (but for its file's write buffer) to its temp file:
        # the upload is under way, and cannot end, its last chunk not being sent
        need = len(half) - 64 * 1024
        deadline = time.monotonic() + 30
        while _received(tmp) < need and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _received(tmp) >= need, server.log()
        left = list(tmp.iterdir())
        server.kill()  # SIGKILL mid-body
    finally:
        sock.close()
    assert all(p.exists() for p in left)  # killed mid-upload: its temp file not even removed
    server.start()
    with server.client() as c:
        assert [m["id"] for m in c.get("/meshes").json()] == ["bunny", "menger", "teapot"]
        assert not list(tmp.iterdir())  # the dead writer's lock is gone: its temp file was removed
        assert [p.name for p in (server.data_dir / "meshes").iterdir()] == []
        r = c.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
        assert r.status_code == 201, r.text


def test_a_kill_in_the_middle_of_a_grid_save_never_leaves_a_bad_grid(tmp_path):
    """The server's save stops halfway through writing a grid (``serve_on_fd.py``'s fault
    injection: half the bytes flushed, the file named in a marker, then it waits forever), so
    the kill lands inside the save every time, not after a guessed delay."""
    marker = tmp_path / "saving"
    server = Server(tmp_path / "data", tmp_path / "server.log",
                    env={"VOXCAST_WARMUP": "false", "VOXCAST_TEST_STOP_MID_SAVE": str(marker)})
    params = {"resolution": 64, "width": 64, "height": 48, "structure": "octree"}
    grids = server.data_dir / "grids"
    answers: list[object] = []

    def ask() -> None:
        try:
            answers.append(httpx.get(server.url + "/meshes/menger/frame", params=params, timeout=300))
        except httpx.HTTPError as e:
            answers.append(e)

    server.start()
    try:
        t = threading.Thread(target=ask, daemon=True)
        t.start()
        deadline = time.monotonic() + 300  # the first frame compiles the kernels
        while not marker.exists() and server.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert marker.exists(), server.log()
        name, written = marker.read_text().split("\n")
        saving = Path(name)
        assert saving.parent.parent.parent == grids and saving.stat().st_size == int(written) > 0
        server.kill()  # SIGKILL, with the save held halfway
        t.join(30)
        assert answers and isinstance(answers[0], httpx.HTTPError), answers  # it never answered
        assert saving.stat().st_size == int(written)  # the kill landed inside the save
        # what sits at a grid's name is whole, or absent; nor does any metadata name a grid
        for p in grids.rglob("*"):
            if p.name.startswith(".tmp-"):
                continue  # a killed save's temp file, not at a grid's name (removed by the next save, below)
            if p.suffix == ".npz":
                assert len(engine.VoxelGrid.load(p)) > 0
            elif p.suffix == ".json":
                assert p.with_name(p.stem + ".v2.npz").exists(), p
        del server.extra_env["VOXCAST_TEST_STOP_MID_SAVE"]
        server.start()
        with server.client() as c:
            r = c.get("/meshes/menger/frame", params=params)
            assert r.status_code == 200 and r.headers["x-grid-source"] == "voxelized", r.text
        # the save in that folder removed what the killed one left (nobody holds it)
        assert not saving.exists() and not list(grids.rglob(".tmp-*"))
        server.restart()
        with server.client() as c:
            again = c.get("/meshes/menger/frame", params=params)
        assert again.headers["x-grid-source"] == "disk" and again.content == r.content
    finally:
        server.stop()
