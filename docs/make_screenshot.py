"""Screenshot the viewer for the README: ``python docs/make_screenshot.py`` -> docs/img/viewer.png.

Serves the app on a free loopback port with a throw-away data folder, opens the viewer in
Debian's chromium through Playwright (the browser the tests use), turns on a sun with
shadows and ambient occlusion, and saves the page once the frame and statistics are in.
"""
from __future__ import annotations

import pathlib
import socket
import tempfile
import threading
import time

import uvicorn
from playwright.sync_api import sync_playwright

from service.app import create_app
from service.settings import Settings

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "img" / "viewer.png"
CHROMIUM = "/usr/bin/chromium"
VIEW = "/?mesh=menger&resolution=256&structure=k3tree&mode=shaded"
AO = 16
#: A cold machine compiles the engine's kernels before the first frame.
TIMEOUT_MS = 600_000


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    with tempfile.TemporaryDirectory() as data:
        port = free_port()
        app = create_app(Settings(data=pathlib.Path(data), warmup=False))
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        threading.Thread(target=server.run, daemon=True).start()
        while not server.started:
            time.sleep(0.05)
        try:
            shoot(f"http://127.0.0.1:{port}")
        finally:
            server.should_exit = True
    print(OUT.relative_to(ROOT))


#: A new full frame (its URL other than `previous` and containing `asked`), with the statistics in.
SETTLED = """([previous, asked]) => {
  const img = document.querySelector('#frame img');
  const url = img.dataset.url || '';
  return img.naturalWidth > 0 && url !== previous && url.includes(asked) && !img.classList.contains('coarse')
    && document.querySelector('#frame').dataset.state === 'idle'
    && !document.querySelector('#stats tbody').textContent.includes('…');
}"""


def shoot(base_url: str) -> None:
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM)
        page = browser.new_page(viewport={"width": 1280, "height": 800}, base_url=base_url)
        page.goto(VIEW)
        page.wait_for_function(SETTLED, arg=[None, ""], timeout=TIMEOUT_MS)
        page.check("#sun")
        page.check("#shadows")
        page.fill("#ao", str(AO))
        page.dispatch_event("#ao", "change")
        page.wait_for_function(SETTLED, arg=[None, f"ao={AO}"], timeout=TIMEOUT_MS)
        page.screenshot(path=str(OUT))
        browser.close()


if __name__ == "__main__":
    main()
