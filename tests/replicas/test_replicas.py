"""Two replicas that share nothing but an S3 store, with real parts on loopback only.

moto's server mode is the S3 endpoint (in this process, on 127.0.0.1: stopping it and
starting it again keeps its objects, as a real store's outage would), two uvicorn
replicas each with its own empty data directory, and Debian's nginx in front of them
where it is installed. Every wait is bounded, and waits on a condition, not a guessed time.
Every server keeps its port for the whole module (``service_support.HeldPort``): one
restarted on it never races another process for it.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import boto3
import httpx
import numpy as np
import pytest
from moto.core import DEFAULT_ACCOUNT_ID
from moto.moto_server.werkzeug_app import DomainDispatcherApplication, MotoRequestHandler, create_backend_app
from moto.s3.models import s3_backends
from werkzeug.serving import ThreadedWSGIServer

import engine

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service.loadtest import wait_healthy  # noqa: E402
from service_support import DATA, MODELS, HeldPort, Server, missing  # noqa: E402

from service.settings import Settings  # noqa: E402
from service.store_s3 import S3Store, parse_url  # noqa: E402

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
    """moto's S3 app served by werkzeug (as moto's ThreadedMotoServer does, which binds its port
    anew at each start) on a listening socket of this module's held port. Werkzeug closes every
    connection after its answer, so a stopped endpoint leaves none open to answer a replica."""

    def __init__(self):
        self._port = HeldPort()
        self.port = self._port.port
        self.url = f"http://127.0.0.1:{self.port}"
        self._server: ThreadedWSGIServer | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        listener = self._port.listener()
        try:  # werkzeug keeps a duplicate of the descriptor
            self._server = ThreadedWSGIServer("127.0.0.1", self.port, DomainDispatcherApplication(create_backend_app),
                                              MotoRequestHandler, fd=listener.fileno())
        finally:
            listener.close()
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Down: its accept loop ends and closes the listening socket; connections are refused."""
        if self._server is None:
            return
        self._server.shutdown()
        self._thread.join(30)
        self._server = None

    def close(self) -> None:
        self.stop()
        self._port.close()

    def keys(self, bucket: str = BUCKET, prefix: str = PREFIX) -> list[str]:
        pages = self.client.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix)
        return [o["Key"] for page in pages for o in page.get("Contents", [])]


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
    endpoint.close()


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


def _poll(send: Callable[[], httpx.Response], done: Callable[[httpx.Response], bool], since: float,
          within: float) -> httpx.Response:
    """Send until an answer is ``done``, or until a request sent more than ``within`` seconds
    after ``since`` (``time.monotonic()``) has been answered: that answer is returned, and the
    caller's assertion on it holds however slow the machine (each request is judged by when it
    was sent, which is before the server read it)."""
    while True:
        sent = time.monotonic()
        r = send()
        if done(r) or sent - since > within:
            return r
        time.sleep(0.02)  # the poll's interval, not a guess at when it is done


def _bucket_objects(s3: S3Endpoint, mid: str) -> list[str]:
    """The bucket's keys that belong to an upload: its blob (the full sha256, which starts with
    the id), its metadata and its grids (under the content key, the id again)."""
    return [k for k in s3.keys() if mid in k]


def _grid_key(mid: str, resolution: int) -> str:
    return f"{PREFIX}/grids/engine-{engine.__version__}/{mid}/r{resolution}.v2.npz"


