"""Helpers shared by the service tests: paths, samples, and a real uvicorn server in a subprocess.

A module with a unique name (not conftest) so that ``from service_support import ...``
cannot pick up another directory's conftest.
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


