"""The viewer at ``/`` in a real headless chromium: frames, orbiting, uploads, errors, the token
(against a server that needs one), and each scene control, pan and reset-view seen both in the
request chromium sends and in the pixels it draws."""

from __future__ import annotations

import base64
import io
import math
import random
import time
from urllib.parse import parse_qs, urlsplit

import httpx
import numpy as np
import pytest
from PIL import Image

import engine

from bench.first_frame import scan_like, stl_bytes
from service_support import DATA

START = "/?mesh=teapot&resolution=64"
#: The first frame of a fresh checkout waits for the server to compile the engine's kernels.
FIRST_FRAME_MS = 300_000
#: A window for a small frame (about 460 x 270 pixels beside the controls): cheap AO frames.
SMALL = {"width": 760, "height": 500}

NEW_FULL_FRAME = """(previous) => {
  const img = document.querySelector('#frame img');
  return img.naturalWidth > 0 && img.dataset.url !== previous && img.dataset.kind === 'final';
}"""

#: Records, from now on, each frame the page shows ({url, kind, info: the status line, t: when, on
#: the page's performance clock}; read in the
#: same task as the page sets them, so they belong together) and each state of the first frames'
#: progress ({text, states}), in window.shownFrames and window.progressShown.
RECORD = """() => {
  window.shownFrames = [];
  window.progressShown = [];
  const img = document.querySelector('#frame img');
  new MutationObserver(() => window.shownFrames.push(
    {url: img.dataset.url, kind: img.dataset.kind, info: document.querySelector('#frame-info').textContent,
     t: performance.now()}
  )).observe(img, {attributes: true, attributeFilter: ['data-url']});
  const progress = document.querySelector('#frame-progress');
  new MutationObserver(() => window.progressShown.push({
    text: progress.hidden ? null : progress.textContent,
    states: [...progress.querySelectorAll('[data-state]')].map((s) => s.dataset.state).join(','),
  })).observe(progress, {childList: true, subtree: true, attributes: true});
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


#: The <img>'s pixels as drawn (read back through a canvas once its source is decoded) and the
#: PNG it was drawn from (the bytes of the response, kept by the page as a blob).
DRAWN = """async () => {
  const img = document.querySelector('#frame img');
  const src = img.src, url = img.getAttribute('data-url');
  // null when the page swaps in a newer frame (revoking this one's blob) while it is read
  try { await img.decode(); } catch (e) { if (img.src !== src) return null; throw e; }
  let png;
  try { png = new Uint8Array(await (await fetch(src)).arrayBuffer()); }
  catch (e) { if (img.src !== src) return null; throw e; }
  if (img.src !== src) return null;
  const canvas = document.createElement('canvas');
  canvas.width = img.naturalWidth;
  canvas.height = img.naturalHeight;
  const g = canvas.getContext('2d');
  g.drawImage(img, 0, 0);
  const rgba = g.getImageData(0, 0, canvas.width, canvas.height).data;
  const base64 = (bytes) => {
    let text = '';
    for (let i = 0; i < bytes.length; i += 0x8000)
      text += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
    return btoa(text);
  };
  if (img.src !== src) return null;
  return [canvas.width, canvas.height, base64(rgba), base64(png), url];
}"""


def query_of(url: str) -> dict[str, str]:
    return {k: v[0] for k, v in parse_qs(urlsplit(url).query).items()}


def changed(before: dict[str, str], after: dict[str, str]) -> dict[str, str | None]:
    """The parameters of ``after`` that differ from ``before`` (None: no longer sent)."""
    return {k: after.get(k) for k in before.keys() | after.keys() if before.get(k) != after.get(k)}


class Frames:
    """The frames a page asks for and draws, from the requests chromium really sends (Playwright
    does not intercept them: they reach the server, auth headers and all, as a person's would)."""

    def __init__(self, page):
        self.page = page
        self.sent = []
        page.on("request", lambda r: "/frame?" in r.url and self.sent.append(r))

    def next(self, action=None, timeout: float = 30_000, previous: str | None = "shown"
             ) -> tuple[dict[str, str], np.ndarray, dict[str, str]]:
        """Does ``action`` (a person's input) and waits for the full frame it leads to (another
        than ``previous``, by default the one shown): its query as sent, its pixels as drawn
        (checked to be the PNG the server answered: RGB, or RGBA where the frame has see-through
        pixels, whose colour a canvas does not keep) and the answer's headers."""
        if previous == "shown":
            previous = self.page.get_attribute("#frame img", "data-url")
        if action is not None:
            action()
        self.page.wait_for_function(NEW_FULL_FRAME, arg=previous, timeout=timeout)
        for _ in range(10):
            drawn = self.page.evaluate(DRAWN)
            if drawn is not None:
                break
            # a newer frame replaced the one being read (the first frames of a page can follow each
            # other closely): read the full frame shown once the page settles on one
            self.page.wait_for_function(NEW_FULL_FRAME, arg=None, timeout=timeout)
        assert drawn is not None, "the page never kept one frame long enough to be read"
        width, height, rgba, png, url = drawn
        sent = [r for r in self.sent if r.url.endswith(url)]
        assert sent, f"the frame drawn, {url}, was never requested: {[r.url for r in self.sent]}"
        response = sent[-1].response()
        assert response.status == 200 and response.headers["content-type"] == "image/png"
        png = base64.b64decode(png)
        assert len(png) == int(response.headers["content-length"])
        drawn = np.frombuffer(base64.b64decode(rgba), np.uint8).reshape(height, width, 4)
        sent_rgba = np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))
        opaque = sent_rgba[..., 3] == 255  # a canvas keeps no colour under alpha 0
        assert np.array_equal(drawn[..., 3], sent_rgba[..., 3]) and np.array_equal(drawn[opaque], sent_rgba[opaque]), \
            "the page drew another picture than the PNG it was sent"
        return query_of(url), (drawn[..., :3] if opaque.all() else sent_rgba), response.headers


