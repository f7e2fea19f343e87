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
import pytest

from service.loadtest import wait_healthy

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
MODELS = ROOT / "models"
#: How :class:`Server` runs uvicorn: on a listening socket it inherits (see :class:`HeldPort`).
SERVE_ON_FD = Path(__file__).with_name("serve_on_fd.py")

def missing(what: str, install: str):
    """Skip the test for want of ``what``, naming it and how to get it. Under CI (``CI`` set,
    as ``.ci/run`` is run) that is a failure instead: ``.ci/run`` installs every such thing,
    so a CI run that would skip has a broken install step, not a passing suite."""
    message = f"{what} is missing: {install}"
    if os.environ.get("CI"):
        pytest.fail(f"{message} (.ci/run should have installed it)", pytrace=False)
    pytest.skip(message)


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
    """A loopback port free when this returns. Its socket is closed: another process may bind
    the port before the caller does. A server a test starts (or restarts) on one port takes a
    :class:`HeldPort` instead."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class HeldPort:
    """A loopback port reserved from creation to :meth:`close`, with no window in which another
    process can take it, even while no server listens on it (between a kill and a restart).

    A socket bound to the port with ``SO_REUSEPORT``, never listening, holds it: Linux gives a
    bound port to no ``bind(0)`` and no outgoing connection, and refuses an explicit bind of it
    without ``SO_REUSEPORT`` from the same user. Each server start gets a fresh listening socket
    (:meth:`listener`) bound beside the holder (``SO_REUSEPORT``, same user), handed to the
    server process and closed here: once that process dies nothing listens, so connections
    are refused as by a server that is down, and the holder still keeps the port.
    """

    def __init__(self) -> None:
        self._holder = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        self._holder.bind(("127.0.0.1", 0))
        self.port: int = self._holder.getsockname()[1]

    def listener(self, backlog: int = 128) -> socket.socket:
        """A new socket listening on the port; the caller hands it over and closes its copy."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            # SO_REUSEADDR for the previous server's connections in TIME_WAIT on this port
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            s.bind(("127.0.0.1", self.port))
            s.listen(backlog)
        except BaseException:
            s.close()
            raise
        return s

    def close(self) -> None:
        self._holder.close()


class Server:
    """A uvicorn subprocess serving service.app:app."""

    def __init__(self, data_dir: Path, log_path: Path, env: dict[str, str] | None = None):
        self.data_dir = data_dir
        self.log_path = log_path
        self.extra_env = dict(env or {})
        self._held = HeldPort()  # the same port across restarts, never free for another to take
        self.port = self._held.port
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
        listener = self._held.listener()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, str(SERVE_ON_FD), str(listener.fileno()), "warning"],
                cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT, pass_fds=(listener.fileno(),),
            )
        finally:
            listener.close()  # the server's now: when it dies, nothing listens on the port
        if wait_healthy(self.url, self.proc, timeout):
            return
        if self.proc.poll() is not None:
            raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log()}")
        raise RuntimeError(f"server did not answer /health within {timeout}s:\n{self.log()}")

    def wait_warm(self, timeout: float = 600.0) -> None:
        """Wait until /health no longer says the engine is "warming": the background warm-up
        compiles the kernels (about a minute from a cold cache) and holds Numba's compiler
        while it does, so a test that times a frame must not start before it ends."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if httpx.get(self.url + "/health", timeout=10.0).json().get("engine") != "warming":
                return
            time.sleep(0.5)
        raise RuntimeError(f"the engine was still warming up after {timeout}s:\n{self.log()}")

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




# -- what a 422 blames: the fuzzers check it is a field that could be wrong ----------------

#: A 422 the engine gives (no `errors` list) names a group of fields, not one of them:
#: a degenerate camera can come from any camera field, even each valid on its own.
ENGINE_FIELDS = {"camera": {"eye", "target", "up", "fov", "width", "height", "view", "projection",
                             "ortho_height"}}


def blamed_fields(body: dict, where: str) -> list[str]:
    """The top-level fields a 422 names, in its order: each error's ``loc`` (``[where, field, ...]``),
    the fields a model-level error's message starts with (``"width, height: ..."``), or for an
    engine error the detail's prefix (``"camera: ..."``)."""
    if "errors" not in body:
        return [body["detail"].split(":", 1)[0]]
    names = []
    for err in body["errors"]:
        loc = err["loc"]
        assert loc[0] == where, err
        if len(loc) > 1:
            names.append(str(loc[1]))
        else:
            msg = err["msg"].removeprefix("Value error, ")
            assert ":" in msg, err
            names += msg.split(":", 1)[0].split(", ")
    return names


def assert_blames_a_suspect(r, sent: dict[str, tuple[object, bool]], where: str) -> None:
    """A 422 names only fields whose sent value was not known to be valid on its own (``sent``:
    field -> (value, known good)), or an engine group one of whose fields was sent, and its
    detail starts with the first of them, each error's dotted loc opening one of its parts."""
    body = r.json()
    detail = body["detail"]
    names = blamed_fields(body, where)
    assert names, body
    suspects = {f for f, (_, good) in sent.items() if not good}
    for name in names:
        if name in ENGINE_FIELDS:
            assert ENGINE_FIELDS[name] & set(sent), (name, sent, body)
        else:
            assert name in suspects, (name, sent, body)
    assert detail.startswith(names[0]), body
    parts = detail.split("; ")
    for err in body.get("errors", ()):
        if len(err["loc"]) > 1:
            dotted = ".".join(str(p) for p in err["loc"][1:])
            assert any(p.startswith(dotted) for p in parts), (dotted, body)
