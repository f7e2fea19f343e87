"""A bounded loopback load test: ``python -m service.loadtest`` (``make load``).

It starts its own uvicorn on 127.0.0.1 (a free port, a temporary data directory, a
token), sends a fixed number of requests from a few client threads, mixed and seeded
(uploads, first frames at several resolutions and structures, cached frames, stats,
deletes, and hostile inputs interleaved), while one more thread times ``/health``; it
stops at the request count or the time limit, whichever comes first. Then it checks every
upload that was not deleted is still there, byte for byte, and writes the throughput,
p50/p95/p99 per route and the counts of answers to a Markdown report.

A second phase, after the first, times thumbnails (``GET /meshes/{id}/thumbnail``) from as
many client threads: each uploads a fresh copy of the teapot (its own bytes, so its own
grid) and asks for its thumbnail three times: cold (the first for the mesh: voxelizing,
building and rendering), again (the grid and structure cached in the server; the frame,
which the server does not keep, rendered again) and with the ETag of the first
(``If-None-Match``: a 304, nothing rendered), a fixed number of meshes or a time limit.

A third phase times frames under a deadline (``Deadlines``): the viewer's default scene, a
shaded 640x480 frame of the bunny through the k3-tree at 256, with ``deadline_ms=100``, the
camera orbiting as while dragging, from 1, 2, 4 and 8 closed-loop clients in turn (keep-alive
``http.client`` connections: the lightest client, since they share the server's cores), a fixed
number of frames or a time limit for each; it reports the share of frames within the
deadline by the server's own measure (``X-Queue-Ms`` + ``X-Total-Ms``) and end to end, the
overshoot p99 (p99 latency over the deadline), the resolutions given and a histogram of
the latencies, against issue 29's targets (99 % within, overshoot p99 <= 1.2x).

It fails (exit status 1) on any 5xx, any answer a request did not expect, any lost or
corrupted upload, or ``/health`` p99 over 100 ms, or a deadline target missed (the latency
limits only without ``--no-latency-limit``).
"""

from __future__ import annotations

import argparse
import hashlib
import http.client
import json
import os
import random
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

import engine