def settle(page, frames, quiet_ms: int = 400, rounds: int = 25) -> None:
    """Waits until every frame the page asked for has its answer (or failed) and the page asks
    for none during ``quiet_ms``: a page's first frames can follow each other (another frame
    asked just after the first one shown), and a test that counts the frames an action leads
    to must start after them. At most ``rounds`` quiet periods, then fails."""
    for _ in range(rounds):
        n = len(frames.sent)
        for r in frames.sent[:n]:
            r.response()  # (None for an aborted one)
        page.wait_for_timeout(quiet_ms)
        if len(frames.sent) == n:
            return
    raise AssertionError(f"the page kept asking for frames: {[r.url for r in frames.sent[-5:]]}")


def open_frames(new_page):
    """A new page (SMALL) on the viewer's START with its Frames, and the page's first full frame
    (``Frames.next``'s triple). The first frame may be drawn before the wait begins, so the wait
    takes any full frame, not one after the frame shown."""
    page = new_page(viewport=SMALL)
    frames = Frames(page)
    page.goto(START)
    return page, frames, frames.next(timeout=FIRST_FRAME_MS, previous=None)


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
    rows = {r[0]: r[1:] for r in (tr.locator("td").all_inner_texts() for tr in page.locator("#stats tbody tr").all())}

    def shown(n):
        return f"{n} B" if n < 1024 else f"{n / 1024:.1f} KiB" if n < 1 << 20 else f"{n / 2**20:.1f} MiB"
    assert list(rows)[:3] == ["occupancy memory", "attributes (normals)", "contours"]
    for i, kind in enumerate(engine.KINDS):
        assert rows["occupancy memory"][i] == shown(stats[kind]["memory_bytes"])
        assert rows["attributes (normals)"][i] == shown(stats[kind]["attribute_bytes"])
        assert rows["contours"][i] == (shown(stats[kind]["contour_bytes"]) if stats[kind]["contour_bytes"] else "—")
    assert "hit ratio" in page.inner_text("#frame-stats")


