"""The OpenAPI document is the API: a property-based fuzzer generates requests from it alone
(schemathesis, seeded) and sends them to a live loopback server that has a token set.

Every answer must be what the document says: no 5xx, a documented status code, a documented
content type and headers, a body matching the documented schema; a request the document
forbids is refused (negative data, ``negative_data_rejection``) and one it allows is
accepted (``positive_data_acceptance``, issue 31), with two exceptions:

* an upload's bytes the document cannot judge (a body that is no mesh): the upload runs
  without ``positive_data_acceptance``;
* the 422s the document states in words because no JSON schema can (they relate several
  fields): a degenerate camera (eye at the target, up along the view), width*height over
  4 Mpixel, a frame over VOXCAST_MAX_RAYS, an ortho_height without projection=orthographic, a
  transparent background asked of a JPEG. Each is let through only when this module's own
  arithmetic on the request agrees it is that case; any other 422 of a schema-valid request
  fails the test;
* a schema-invalid request whose query holds a parameter the document does not name: the
  service ignores unknown query parameters (no OpenAPI query can forbid them), so such a case
  is not held to ``negative_data_rejection``.

Before an operation's generated requests, the few ``SEEDS`` go through the same checks: the
answers a draw reaches only by luck (a turntable's 200: a drawn one is mostly over MAX_RAYS; a
GET frame's 422), so the coverage asserted at the end stays true whatever the draw.

Every answer that carries an ETag (frames, thumbnails, turntables, batches) is sent again with
that ETag in ``If-None-Match``, which a generated header never matches: a GET must answer 304
and a POST 412, each as the document says.
"""
import math

import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import engine

from service.routes.views import MAX_SHEET_PIXELS
from service.schemas import MAX_PIXELS
from service_support import Server, missing

try:
    import schemathesis
    from schemathesis import GenerationMode
except ImportError:  # pragma: no cover - the test extra installs it
    schemathesis = None

TOKEN = "fuzz-token"
EXAMPLES = 15  # per operation and mode (schema-valid, schema-invalid): 10 operations, about 300 requests
# (30 drew 605 in 130 s of a loaded 2-core machine; the routes' own bad-input and query-grammar tests
# and test_service_units' frame-query fuzz cover the parameters one by one)
#: mesh ids the generated requests use half of the time: random ids only ever meet a 404,
#: these reach the frames and stats (the built-ins; deletes of them are a documented 403)
MESH_IDS = ("teapot", "bunny", "menger")
#: small, so that the big frames a generator draws are refused (a "rays" 422) rather than rendered
MAX_RAYS = 1 << 21
UPLOAD = "POST /meshes"
#: schema-valid requests sent before the generated ones, through the same checks: the routes whose
#: 200 (and so the 304 or 412 of its ETag) the coverage asserted at the end needs: a draw reaches
#: them only by luck (most drawn turntables are over MAX_RAYS, half the drawn ids are unknown, a
#: drawn deadline frame has no 304), and the draws differ from run to run of the whole test
SEEDS = {"GET /meshes/{mesh_id}/turntable": [dict(path_parameters={"mesh_id": "teapot"},
                                                  query={"frames": 2, "size": 32, "format": "gif"})],
         "GET /meshes/{mesh_id}/thumbnail": [dict(path_parameters={"mesh_id": "bunny"}, query={"size": 32})],
         "GET /meshes/{mesh_id}/frame": [dict(path_parameters={"mesh_id": "menger"},
                                              query={"width": 32, "height": 24}),
                                         # its 422: run alone the draw reaches one, after the other
                                         # service tests (the server's state) it did not
                                         dict(path_parameters={"mesh_id": "menger"},
                                              query={"width": "wide", "height": 24})],
         "POST /meshes/{mesh_id}/frame": [dict(path_parameters={"mesh_id": "teapot"},
                                               body={"width": 32, "height": 24}, media_type="application/json")],
         "GET /meshes/{mesh_id}/stats": [dict(path_parameters={"mesh_id": "bunny"})]}


