"""The viewer at ``/`` in a real headless chromium: frames, orbiting, uploads, errors, the token."""

from __future__ import annotations

import random
from urllib.parse import parse_qs, urlsplit

import httpx
import numpy as np
import pytest

import engine

from service_support import DATA

START = "/?mesh=teapot&resolution=64"
#: The first frame of a fresh checkout waits for the server to compile the engine's kernels.
FIRST_FRAME_MS = 300_000

NEW_FULL_FRAME = """(previous) => {
  const img = document.querySelector('#frame img');
  return img.naturalWidth > 0 && img.dataset.url !== previous && !img.classList.contains('coarse');
}"""


def frame_query(page) -> dict[str, str]:
    url = page.get_attribute("#frame img", "data-url")
    return {k: v[0] for k, v in parse_qs(urlsplit(url).query).items()}


def vector(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split(",")])


def open_viewer(page, path: str = START) -> dict[str, str]:
    page.goto(path)
    page.wait_for_function(NEW_FULL_FRAME, arg=None, timeout=FIRST_FRAME_MS)
    return frame_query(page)


def test_the_page_shows_a_frame_from_the_servers_default_camera(page, server):
    q = open_viewer(page)
    assert page.evaluate("document.querySelector('#frame img').naturalWidth") == int(q["width"])
    assert q["resolution"] == "64" and q["structure"] == "k3tree"
    teapot = httpx.get(server.url + "/meshes/teapot").json()
    default = engine.Camera.framing(teapot["bounds"], width=int(q["width"]), height=int(q["height"]))
    assert np.allclose(vector(q["eye"]), default.eye, rtol=1e-5)
    assert np.allclose(vector(q["target"]), default.target, rtol=1e-5)
    info = page.inner_text("#frame-info")
    assert "render" in info and "total" in info and " ms" in info
    assert {"bunny", "menger", "teapot"} <= set(page.locator("#mesh-list .name").all_inner_texts())


def test_choices_come_from_the_openapi_document(page, server):
    open_viewer(page)
    params = httpx.get(server.url + "/openapi.json").json()["paths"]["/meshes/{mesh_id}/frame"]["get"]["parameters"]
    enum = {p["name"]: p["schema"].get("enum") for p in params}
    assert page.eval_on_selector_all("#structure option", "os => os.map(o => o.value)") == enum["structure"]
    assert page.eval_on_selector_all("#mode option", "os => os.map(o => o.value)") == enum["mode"]
    previous = page.get_attribute("#frame img", "data-url")
    page.select_option("#structure", "octree")
    page.wait_for_function(NEW_FULL_FRAME, arg=previous)
    assert frame_query(page)["structure"] == "octree"


def test_statistics_of_the_three_structures(page, server):
    open_viewer(page)
    page.wait_for_function("!document.querySelector('#stats tbody').textContent.includes('…')")
    heads = page.locator("#stats thead th").all_inner_texts()[1:]
    assert heads == list(engine.KINDS)
    stats = httpx.get(server.url + "/meshes/teapot/stats", params={"resolution": 64}).json()["structures"]
    memory_row = page.locator("#stats tbody tr").first.locator("td").all_inner_texts()
    assert memory_row[0] == "occupancy memory"
    for kind, text in zip(engine.KINDS, memory_row[1:]):
        n = stats[kind]["memory_bytes"]
        assert text == (f"{n} B" if n < 1024 else f"{n / 1024:.1f} KiB" if n < 1 << 20 else f"{n / 2**20:.1f} MiB")
    assert "hit ratio" in page.inner_text("#frame-stats")


def test_dragging_orbits_with_coarse_frames_then_a_full_one(page):
    first = open_viewer(page)
    asked: list[dict[str, str]] = []
    page.on("request", lambda r: "/frame?" in r.url and asked.append(
        {k: v[0] for k, v in parse_qs(urlsplit(r.url).query).items()}))
    box = page.locator("#frame").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 120, y + 40, steps=8)
    page.mouse.up()
    page.wait_for_function(NEW_FULL_FRAME, arg=page.get_attribute("#frame img", "data-url"))
    last = frame_query(page)
    assert not np.allclose(vector(last["eye"]), vector(first["eye"]))
    assert last["target"] == first["target"]  # orbiting turns the eye around the same target
    assert (last["width"], last["height"]) == (first["width"], first["height"])
    coarse = [q for q in asked if int(q["width"]) == round(int(first["width"]) / 4)]
    assert coarse, f"no quarter-size frame while dragging: {asked}"