def test_a_delete_through_one_replica_is_honoured_by_the_other_within_a_second(replicas, s3):
    a, b = replicas
    body = _unique_stl("deleted")
    mid = _upload(a.url, body).json()["id"]
    assert _frame(a.url, mid).status_code == 200  # A has its metadata, grid and structure in memory
    assert httpx.get(f"{a.url}/meshes/{mid}").status_code == 200
    sha = hashlib.sha256(body).hexdigest()
    stored = {f"{PREFIX}/blobs/{sha}", f"{PREFIX}/meshes/{mid}.json", _grid_key(mid, FRAME["resolution"])}
    assert set(_bucket_objects(s3, mid)) == stored  # what the delete has to remove
    # A's listing reads every mesh's metadata afresh: the delete comes just after A's last look
    # at it, with A's whole span of trust in what it read still to run
    assert mid in [m["id"] for m in httpx.get(a.url + "/meshes").json()]
    assert httpx.delete(f"{b.url}/meshes/{mid}").status_code == 204
    deleted = time.monotonic()
    # the blob and the grids go with the metadata: no orphan left for the bucket's owner to pay for
    assert _bucket_objects(s3, mid) == []
    r = _poll(lambda: httpx.get(f"{a.url}/meshes/{mid}/frame", params=FRAME), lambda r: r.status_code == 404,
              since=deleted, within=1.0)
    assert r.status_code == 404, "replica A still served the deleted mesh to a request sent 1 s after the delete"
    assert httpx.get(f"{a.url}/meshes/{mid}").status_code == 404
    assert _bucket_objects(s3, mid) == []  # and A, asked meanwhile, wrote nothing back


def test_a_replica_killed_mid_upload_leaves_nothing_visible(replicas, s3):
    a, b = replicas
    mesh = (MODELS / "bunny.stl").read_bytes()  # 0.8 MB: the half sent is far more than a write buffer
    body = b"killed".ljust(80, b" ") + mesh[80:]
    half = len(body) // 2
    release = threading.Event()
    outcome: list[object] = []

    def stalled_body():
        yield body[:half]
        release.wait(60)  # the rest only once A is dead
        yield body[half:]

    def send() -> None:
        try:
            outcome.append(httpx.post(a.url + "/meshes", content=stalled_body(),
                                      headers={"Content-Type": "model/stl"}, timeout=60))
        except httpx.HTTPError as e:
            outcome.append(e)

    tmp = a.data_dir / "tmp"

    def received() -> int:
        return max((p.stat().st_size for p in tmp.glob("upload-*")), default=0) if tmp.is_dir() else 0

    t = threading.Thread(target=send, daemon=True)
    t.start()
    try:
        deadline = time.monotonic() + 30
        # A's temp file holds the first half (but for its write buffer): the upload is in flight,
        # and cannot be finished, its second half not being sent yet
        while received() < half - 64 * 1024 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert received() >= half - 64 * 1024, (received(), half, a.log())
        a.kill()
    finally:
        release.set()
    t.join(60)
    try:
        assert outcome and isinstance(outcome[0], httpx.HTTPError), outcome  # A never answered it
        assert received() >= half - 64 * 1024  # killed with the upload in flight: its temp file not even removed
        mid = hashlib.sha256(body).hexdigest()[:16]
        assert httpx.get(f"{b.url}/meshes/{mid}").status_code == 404
        assert mid not in [m["id"] for m in httpx.get(b.url + "/meshes").json()]
        keys = s3.keys()
        assert not [k for k in keys if mid in k], keys  # neither its blob (the full sha256) nor its metadata
    finally:
        a.start()


def _unavailable(r: httpx.Response) -> None:
    assert r.status_code == 503, r.text
    assert r.json()["detail"].startswith("store unavailable: "), r.text
    assert r.headers.get("Retry-After") == "1", r.headers  # a client is told when to try again


def test_the_store_s_outage_gives_503_and_the_service_recovers(replicas, s3):
    a, b = replicas
    mid = _upload(a.url, _unique_stl("outage")).json()["id"]
    for url in (a.url, b.url):  # a listing reads every mesh's metadata afresh: both hold it, just read
        assert mid in [m["id"] for m in httpx.get(url + "/meshes").json()]
    s3.stop()
    stopped = time.monotonic()
    try:
        for url in (a.url, b.url):
            # a replica trusts the metadata it read REVALIDATE_S (0.25 s), then asks the store again
            r = _poll(lambda: httpx.get(f"{url}/meshes/{mid}", timeout=30), lambda r: r.status_code != 200,
                      since=stopped, within=1.0)
            _unavailable(r)
            _unavailable(httpx.get(f"{url}/meshes/{mid}/frame", params=FRAME, timeout=30))
        _unavailable(_upload(b.url, _unique_stl("during outage")))
    finally:
        s3.start()
    for url in (a.url, b.url):
        r = _frame(url, mid)
        assert r.status_code == 200, r.text