def test_dragging_asks_full_size_frames_under_a_deadline_one_at_a_time_then_the_final_one(new_page, server):
    """While the pointer drags: full-size frames with deadline_ms (AO on: deadline_effects, the
    server may lower it), the next one only once the one in flight is shown (and then with the
    newest camera), each status line naming the grid the answer says it rendered (X-Resolution); on
    release one frame without a deadline at the chosen resolution, the route's own pixels for that
    camera. With the Surface menu on contour, the drag's frames ask for the voxels (their levels)
    and the release for the contours."""
    page, frames, _ = open_frames(new_page)
    frames.next(lambda: page.select_option("#surface", "contour"))
    first, _, _ = frames.next(lambda: page.fill("#ao", "2"))
    canvas = page.evaluate("(() => { const f = document.querySelector('#frame'); "
                           "return [f.clientWidth, f.clientHeight]; })()")
    assert [int(first["width"]), int(first["height"])] == canvas
    page.evaluate(RECORD)
    # The drag's first frame is held here until the test lets it go, so that the moves after it
    # happen while it is in flight; the page gets for each drag frame the server's answer to it at
    # 16³ (its coarsest), so the level answered (X-Resolution: 16) differs from the page's ceiling
    # (64) and the status line can show it only from the answer.
    held = []

    def answer(route):
        route.fulfill(response=route.fetch(url=route.request.url.replace("resolution=64", "resolution=16")))

    def deadline_frame(route):
        if held:
            answer(route)
        else:
            held.append(route)

    page.route(lambda url: "/frame?" in url and "deadline_ms=" in url, deadline_frame)
    sent_before = len(frames.sent)
    box = page.locator("#frame").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for i in (1, 2, 3, 4):  # the first sends a frame; the others come while it is in flight
        page.mouse.move(x + 15 * i, y + 5 * i)
    deadline = time.monotonic() + 30
    while not held:  # Playwright delivers the route's event while it answers a call
        assert time.monotonic() < deadline, "the drag sent no frame with a deadline"
        page.evaluate("0")
    answer(held[0])
    page.wait_for_function("window.shownFrames.filter((f) => f.kind === 'drag').length === 2", timeout=30_000)
    query, drawn, headers = frames.next(page.mouse.up)

    during = frames.sent[sent_before:]
    dragged = [query_of(r.url) for r in during[:-1]]
    final = query_of(during[-1].url)
    assert len(dragged) == 2 and all("deadline_ms" in q for q in dragged), dragged  # the three moves
    # made while the first was in flight became one request
    for q in dragged:
        assert [int(q["width"]), int(q["height"])] == canvas and q["resolution"] == "64"
        assert 0 < int(q["deadline_ms"]) <= 100, q["deadline_ms"]
        assert (q["ao"], q["deadline_effects"]) == ("2", "true")
        assert q["surface"] == "voxel"  # the levels' surface, whatever the menu's (contour)
    assert dragged[0]["eye"] != dragged[1]["eye"] and dragged[1]["eye"] == query["eye"]  # the newest camera
    shown = page.evaluate("window.shownFrames")
    drags = [f for f in shown if f["kind"] == "drag"]
    assert [f["url"] for f in drags] == [r.url.removeprefix(server.url) for r in during[:2]]
    for frame, request in zip(drags, during):
        assert request.response().headers["x-resolution"] == "16"
        assert "16³ of 64³" in frame["info"] and " · voxel · " in frame["info"], frame["info"]

    assert final == query and query["resolution"] == "64" and query["ao"] == "2"
    assert query["surface"] == "contour" and headers["x-surface"] == "contour"  # the menu's, on release
    assert not {"deadline_ms", "deadline_effects"} & query.keys()
    assert [int(query["width"]), int(query["height"])] == canvas
    assert headers["x-resolution"] == "64" and " 64³ · " in page.inner_text("#frame-info")
    assert np.array_equal(drawn, served(server, **query))
    assert query["eye"] != first["eye"] and query["target"] == first["target"]  # an orbit about the target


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


def test_an_uploaded_mesh_is_listed_and_shown_coarse_first_then_at_the_chosen_resolution(new_page, server):
    """A fresh upload's first frame is a coarse one (64³), then the chosen resolution's (128³)
    replaces it, the progress showing each step; the last is the route's own frame."""
    page = new_page(viewport=SMALL)
    frames = Frames(page)
    page.goto("/?mesh=teapot&resolution=128")
    frames.next(timeout=FIRST_FRAME_MS, previous=None)
    settle(page, frames)  # the teapot's frames all answered: only the upload's follow
    page.evaluate(RECORD)
    sent_before = len(frames.sent)
    query, drawn, _ = frames.next(lambda: page.set_input_files("#upload", str(DATA / "octagonal_pocket.stl")))
    chosen = page.locator('#mesh-list button[aria-pressed="true"]')
    chosen.locator(".name", has_text="octagonal_pocket").wait_for()
    mesh_id = chosen.get_attribute("data-id")
    assert any(m["id"] == mesh_id for m in httpx.get(server.url + "/meshes").json())

    asked = frames.sent[sent_before:]
    assert {urlsplit(r.url).path for r in asked} == {f"/meshes/{mesh_id}/frame"}
    asked = [query_of(r.url) for r in asked]
    assert [q["resolution"] for q in asked] == ["64", "128"] and not any("deadline_ms" in q for q in asked), asked
    assert asked[-1] == query and all(changed(asked[0], q).keys() == {"resolution"} for q in asked[1:])
    shown = page.evaluate("window.shownFrames")
    assert [(f["kind"], query_of(f["url"])["resolution"]) for f in shown] == [("step", "64"), ("final", "128")]
    assert "64³, finer to come" in shown[0]["info"] and " 128³ · " in shown[1]["info"], shown
    progress = [p for p in page.evaluate("window.progressShown") if p["text"] is not None]
    assert {p["text"] for p in progress} == {"64³ → 128³"}, progress
    states = [p["states"] for i, p in enumerate(progress) if not i or p["states"] != progress[i - 1]["states"]]
    assert states == ["current,due", "done,current", "done,done"], states
    assert np.array_equal(drawn, served(server, mesh_id, **query))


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


