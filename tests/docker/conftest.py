"""Session fixtures of the container tests: podman set up for this machine, and the images.

Only tests/docker uses podman, so ``pytest tests/docker`` (or ``--deselect``/``-k``) selects
them. The first run on a machine builds the images (minutes); later runs reuse them.

The voxcast image's build starts in the background as soon as collection shows a selected
test needs it (``pytest_collection_finish``), so that after a source change its warm-up (most
of a rebuild: every kernel compiled, one process, one core) runs beside the tests collected
before this folder instead of holding the session while they wait; ``voxcast_image`` waits for
it. The image and its build are the same as before: only when it starts changes. A session
that ends before a test asked for the image waits for the build too (no podman left running).
"""
from __future__ import annotations

import os
import shutil
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from docker_support import MEASURED, Podman, require_tools  # noqa: E402

#: the build started at collection: its thread, its Podman, and its tag or error once done
_EARLY: dict = {}


def _tools_present() -> bool:
    """What ``require_tools`` asks for, without skipping or failing (its fixture reports it)."""
    return bool(os.geteuid() == 0 and shutil.which("podman") and shutil.which("debootstrap")
                and os.path.exists("/usr/sbin/runc"))


def pytest_collection_finish(session):
    if session.config.option.collectonly:
        return
    needs = [item for item in session.items if "voxcast_image" in getattr(item, "fixturenames", ())]
    if not needs or not _tools_present() or os.environ.get("VOXCAST_EARLY_IMAGE_BUILD") == "0":
        return
    podman = Podman(session.config._tmp_path_factory.mktemp("podman"))

    def build():
        try:
            _EARLY["tag"] = podman.voxcast_image()
        except BaseException as e:  # handed to the fixture, which raises it in the test
            _EARLY["error"] = e

    _EARLY["podman"] = podman
    _EARLY["started"] = time.monotonic()
    _EARLY["thread"] = threading.Thread(target=build, name="voxcast-image-build", daemon=True)
    _EARLY["thread"].start()


def pytest_sessionfinish(session):
    thread = _EARLY.get("thread")
    if thread is not None:
        thread.join()  # bounded: every podman call in the build has its own timeout


@pytest.fixture(scope="session")
def podman(tmp_path_factory):
    require_tools()
    return _EARLY.get("podman") or Podman(tmp_path_factory.mktemp("podman"))


@pytest.fixture(scope="session")
def voxcast_image(podman):
    thread = _EARLY.get("thread")
    if thread is None:
        return podman.voxcast_image()
    t = time.monotonic()
    thread.join()
    MEASURED["voxcast image waited for s"] = time.monotonic() - t
    MEASURED["voxcast build started before its first test s"] = t - _EARLY["started"]
    if "error" in _EARLY:
        raise _EARLY["error"]
    return _EARLY["tag"]


def pytest_terminal_summary(terminalreporter):
    if MEASURED:
        terminalreporter.section("tests/docker measured")
        for k, v in MEASURED.items():
            terminalreporter.write_line(f"{k}: {v:.1f}" if isinstance(v, float) else f"{k}: {v}")
