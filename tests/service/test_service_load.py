"""The load test of ``make load`` (service.loadtest), small: its own loopback server, a fixed
number of requests and a time limit; it fails on a 5xx, an unexpected answer, a lost or
corrupted upload or /health p99 over 100 ms."""

from __future__ import annotations

from service import loadtest


def test_small_load_run(tmp_path):
    out = tmp_path / "load.md"
    rc = loadtest.main(["--requests", "120", "--concurrency", "4", "--time-limit", "20", "--seed", "3",
                        "--out", str(out)])
    text = out.read_text()
    assert rc == 0, text
    assert "**0**" in text and "**pass**" in text