def test_a_token_is_asked_for_kept_and_sent(new_page, token_server):
    """Against a server started with VOXCAST_TOKEN: the page asks for the token on the server's
    own 401, refuses a wrong one, sends the right one on every call, keeps it over a reload, and
    forgets it when cleared."""
    token, url = token_server.token, token_server.url
    refused = httpx.get(url + "/meshes")
    assert refused.status_code == 401  # the server itself checks: the page's 401s below are real
    assert httpx.get(url + "/meshes", headers={"Authorization": f"Bearer {token}"}).status_code == 200
    page = new_page(base_url=url, viewport=SMALL)
    frames = Frames(page)
    answers = []  # every call of the API chromium made, and its answer
    page.on("response", lambda r: urlsplit(r.url).path.startswith("/meshes") and answers.append(r))
    listing = lambda r: urlsplit(r.url).path == "/meshes"  # noqa: E731

    def sent_token(response) -> str | None:
        return response.request.header_value("authorization")

    def all_sent_the_token(got) -> bool:
        # one slice, compared with itself: chromium's answers keep arriving while the test reads
        # them (a count taken after the slice once saw one more)
        return bool(got) and all((r.status, sent_token(r)) == (200, f"Bearer {token}") for r in got)

    with page.expect_response(listing) as first:
        page.goto(START)
    assert first.value.status == 401 and sent_token(first.value) is None
    page.locator("#auth").wait_for(state="visible")
    assert refused.json()["detail"] in page.inner_text("#error")
    assert page.get_attribute("#frame img", "src") is None and page.locator("#mesh-list button").count() == 0

    with page.expect_response(listing) as wrong:
        page.fill("#token", "not-" + token)
        page.click("#token-form button")
    assert wrong.value.status == 401 and sent_token(wrong.value) == f"Bearer not-{token}"
    assert page.is_visible("#error") and page.locator("#mesh-list button").count() == 0

    def use_token():
        page.fill("#token", token)
        page.click("#token-form button")

    seen = len(answers)
    query, drawn, _ = frames.next(use_token, timeout=FIRST_FRAME_MS)
    assert urlsplit(frames.sent[-1].url).path == "/meshes/teapot/frame"
    assert page.is_hidden("#error") and page.locator("#mesh-list button").count() >= 3
    assert page.evaluate("localStorage.getItem('voxcast.token')") == token
    assert all_sent_the_token(answers[seen:])

    seen = len(answers)
    again, redrawn, _ = frames.next(page.reload, previous=None)  # kept: no prompt, no 401
    assert (again, redrawn.tobytes()) == (query, drawn.tobytes())
    assert all_sent_the_token(answers[seen:])
    assert page.input_value("#token") == token  # offered to change

    with page.expect_response(listing) as cleared:
        page.fill("#token", "")
        page.click("#token-form button")
    assert cleared.value.status == 401 and sent_token(cleared.value) is None
    assert page.evaluate("localStorage.getItem('voxcast.token')") is None


@pytest.mark.parametrize("path", ["/static/viewer.js", "/static/viewer.css"])
def test_static_files_are_served_and_nothing_else(server, path):
    assert httpx.get(server.url + path).status_code == 200
    assert httpx.get(server.url + "/static/..%2Fapp.py").status_code == 404


# ---- the scene controls, pan and reset-view, each seen in the request and in the picture ----------

EFFECTS = {"light", "point_light", "shadows", "ao", "fog", "smooth"}


def sun(azimuth: float, elevation: float) -> np.ndarray:
    """The direction a sun's light travels for the viewer's sliders (degrees): down from the
    sun, which stands ``elevation`` above the horizon, ``azimuth`` from +z towards +x."""
    az, el = math.radians(azimuth), math.radians(elevation)
    return -np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])


