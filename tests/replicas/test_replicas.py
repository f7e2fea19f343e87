"""Two replicas that share nothing but an S3 store, with real parts on loopback only.

moto's server mode is the S3 endpoint (in this process, on 127.0.0.1: stopping it and
starting it again keeps its objects, as a real store's outage would), two uvicorn
replicas each with its own empty data directory, and Debian's nginx in front of them
where it is installed. Every wait is bounded.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import boto3
import httpx
import pytest
from moto.server import ThreadedMotoServer

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service.loadtest import wait_healthy  # noqa: E402
from service_support import DATA, Server, free_port, missing  # noqa: E402

from service.settings import Settings  # noqa: E402
from service.store_s3 import parse_url  # noqa: E402

BUCKET = "voxcast-test"
PREFIX = "replicas"
FRAME = {"resolution": 32, "width": 48, "height": 36, "structure": "k3tree"}
AWS = {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test", "AWS_DEFAULT_REGION": "us-east-1"}


@pytest.mark.parametrize("url", ["bucket/prefix", "s3://", "s3:///prefix", "file:///data"])
def test_voxcast_store_must_be_an_s3_url(url, monkeypatch):
    monkeypatch.setenv("VOXCAST_STORE", url)
    with pytest.raises(ValueError, match="s3://bucket/prefix"):
        Settings()


def test_an_s3_url_names_a_bucket_and_a_prefix():
    assert parse_url("s3://b") == ("b", "")
    assert parse_url("s3://b/") == ("b", "")
    assert parse_url("s3://b/one/two/") == ("b", "one/two/")


class S3Endpoint:
    def __init__(self):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self._server: ThreadedMotoServer | None = None

    def start(self) -> None:
        self._server = ThreadedMotoServer(ip_address="127.0.0.1", port=self.port, verbose=False)
        self._server.start()

    def stop(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None


@pytest.fixture(scope="module")
def s3():
    endpoint = S3Endpoint()
    endpoint.start()
    client = boto3.client("s3", endpoint_url=endpoint.url, **{k.lower(): v for k, v in AWS.items()
                                                              if k != "AWS_DEFAULT_REGION"},
                          region_name=AWS["AWS_DEFAULT_REGION"])
    client.create_bucket(Bucket=BUCKET)
    endpoint.client = client
    yield endpoint
    endpoint.stop()


def _replica(tmp: Path, name: str, s3: S3Endpoint) -> Server:
    env = {"VOXCAST_STORE": f"s3://{BUCKET}/{PREFIX}", "AWS_ENDPOINT_URL": s3.url, "VOXCAST_WARMUP": "false", **AWS}
    return Server(tmp / name / "data", tmp / f"{name}.log", env=env)


@pytest.fixture(scope="module")
def replicas(s3, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replicas")
    a, b = _replica(tmp, "a", s3), _replica(tmp, "b", s3)
    threads = [threading.Thread(target=srv.start) for srv in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(150)
    assert a.alive() and b.alive(), a.log() + b.log()
    yield a, b
    for srv in (a, b):
        srv.stop()


def _unique_stl(tag: str) -> bytes:
    """The spider with its 80-byte binary STL header rewritten: the same mesh, other bytes, a fresh id."""
    body = (DATA / "Spider_binary.stl").read_bytes()
    return tag.encode().ljust(80, b" ")[:80] + body[80:]


def _upload(url: str, body: bytes) -> httpx.Response:
    return httpx.post(url + "/meshes", content=body, headers={"Content-Type": "model/stl"}, timeout=120)


def _frame(url: str, mid: str) -> httpx.Response:
    return httpx.get(f"{url}/meshes/{mid}/frame", params=FRAME, timeout=300)


def test_a_grid_voxelized_by_one_replica_is_read_by_the_other(replicas):
    a, b = replicas
    r = _upload(a.url, _unique_stl("read-by-b"))
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    fa = _frame(a.url, mid)
    assert fa.status_code == 200, fa.text
    assert fa.headers["X-Grid-Source"] == "voxelized"
    fb = _frame(b.url, mid)
    assert fb.status_code == 200, fb.text
    assert fb.headers["X-Grid-Source"] == "store"
    assert fb.content == fa.content
    assert [m["id"] for m in httpx.get(b.url + "/meshes").json() if not m["builtin"]].count(mid) == 1


def test_the_same_upload_to_both_at_once_is_created_once(replicas):
    a, b = replicas
    body = _unique_stl("at-once")
    start = threading.Barrier(2)
    answers: list[httpx.Response] = []

    def send(url: str) -> None:
        start.wait(10)
        answers.append(_upload(url, body))

    threads = [threading.Thread(target=send, args=(srv.url,)) for srv in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert sorted(r.status_code for r in answers) == [200, 201], [r.text for r in answers]
    assert len({r.json()["id"] for r in answers}) == 1


def test_a_delete_through_one_replica_is_honoured_by_the_other_within_a_second(replicas):
    a, b = replicas
    mid = _upload(a.url, _unique_stl("deleted")).json()["id"]
    assert _frame(a.url, mid).status_code == 200  # A has its metadata, grid and structure in memory
    assert httpx.get(f"{a.url}/meshes/{mid}").status_code == 200
    assert httpx.delete(f"{b.url}/meshes/{mid}").status_code == 204
    deleted = time.monotonic()
    while True:
        got = httpx.get(f"{a.url}/meshes/{mid}/frame", params=FRAME).status_code
        if got == 404 or time.monotonic() - deleted > 1.0:
            break
        time.sleep(0.02)
    assert got == 404, f"replica A still served the deleted mesh {time.monotonic() - deleted:.2f} s later"
    assert httpx.get(f"{a.url}/meshes/{mid}").status_code == 404


def test_a_replica_killed_mid_upload_leaves_nothing_visible(replicas, s3):
    a, b = replicas
    body = _unique_stl("killed")
    sent_half = threading.Event()

    def slow_body():
        yield body[: len(body) // 2]
        sent_half.set()
        time.sleep(30)  # A is killed meanwhile
        yield body[len(body) // 2:]

    def send() -> None:
        try:
            httpx.post(a.url + "/meshes", content=slow_body(), headers={"Content-Type": "model/stl"}, timeout=40)
        except httpx.HTTPError:
            pass

    t = threading.Thread(target=send, daemon=True)
    t.start()
    assert sent_half.wait(30)
    time.sleep(0.3)  # the half reaches A's temp file
    a.kill()
    try:
        mid = hashlib.sha256(body).hexdigest()[:16]
        assert httpx.get(f"{b.url}/meshes/{mid}").status_code == 404
        assert mid not in [m["id"] for m in httpx.get(b.url + "/meshes").json()]
        keys = [o["Key"] for o in s3.client.list_objects_v2(Bucket=BUCKET, Prefix=PREFIX).get("Contents", [])]
        assert not [k for k in keys if mid in k], keys  # neither its blob (the full sha256) nor its metadata
    finally:
        a.start()


def test_the_store_s_outage_gives_503_and_the_service_recovers(replicas, s3):
    a, b = replicas
    mid = _upload(a.url, _unique_stl("outage")).json()["id"]
    s3.stop()
    try:
        time.sleep(0.3)  # past the replicas' revalidation of the metadata they hold
        for url in (a.url, b.url):
            r = httpx.get(f"{url}/meshes/{mid}/frame", params=FRAME, timeout=30)
            assert r.status_code == 503, r.text
            assert r.json()["detail"].startswith("store unavailable: "), r.text
        r = _upload(b.url, _unique_stl("during outage"))
        assert r.status_code == 503 and "store unavailable" in r.json()["detail"], r.text
    finally:
        s3.start()
    for url in (a.url, b.url):
        r = _frame(url, mid)
        assert r.status_code == 200, r.text


NGINX = shutil.which("nginx") or ("/usr/sbin/nginx" if Path("/usr/sbin/nginx").exists() else None)


def test_through_nginx_every_replica_answers_the_same_bytes(replicas, tmp_path):
    if NGINX is None:
        missing("Debian's nginx", "apt-get install --no-install-recommends nginx")
    a, b = replicas
    port = free_port()
    conf = tmp_path / "nginx.conf"
    conf.write_text(f"""