ROOT = Path(__file__).resolve().parent.parent
HEALTH_P99_MS = 100.0
TOKEN = "load-test-token"
THUMBNAIL_MESH = ROOT / "models" / "teapot.stl"
#: the thumbnail phase's routes, in the order each client asks them of one fresh mesh
THUMBNAIL_ROUTES = ("cold", "structure cached", "If-None-Match")
RESOLUTIONS = (32, 64, 128)
#: the engine's structures and modes, read from it: one it adds is loaded (and warmed) too
STRUCTURES = tuple(engine.KINDS)
MODES = tuple(engine.MODES)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stl(tris: np.ndarray) -> bytes:
    rec = np.zeros(len(tris), dtype=[("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["v"] = tris
    return b"\0" * 80 + struct.pack("<I", len(tris)) + rec.tobytes()


def _random_mesh(rng: random.Random) -> bytes:
    """A small closed-ish random mesh: unique bytes for every upload."""
    n = rng.randint(20, 200)
    gen = np.random.default_rng(rng.getrandbits(32))
    return _stl(gen.random((n, 3, 3)).astype(np.float32))


#: (name, request kwargs, expected statuses): every hostile input of issue 10
HOSTILE = [
    ("slanted STL at 2048", None, {422}),
    ("64 KiB+ JSON frame body", None, {413}),
    ("PLY face index past the vertices", None, {422}),
    ("point light at 1e308", None, {422}),
    ("light direction 1e300,1e300,0", None, {200}),
    ("unknown mesh", None, {404}),
    ("no token", None, {401}),
]


def _hostile(name: str) -> tuple[str, str, dict]:
    frame = {"resolution": 32, "width": 32, "height": 32}
    if name == "slanted STL at 2048":
        return "POST", "/meshes", {"content": _stl(np.tile(np.array([[0, 0, 0], [1, 0, 1], [0, 1, 1]], np.float32),
                                                            (1000, 1, 1))),
                                   "headers": {"Content-Type": "model/stl"}, "then_frame": {"resolution": 2048}}
    if name == "64 KiB+ JSON frame body":
        return "POST", "/meshes/teapot/frame", {"content": json.dumps({"pad": "x" * 70_000}),
                                                "headers": {"Content-Type": "application/json"}}
    if name == "PLY face index past the vertices":
        ply = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
               b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
        return "POST", "/meshes", {"content": ply, "headers": {"Content-Type": "application/ply"}}
    if name == "point light at 1e308":
        return "GET", "/meshes/teapot/frame", {"params": {**frame, "point_light": "1e308,1e308,1e308"}}
    if name == "light direction 1e300,1e300,0":
        return "GET", "/meshes/teapot/frame", {"params": {**frame, "light": "1e300,1e300,0", "mode": "shaded"}}
    if name == "unknown mesh":
        return "GET", "/meshes/0123456789abcdef/frame", {"params": frame}
    return "GET", "/meshes", {"headers": {"Authorization": ""}}


@dataclass
class Results:
    times: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    statuses: dict[str, dict[int, int]] = field(default_factory=lambda: defaultdict(lambda: defaultdict(int)))
    unexpected: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, route: str, ms: float, r: httpx.Response, expected: set[int]) -> None:
        with self.lock:
            self.times[route].append(ms)
            self.statuses[route][r.status_code] += 1
            if r.status_code >= 500 or r.status_code not in expected:
                self.unexpected.append(f"{route} {r.url.path}?{r.url.query.decode()}: {r.status_code} "
                                       f"(expected {sorted(expected)}) {r.text[:200]}")


class Load:
    def __init__(self, url: str, requests: int, concurrency: int, time_limit: float, seed: int):
        self.url, self.total, self.concurrency = url, requests, concurrency
        self.deadline = time.monotonic() + time_limit
        self.rng = random.Random(seed)
        self.results = Results()
        self.uploads: dict[str, bytes] = {}  # id -> bytes, of the uploads not deleted
        self.deleted: set[str] = set()
        self.seen: set[tuple] = set()  # (mesh, resolution, structure) frames already asked for
        self._lock = threading.Lock()
        self._left = requests
        self.stop_health = threading.Event()

    def _take(self) -> bool:
        with self._lock:
            if self._left <= 0 or time.monotonic() > self.deadline:
                return False
            self._left -= 1
            return True

    def _timed(self, c: httpx.Client, route: str, expected: set[int], method: str, url: str, **kw) -> httpx.Response:
        t0 = time.perf_counter()
        r = c.request(method, url, **kw)
        self.results.add(route, (time.perf_counter() - t0) * 1000.0, r, expected)
        return r

    def _one(self, c: httpx.Client, rng: random.Random) -> None:
        kind = rng.choices(["upload", "first", "cached", "stats", "delete", "hostile", "list"],
                           weights=[15, 25, 25, 10, 8, 12, 5])[0]
        with self._lock:
            ids = sorted(self.uploads)
        mesh = rng.choice(ids + ["teapot", "bunny"]) if kind in ("first", "cached", "stats") else None
        if kind == "upload":
            body = _random_mesh(rng)
            r = self._timed(c, "POST /meshes", {200, 201}, "POST", "/meshes", content=body,
                            headers={"Content-Type": "model/stl"})
            if r.status_code in (200, 201):
                with self._lock:
                    self.uploads[r.json()["id"]] = body
        elif kind in ("first", "cached"):
            with self._lock:
                seen = [s for s in self.seen if s[0] in ids or s[0] in ("teapot", "bunny")]
            if kind == "cached" and seen:
                mesh, res, structure = rng.choice(seen)
            else:
                res, structure = rng.choice(RESOLUTIONS), rng.choice(STRUCTURES)
            with self._lock:
                self.seen.add((mesh, res, structure))
            route = f"GET /meshes/{{id}}/frame ({kind})"
            # a mesh deleted meanwhile by another thread is a 404
            self._timed(c, route, {200, 404}, "GET", f"/meshes/{mesh}/frame",
                        params={"resolution": res, "structure": structure, "width": 96, "height": 64})
        elif kind == "stats":
            self._timed(c, "GET /meshes/{id}/stats", {200, 404}, "GET", f"/meshes/{mesh}/stats",
                        params={"resolution": 32, "width": 32, "height": 32})
        elif kind == "delete" and ids:
            victim = rng.choice(ids)
            with self._lock:
                self.uploads.pop(victim, None)
                self.deleted.add(victim)
            self._timed(c, "DELETE /meshes/{id}", {204, 404}, "DELETE", f"/meshes/{victim}")
        elif kind == "hostile":
            name, _, expected = rng.choice(HOSTILE)
            method, url, kw = _hostile(name)
            then = kw.pop("then_frame", None)
            if then is None:
                self._timed(c, f"hostile: {name}", expected, method, url, **kw)
            else:  # upload the hostile mesh (it is a valid mesh), then ask for the frame that is refused
                r = self._timed(c, "POST /meshes", {200, 201}, method, url, **kw)
                if r.status_code in (200, 201):
                    self._timed(c, f"hostile: {name}", expected, "GET", f"/meshes/{r.json()['id']}/frame",
                                params=then)
        else:
            self._timed(c, "GET /meshes", {200}, "GET", "/meshes")

    def _worker(self, index: int) -> None:
        rng = random.Random(self.rng.random() + index)
        with httpx.Client(base_url=self.url, timeout=120, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            while self._take():
                self._one(c, rng)

    def _health(self) -> None:
        with httpx.Client(base_url=self.url, timeout=10) as c:
            while not self.stop_health.wait(0.05):
                self._timed(c, "GET /health", {200}, "GET", "/health")

    def run(self) -> float:
        health = threading.Thread(target=self._health, daemon=True)
        workers = [threading.Thread(target=self._worker, args=(i,), daemon=True) for i in range(self.concurrency)]
        t0 = time.perf_counter()
        health.start()
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        elapsed = time.perf_counter() - t0
        self.stop_health.set()
        health.join()
        return elapsed

    def check_uploads(self) -> list[str]:
        """Every upload not deleted is still there with its bytes' hash: none lost or corrupted."""
        bad = []
        with httpx.Client(base_url=self.url, timeout=60, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            for mid, body in sorted(self.uploads.items()):
                r = c.get(f"/meshes/{mid}")
                if r.status_code != 200 or r.json()["sha256"] != hashlib.sha256(body).hexdigest():
                    bad.append(f"{mid}: {r.status_code}")
        return bad


class Thumbnails:
    """The thumbnail phase: ``count`` fresh uploads of the teapot (a unique 80-byte STL header
    each), shared by ``concurrency`` client threads; each mesh's thumbnail asked cold, again
    and with its ETag (``THUMBNAIL_ROUTES``). An answer whose status, ``X-Cache`` or ETag is
    not what its step expects is one of the run's failures."""

    def __init__(self, url: str, count: int, concurrency: int, size: int, time_limit: float, seed: int):
        self.url, self.concurrency, self.size = url, concurrency, size
        self.deadline = time.monotonic() + time_limit
        self.teapot = THUMBNAIL_MESH.read_bytes()
        self.seed = seed
        self.results = Results()
        self.uploads: dict[str, bytes] = {}
        self._left = count
        self._lock = threading.Lock()

    def _take(self) -> int | None:
        with self._lock:
            if self._left <= 0 or time.monotonic() > self.deadline:
                return None
            self._left -= 1
            return self._left

    def _timed(self, c: httpx.Client, route: str, expected: set[int], url: str, cache: str | None = None,
               **kw) -> httpx.Response:
        t0 = time.perf_counter()
        r = c.get(url, **kw)
        self.results.add(route, (time.perf_counter() - t0) * 1000.0, r, expected)
        if cache is not None and r.status_code == 200 and r.headers.get("x-cache") != cache:
            with self.results.lock:  # the step would be timed under the wrong name
                self.results.unexpected.append(f"{route} {url}: X-Cache {r.headers.get('x-cache')!r}, "
                                               f"expected {cache!r}")
        return r

    def _one(self, c: httpx.Client, n: int) -> None:
        body = f"voxcast load test thumbnail {self.seed} {n}".encode().ljust(80, b" ") + self.teapot[80:]
        r = c.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
        if r.status_code not in (200, 201):
            with self.results.lock:
                self.results.unexpected.append(f"thumbnail phase upload: {r.status_code} {r.text[:200]}")
            return
        mid = r.json()["id"]
        with self._lock:
            self.uploads[mid] = body
        url, params = f"/meshes/{mid}/thumbnail", {"size": self.size}
        cold, again, revalidated = (f"GET /meshes/{{id}}/thumbnail ({step})" for step in THUMBNAIL_ROUTES)
        first = self._timed(c, cold, {200}, url, cache="miss", params=params)
        second = self._timed(c, again, {200}, url, cache="hit", params=params)
        etag = first.headers.get("etag")
        if etag is None or second.headers.get("etag") != etag:
            with self.results.lock:
                self.results.unexpected.append(f"{url}: ETags {etag!r} then {second.headers.get('etag')!r}")
            return
        self._timed(c, revalidated, {304}, url, params=params, headers={"If-None-Match": etag})

    def _worker(self) -> None:
        with httpx.Client(base_url=self.url, timeout=300, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            while (n := self._take()) is not None:
                self._one(c, n)

    def run(self) -> float:
        workers = [threading.Thread(target=self._worker, daemon=True) for _ in range(self.concurrency)]
        t0 = time.perf_counter()
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        return time.perf_counter() - t0


#: the deadline phase: the viewer's default scene (its first mesh, the k3-tree at 256, a shaded
#: 640x480 frame, the headlight) asked under a deadline while the camera orbits, as while dragging
DEADLINE_MESH = "bunny"
DEADLINE_FRAME = {"width": 640, "height": 480, "resolution": 256, "structure": "k3tree", "mode": "shaded"}
DEADLINE_MS = 100
DEADLINE_CLIENTS = (1, 2, 4, 8)
#: the targets of issue 29: this share of frames within the deadline, overshoot p99 at most this
DEADLINE_SHARE = 0.99
DEADLINE_OVERSHOOT = 1.2
#: the histogram's buckets, as ratios of the deadline (the last one open)
DEADLINE_BUCKETS = (0.25, 0.5, 0.75, 1.0, 1.2, 1.5, 2.0)


def orbit_eye(bounds, angle: float) -> str:
    """The deadline phase's eye at ``angle`` around the mesh of ``bounds``, as a query value."""
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    centre, size = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    eye = centre + size * np.array([np.sin(angle), 0.35, np.cos(angle)])
    return ",".join(f"{v:.6g}" for v in eye)


@dataclass
class DeadlineFrame:
    clients: int
    status: int
    latency_ms: float         # the client's, end to end
    server_ms: float | None   # X-Queue-Ms + X-Total-Ms: the server's own measure
    met: str | None           # X-Deadline-Met
    resolution: int | None    # X-Resolution
    parts: tuple[float, ...] = ()  # X-Queue-Ms, X-Render-Ms, X-Encode-Ms, X-Total-Ms, X-Deadline-Budget-Ms


def _get(c: http.client.HTTPConnection, path: str, headers: dict) -> tuple[http.client.HTTPResponse, bytes]:
    """GET ``path`` on the keep-alive connection ``c``: (the response, its body). A connection the
    server closed meanwhile (its keep-alive timeout) is opened again once; a second failure raises."""
    def once():
        c.request("GET", path, headers=headers)
        r = c.getresponse()
        return r, r.read()

    try:
        return once()
    except (http.client.RemoteDisconnected, ConnectionResetError, BrokenPipeError):
        c.close()  # the next request connects again
        return once()


class Deadlines:
    """The deadline phase: for each count of ``clients`` closed-loop client threads, ``frames``
    frames of the viewer's default scene with ``deadline_ms``, each client orbiting the mesh
    (its own start angle, a few degrees a frame, seeded), at most ``time_limit`` seconds a count.
    One untimed frame without a deadline first, as the viewer's first full frame (it builds the
    structure at 256 and is the model's first measurement)."""

    def __init__(self, url: str, frames: int, clients: tuple[int, ...], deadline_ms: int, time_limit: float,
                 seed: int):
        self.url, self.frames, self.clients, self.deadline_ms = url, frames, clients, deadline_ms
        self.time_limit, self.seed = time_limit, seed
        self.results: list[DeadlineFrame] = []
        self.unexpected: list[str] = []
        self._lock = threading.Lock()

    def _client(self, c: http.client.HTTPConnection, clients: int, index: int, bounds, left: list,
                stop: float) -> None:
        rng = random.Random(self.seed * 1000 + clients * 10 + index)
        angle = rng.uniform(0, 2 * np.pi)
        auth = {"Authorization": f"Bearer {TOKEN}"}
        while True:
            with self._lock:
                if left[0] <= 0 or time.monotonic() > stop:
                    return
                left[0] -= 1
            angle += np.radians(rng.uniform(2, 6))
            params = {**DEADLINE_FRAME, "deadline_ms": self.deadline_ms, "eye": orbit_eye(bounds, angle)}
            path = f"/meshes/{DEADLINE_MESH}/frame?{urllib.parse.urlencode(params)}"
            t0 = time.perf_counter()
            try:
                r, body = _get(c, path, auth)
            except (http.client.HTTPException, OSError) as e:
                with self._lock:
                    self.unexpected.append(f"deadline phase: {type(e).__name__}: {e}")
                return
            ms = (time.perf_counter() - t0) * 1000.0
            h = r.headers
            server = (float(h["X-Queue-Ms"]) + float(h["X-Total-Ms"])) if "X-Queue-Ms" in h else None
            parts = ("X-Queue-Ms", "X-Render-Ms", "X-Encode-Ms", "X-Total-Ms", "X-Deadline-Budget-Ms")
            frame = DeadlineFrame(clients, r.status, ms, server, h.get("X-Deadline-Met"),
                                  int(h["X-Resolution"]) if "X-Resolution" in h else None,
                                  tuple(float(h[k]) for k in parts) if all(k in h for k in parts) else ())
            with self._lock:
                self.results.append(frame)
                if r.status != 200 or server is None:
                    self.unexpected.append(f"deadline phase: {r.status} {body[:200]!r}")
                elif frame.met != ("true" if server <= self.deadline_ms else "false"):  # never a false claim
                    self.unexpected.append(f"deadline phase: X-Deadline-Met {frame.met} for {server:.1f} ms")

    def run(self) -> float:
        t0 = time.perf_counter()
        auth = {"Authorization": f"Bearer {TOKEN}"}
        with httpx.Client(base_url=self.url, timeout=120, headers=auth) as c:
            bounds = c.get(f"/meshes/{DEADLINE_MESH}").json()["bounds"]
            c.get(f"/meshes/{DEADLINE_MESH}/frame", params=DEADLINE_FRAME)  # the viewer's first full frame
        for clients in self.clients:
            left, stop = [self.frames], time.monotonic() + self.time_limit
            # keep-alive connections of the standard library's client: the clients share the server's
            # two cores, and httpx's Python took 1.8-3.4 ms of CPU a frame there against 0.5-0.8 ms
            # (a viewer's browser, on its own machine, takes none of the server's)
            where = urllib.parse.urlsplit(self.url)
            conns = [http.client.HTTPConnection(where.hostname, where.port, timeout=120) for _ in range(clients)]
            threads = [threading.Thread(target=self._client, args=(conns[i], clients, i, bounds, left, stop),
                                        daemon=True) for i in range(clients)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            for conn in conns:
                conn.close()
        return time.perf_counter() - t0

    def summary(self, clients: int) -> dict:
        frames = [f for f in self.results if f.clients == clients and f.server_ms is not None]
        d = float(self.deadline_ms)
        lat = [f.latency_ms for f in frames]
        res = sorted({f.resolution for f in frames})
        return {
            "frames": len(frames),
            "server_within": sum(f.server_ms <= d for f in frames) / len(frames) if frames else float("nan"),
            "met_header": sum(f.met == "true" for f in frames) / len(frames) if frames else float("nan"),
            "e2e_within": sum(x <= d for x in lat) / len(lat) if lat else float("nan"),
            "p50": percentile(lat, 50), "p99": percentile(lat, 99),
            "server_p99": percentile([f.server_ms for f in frames], 99),
            "overshoot_p99": percentile(lat, 99) / d, "server_overshoot_p99": percentile(
                [f.server_ms for f in frames], 99) / d,
            "resolutions": {r: sum(f.resolution == r for f in frames) for r in res},
        }

    def failures(self) -> list[str]:
        """The targets missed, at any count of clients (the server's measure and the client's)."""
        out = []
        for n in self.clients:
            s = self.summary(n)
            if not s["frames"]:
                continue
            if s["server_within"] < DEADLINE_SHARE or s["e2e_within"] < DEADLINE_SHARE:
                out.append(f"deadline phase, {n} clients: {100 * s['server_within']:.1f} % (server) and "
                           f"{100 * s['e2e_within']:.1f} % (end to end) within {self.deadline_ms} ms, under "
                           f"{100 * DEADLINE_SHARE:.0f} %")
            if s["overshoot_p99"] > DEADLINE_OVERSHOOT:
                out.append(f"deadline phase, {n} clients: overshoot p99 {s['overshoot_p99']:.2f}x > "
                           f"{DEADLINE_OVERSHOOT}x")
        return out


def deadline_section(dl: Deadlines, elapsed: float) -> list[str]:
    d = dl.deadline_ms
    edges = [b * d for b in DEADLINE_BUCKETS]
    names = [f"<= {edges[0]:.0f}"] + [f"{a:.0f}-{b:.0f}" for a, b in zip(edges, edges[1:])] + [f"> {edges[-1]:.0f}"]
    lines = [
        "## Deadlines", "",
        f"The third phase ({elapsed:.1f} s): `GET /meshes/{DEADLINE_MESH}/frame` with `deadline_ms={d}`, the viewer's "
        f"default scene (the k3-tree at {DEADLINE_FRAME['resolution']}, shaded, headlight, "
        f"{DEADLINE_FRAME['width']}x{DEADLINE_FRAME['height']}), each client orbiting the mesh a few degrees a "
        "frame, closed loop, on a keep-alive connection of the standard library's `http.client` (the clients "
        "share the server's cores; httpx's Python cost 1.8-3.4 ms of CPU a frame there, `http.client` "
        f"0.5-0.8 ms); {dl.frames} frames (or {dl.time_limit:.0f} s) for each count of clients, after "
        "one untimed full frame without a deadline (the viewer's first: the structure at 256 built, the cost "
        "model's first measurement). *Server*: `X-Queue-Ms` + `X-Total-Ms`, the server's own measure from the "
        "request reaching the server's app (its wait for the event loop and for a render slot included) to "
        "the encoded answer; "
        "*end to end*: the client's, connection and transfer included. Overshoot p99: the p99 latency over "
        f"the deadline. Targets: {100 * DEADLINE_SHARE:.0f} % within, overshoot p99 <= {DEADLINE_OVERSHOOT}x. "
        "The admission's waits count against the deadline: the server chooses the level on the render thread "
        "with what the event loop, the parsing and the render-slot queue left of it, less what the frames "
        "waiting behind it for a slot need to keep theirs (`X-Deadline-Budget-Ms`), predicted under the renders "
        "in flight (a frame that waited past it gets the coarsest level, `X-Deadline-Met: false`; a full queue "
        "is still a 503).", "",
        "| clients | frames | within (server) | within (end to end) | p50 ms | p99 ms | overshoot p99 "
        "(server) | overshoot p99 (end to end) | resolutions given |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for n in dl.clients:
        s = dl.summary(n)
        res = ", ".join(f"{r}: {c}" for r, c in s["resolutions"].items())
        lines.append(f"| {n} | {s['frames']} | {100 * s['server_within']:.1f} % | {100 * s['e2e_within']:.1f} % | "
                     f"{s['p50']:.1f} | {s['p99']:.1f} | {s['server_overshoot_p99']:.2f}x | "
                     f"{s['overshoot_p99']:.2f}x | {res} |")
    lines += ["", "End-to-end latency, frames per bucket (ms):", "",
              "| clients | " + " | ".join(names) + " |", "|---:|" + "---:|" * len(names)]
    for n in dl.clients:
        lat = [f.latency_ms for f in dl.results if f.clients == n and f.server_ms is not None]
        counts = np.histogram(lat, bins=[0.0, *edges, float("inf")])[0] if lat else [0] * len(names)
        lines.append(f"| {n} | " + " | ".join(str(int(c)) for c in counts) + " |")
    lines += ["", "The server's parts of a frame, medians (ms): the wait before its render slot, the engine's "
              "render, the encoding, the rest of its time on the render thread (the plan, the camera, the "
              "headers), and the budget it was held to:", "",
              "| clients | queue | render | encode | rest | budget |", "|---:|---:|---:|---:|---:|---:|"]
    for n in dl.clients:
        parts = np.array([f.parts for f in dl.results if f.clients == n and len(f.parts) == 5])
        if len(parts):
            q, rd, en, tot, bud = np.median(parts, axis=0)
            rest = float(np.median(parts[:, 3] - parts[:, 1] - parts[:, 2]))
            lines.append(f"| {n} | {q:.1f} | {rd:.1f} | {en:.1f} | {rest:.1f} | {bud:.1f} |")
    fails = dl.failures()
    lines += ["", "Targets: " + ("**met**" if not fails else "**missed**: " + "; ".join(fails)), ""]
    return lines


def warm(url: str) -> None:
    """One small frame of every structure and mode, and stats, untimed: the server loads its
    kernels (compiled and cached on disk) before the timed run."""
    with httpx.Client(base_url=url, timeout=600, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        for structure in STRUCTURES:
            for mode in MODES:
                c.get("/meshes/teapot/frame", params={"resolution": 16, "width": 8, "height": 8,
                                                      "structure": structure, "mode": mode})
        c.get("/meshes/teapot/frame", params={"resolution": 16, "width": 8, "height": 8, "light": "1,1,0",
                                              "mode": "shaded", "ao": 2})
        c.get("/meshes/teapot/stats", params={"resolution": 16, "width": 8, "height": 8})
        c.get("/meshes/teapot/thumbnail", params={"size": 8})  # its transparent frame's coverage kernels


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (0..100, linear between samples) of ``values``; nan when empty."""
    return float(np.percentile(values, q)) if values else float("nan")


def _route_row(route: str, t: list[float], statuses: dict[int, int]) -> str:
    answers = ", ".join(f"{s}: {c}" for s, c in sorted(statuses.items()))
    return f"| {route} | {len(t)} | {percentile(t, 50):.1f} | {percentile(t, 95):.1f} | {percentile(t, 99):.1f} | {answers} |"


def thumbnail_section(thumbs: Thumbnails, elapsed: float) -> list[str]:
    res = thumbs.results
    routes = [f"GET /meshes/{{id}}/thumbnail ({step})" for step in THUMBNAIL_ROUTES]
    return [
        "## Thumbnails", "",
        f"The second phase: {thumbs.concurrency} client threads, {len(thumbs.uploads)} fresh uploads of the "
        f"teapot ({THUMBNAIL_MESH.stat().st_size:,} bytes of STL, each with its own header and so its own grid) "
        f"in {elapsed:.1f} s; for each, `GET /meshes/{{id}}/thumbnail?size={thumbs.size}` (iso, transparent, "
        f"k3tree at the grid resolution the size gives) three times, the threads' requests interleaved:",
        "",
        "- **cold**: the first for the mesh: reading it, voxelizing, building the k3-tree, rendering, encoding;",
        "- **structure cached**: the same URL again, no `If-None-Match`: the grid and the structure come from "
        "the server's cache (`X-Cache: hit`), the frame is rendered and encoded again (the server keeps no frames);",
        "- **If-None-Match**: the same URL with the first answer's ETag, as a browser or CDN revalidates: 304, "
        "nothing rendered.", "",
        "| thumbnail | requests | p50 ms | p95 ms | p99 ms | answers |",
        "|---|---:|---:|---:|---:|---|",
        *[_route_row(r.split("(")[1].rstrip(")"), res.times.get(r, []), res.statuses.get(r, {})) for r in routes],
        "",
    ]


def report(load: Load, elapsed: float, lost: list[str], settings: dict,
           thumbnails: tuple[Thumbnails, float] | None = None,
           deadlines: tuple[Deadlines, float] | None = None) -> tuple[str, list[str]]:
    res = load.results
    n = sum(len(v) for k, v in res.times.items() if k != "GET /health")
    health = res.times.get("GET /health", [])
    failures = list(res.unexpected) + (list(thumbnails[0].results.unexpected) if thumbnails else [])
    failures += [f"upload lost or corrupted: {x}" for x in lost]
    limit = settings.get("health_p99_ms", HEALTH_P99_MS)
    if limit is not None and percentile(health, 99) > limit:
        failures.append(f"/health p99 {percentile(health, 99):.1f} ms > {limit:.0f} ms")
    if deadlines is not None:
        failures += deadlines[0].unexpected
        if limit is not None:  # the latency targets, as the /health limit: not in a correctness run
            failures += deadlines[0].failures()
    five = sum(c for r in [res] + ([thumbnails[0].results] if thumbnails else [])
               for st in r.statuses.values() for s, c in st.items() if s >= 500)
    lines = [
        "# Load test", "",
        "`make load` (`python -m service.loadtest`): a loopback uvicorn started by the script, "
        f"{settings['concurrency']} client threads plus one timing `/health` every 50 ms, seed {settings['seed']}, "
        f"{settings['requests']} requests or {settings['time_limit']:.0f} s, whichever comes first, after an "
        "untimed warm-up (the server's own, waited for, then one small frame per structure and mode). "
        f"Machine: {os.cpu_count()} CPUs, "
        f"load average {settings.get('load_average', float('nan')):.1f} before the run (other work on them "
        "slows every figure here).", "",
        f"- requests: {n} in {elapsed:.1f} s, **{n / elapsed:.1f} requests/s** (besides {len(health)} health checks)",
        f"- 5xx: **{five}**; answers a request did not expect: **{len(res.unexpected)}**",
        f"- uploads checked after the run: {len(load.uploads)} kept, {len(load.deleted)} deleted, "
        f"**{len(lost)} lost or corrupted**",
        f"- `/health` p99: **{percentile(health, 99):.1f} ms** "
        + (f"(limit {limit:.0f} ms)" if limit is not None else "(no limit: a correctness run)"), "",
        "| route | requests | p50 ms | p95 ms | p99 ms | answers |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for route in sorted(res.times):
        lines.append(_route_row(route, res.times[route], res.statuses[route]))
    lines += [""]
    if thumbnails is not None:
        lines += thumbnail_section(*thumbnails)
    if deadlines is not None:
        lines += deadline_section(*deadlines)
    lines += ["Result: " + ("**pass**" if not failures else "**FAIL**: " + "; ".join(failures[:20])), ""]
    return "\n".join(lines), failures


def _other_sections(path: Path, text: str) -> str:
    """The "## " sections of the page that this run did not write (the replicas' measurements,
    bench/replicas_load.py), kept below its own."""
    if not path.exists():
        return ""
    old = path.read_text()
    at = old.find("\n## ")
    kept = [sec for sec in old[at + 1:].split("\n## ") if at >= 0 and sec.split("\n", 1)[0] not in text]
    return "".join("\n## " + sec.removeprefix("## ").rstrip() + "\n" for sec in kept)


def _poll_health(url: str, proc: subprocess.Popen, timeout: float, done, interval: float) -> bool:
    """Ask ``url``/health every ``interval`` seconds until ``done(response)`` (True), or ``proc``
    exits or ``timeout`` seconds pass (False); a failed request or an unreadable body is asked
    again."""
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            if done(httpx.get(url + "/health", timeout=2.0)):
                return True
        except (httpx.HTTPError, ValueError):
            pass
        time.sleep(interval)
    return False


def wait_healthy(url: str, proc: subprocess.Popen, timeout: float) -> bool:
    """Poll ``url``/health until it answers 200 (True), or ``proc`` exits or ``timeout`` seconds
    pass (False): how everything that starts a server on loopback waits for it."""
    return _poll_health(url, proc, timeout, lambda r: r.status_code == 200, 0.1)


def wait_warmed(url: str, proc: subprocess.Popen, timeout: float) -> bool:
    """Poll ``url``/health until its ``engine`` is no longer "warming" (True: "ready", or "cold"
    when the warm-up failed and each kernel loads at its first use), or ``proc`` exits or
    ``timeout`` seconds pass (False). A warm Numba cache: about 4 s; a cold one compiles."""
    return _poll_health(url, proc, timeout, lambda r: r.json().get("engine") != "warming", 0.2)


def floor_section(frames: int = 30, seed: int = 0) -> list[str]:
    """``--only floor``: the CPU time of the deadline phase's frame at each level, in this process
    (no server): the bunny voxelized at the phase's resolution once, each level coarsened from it
    and built as the service builds it, then ``frames`` orbiting 640x480 shaded frames a level
    with one Numba thread, each part timed with ``time.thread_time`` (the CPU of this thread
    alone, so other work on the machine does not count): the camera, the render (of which the
    primary rays, the engine's own wall split applied) and the PNG encoding. Medians."""
    import numba

    engine.retain_freed_memory()
    numba.set_num_threads(1)
    mesh = engine.load_mesh(ROOT / "models" / f"{DEADLINE_MESH}.stl")
    top = DEADLINE_FRAME["resolution"]
    grid = engine.voxelize(mesh, top, keep_pairs=True, contours=True)
    levels = [top >> s for s in range(top.bit_length()) if top >> s >= 16]
    structures = {r: engine.build(grid if r == top else grid.coarsen(r), DEADLINE_FRAME["structure"]).prepare_frames()
                  for r in levels}
    bounds = mesh.bounds
    rng = random.Random(seed)
    angles = [rng.uniform(0, 2 * np.pi) for _ in range(frames)]
    lines = ["## The deadline frame's floor", "",
             f"`python -m service.loadtest --only floor`: CPU ms of the deadline phase's frame ({DEADLINE_MESH}, "
             f"{DEADLINE_FRAME['structure']}, {DEADLINE_FRAME['width']}x{DEADLINE_FRAME['height']} shaded, headlight) "
             f"at each level, one Numba thread, `time.thread_time` (other work on the machine not counted), the "
             f"median of {frames} orbiting frames; load average {os.getloadavg()[0]:.1f}. Primary: the camera "
             "rays' setup, coarse pass and cast (the render's CPU times the engine's wall share of them); shading: "
             "the rest of the render. The service adds its Python (parsing, the plan, the headers) and the event "
             "loop's share of the GIL.", "",
             "| level | camera | primary rays | shading | PNG | total |", "|---:|---:|---:|---:|---:|---:|"]
    def camera(angle: float):
        eye = tuple(float(v) for v in orbit_eye(bounds, angle).split(","))
        return engine.Camera.framing_with(bounds, eye, width=DEADLINE_FRAME["width"], height=DEADLINE_FRAME["height"])

    for r in levels:
        s = structures[r]
        for a in angles[:3]:  # untimed: kernels loaded, the allocator warm
            engine.render(s, camera(a), DEADLINE_FRAME["mode"]).to_png()
        rows = []
        for a in angles:
            t0 = time.thread_time()
            cam = camera(a)
            t1 = time.thread_time()
            f = engine.render(s, cam, DEADLINE_FRAME["mode"])
            t2 = time.thread_time()
            f.to_png()
            t3 = time.thread_time()
            share = f.stats["primary_seconds"] / f.stats["seconds"] if f.stats["seconds"] > 0 else 0.0
            render = (t2 - t1) * 1000.0
            rows.append(((t1 - t0) * 1000.0, render * share, render * (1 - share), (t3 - t2) * 1000.0,
                         (t3 - t0) * 1000.0))
        m = np.median(np.array(rows), axis=0)
        lines.append(f"| {r} | " + " | ".join(f"{v:.1f}" for v in m) + " |")
    return lines + [""]


def _deadline_only(url: str, args: argparse.Namespace) -> int:
    """``--only deadline``: the deadline phase alone, its section printed (and written to ``--out``
    when given); the exit status as the whole run's would be for this phase."""
    dl = Deadlines(url, args.deadline_frames, tuple(int(n) for n in args.deadline_clients.split(",")),
                   args.deadline_ms, args.deadline_time_limit, args.seed)
    elapsed = dl.run()
    text = "\n".join(deadline_section(dl, elapsed) + [f"Load average before the run: {args.load_average:.1f}", ""])
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text)
    failures = dl.unexpected + (dl.failures() if args.health_p99_ms is not None else [])
    print("\n".join(dl.unexpected[:20]), file=sys.stderr)
    return 1 if failures else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=600)
    ap.add_argument("--concurrency", type=int, default=6)
    ap.add_argument("--time-limit", type=float, default=240.0, help="seconds")
    ap.add_argument("--seed", type=int, default=10)
    ap.add_argument("--out", type=Path, default=None, help="the report (default docs/load.md)")
    ap.add_argument("--thumbnails", type=int, default=60, help="fresh meshes of the thumbnail phase (0: none)")
    ap.add_argument("--thumbnail-size", type=int, default=256)
    ap.add_argument("--thumbnail-time-limit", type=float, default=180.0, help="seconds")
    ap.add_argument("--deadline-frames", type=int, default=300,
                    help="frames of the deadline phase for each count of clients (0: no phase)")
    ap.add_argument("--deadline-clients", default=",".join(map(str, DEADLINE_CLIENTS)),
                    help="the counts of concurrent clients, comma-separated")
    ap.add_argument("--deadline-ms", type=int, default=DEADLINE_MS)
    ap.add_argument("--deadline-time-limit", type=float, default=60.0, help="seconds for each count of clients")
    ap.add_argument("--only", choices=["deadline", "floor"], default=None,
                    help="run only this phase (after the warm-up) and print its section; written to --out only "
                         "when --out is given; floor: the deadline frame's CPU time per level, in this process, "
                         "no server")
    # the suite's run checks answers only: a latency limit is a benchmark's target, and a timed
    # assertion fails on a loaded machine (it did at 107 ms with other work on both cores)
    ap.add_argument("--no-latency-limit", dest="health_p99_ms", action="store_const", const=None,
                    default=HEALTH_P99_MS, help="do not fail on /health p99 (a correctness run)")
    args = ap.parse_args(argv)
    args.load_average = os.getloadavg()[0]  # the one-minute load before the server starts
    if args.only == "floor":
        text = "\n".join(floor_section())
        if args.out is not None:
            args.out.write_text(text)
        print(text)
        return 0
    port = _free_port()
    with tempfile.TemporaryDirectory(prefix="voxcast-load-") as tmp:
        env = {k: v for k, v in os.environ.items() if not k.startswith("VOXCAST_")}
        # the server's own warm-up, waited for (its kernel loading would hold the GIL during a
        # timed run): it loads the kernels as a deployed server does, and then freezes them out of
        # the garbage collector's way (service.app.freeze_long_lived); warm() then asks for one
        # frame of each kind, untimed
        env.update(VOXCAST_DATA=str(Path(tmp) / "data"), VOXCAST_TOKEN=TOKEN, VOXCAST_WARMUP="true",
                   PYTHONUNBUFFERED="1")
        log = open(Path(tmp) / "server.log", "wb")
        server = subprocess.Popen([sys.executable, "-m", "uvicorn", "service.app:app", "--host", "127.0.0.1",
                                   "--port", str(port), "--log-level", "warning"],
                                  cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{port}"
        try:
            if not (wait_healthy(url, server, 120) and wait_warmed(url, server, 900)):
                print((Path(tmp) / "server.log").read_text(errors="replace"), file=sys.stderr)
                return 1
            warm(url)
            if args.only == "deadline":
                return _deadline_only(url, args)
            load = Load(url, args.requests, args.concurrency, args.time_limit, args.seed)
            elapsed = load.run()
            thumbnails = None
            if args.thumbnails > 0:
                thumbs = Thumbnails(url, args.thumbnails, args.concurrency, args.thumbnail_size,
                                    args.thumbnail_time_limit, args.seed)
                thumbnails = (thumbs, thumbs.run())
                load.uploads.update(thumbs.uploads)  # checked with the rest
            deadlines = None
            if args.deadline_frames > 0:
                dl = Deadlines(url, args.deadline_frames, tuple(int(n) for n in args.deadline_clients.split(",")),
                               args.deadline_ms, args.deadline_time_limit, args.seed)
                deadlines = (dl, dl.run())
            lost = load.check_uploads()
        finally:
            server.terminate()
            server.wait(30)
            log.close()
        text, failures = report(load, elapsed, lost, vars(args), thumbnails, deadlines)
    args.out = args.out or ROOT / "docs" / "load.md"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + _other_sections(args.out, text))
    print(text)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