def _with_known_mesh(case_and_pick):
    case, pick = case_and_pick
    meta = case.meta
    path_is_valid = meta is None or all(
        info.mode == GenerationMode.POSITIVE for loc, info in meta.components.items()
        if getattr(loc, "value", loc) == "path")
    if pick is not None and path_is_valid and case.path_parameters and "mesh_id" in case.path_parameters:
        case.path_parameters["mesh_id"] = pick
    return case


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    srv = Server(d / "data", d / "server.log", env={"VOXCAST_TOKEN": TOKEN, "VOXCAST_WARMUP": "false",
                                                     "VOXCAST_MAX_RESOLUTION": "64",
                                                     "VOXCAST_MAX_RAYS": str(MAX_RAYS)})
    srv.start()
    yield srv
    srv.stop()


# -- the 422s the document states in words: checked here by arithmetic on the request ---------

def _sent(case) -> dict:
    return dict(case.query or {}) if case.method.upper() == "GET" else dict(case.body or {})


def _vec(v) -> np.ndarray | None:
    if v is None:
        return None
    return np.array([float(p) for p in (v.split(",") if isinstance(v, str) else v)])


def _flag(v) -> bool:
    return v is True or str(v).lower() in ("true", "1", "yes", "on")


def _over_pixels(sent: dict) -> bool:
    return int(sent.get("width", 640)) * int(sent.get("height", 480)) > MAX_PIXELS


def _over_rays(sent: dict, method: str) -> bool:
    """An upper bound of the frame's rays over the limit: every sample a primary ray, and per hit
    at most a probe ray, the AO rays (with ambient > 0) and a shadow ray per shadowed light."""
    return _rays(sent, method) > MAX_RAYS


def _rays(sent: dict, method: str) -> int:
    """The upper bound of a frame's rays that _over_rays compares with the limit."""
    if sent.get("mode", "shaded") != "shaded" or sent.get("format", "png") not in ("png", "jpeg", "webp"):
        return int(sent.get("width", 640)) * int(sent.get("height", 480))
    ao = int(sent.get("ao", 0)) if float(sent.get("ambient", 0.15)) > 0 else 0
    if method == "GET":
        lights = len(sent.get("light") or ()) + len(sent.get("point_light") or ())
        shadowed = (lights or 1) if _flag(sent.get("shadows", False)) else 0
    else:
        shadowed = sum(1 for light in sent.get("lights") or () if light.get("shadows"))
    per_sample = 1 + 1 + ao + shadowed
    pixels = int(sent.get("width", 640)) * int(sent.get("height", 480))
    return pixels * int(sent.get("samples", 1)) * per_sample


def _degenerate_camera(sent: dict, bounds) -> bool:
    """Eye at the target, or up along the view, once the defaults fill what was not sent."""
    if not {"eye", "target", "up"} & set(sent):
        return False  # the default camera is a good one, of every view
    framing = engine.Camera.framing(bounds, fov=float(sent.get("fov", 60.0)), view=sent.get("view"),
                                    projection=sent.get("projection", "perspective"))
    eye, target = _vec(sent.get("eye")), _vec(sent.get("target"))
    eye = framing.eye if eye is None else eye
    target = framing.target if target is None else target
    up = _vec(sent.get("up"))
    up = framing.up if up is None else up  # the view's own up (0,1,0 but for top and bottom)
    view = target - eye
    if not np.linalg.norm(view) > 0:
        return True
    f = view / np.linalg.norm(view)
    u = up / np.abs(up).max()
    return float(np.linalg.norm(np.cross(f, u / np.linalg.norm(u)))) < 1e-6