def test_the_wheel_zooms_towards_the_target(page):
    first = open_viewer(page)
    page.mouse.move(400, 200)
    page.mouse.wheel(0, -200)  # up: closer
    page.wait_for_function(NEW_FULL_FRAME, arg=page.get_attribute("#frame img", "data-url"))
    last = frame_query(page)
    target = vector(first["target"])
    assert np.linalg.norm(vector(last["eye"]) - target) < np.linalg.norm(vector(first["eye"]) - target)


def test_pinching_zooms_in_on_a_touch_screen(new_page):
    page = new_page(has_touch=True)
    first = open_viewer(page)
    touch = page.context.new_cdp_session(page)  # real touch input: chromium makes the pointer events
    box = page.locator("#frame").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

    def fingers(kind: str, gap: float) -> None:
        points = [{"x": x - gap, "y": y, "id": 1}, {"x": x + gap, "y": y, "id": 2}]
        touch.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": points if gap else []})

    fingers("touchStart", 20)
    for gap in (40, 60, 80):
        fingers("touchMove", gap)
    fingers("touchEnd", 0)
    page.wait_for_function(NEW_FULL_FRAME, arg=page.get_attribute("#frame img", "data-url"))
    last = frame_query(page)
    target = vector(first["target"])
    assert np.linalg.norm(vector(last["eye"]) - target) < np.linalg.norm(vector(first["eye"]) - target) / 2


def test_an_uploaded_mesh_is_listed_and_shown(page, server):
    open_viewer(page)
    page.set_input_files("#upload", str(DATA / "octagonal_pocket.stl"))
    chosen = page.locator('#mesh-list button[aria-pressed="true"]')
    chosen.locator(".name", has_text="octagonal_pocket").wait_for()
    mesh_id = chosen.get_attribute("data-id")
    assert any(m["id"] == mesh_id for m in httpx.get(server.url + "/meshes").json())
    page.wait_for_function("(id) => (document.querySelector('#frame img').dataset.url || '').includes(`/meshes/${id}/`)",
                           arg=mesh_id)


def test_a_bad_file_dropped_on_the_page_shows_the_apis_detail(page, server):
    open_viewer(page)
    garbage = random.Random(7).randbytes(23)
    expected = httpx.post(server.url + "/meshes", files={"file": ("garbage.stl", garbage)}).json()["detail"]
    page.evaluate("""(bytes) => {
      const data = new DataTransfer();
      data.items.add(new File([new Uint8Array(bytes)], "garbage.stl"));
      for (const type of ["dragenter", "dragover", "drop"])
        document.body.dispatchEvent(new DragEvent(type, {dataTransfer: data, bubbles: true, cancelable: true}));
    }""", list(garbage))
    error = page.locator("#error")
    error.wait_for(state="visible")
    assert expected in error.inner_text() and "garbage.stl" in error.inner_text()
    assert page.is_hidden("#drop-overlay")


def test_a_token_is_asked_for_kept_and_sent(page):
    token = "s3cret"
    seen: list[str | None] = []

    def guard(route):  # the server's own check, as it answers with VOXCAST_TOKEN set
        seen.append(route.request.headers.get("authorization"))
        if seen[-1] != f"Bearer {token}":
            route.fulfill(status=401, json={"detail": "Authorization: missing or wrong bearer token"})
        else:
            route.continue_()

    page.route("**/meshes**", guard)
    page.goto(START)
    page.locator("#auth").wait_for(state="visible")
    assert "Authorization: missing or wrong bearer token" in page.inner_text("#error")
    page.fill("#token", token)
    page.click("#token-form button")
    page.locator("#mesh-list button").first.wait_for()  # within the default timeout: the token got through
    page.wait_for_function(NEW_FULL_FRAME, arg=None, timeout=FIRST_FRAME_MS)
    assert page.is_hidden("#error")
    assert page.evaluate("localStorage.getItem('voxcast.token')") == token
    assert seen[0] is None and seen[-1] == f"Bearer {token}"


@pytest.mark.parametrize("path", ["/static/viewer.js", "/static/viewer.css"])
def test_static_files_are_served_and_nothing_else(server, path):
    assert httpx.get(server.url + path).status_code == 200
    assert httpx.get(server.url + "/static/..%2Fapp.py").status_code == 404
