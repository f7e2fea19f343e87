"""``deadline_ms`` on the frame routes, and the cost model that picks the level (service.costmodel).

Over HTTP (the session's live server; each test a teapot upload of its own, so the model's
measurements of one test are not another's): the headers say what was rendered, and say it
truthfully (the frame's bytes and ETag are those of the same request at ``X-Resolution``,
``X-AO-Rays`` and ``X-Samples`` without a deadline), the first frame of a mesh takes the
coarsest level, a generous deadline the resolution asked for once the model has measured a
frame, a tiny one a coarser level; bad values are 422s; the OpenAPI document lists the
fields and headers. The model itself on synthetic measurements: the choices a model that
ignores the resolution (or the build, or the prior) would get wrong.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

import engine
from service import costmodel
from service.costmodel import CostModel, Work
from service.schemas import MAX_DEADLINE_MS, MIN_DEADLINE_MS
from service_support import MODELS

TEAPOT = engine.load_mesh(MODELS / "teapot.stl")


@pytest.fixture
def warm(server, client):
    """The session's client once the server's warm-up is over: the model measures every frame,
    and one timed while the warm-up still compiles kernels would teach it a cost a hundred
    times the real one."""
    server.wait_warm()
    return client
FRAME = {"width": 48, "height": 36, "structure": "octree", "resolution": 64}
DEADLINE_HEADERS = ("X-Deadline-Ms", "X-Deadline-Met", "X-Deadline-Choice", "X-Queue-Ms", "X-AO-Rays", "X-Samples",
                    "X-Deadline-Budget-Ms")


def _upload(client, tag: str) -> str:
    tris = TEAPOT.triangles.astype(np.float32)
    rec = np.zeros(len(tris), dtype=[("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["v"] = tris
    body = f"voxcast test_service_deadline {tag}".encode().ljust(80, b" ") + np.uint32(len(tris)).tobytes() \
        + rec.tobytes()
    r = client.post("/meshes", content=body, headers={"Content-Type": "model/stl"})
    assert r.status_code in (200, 201), r.text
    return r.json()["id"]


def _get(client, mid: str, **params):
    r = client.get(f"/meshes/{mid}/frame", params={**FRAME, **params})
    assert r.status_code == 200, r.text
    return r


def _post(client, mid: str, **body):
    r = client.post(f"/meshes/{mid}/frame", json={**FRAME, **body})
    assert r.status_code == 200, r.text
    return r


def _truthful(client, mid: str, answer, **asked) -> None:
    """The answer is the frame of the request at what it says it rendered, without a deadline, and says
    whether its own measured time was within the deadline."""
    h = answer.headers
    plain = {k: v for k, v in asked.items() if k not in ("deadline_ms", "deadline_effects")}
    plain.update(resolution=int(h["X-Resolution"]), ao=int(h["X-AO-Rays"]), samples=int(h["X-Samples"]))
    want = _get(client, mid, **plain)
    assert answer.content == want.content
    assert h["ETag"] == want.headers["ETag"]
    assert want.headers["X-Resolution"] == h["X-Resolution"]
    assert h["X-Deadline-Ms"] == str(asked["deadline_ms"])
    spent = float(h["X-Queue-Ms"]) + float(h["X-Total-Ms"])
    assert h["X-Deadline-Met"] == ("true" if spent <= asked["deadline_ms"] else "false")
    assert h["Cache-Control"] == "public, no-cache"
    assert want.headers["Cache-Control"].endswith("immutable")


def test_a_frame_without_a_deadline_says_its_resolution_and_nothing_else(warm):
    client = warm
    mid = _upload(client, "plain")
    for r in (_get(client, mid), _post(client, mid)):
        assert r.headers["X-Resolution"] == "64"
        assert not [k for k in DEADLINE_HEADERS if k in r.headers]
        assert r.headers["Cache-Control"] == "public, max-age=31536000, immutable"
    r = client.get(f"/meshes/{mid}/frame", params={**FRAME, "resolution": 32, "format": "npy"})
    assert r.status_code == 200 and r.headers["X-Resolution"] == "32"


def test_the_first_frame_takes_the_coarsest_level_then_the_model_the_asked_one(warm):
    client = warm
    mid = _upload(client, "generous")
    generous = {"deadline_ms": MAX_DEADLINE_MS}
    first = _get(client, mid, **generous)  # nothing measured: the prior, whatever the deadline
    assert (first.headers["X-Resolution"], first.headers["X-Deadline-Choice"]) == ("16", "prior")
    assert first.headers["X-Grid-Source"] == "voxelized"
    _truthful(client, mid, first, **generous)
    # measured once: a minute is enough for the resolution asked (voxelizing it included)
    for answer in (_get(client, mid, **generous), _post(client, mid, **generous)):
        assert (answer.headers["X-Resolution"], answer.headers["X-Deadline-Choice"]) == ("64", "model")
        _truthful(client, mid, answer, **generous)


def test_a_tiny_deadline_gives_a_coarser_level(warm):
    client = warm
    mid = _upload(client, "tiny")
    big = {"width": 160, "height": 120}
    _get(client, mid, **big)  # 64 built and cached; a frame of the key measured at 16 next
    _get(client, mid, **big, deadline_ms=MAX_DEADLINE_MS)
    tiny = _post(client, mid, **big, deadline_ms=MIN_DEADLINE_MS)
    assert int(tiny.headers["X-Resolution"]) < 64 and tiny.headers["X-Deadline-Choice"] == "fallback"
    assert tiny.headers["X-Grid-Source"] in ("memory", "level")  # a level of the 64 grid, not voxelized
    _truthful(client, mid, tiny, **big, deadline_ms=MIN_DEADLINE_MS)
    # revalidated with its ETag: the same choice, a 304 that says so
    again = client.get(f"/meshes/{mid}/frame", params={**FRAME, **big, "deadline_ms": MIN_DEADLINE_MS},
                       headers={"If-None-Match": tiny.headers["ETag"]})
    assert again.status_code == 304 and again.headers["X-Resolution"] == tiny.headers["X-Resolution"]
    assert again.headers["Cache-Control"] == "public, no-cache"


def test_deadline_effects_lower_ao_and_samples_only_when_allowed(warm):
    client = warm
    mid = _upload(client, "effects")
    scene = {"ao": 8, "samples": 4, "light": "-1,-2,-1", "shadows": "true"}
    kept = _get(client, mid, **scene, deadline_ms=MIN_DEADLINE_MS)
    assert (kept.headers["X-AO-Rays"], kept.headers["X-Samples"]) == ("8", "4")
    lowered = _get(client, mid, **scene, deadline_ms=MIN_DEADLINE_MS, deadline_effects="true")
    assert (lowered.headers["X-AO-Rays"], lowered.headers["X-Samples"]) == ("1", "1")
    assert lowered.headers["X-Rays-AO"] != kept.headers["X-Rays-AO"]
    _truthful(client, mid, lowered, **scene, deadline_ms=MIN_DEADLINE_MS)


def test_deadline_frames_in_a_queue_say_truthfully_whether_they_were_met(warm):
    """Frames from 4 threads at once on the server's render slots (the CPU count), each thread
    cycling through deadlines from 2 to 128 ms, so that on any machine some frames wait for a
    slot and some render within the deadline but wait past it: every answer says met exactly
    when its X-Queue-Ms + X-Total-Ms were within the deadline, and was chosen to fit no more
    than what its wait left (X-Deadline-Budget-Ms)."""
    client = warm
    mid = _upload(client, "queue")
    big = {"width": 160, "height": 120}
    _get(client, mid, **big)  # the model measured: the choices are the model's, not the prior's
    deadlines = [2, 4, 8, 16, 32, 64, 128]
    answers, errors = [], []

    def one(offset: int) -> None:
        try:
            for i in range(len(deadlines)):
                d = deadlines[(i + offset) % len(deadlines)]
                r = client.get(f"/meshes/{mid}/frame", params={**FRAME, **big, "deadline_ms": d})
                answers.append((d, r.status_code, r.headers))
        except Exception as e:  # reported below, not lost in the thread
            errors.append(e)

    threads = [threading.Thread(target=one, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert not errors and len(answers) == 4 * len(deadlines), errors
    for d, status, h in answers:
        assert status == 200
        queue, total, budget = float(h["X-Queue-Ms"]), float(h["X-Total-Ms"]), float(h["X-Deadline-Budget-Ms"])
        assert h["X-Deadline-Met"] == ("true" if queue + total <= d else "false"), (d, queue, total)
        assert budget <= d - queue + 1e-3, (d, queue, budget)


@pytest.mark.parametrize("bad", [0, -5, MAX_DEADLINE_MS + 1, "abc", "1.5"])
def test_bad_deadlines_are_422s(client, bad):
    r = client.get("/meshes/teapot/frame", params={**FRAME, "deadline_ms": bad})
    assert r.status_code == 422 and r.json()["detail"].startswith("deadline_ms"), r.text
    body = bad if isinstance(bad, int) else (1.5 if bad == "1.5" else bad)
    r = client.post("/meshes/teapot/frame", json={**FRAME, "deadline_ms": body})
    assert r.status_code == 422 and r.json()["detail"].startswith("deadline_ms"), r.text


def test_deadline_effects_alone_change_nothing_and_batches_take_no_deadline(warm):
    client = warm
    mid = _upload(client, "alone")
    plain, alone = _get(client, mid), _get(client, mid, deadline_effects="true")
    assert alone.content == plain.content and alone.headers["ETag"] == plain.headers["ETag"]
    assert not [k for k in DEADLINE_HEADERS if k in alone.headers]
    r = client.post("/meshes/teapot/frames", json={"frames": [FRAME, {**FRAME, "deadline_ms": 50}]})
    assert r.status_code == 422 and r.json()["detail"].startswith("frames.1.deadline_ms"), r.text


def test_a_frame_over_the_ray_limit_is_refused_whatever_its_deadline_allows(client):
    # 2048x2048 pixels, 4 samples, 256 AO rays: over VOXCAST_MAX_RAYS, even if the deadline would lower them
    body = {**FRAME, "width": 2048, "height": 2048, "samples": 4, "ao": 256, "deadline_ms": 50,
            "deadline_effects": True}
    r = client.post("/meshes/teapot/frame", json=body)
    assert r.status_code == 422 and r.json()["detail"].startswith("rays"), r.text


def test_the_openapi_document_lists_the_deadline(client):
    doc = client.get("/openapi.json").json()
    path = doc["paths"]["/meshes/{mesh_id}/frame"]
    params = {p["name"]: p for p in path["get"]["parameters"]}
    body = doc["components"]["schemas"]["FrameRequest"]["properties"]
    for where in (params["deadline_ms"]["schema"], body["deadline_ms"]):
        integer = next(s for s in where["anyOf"] if s.get("type") == "integer")
        assert (integer["minimum"], integer["maximum"]) == (MIN_DEADLINE_MS, MAX_DEADLINE_MS)
    assert params["deadline_ms"]["description"] and body["deadline_effects"]["description"]
    assert params["deadline_effects"]["schema"]["type"] == "boolean"
    for method in ("get", "post"):
        headers = path[method]["responses"]["200"]["headers"]
        assert {"X-Resolution", *DEADLINE_HEADERS} <= set(headers), method
        assert all(headers[h]["description"] for h in ("X-Resolution", *DEADLINE_HEADERS))
    assert "X-Resolution" in path["get"]["responses"]["304"]["headers"]
    batch = doc["paths"]["/meshes/{mesh_id}/frames"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    frame = doc["components"]["schemas"][batch["$ref"].rsplit("/", 1)[1]]["properties"]["frames"]["items"]
    assert not {"deadline_ms", "deadline_effects"} & set(doc["components"]["schemas"][frame["$ref"].rsplit("/", 1)[1]]
                                                         ["properties"])


# -- the model on synthetic measurements ------------------------------------------------------

KEY, BUILD = ("mesh", "octree", "shaded"), ("mesh", "octree")
WORK = Work(pixels=640 * 480, samples=1, per_hit=0)
BUILT = [(r, "built") for r in (256, 128, 64, 32, 16)]


def _measured(model: CostModel, ms_at: dict[int, float], key=KEY, work=WORK, times: int = 3) -> None:
    """Frames of ``work`` whose engine time at each resolution is ``ms_at[r]`` (no other cost)."""
    for _ in range(times):
        for r, ms in ms_at.items():
            model.observe(key, r, work, primary_ms=ms, secondary_ms=0.0, other_ms=0.0, secondary_rays=0)


def test_the_choice_is_the_finest_level_predicted_within_the_deadline():
    model = CostModel()
    _measured(model, {64: 10.0, 128: 20.0, 256: 40.0})
    h = costmodel.HEADROOM
    # 32 is not measured: 64's rate scaled by the fitted exponent (1 here), 5 ms; 16 likewise 2.5
    for deadline, want in ((40 * h + 1, 256), (40 * h - 1, 128), (20 * h - 1, 64), (10 * h - 1, 32), (5 * h - 1, 16)):
        choice = model.choose(KEY, BUILD, BUILT, [WORK], deadline)
        assert choice.resolution == want, (deadline, choice)
    assert model.choose(KEY, BUILD, BUILT, [WORK], 1.0).basis == "fallback"
    assert model.choose(KEY, BUILD, BUILT, [WORK], 100.0) == costmodel.Choice(256, 0, pytest.approx(40.0), "model")
    # the rates are per ray: a frame of a quarter of the pixels costs a quarter
    assert model.predict(KEY, 128, Work(320 * 240, 1, 0)) == pytest.approx(5.0)


def test_before_any_measurement_the_prior_is_the_coarsest_level():
    model = CostModel()
    _measured(model, {256: 1.0}, key=("another mesh",))
    choice = model.choose(KEY, BUILD, BUILT, [WORK, Work(WORK.pixels, 1, 0)], 1e6)
    assert choice == costmodel.Choice(16, 1, None, "prior")


def test_unmeasured_levels_are_extrapolated_conservatively_then_by_the_fitted_exponent():
    model = CostModel()
    _measured(model, {64: 10.0})
    assert model.predict(KEY, 128, WORK) == pytest.approx(20.0)  # prior up: proportional to r
    assert model.predict(KEY, 16, WORK) == pytest.approx(5.0)    # prior down: sqrt, less saving
    _measured(model, {32: 2.5})                                   # the cost goes as r^2 here
    assert model.predict(KEY, 128, WORK) == pytest.approx(40.0)
    assert model.predict(KEY, 16, WORK) == pytest.approx(0.625)


def test_a_level_not_measured_for_a_while_is_predicted_from_the_fresh_one():
    model = CostModel()
    _measured(model, {64: 10.0, 256: 40.0})
    assert model.predict(KEY, 256, WORK) == pytest.approx(40.0)
    _measured(model, {64: 20.0}, times=costmodel.STALE)  # the machine got busier: 64 only, twice the cost
    assert model.predict(KEY, 256, WORK) == pytest.approx(40.0)  # 256 still fresh: its own window
    _measured(model, {64: 20.0}, times=1)
    assert model.predict(KEY, 256, WORK) == pytest.approx(80.0)  # stale: 64's rate, the prior up


def test_secondary_rays_are_predicted_from_their_rate_and_the_hit_share():
    model = CostModel()
    work = Work(pixels=1000, samples=1, per_hit=8)  # AO 8: up to 8000 secondary rays
    for _ in range(3):  # half the pixels hit: 4000 AO rays, 1 us each; primary 1 us each
        model.observe(KEY, 64, work, primary_ms=1.0, secondary_ms=4.0, other_ms=0.5, secondary_rays=4000)
    assert model.predict(KEY, 64, work) == pytest.approx(1.0 + 4.0 + 0.5)
    assert model.predict(KEY, 64, Work(1000, 1, 2)) == pytest.approx(1.0 + 1.0 + 0.5)  # AO 2
    assert model.predict(KEY, 64, Work(1000, 4, 8)) == pytest.approx(4.0 + 16.0 + 0.5)  # 4 samples


def test_a_level_to_build_costs_its_build_and_an_unknown_build_is_not_chosen():
    model = CostModel()
    _measured(model, {16: 1.0, 32: 2.0, 64: 4.0})
    levels = [(64, "voxelize"), (32, "level"), (16, "built")]
    # no build measured: only the level already built is predicted, however long the deadline
    assert model.choose(KEY, BUILD, levels, [WORK], 1e6).resolution == 16
    model.observe_build(BUILD, "voxelize", 16, 10.0)
    # a level's coarsening is bounded by the voxelization measured (a costlier way), scaled by r^2 up
    assert model.predict_build(BUILD, "level", 32) == pytest.approx(40.0)
    assert model.predict_build(BUILD, "voxelize", 64) == pytest.approx(160.0)
    assert model.predict_build(BUILD, "grid", 64) == pytest.approx(160.0)
    assert model.predict_build(BUILD, "built", 64) == 0.0
    h = costmodel.HEADROOM
    assert model.choose(KEY, BUILD, levels, [WORK], (160 + 4) * h + 1).resolution == 64
    assert model.choose(KEY, BUILD, levels, [WORK], (160 + 4) * h - 1).resolution == 32
    assert model.choose(KEY, BUILD, levels, [WORK], (40 + 2) * h - 1).resolution == 16
    model.observe_build(BUILD, "level", 32, 3.0)  # its own way measured: cheaper than the bound
    assert model.choose(KEY, BUILD, levels, [WORK], (3 + 2) * h + 1).resolution == 32


def test_lowered_effects_are_tried_at_a_level_before_a_coarser_level():
    model = CostModel()
    full, lowered = Work(1000, 4, 16), Work(1000, 1, 1)
    for r in (32, 64):
        for _ in range(3):
            model.observe(KEY, r, full, primary_ms=4.0 * r / 64, secondary_ms=32.0 * r / 64, other_ms=0.0,
                          secondary_rays=32000)
    assert model.predict(KEY, 64, full) == pytest.approx(36.0)
    assert model.predict(KEY, 64, lowered) == pytest.approx(1.0 + 0.5)
    levels = [(64, "built"), (32, "built"), (16, "built")]
    assert model.choose(KEY, BUILD, levels, [full], 10.0).resolution == 16
    choice = model.choose(KEY, BUILD, levels, [full, lowered], 10.0)
    assert (choice.resolution, choice.variant) == (64, 1)


def test_the_model_is_bounded():
    model = CostModel(max_keys=4)
    for k in range(10):
        _measured(model, {16: 1.0, 32: 2.0}, key=("mesh", k), times=costmodel.WINDOW * 2)
        model.observe_build(("mesh", k), "voxelize", 16, 1.0)
    assert len(model._frames) == 4 and len(model._builds) == 4
    assert not model.measured(("mesh", 0)) and model.measured(("mesh", 9))
    rates = model._frames[("mesh", 9)].under[1].primary.by_res
    assert set(rates) == {16, 32} and all(len(w) == costmodel.WINDOW for w in rates.values())
