"""Session fixtures of the container tests: podman set up for this machine, and the images.

Only tests/docker uses podman, so ``pytest tests/docker`` (or ``--deselect``/``-k``) selects
them. The first run on a machine builds the images (minutes); later runs reuse them.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from docker_support import MEASURED, Podman, require_tools  # noqa: E402


@pytest.fixture(scope="session")
def podman(tmp_path_factory):
    require_tools()
    return Podman(tmp_path_factory.mktemp("podman"))


@pytest.fixture(scope="session")
def voxcast_image(podman):
    return podman.voxcast_image()


def pytest_terminal_summary(terminalreporter):
    if MEASURED:
        terminalreporter.section("tests/docker measured")
        for k, v in MEASURED.items():
            terminalreporter.write_line(f"{k}: {v:.1f}" if isinstance(v, float) else f"{k}: {v}")
