"""The load test of ``make load`` (service.loadtest), small: its own loopback server, a fixed
number of requests and a time limit; it fails on a 5xx, an unexpected answer, or a lost or
corrupted upload. Its latency is not asserted (a timed test fails on a loaded machine): the
/health p99 limit is ``make load``'s, checked by :func:`test_the_latency_limit_fails_a_slow_health`."""

from __future__ import annotations

from service import loadtest


def test_small_load_run(tmp_path):
    out = tmp_path / "load.md"
    rc = loadtest.main(["--requests", "120", "--concurrency", "4", "--time-limit", "20", "--seed", "3",
                        "--out", str(out), "--no-latency-limit",
                        "--thumbnails", "2", "--thumbnail-size", "16", "--thumbnail-time-limit", "20",
                        "--deadline-frames", "3", "--deadline-clients", "1,2", "--deadline-time-limit", "20"])
    text = out.read_text()
    assert rc == 0, text
    assert "**0**" in text and "**pass**" in text
    # the thumbnail phase, tiny here: each step answered as it must be (its X-Cache and ETag checked by the run)
    thumbnails = text.split("## Thumbnails")[1].split("## Deadlines")[0]
    rows = {line.split("|")[1].strip(): line.split("|")[-2].strip() for line in thumbnails.splitlines()
            if line.startswith("| ") and "requests" not in line}
    assert rows == {"cold": "200: 2", "structure cached": "200: 2", "If-None-Match": "304: 2"}, rows
    # the deadline phase, tiny here: every frame a 200 with its deadline headers (checked by the run), a row
    # per count of clients with the frames it asked for, and the histogram's rows counting them all
    deadlines = text.split("## Deadlines")[1]
    rows = [line.split("|")[1:-1] for line in deadlines.splitlines() if line.startswith("| ") and "clients" not in line]
    assert [(r[0].strip(), r[1].strip()) for r in rows[:2]] == [("1", "3"), ("2", "3")], rows
    assert [sum(int(c) for c in r[1:]) for r in rows[2:4]] == [3, 3], rows
    # and the server's parts of a frame (queue, render, encode, rest, budget), a row per count of clients
    assert [(r[0].strip(), len(r)) for r in rows[4:]] == [("1", 6), ("2", 6)], rows


def test_the_latency_limit_fails_a_slow_health():
    """``make load``'s /health p99 limit, without a server: a report with a tenth of its health checks slow
    fails, one without the limit does not (what the suite's run above relies on)."""
    load = loadtest.Load("http://127.0.0.1:9", requests=1, concurrency=1, time_limit=1.0, seed=0)  # never run
    load.results.times["GET /health"] = [1.0] * 90 + [loadtest.HEALTH_P99_MS * 3] * 10
    load.results.statuses["GET /health"] = {200: 100}
    settings = {"concurrency": 1, "seed": 0, "requests": 1, "time_limit": 1.0}
    _, failures = loadtest.report(load, 1.0, [], {**settings, "health_p99_ms": loadtest.HEALTH_P99_MS})
    assert any("/health p99" in f for f in failures)
    _, failures = loadtest.report(load, 1.0, [], {**settings, "health_p99_ms": None})
    assert failures == []


def test_the_deadline_clients_connect_again_when_the_server_closed_the_connection():
    """The deadline phase's keep-alive ``http.client`` connections (``loadtest._get``): a server
    that closes a connection between two requests without saying so (as uvicorn does after its
    keep-alive timeout) costs the client one new connection, not the request."""
    import http.client
    import http.server
    import threading

    class ClosesSilently(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Length", "2")
            self.end_headers()
            self.wfile.write(b"ok")
            self.close_connection = True  # no "Connection: close": the client expects to reuse it

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), ClosesSilently)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        c = http.client.HTTPConnection("127.0.0.1", server.server_address[1], timeout=10)
        bodies = [loadtest._get(c, "/", {})[1] for _ in range(3)]
        c.close()
    finally:
        server.shutdown()
        server.server_close()
    assert bodies == [b"ok"] * 3
