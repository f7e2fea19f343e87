"""``voxcast stats``, ``voxcast voxelize`` and ``voxcast serve``."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import httpx
import numpy as np

import engine
from voxcast.cli import main
from voxcast.progress import step

from cli_support import RESOLUTION, ROOT, SMALL


def test_stats_is_json_with_the_three_structures(capsys, teapot_grid):
    assert main(["stats", "teapot", *SMALL]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["voxels"] == len(teapot_grid) and report["resolution"] == RESOLUTION
    assert set(report["structures"]) == set(engine.KINDS)
    for kind, stats in report["structures"].items():
        assert stats == {**stats, **engine.build(teapot_grid, kind).stats(), "build_seconds": stats["build_seconds"]}
        jumps = stats["jumps"]
        assert jumps["rays"] == 48 * 36 and jumps["mean"] > 0 and 0 < jumps["hit_ratio"] < jumps["p"] <= 1
    # the trees skip empty space the dense array walks voxel by voxel
    means = {k: s["jumps"]["mean"] for k, s in report["structures"].items()}
    assert means["octree"] == means["k3tree"] < means["array"]


def test_stats_of_one_structure(capsys):
    assert main(["stats", "teapot", *SMALL, "--structure", "octree"]) == 0
    assert list(json.loads(capsys.readouterr().out)["structures"]) == ["octree"]


def test_voxelize_writes_the_engines_grid(tmp_path, teapot_grid):
    out = tmp_path / "grid"  # no extension: written where asked, not to grid.npz
    assert main(["voxelize", "teapot", "-r", str(RESOLUTION), "-o", str(out)]) == 0
    grid = engine.VoxelGrid.load(out)
    assert grid.resolution == teapot_grid.resolution and grid.voxel_size == teapot_grid.voxel_size
    for name in ("coords", "normals", "origin"):
        assert np.array_equal(getattr(grid, name), getattr(teapot_grid, name)), name


class FakeTerminal:
    def __init__(self):
        self.text = ""

    def isatty(self):
        return True

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_progress_only_for_slow_steps_on_a_terminal():
    slow, quick = FakeTerminal(), FakeTerminal()
    with step("voxelizing", stream=slow, after=0.01):
        time.sleep(0.2)
    with step("voxelizing", stream=quick, after=5.0):
        pass
    assert slow.text.startswith("voxcast: voxelizing ...") and slow.text.endswith(" s\n")
    assert quick.text == ""


def test_serve_answers_health_and_the_viewer(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "VOXCAST_DATA": str(tmp_path), "VOXCAST_WARMUP": "false"}
    proc = subprocess.Popen([sys.executable, "-m", "voxcast", "serve", "--port", str(port)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, proc.stderr.read().decode()
            try:
                health = httpx.get(url + "/health", timeout=2)
                break
            except httpx.HTTPError:
                assert time.monotonic() < deadline, "voxcast serve did not answer in 60 s"
                time.sleep(0.2)
        assert health.json()["status"] == "ok"
        assert "<title>voxcast" in httpx.get(url + "/", timeout=10).text
    finally:
        proc.terminate()
        proc.wait(timeout=15)
