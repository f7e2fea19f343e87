"""Fixtures for the service tests.

``server`` is one uvicorn process for the whole session, on a free loopback
port, with its own temporary data directory. ``server.restart()`` kills it
(SIGKILL) and starts it again on the same data directory and port.
"""

from __future__ import annotations

import pytest

from service_support import DATA, Server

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