def _documented_rejection(case, response, bounds_of) -> str | None:
    """The group of a schema-valid request's 422 that the document states in words, when this
    module's arithmetic agrees the request is such a case; else None."""
    if response.status_code != 422 or case.meta is None or case.meta.generation.mode != GenerationMode.POSITIVE:
        return None
    group = response.json().get("detail", "").split(":", 1)[0]
    sent = _sent(case)
    if case.path.endswith("/frames"):  # a batch: its frames' own 422s, the whole batch's rays, a sheet of npy
        return _batch_rejection(group, response.json()["detail"], sent, bounds_of(case.path_parameters["mesh_id"]))
    turntable = case.path.endswith("/turntable")  # its rays: frames x size^2, the whole animation's
    checks = {"width, height": lambda: _over_pixels(sent),
              "rays": lambda: (int(sent.get("frames", 36)) * int(sent.get("size", 256)) ** 2 > MAX_RAYS
                               if turntable else _over_rays(sent, case.method.upper())),
              "camera": lambda: _degenerate_camera(sent, bounds_of(case.path_parameters["mesh_id"])),
              "ortho_height": lambda: sent.get("ortho_height") is not None
              and sent.get("projection", "perspective") != "orthographic",
              "background, format": lambda: _transparent_jpeg(sent)}
    return group if group in checks and checks[group]() else None


def _transparent_jpeg(sent: dict) -> bool:
    """A transparent background asked of a JPEG, which has no alpha channel."""
    return sent.get("format", "png") == "jpeg" and sent.get("background") == "transparent"


def _sheet_pixels(sent: dict) -> int:
    frames = sent["frames"]
    cols = sent.get("columns") or math.ceil(math.sqrt(len(frames)))
    rows = math.ceil(len(frames) / cols)
    return (rows * max(int(f.get("height", 480)) for f in frames)
            * cols * max(int(f.get("width", 640)) for f in frames))


def _batch_rejection(group: str, detail: str, sent: dict, bounds) -> str | None:
    frames = sent.get("frames") or []
    if group.startswith("frames.") and group.split(".")[1].isdigit():  # "frames.3: width, height: ..."
        frame = frames[int(group.split(".")[1])]
        inner = detail.split(":", 2)[1].strip()
        ok = {"width, height": lambda: _over_pixels(frame),
              "ortho_height": lambda: frame.get("ortho_height") is not None
              and frame.get("projection", "perspective") != "orthographic",
              "background, format": lambda: _transparent_jpeg(frame)}
        return group if inner in ok and ok[inner]() else None
    checks = {"rays": lambda: sum(_rays(f, "POST") for f in frames) > MAX_RAYS,
              "layout": lambda: sent.get("layout") == "sheet" and (
                  any(f.get("format", "png") != "png" for f in frames) or _sheet_pixels(sent) > MAX_SHEET_PIXELS),
              "camera": lambda: any(_degenerate_camera(f, bounds) for f in frames)}
    return group if group in checks and checks[group]() else None