daemon off;
worker_processes 1;
pid {tmp_path}/nginx.pid;
error_log {tmp_path}/error.log warn;
events {{ worker_connections 64; }}
http {{
    access_log off;
    client_body_temp_path {tmp_path}/body;
    proxy_temp_path {tmp_path}/proxy;
    fastcgi_temp_path {tmp_path}/fastcgi;
    uwsgi_temp_path {tmp_path}/uwsgi;
    scgi_temp_path {tmp_path}/scgi;
    upstream voxcast {{ server 127.0.0.1:{a.port}; server 127.0.0.1:{b.port}; }}
    server {{
        listen 127.0.0.1:{port};
        client_max_body_size 64m;
        # Streamed both ways, as the service streams uploads: no temp files for nginx's
        # worker (nobody, when the tests run as root) to write in this private folder.
        proxy_request_buffering off;
        proxy_buffering off;
        location / {{ proxy_pass http://voxcast; add_header X-Upstream $upstream_addr always; }}
    }}
}}
""")
    proc = subprocess.Popen([NGINX, "-p", str(tmp_path), "-c", str(conf)], stderr=subprocess.PIPE)
    try:
        url = f"http://127.0.0.1:{port}"
        assert wait_healthy(url, proc, 10), (tmp_path / "error.log").read_text()
        r = _upload(url, _unique_stl("nginx"))
        assert r.status_code == 201, r.text + (tmp_path / "error.log").read_text()
        frames = [_frame(url, r.json()["id"]) for _ in range(4)]
        assert all(f.status_code == 200 for f in frames), [f.text for f in frames]
        assert {f.headers["X-Upstream"] for f in frames} == {f"127.0.0.1:{a.port}", f"127.0.0.1:{b.port}"}
        assert len({f.content for f in frames}) == 1
    finally:
        proc.terminate()
        proc.wait(10)