def test_each_effect_control_changes_the_frame_asked_for_and_drawn(new_page, server):
    page, frames, (before, pixels, _) = open_frames(new_page)
    assert not EFFECTS & before.keys()  # the headlight, no effects: nothing but the camera is sent
    background = pixels[0, 0].astype(int)  # a corner the teapot does not cover
    top = httpx.get(server.url + "/meshes/teapot").json()["bounds"][1][1]

    def step(action, *sent: str):
        """The frame after ``action``: only the parameters ``sent`` changed, and the picture too."""
        nonlocal before, pixels
        query, drawn, headers = frames.next(action)
        assert set(changed(before, query)) == set(sent), changed(before, query)
        assert (drawn != pixels).any(), f"{sent} changed the request, not the picture"
        old, before, pixels = pixels.astype(int), query, drawn
        return query, drawn.astype(int), old, headers

    q, *_ = step(lambda: page.check("#sun"), "light")
    assert np.allclose(vector(q["light"]), sun(35, 50), atol=1e-6)  # the sliders' first position
    q, *_ = step(lambda: page.fill("#sun-azimuth", "200"), "light")
    assert np.allclose(vector(q["light"]), sun(200, 50), atol=1e-6)

    q, new, old, headers = step(lambda: page.check("#shadows"), "shadows")
    assert q["shadows"] == "true" and int(headers["x-rays-shadow"]) > 0
    assert (new <= old).all()  # a shadow only takes light away

    q, *_ = step(lambda: page.check("#point"), "point_light")
    assert q["point_light"] == page.input_value("#point-position") and vector(q["point_light"])[1] > top  # above it
    q, *_ = step(lambda: (page.fill("#point-position", "0,30,60"), page.press("#point-position", "Enter")),
                 "point_light")
    assert vector(q["point_light"]).tolist() == [0, 30, 60]

    q, new, old, headers = step(lambda: page.fill("#ao", "6"), "ao")
    assert q["ao"] == "6" and int(headers["x-rays-ao"]) > 0
    assert (new <= old).all()  # occlusion only darkens

    q, new, old, headers = step(lambda: page.fill("#fog", "1.5"), "fog")
    assert q["fog"] == "1.5" and "fog" in headers["x-effects"].split(",")
    assert (np.abs(new - background) <= np.abs(old - background)).all()  # every pixel nearer the fog colour

    assert "smooth_normals" in headers["x-effects"].split(",")
    q, new, old, headers = step(lambda: page.uncheck("#smooth"), "smooth")
    assert q["smooth"] == "false" and "smooth_normals" not in headers["x-effects"].split(",")

    q, *_ = step(lambda: page.select_option("#mode", "normals"), "mode", *EFFECTS)
    assert q["mode"] == "normals" and not EFFECTS & q.keys()  # the other modes cast camera rays only