def test_a_damaged_grid_object_is_voxelized_again_and_replaced(replicas, s3):
    a, b = replicas
    mid = _upload(a.url, _unique_stl("damaged grid")).json()["id"]
    fa = _frame(a.url, mid)
    assert fa.status_code == 200 and fa.headers["X-Grid-Source"] == "voxelized", fa.text
    key = _grid_key(mid, FRAME["resolution"])
    good = s3.client.get_object(Bucket=BUCKET, Key=key)["Body"].read()
    # cut short, as a broken disk or a bad copy leaves it; its metadata (voxelize-ms) kept
    s3.client.put_object(Bucket=BUCKET, Key=key, Body=good[: len(good) // 2], Metadata={"voxelize-ms": "1.0"})
    fb = _frame(b.url, mid)  # B has nothing of this mesh in memory: it reads the store's grid
    assert fb.status_code == 200, fb.text
    assert fb.headers["X-Grid-Source"] == "voxelized"
    assert fb.content == fa.content
    repaired = engine.VoxelGrid.load(io.BytesIO(s3.client.get_object(Bucket=BUCKET, Key=key)["Body"].read()))
    original = engine.VoxelGrid.load(io.BytesIO(good))
    assert np.array_equal(repaired.coords, original.coords) and np.array_equal(repaired.normals, original.normals)


def test_the_mesh_listing_reads_every_page_past_1000_objects(s3, tmp_path):
    """S3 answers a listing 1,000 keys a page at most: the store follows the continuation
    token to the end. The objects are put in moto's backend directly (its API is this
    process's): a thousand PUTs over HTTP would cost a minute on a 2-core machine."""
    bucket = "voxcast-listing"
    s3.client.create_bucket(Bucket=bucket)
    backend = s3_backends[DEFAULT_ACCOUNT_ID]["global"]
    ids = sorted(f"{i:016x}" for i in range(1005))
    for mid in ids:
        backend.put_object(bucket, f"many/meshes/{mid}.json", b"{}")
    backend.put_object(bucket, "many/meshes/notes.txt", b"")  # not metadata
    backend.put_object(bucket, "other/meshes/0123456789abcdef.json", b"{}")  # another prefix

    pages: list[tuple[int, bool]] = []

    class Counting:  # the bucket's client, counting the pages it is answered
        def __getattr__(self, name):
            return getattr(s3.client, name)

        def list_objects_v2(self, **kw):
            page = s3.client.list_objects_v2(**kw)
            pages.append((len(page.get("Contents", [])), bool(page.get("IsTruncated"))))
            return page

    store = S3Store(f"s3://{bucket}/many", tmp_path / "data", MODELS, 1 << 20, client=Counting())
    assert sorted(store._upload_ids()) == ids
    assert pages == [(1000, True), (6, False)]  # the listing did need its second page


NGINX = shutil.which("nginx") or ("/usr/sbin/nginx" if Path("/usr/sbin/nginx").exists() else None)



def _start_nginx(tmp_path, replicas, port: int, location: str, top: str = "", http: str = ""):
    """nginx in the foreground on 127.0.0.1:``port`` (reuseport: beside the test's HeldPort)
    before the replicas, its files in ``tmp_path``; ``location``: the server block's body after
    its listen and body-size lines, ``top`` and ``http``: lines of the main and http contexts."""
    a, b = replicas
    conf = tmp_path / "nginx.conf"
    conf.write_text(f"""
daemon off;
{top}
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
    {http}
    upstream voxcast {{ server 127.0.0.1:{a.port}; server 127.0.0.1:{b.port}; }}
    server {{
        listen 127.0.0.1:{port} reuseport;
        client_max_body_size 64m;{location}
    }}
}}
""")
    return subprocess.Popen([NGINX, "-p", str(tmp_path), "-c", str(conf)], stderr=subprocess.PIPE)

def test_through_nginx_every_replica_answers_the_same_bytes(replicas, tmp_path):
    if NGINX is None:
        missing("Debian's nginx", "apt-get install --no-install-recommends nginx")
    a, b = replicas
    held = HeldPort()  # nginx binds it beside the holder (reuseport): no window for another process
    port = held.port
    proc = _start_nginx(tmp_path, replicas, port, f"""
        # Streamed both ways, as the service streams uploads: no temp files for nginx's
        # worker (nobody, when the tests run as root) to write in this private folder.
        proxy_request_buffering off;
        proxy_buffering off;
        location / {{ proxy_pass http://voxcast; add_header X-Upstream $upstream_addr always; }}""")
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
        held.close()


def test_behind_nginx_s_proxy_cache_a_frame_is_served_from_the_cache(replicas, tmp_path):
    """The frames' Cache-Control and ETag as a real HTTP cache reads them: the second GET is a HIT
    that neither replica rendered, a conditional GET is answered 304 by the cache, and errors
    (no-store) are never cached."""
    if NGINX is None:
        missing("Debian's nginx", "apt-get install --no-install-recommends nginx")
    a, b = replicas
    held = HeldPort()
    port = held.port
    # the cache's files are written by the worker: as root (the tests' user in CI) it must stay
    # root, for nobody cannot reach the test's private folder
    user = "user root;" if os.geteuid() == 0 else ""
    cache = (f"proxy_cache_path {tmp_path}/cache levels=1:2 keys_zone=frames:1m max_size=32m inactive=10m "
             "use_temp_path=off;")
    proc = _start_nginx(tmp_path, replicas, port, """
        proxy_request_buffering off;
        location / {
            proxy_pass http://voxcast;
            proxy_cache frames;  # what the upstream's Cache-Control allows, nothing else
            add_header X-Cache-Status $upstream_cache_status always;
            add_header X-Upstream $upstream_addr always;
        }""", top=user, http=cache)

    def rendered() -> int:
        return sum(httpx.get(s.url + "/health", timeout=30).json()["frames_rendered"] for s in (a, b))

    try:
        url = f"http://127.0.0.1:{port}"
        assert wait_healthy(url, proc, 10), (tmp_path / "error.log").read_text()
        r = _upload(url, _unique_stl("nginx-cache"))
        assert r.status_code == 201, r.text + (tmp_path / "error.log").read_text()
        mid = r.json()["id"]
        first = _frame(url, mid)
        assert first.status_code == 200, first.text
        assert first.headers["X-Cache-Status"] == "MISS"
        before = rendered()
        again = _frame(url, mid)
        assert again.headers["X-Cache-Status"] == "HIT", (tmp_path / "error.log").read_text()
        assert again.content == first.content and again.headers["ETag"] == first.headers["ETag"]
        conditional = httpx.get(f"{url}/meshes/{mid}/frame", params=FRAME, timeout=300,
                                headers={"If-None-Match": first.headers["ETag"]})
        assert conditional.status_code == 304 and conditional.headers["X-Cache-Status"] == "HIT"
        assert rendered() == before
        # a thumbnail and a turntable are cached by the same rule: a MISS rendered once, then HITs
        for path in ("thumbnail?size=16", "turntable?frames=2&size=16"):
            views = [httpx.get(f"{url}/meshes/{mid}/{path}", timeout=300) for _ in range(2)]
            assert [v.status_code for v in views] == [200, 200], views[0].text
            assert [v.headers["X-Cache-Status"] for v in views] == ["MISS", "HIT"], path
            assert views[1].content == views[0].content
        before = rendered()
        assert httpx.get(f"{url}/meshes/{mid}/thumbnail?size=16", timeout=60).headers["X-Cache-Status"] == "HIT"
        assert rendered() == before
        assert httpx.delete(f"{url}/meshes/{mid}", timeout=60).status_code in (200, 204)
        gone = [httpx.get(f"{url}/meshes/{mid}/frame", params={**FRAME, "width": 40}, timeout=60) for _ in range(2)]
        assert [g.status_code for g in gone] == [404, 404]
        assert [g.headers["X-Cache-Status"] for g in gone] == ["MISS", "MISS"]  # no-store: never cached
    finally:
        proc.terminate()
        proc.wait(10)
        held.close()