def test_every_answer_is_what_the_openapi_document_says(fuzz_server):
    if schemathesis is None:
        missing("schemathesis (the Python package)", "pip install -e '.[test]'")
    schema = schemathesis.openapi.from_url(fuzz_server.url + "/openapi.json")
    auth = {"Authorization": f"Bearer {TOKEN}"}
    bounds: dict[str, list] = {}

    def bounds_of(mesh_id: str) -> list:
        if mesh_id not in bounds:
            r = httpx.get(f"{fuzz_server.url}/meshes/{mesh_id}", headers=auth, timeout=60)
            bounds[mesh_id] = r.json()["bounds"]
        return bounds[mesh_id]

    failures: dict[tuple[str, str], int] = {}
    statuses: set[tuple[str, int]] = set()
    documented: dict[str, int] = {}
    cases = {mode: 0 for mode in GenerationMode}
    accept = schemathesis.checks.positive_data_acceptance

    def revalidate(case, r) -> None:
        """An answer with an ETag asked again with it in If-None-Match (the header the generator
        never matches by chance): a GET's 304, a POST's 412, each as the document says, unrendered."""
        etag = (r.headers.get("etag") or [None])[0] if r.status_code == 200 else None  # a header's values
        if etag is None:
            return
        # the case's own headers (a generated If-None-Match among them) with the ETag in its place
        case.headers = {**{k: v for k, v in (case.headers or {}).items() if k.lower() != "if-none-match"},
                        "If-None-Match": etag}
        again = case.call(headers=auth, timeout=60)
        statuses.add((case.operation.label, again.status_code))
        want = 304 if case.method.upper() == "GET" else 412
        if r.headers.get("x-deadline-ms") and again.status_code == 200:
            # under deadline_ms the server chooses again (no-cache): a 200 must then be another frame
            assert (again.headers.get("etag") or [None])[0] != etag, "If-None-Match: the same frame sent again"
        else:
            assert again.status_code == want, f"If-None-Match: its ETag answered {again.status_code}, not {want}"
        # the answer's form only: whether the request was one to accept was the first answer's question
        case.validate_response(again, headers=auth,
                               excluded_checks=[accept, schemathesis.checks.negative_data_rejection])

    for result in schema.get_all_operations():
        op = result.ok()
        declared = {p.name for p in op.query}
        modes = st.one_of(op.as_strategy(GenerationMode.POSITIVE), op.as_strategy(GenerationMode.NEGATIVE))

        def check(case):
            r = None
            try:
                r = case.call(headers=auth, timeout=60)
                statuses.add((op.label, r.status_code))
                group = None if op.label == UPLOAD else _documented_rejection(case, r, bounds_of)
                if group is not None:
                    documented[group] = documented.get(group, 0) + 1
                excluded = [accept] if op.label == UPLOAD or group is not None else []
                if r.status_code < 400 and set(case.query or {}) - declared:
                    # a query parameter the document does not name is ignored, as HTTP services do
                    # (an OpenAPI query cannot be closed like a JSON object): only its presence made
                    # the case schema-invalid, so the answer it gets says nothing about the document
                    excluded.append(schemathesis.checks.negative_data_rejection)
                    documented["unknown query parameter"] = documented.get("unknown query parameter", 0) + 1
                case.validate_response(r, headers=auth, excluded_checks=excluded)
                revalidate(case, r)
            except BaseException as e:  # noqa: BLE001  (a failure group: count each kind once)
                # an image's bytes are no text: show the start of a body only when it decodes
                answer = "" if r is None else f" ({r.status_code} {r.content[:100].decode('utf-8', 'replace')})"
                for sub in getattr(e, "exceptions", [e]):
                    key = (op.label, str(sub).strip().splitlines()[0][:200] + answer)
                    failures[key] = failures.get(key, 0) + 1

        @settings(max_examples=2 * EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck), phases=[Phase.generate])
        @given(st.tuples(modes, st.one_of(st.none(), st.sampled_from(MESH_IDS))).map(_with_known_mesh))
        def run(case):
            if case.meta is not None:
                cases[case.meta.generation.mode] += 1
            check(case)

        for seed in SEEDS.get(op.label, []):
            check(op.Case(**seed))
        run()
    print(f"schemathesis: {dict((m.value, n) for m, n in cases.items())} cases, the 422s stated in words: {documented}")
    assert cases[GenerationMode.POSITIVE] >= 5 * EXAMPLES and cases[GenerationMode.NEGATIVE] >= 3 * EXAMPLES, cases
    # the fuzz reached the work, not only the front door
    for answered in (("GET /meshes/{mesh_id}/frame", 200), ("GET /meshes/{mesh_id}/frame", 422),
                     ("GET /meshes/{mesh_id}/stats", 200), ("POST /meshes/{mesh_id}/frame", 200),
                     ("POST /meshes/{mesh_id}/frame", 422), ("GET /meshes/{mesh_id}/frame", 304),
                     ("POST /meshes/{mesh_id}/frame", 412), *((f"GET /meshes/{{mesh_id}}/{route}", status)
                                                              for route in ("thumbnail", "turntable")
                                                              for status in (200, 304, 422))):
        assert answered in statuses, (answered, sorted(statuses))
    assert not failures, "\n".join(f"{n}x {label}: {what}" for (label, what), n in failures.items())