def test_panning_moves_the_model_with_the_pointer_and_reset_view_restores_the_first_frame(new_page):
    page, frames, (first, first_pixels, _) = open_frames(new_page)
    box = page.locator("#frame").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

    def drag(dx: float, dy: float, button: str = "left", shift: bool = False):
        page.mouse.move(x, y)
        if shift:
            page.keyboard.down("Shift")
        page.mouse.down(button=button)
        page.mouse.move(x + dx, y + dy, steps=4)
        page.mouse.up(button=button)
        if shift:
            page.keyboard.up("Shift")

    def centre(image: np.ndarray) -> np.ndarray:
        """The centre of the model's pixels (all but the background's colour), (x, y)."""
        ys, xs = np.nonzero((image != image[0, 0]).any(axis=2))
        return np.array([xs.mean(), ys.mean()])

    before, pixels = first, first_pixels
    for dx, dy, how in [(30, 20, dict(button="right")), (-25, 15, dict(shift=True))]:
        query, drawn, _ = frames.next(lambda: drag(dx, dy, **how))
        assert set(changed(before, query)) == {"eye", "target"}, (how, changed(before, query))
        eye, target = vector(before["eye"]), vector(before["target"])
        shift = vector(query["target"]) - target
        assert np.allclose(vector(query["eye"]) - eye, shift, atol=1e-3)  # the view turns not
        # in the frame's plane, by the pointer's travel at the target's distance (a grab)
        forward = (target - eye) / np.linalg.norm(target - eye)
        right = np.cross(forward, [0, 1, 0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        per_pixel = 2 * np.linalg.norm(target - eye) * math.tan(math.radians(float(query["fov"])) / 2) / int(
            query["height"])
        assert np.allclose([shift @ right, shift @ up, shift @ forward], [-dx * per_pixel, dy * per_pixel, 0],
                           atol=1e-3), how
        # and the picture: the model follows the pointer (parallax only, about a pixel here)
        assert np.allclose(centre(drawn) - centre(pixels), [dx, dy], atol=3), (how, centre(drawn) - centre(pixels))
        before, pixels = query, drawn

    for name, move in [("orbit", lambda: drag(60, 0)), ("zoom", lambda: page.mouse.wheel(0, -200))]:
        query, drawn, _ = frames.next(move)
        assert set(changed(before, query)) == {"eye"} and not np.array_equal(drawn, pixels), name
        before, pixels = query, drawn

    query, drawn, _ = frames.next(lambda: page.click("#reset-view"))
    assert query == first, changed(first, query)  # the same request, so the same picture
    assert np.array_equal(drawn, first_pixels)


# ---- named views, the projection toggle, a transparent background ---------------------------------

def served(server, mesh: str = "teapot", **query) -> np.ndarray:
    """GET /meshes/{mesh}/frame of ``query`` (made here, not read from the page), decoded."""
    r = httpx.get(f"{server.url}/meshes/{mesh}/frame", params=query, timeout=60)
    assert r.status_code == 200, r.text
    return np.asarray(Image.open(io.BytesIO(r.content)))


def click_view(page, name: str):
    return lambda: page.click(f'#views button[data-view="{name}"]')


def test_a_view_button_shows_the_named_view_and_a_drag_turns_on_from_it(new_page, server):
    page, frames, (first, _, _) = open_frames(new_page)
    assert page.eval_on_selector_all("#views button", "bs => bs.map(b => b.dataset.view)") == list(engine.camera.VIEWS)
    size = {"width": first["width"], "height": first["height"], "resolution": "64"}
    shown = {}
    for name in ("front", "top", "iso"):
        query, drawn, _ = frames.next(click_view(page, name))
        assert query["view"] == name and not {"eye", "target", "up"} & query.keys(), query
        assert np.array_equal(drawn, served(server, view=name, **size)), name
        assert page.eval_on_selector_all('#views button[aria-pressed="true"]', "bs => bs.map(b => b.dataset.view)") \
            == [name]
        shown[name] = drawn
    assert len({d.tobytes() for d in shown.values()}) == 3

    # a drag from the front view turns the front view's camera about its target by the drag
    frames.next(click_view(page, "front"))
    box = page.locator("#frame").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

    def drag():
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 50, y, steps=5)
        page.mouse.up()

    query, drawn, _ = frames.next(drag)
    bounds = httpx.get(server.url + "/meshes/teapot").json()["bounds"]
    front = engine.Camera.view(bounds, "front", int(query["width"]), int(query["height"]))
    eye, target = vector(query["eye"]), vector(query["target"])
    assert "view" not in query and np.allclose(target, front.target, rtol=1e-5)
    start, now = front.eye - front.target, eye - target
    assert np.isclose(np.linalg.norm(now), np.linalg.norm(start), rtol=1e-5) and np.isclose(now[1], start[1], atol=1e-4)
    turned = math.atan2(np.cross(start, now)[1], start @ now)  # about +y, by 0.01 rad a pixel
    assert math.isclose(abs(turned), 0.5, abs_tol=1e-3), turned
    assert page.locator('#views button[aria-pressed="true"]').count() == 0
    assert not np.array_equal(drawn, shown["front"])


def test_the_projection_toggle_gives_the_orthographic_frame(new_page, server):
    page, frames, (first, perspective, _) = open_frames(new_page)
    size = {"width": first["width"], "height": first["height"], "resolution": "64"}
    # the default camera, orthographic: the same target, the frame as high as the perspective one at it
    query, drawn, _ = frames.next(lambda: page.check("#orthographic"))
    assert set(changed(first, query)) == {"projection", "ortho_height", "eye"}, changed(first, query)
    assert query["projection"] == "orthographic"
    distance = np.linalg.norm(vector(first["eye"]) - vector(first["target"]))
    assert math.isclose(float(query["ortho_height"]), 2 * distance * math.tan(math.radians(60) / 2), rel_tol=1e-5)
    along = vector(query["eye"]) - vector(query["target"])  # the image plane moved back along the same line
    assert np.allclose(np.cross(along, vector(first["eye"]) - vector(first["target"])), 0, atol=1e-3 * distance ** 2)
    assert not np.array_equal(drawn, perspective)

    # a named view in orthographic: the server's own framing of it
    query, drawn, _ = frames.next(click_view(page, "front"))
    assert (query["view"], query["projection"]) == ("front", "orthographic") and "ortho_height" not in query
    assert np.array_equal(drawn, served(server, view="front", projection="orthographic", **size))
    # a zoom from it starts at the server's ortho_height and shrinks it
    bounds = httpx.get(server.url + "/meshes/teapot").json()["bounds"]
    framed = engine.Camera.view(bounds, "front", int(first["width"]), int(first["height"]), projection="orthographic")
    page.mouse.move(400, 200)
    query, zoomed, _ = frames.next(lambda: page.mouse.wheel(0, -100))
    assert "view" not in query and query["projection"] == "orthographic"
    assert math.isclose(float(query["ortho_height"]), framed.ortho_height * math.exp(-0.2), rel_tol=1e-5)
    assert np.allclose(vector(query["target"]), framed.target, rtol=1e-5)

    # and back: perspective, the same orbit
    query, drawn, _ = frames.next(lambda: page.uncheck("#orthographic"))
    assert "projection" not in query and "ortho_height" not in query
    assert np.array_equal(drawn, served(server, **query))


def test_a_transparent_background_shows_the_pages_checkerboard(new_page):
    page, frames, (first, opaque, _) = open_frames(new_page)
    box = page.locator("#frame").bounding_box()

    def screen() -> np.ndarray:
        clip = {"x": box["x"], "y": box["y"], "width": box["width"], "height": box["height"]}
        return np.asarray(Image.open(io.BytesIO(page.screenshot(clip=clip))).convert("RGB")).astype(int)

    corners = [(4, 4), (20, 4), (4, 20), (20, 20)]  # (x, y): one in each square of the first 32x32 tile
    assert all((screen()[y, x] == 255).all() for x, y in corners)  # the opaque frame's white background
    query, rgba, _ = frames.next(lambda: page.check("#transparent"))
    assert changed(first, query) == {"background": "transparent"}
    assert rgba.shape[2] == 4 and all(rgba[y, x, 3] == 0 for x, y in corners)  # see-through there
    assert "conic-gradient" in page.eval_on_selector("#frame", "e => getComputedStyle(e).backgroundImage")
    shot = screen()
    seen = {tuple(shot[y, x]) for x, y in corners}
    assert seen == {(205, 210, 218), (240, 241, 244)}, seen  # the checkerboard's two greys, through the frame
    assert tuple(shot[4, 4]) != tuple(shot[4, 20]) and tuple(shot[4, 4]) == tuple(shot[20, 20])
    covered = rgba[..., 3] == 255  # and the mesh where the frame covers it
    h, w = rgba.shape[:2]
    assert covered.any() and np.abs(shot[:h, :w][covered] - rgba[..., :3][covered]).max() <= 1
    # opaque again: the frame's own white hides the checkerboard
    query, drawn, _ = frames.next(lambda: page.uncheck("#transparent"))
    assert query == first and np.array_equal(drawn, opaque)
    assert all((screen()[y, x] == 255).all() for x, y in corners)


def test_the_surface_menu_gives_the_routes_contour_frame(new_page, server):
    """The menu's names and first choice are the API's (voxel); choosing contour asks only that
    and draws the route's contour frame, the status line naming the surface answered."""
    page, frames, (first, voxel, headers) = open_frames(new_page)
    params = httpx.get(server.url + "/openapi.json").json()["paths"]["/meshes/{mesh_id}/frame"]["get"]["parameters"]
    schema = next(p["schema"] for p in params if p["name"] == "surface")
    assert page.eval_on_selector_all("#surface option", "os => os.map(o => o.value)") == schema["enum"]
    assert first["surface"] == schema["default"] == headers["x-surface"] == "voxel"
    assert " · voxel · " in page.inner_text("#frame-info")
    query, drawn, headers = frames.next(lambda: page.select_option("#surface", "contour"))
    assert changed(first, query) == {"surface": "contour"}, changed(first, query)
    assert headers["x-surface"] == "contour" and " · contour · " in page.inner_text("#frame-info")
    assert np.array_equal(drawn, served(server, **query)) and not np.array_equal(drawn, voxel)


@pytest.fixture(scope="module")
def scan_stl(tmp_path_factory):
    """A 270,000-triangle scan-like mesh (bench.first_frame.scan_like: a bumpy cube-sphere), as a
    13.5 MB binary STL, made once for the module."""
    path = tmp_path_factory.mktemp("scan") / "scan_like.stl"
    path.write_bytes(stl_bytes(scan_like(150)))
    return path


#: From the page's resource timings: the upload's answer, and each frame request's start and end.
TIMINGS = """() => performance.getEntriesByType('resource')
  .filter((e) => e.name.includes('/meshes?') || e.name.includes('/frame?'))
  .map((e) => ({url: e.name, start: e.startTime, end: e.responseEnd}))"""


def test_a_large_uploads_first_frame_joins_the_build_the_upload_started_then_the_finer_one_follows(
        new_page, server, scan_stl):
    """A 270,000-triangle upload: the upload asks prepare=64 (the viewer's first resolution, its
    structure) and the server starts it (X-Prepare: started); the page's first frame of it is
    64³ (X-Resolution), the one that build made (X-Cache: hit: nothing built twice), with the
    progress shown, then the chosen 128³ replaces it. Prints the upload -> first frame time measured on the page (no timed assertion)."""
    page = new_page(viewport=SMALL)
    frames = Frames(page)
    page.goto("/?mesh=teapot&resolution=128")
    frames.next(timeout=FIRST_FRAME_MS, previous=None)
    settle(page, frames)  # the teapot's frames all answered: only the upload's follow
    page.evaluate(RECORD)
    page.evaluate("performance.clearResourceTimings()")
    uploads = []
    page.on("response", lambda r: urlsplit(r.url).path == "/meshes" and r.request.method == "POST"
            and uploads.append(r))
    sent_before = len(frames.sent)
    query, drawn, headers = frames.next(lambda: page.set_input_files("#upload", str(scan_stl)), timeout=120_000)

    (answer,) = uploads
    assert answer.status == 201 and answer.headers["x-prepare"] == "started"
    assert query_of(answer.url) == {"prepare": "64", "prepare_structure": "k3tree"}
    mesh_id = answer.json()["id"]
    assert answer.json()["triangles"] == 270_000
    asked = frames.sent[sent_before:]
    assert {urlsplit(r.url).path for r in asked} == {f"/meshes/{mesh_id}/frame"}
    got = [(query_of(r.url)["resolution"], r.response().headers) for r in asked]
    assert [(r, h["x-resolution"]) for r, h in got] == [("64", "64"), ("128", "128")]
    assert got[0][1]["x-cache"] == "hit"  # the upload's build, joined or done: not a second one
    assert (got[1][1]["x-cache"], got[1][1]["x-grid-source"]) == ("miss", "voxelized")
    assert (query["resolution"], headers["x-resolution"]) == ("128", "128")
    shown = page.evaluate("window.shownFrames")
    assert [(f["kind"], query_of(f["url"])["resolution"]) for f in shown] == [("step", "64"), ("final", "128")]
    progress = [p for p in page.evaluate("window.progressShown") if p["text"] is not None]
    assert {p["text"] for p in progress} == {"64³ → 128³"}, progress
    states = [p["states"] for i, p in enumerate(progress) if not i or p["states"] != progress[i - 1]["states"]]
    assert states == ["current,due", "done,current", "done,done"], states

    timings = page.evaluate(TIMINGS)
    (up,) = [t for t in timings if "/meshes?" in t["url"]]
    first, final = [next(t for t in timings if t["url"].endswith(f["url"])) for f in shown]
    print(f"\n270k-triangle upload: answer {up['end'] - up['start']:.0f} ms after its start; first frame (64³) "
          f"asked {first['start'] - up['end']:.0f} ms after the answer, answered {first['end'] - first['start']:.0f} "
          f"ms later, shown {shown[0]['t'] - up['end']:.0f} ms after the answer; the 128³ frame shown "
          f"{shown[1]['t'] - up['end']:.0f} ms after it")


def test_a_page_load_asks_for_its_first_frame_once(new_page, server):
    """The frame's ResizeObserver reports the frame's size when it starts observing: the page
    asked its first frame a second time for it, the same URL 60-100 ms later, aborting the
    first in flight. It asks again only for a size the last frame was not asked at."""
    page = new_page(viewport=SMALL)
    frames = Frames(page)
    page.goto("/?mesh=teapot&resolution=128")
    frames.next(timeout=FIRST_FRAME_MS, previous=None)
    settle(page, frames)
    urls = [r.url for r in frames.sent]
    assert len(urls) == 1, urls
    page.set_viewport_size({"width": SMALL["width"] - 40, "height": SMALL["height"]})  # a real resize asks again
    settle(page, frames)
    assert len(frames.sent) == 2 and query_of(frames.sent[1].url)["width"] != query_of(urls[0])["width"]
