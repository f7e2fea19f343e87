"""Fixtures for the service tests: a real uvicorn server in a subprocess, and ASGI apps.

``server`` is one uvicorn process for the whole session, on a free loopback
port, with its own temporary data directory. ``server.restart()`` kills it
(SIGKILL) and starts it again on the same data directory and port.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
MODELS = ROOT / "models"

#: Generous: the first requests of a fresh checkout compile the engine's kernels.
TIMEOUT = httpx.Timeout(300.0, connect=10.0)

#: (file, triangles, degenerate triangles) of every real sample the tests upload.
SAMPLES = [
    (DATA / "Spider_binary.stl", 1368, 56),
    (DATA / "Spider_ascii.stl", 1368, 56),
    (DATA / "sphereWithHole.stl", 285, 0),
    (DATA / "octagonal_pocket.stl", 3262, None),
    (DATA / "ADIS16480.STL", 7436, None),
    (MODELS / "teapot.stl", 894, None),
    (MODELS / "bunny.stl", 16301, None),
    (MODELS / "menger.stl", 36096, 0),
]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A uvicorn subprocess serving service.app:app."""

    def __init__(self, data_dir: Path, log_path: Path, env: dict[str, str] | None = None):
        self.data_dir = data_dir
        self.log_path = log_path
        self.extra_env = dict(env or {})
        self.port = free_port()
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 120.0) -> None:
        env = dict(os.environ)
        for k in list(env):
            if k.startswith("VOXCAST_"):
                del env[k]
        env.update(
            VOXCAST_DATA=str(self.data_dir),
            VOXCAST_MODELS=str(MODELS),
            PYTHONUNBUFFERED="1",
        )
        env.update(self.extra_env)
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "service.app:app", "--host", "127.0.0.1",
             "--port", str(self.port), "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + "/health", timeout=2.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"server did not answer /health within {timeout}s:\n{self.log()}")

    def kill(self) -> None:
        """SIGKILL, as a crash would: nothing gets to clean up."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=30)
        self.proc = None
        if getattr(self, "_log", None):
            self._log.close()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=15)
        self.proc = None
        if getattr(self, "_log", None):
            self._log.close()

    def restart(self) -> None:
        self.kill()
        self.start()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-5000:]
        except OSError:
            return ""

    def client(self, **kw) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=TIMEOUT, **kw)


#: Small enough that a dense array at 2048 (1 GiB even as bits) is refused, big enough for the tests.
MAX_STRUCTURE_BYTES = str(256 << 20)


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    base = tmp_path_factory.mktemp("voxcast-server")
    srv = Server(base / "data", base / "server.log", env={"VOXCAST_MAX_STRUCTURE_BYTES": MAX_STRUCTURE_BYTES})
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def client(server):
    with server.client() as c:
        yield c


@pytest.fixture
def check_alive(server, client):
    """After the test, the server must still be up and serving."""
    yield
    assert server.alive(), server.log()
    r = client.get("/health")
    assert r.status_code == 200, server.log()


@pytest.fixture(scope="session")
def spider_id(client) -> str:
    body = (DATA / "Spider_binary.stl").read_bytes()
    r = client.post("/meshes", content=body, headers={"Content-Type": "model/stl"}, params={"name": "spider"})
    assert r.status_code in (200, 201), r.text
    return r.json()["id"]


@pytest.fixture
def anyio_backend():
    return "asyncio"
