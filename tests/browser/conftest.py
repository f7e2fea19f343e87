"""Fixtures for the browser tests: one live server, and Debian's chromium driven by Playwright.

They skip, saying why, where Playwright or /usr/bin/chromium is missing; ``.ci/run``
installs both, so CI always runs them. Playwright never downloads a browser here.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

# The live-server helper of the service tests, reused rather than copied.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service_support import Server, missing  # noqa: E402

CHROMIUM = Path("/usr/bin/chromium")
#: Small enough for quick frames on two cores, large enough for the controls beside the frame.
VIEWPORT = {"width": 900, "height": 600}


# Module scope, not session: Playwright's sync API keeps an event loop running in this
# thread, which would break the asyncio tests that run after this directory.
@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing("Playwright (the Python package)", "pip install -e '.[test]'")
    if not CHROMIUM.exists():
        missing(f"Debian's chromium ({CHROMIUM})", "apt-get install --no-install-recommends chromium")
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM))
        yield chromium
        chromium.close()


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    base = tmp_path_factory.mktemp("voxcast-viewer")
    srv = Server(base / "data", base / "server.log")
    srv.start()
    srv.wait_warm()  # the tests wait 30 s for a frame: not while the kernels still compile
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def token_server(server, tmp_path_factory):
    """A second live server, started with ``VOXCAST_TOKEN`` (its ``token``): the viewer's auth
    flow against the server's own check. Module scope: only the module with the token test pays
    for it. Without the background warm-up (2-3 s less on two cores): ``server``, started first,
    has filled Numba's cache, so the kernels a frame needs load from it when it needs them."""
    base = tmp_path_factory.mktemp("voxcast-viewer-token")
    srv = Server(base / "data", base / "server.log", env={"VOXCAST_TOKEN": "viewer-s3cret", "VOXCAST_WARMUP": "false"})
    srv.token = srv.extra_env["VOXCAST_TOKEN"]
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture
def new_page(browser, server):
    """Opens pages on the live server (or ``base_url=`` another), each in its own context (storage,
    touch, viewport...); a script error fails the test."""
    contexts = []
    script_errors: list[str] = []

    def open_page(**options):
        context = browser.new_context(**{"viewport": VIEWPORT, "base_url": server.url, **options})
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda error: script_errors.append(str(error)))
        return page

    yield open_page
    for context in contexts:
        context.close()
    assert not script_errors, script_errors


@pytest.fixture
def page(new_page):
    return new_page()
