"""A query's vectors and colours, and a JSON body's fields: the OpenAPI document's schema (a
pattern, a ``not``, a bound, a type) decides, and the service agrees (issue 31, item 8).

The document is read from the app and judged by jsonschema_rs (the Rust validator schemathesis
uses, an ECMA regex engine: not Python's ``re``, which the service parses with); the texts are
drawn from the pattern itself and from near misses (numbers too big for the engine, exponents
of three digits, underscores, hex, non-ASCII digits and spaces, nan, a part short). A text the
schema admits is a 200, one it refuses a 422 naming the parameter: a grammar wider than the
parser (a number that overflows, an Arabic-Indic digit) or narrower fails here.
"""

from __future__ import annotations

import anyio
import httpx
import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st

from service.app import create_app
from service.settings import Settings
from service_support import MODELS, missing

try:
    import jsonschema_rs
except ImportError:  # pragma: no cover - schemathesis (the test extra) brings it
    jsonschema_rs = None

#: the vector and colour parameters of GET /frame (a raw depth frame validates the whole scene too)
PARAMS = ("eye", "target", "up", "light", "point_light", "background", "color")
BASE = {"resolution": 16, "width": 2, "height": 1, "mode": "depth", "format": "npy"}
#: with an eye or a target drawn (a far one is almost along an axis): an up along no axis
ODD_UP = {"up": "0.3,0.9,-0.2"}


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    return create_app(Settings(data=tmp_path_factory.mktemp("grammar") / "data", models=MODELS, warmup=False))


@pytest.fixture(scope="module")
def spec(app):
    if jsonschema_rs is None:
        missing("jsonschema_rs (the Python package)", "pip install -e '.[test]'")

    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as c:
            return (await c.get("/openapi.json")).json()

    return anyio.run(go)


@pytest.fixture(scope="module")
def schemas(spec):
    out = {}
    for p in spec["paths"]["/meshes/{mesh_id}/frame"]["get"]["parameters"]:
        if p["name"] in PARAMS:
            text = next(s for s in p["schema"].get("anyOf", [p["schema"]]) if s.get("type") != "null")
            out[p["name"]] = text.get("items", text) if text.get("type") == "array" else text
    assert set(out) == set(PARAMS)
    return out


_near = st.sampled_from([
    "1e100", "9.9e99", "1e101", "1e150", "1e307", "1e308", "1e309", "2e308", "1e-99", "1e-100", "1e-400",
    "1" + "0" * 100, "9" * 100, "9" * 101, "0." + "0" * 99 + "1", "1_0", "0x10", "\u0661", "\u00a03", "\x1c3",
    "nan", "inf", "-inf", "", " ", "+5", "-0", ".5", "5.", ".", "e5", "1e", "1.5e+07", "255", "256", "255.0",
    "2.55e2", "-1", "1.5", "007", "0255", " 4 ", "\t4\n", "abc",
])
_number = st.one_of(_near, st.integers(-10**6, 10**6).map(str), st.floats(allow_nan=True).map(repr),
                    st.from_regex(r"[-+]?[0-9]{0,4}(\.[0-9]{0,3})?([eE][-+]?[0-9]{1,4})?", fullmatch=True))
_near_miss = st.one_of(st.lists(_number, min_size=1, max_size=4).map(",".join),
                       st.tuples(_number, _number, _number).map(",".join))


#: every text here, for every parameter, before the drawn ones: each grammar's bounds, and
#: just past them (a point's 1e100, a direction's float64 limit, a zero, foreign characters)
EDGES = [f"{x},0,0" for x in (
    "1e100", "1e101", "9.9e99", "9" * 100, "9" * 101, "1" + "0" * 100, "9" * 300, "9" * 309, "1e307", "1e308",
    "1e309", "2e308", "1e-99", "1e-100", "1e-400", "0", "1_0", "0x10", "\u0661", "\u00a03", "\x1c3", "nan",
    "255", "256", "2.55e2", "+5", "\x853", "\ufeff3")] + [
    "0,0,0", "-0,0.0,.0e5", "0,1e300,0", "1e300,1e300,0", "1,2", "1,2,3,4", ""]


def _texts(draw_schema):
    return st.one_of(st.from_regex(draw_schema["pattern"], fullmatch=True), _near_miss)


@pytest.mark.parametrize("name", PARAMS)
def test_query_vector_is_what_its_schema_admits(app, schemas, name):
    schema = schemas[name]
    valid = jsonschema_rs.validator_for(schema).is_valid

    def answer(text):
        async def go():
            async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                         timeout=300) as c:
                params = {**BASE, **(ODD_UP if name in ("eye", "target") else {}), name: text}
                return await c.get("/meshes/teapot/frame", params=params)

        r = anyio.run(go)
        if valid(text):
            assert r.status_code == 200, (name, text, r.text)
            return "admits"
        assert r.status_code == 422, (name, text, r.status_code)
        detail = r.json()["detail"]
        # a zero up is the camera's 422 (as one along the view is), the schema's `not` says it
        assert detail.startswith(name) or (name == "up" and detail.startswith("camera: up")), (name, text, detail)
        return "refuses"

    verdicts = {text: answer(text) for text in EDGES}
    assert "admits" in verdicts.values() and "refuses" in verdicts.values(), verdicts

    @settings(max_examples=25, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(_texts(schema))
    def check(text):
        event(f"schema {answer(text)}")

    check()


#: JSON bodies on the edges of what the document says (each field's type, bound, enum, `not`),
#: over BASE's frame; none of them a degenerate camera
BODIES = [
    {"ao": 2}, {"ao": 2.0}, {"ao": "2"}, {"ao": True}, {"ao": 2.5}, {"ao_blur": 8}, {"ao_blur": 9},
    {"ambient": 1}, {"ambient": "0.5"}, {"smooth": False}, {"smooth": 0}, {"smooth": "false"},
    {"samples": 4}, {"samples": 4.0}, {"samples": "4"}, {"samples": 3}, {"resolution": 32}, {"resolution": 32.0},
    {"resolution": 48}, {"resolution": "32"}, {"width": 4.0}, {"fov": 45}, {"fov": "45"}, {"fog": None}, {"fog": 0},
    {"secondary_origin": "face"}, {"secondary_origin": 1}, {"format": "npy"}, {"structure": "octree"},
    {"color": [255, 0, 0]}, {"color": [256, 0, 0]}, {"color": [255.0, 0, 0]}, {"color": [254.5, 0, 0]},
    {"color": "255,0,0"}, {"color": [True, 0, 0]}, {"background": [0, 0]},
    {"eye": [1e100, 1, 1]}, {"eye": [1.0000000000000002e100, 1, 1]}, {"eye": ["40", 30, 50]},
    {"eye": "40,30,50"}, {"target": [0, 5, 0]}, {"up": [0, 0, 1e300]}, {"up": [0, 0, 0]}, {"up": [0, -0.0, 0]},
    {"lights": []}, {"lights": None}, {"lights": [{}]}, {"lights": [{"direction": [0, -1, 0], "position": None}]},
    {"lights": [{"direction": [0, -1, 0], "position": [0, 40, 0]}]}, {"lights": [{"direction": [0, 0, 0]}]},
    {"lights": [{"direction": [1e300, 1e300, 0]}]}, {"lights": [{"position": [0, 40, 1e100]}]},
    {"lights": [{"position": [0, 40, 2e100]}]}, {"lights": [{"direction": [0, -1, 0], "intensity": "1"}]},
    {"lights": [{"direction": [0, -1, 0], "shadows": 1}]}, {"lights": [{"position": [0, 40, 0]}] * 32},
    {"lights": [{"position": [0, 40, 0]}] * 33}, {"lights": [{"colour": [1, 2, 3]}]}, {"shadows": True},
]


_ENGINE_WORDS = {"eye": "eye", "target": "target", "up": "up", "lights": "light position"}


def test_frame_body_is_what_its_schema_admits(app, spec):
    """Each body on the document's edges: the schema (jsonschema_rs, with the document's
    components for its $refs) admits it iff the service renders it."""
    post = spec["paths"]["/meshes/{mesh_id}/frame"]["post"]
    ref = post["requestBody"]["content"]["application/json"]["schema"]["$ref"]
    valid = jsonschema_rs.validator_for({"$ref": ref, "components": spec["components"]}).is_valid

    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=300) as c:
            return [await c.post("/meshes/teapot/frame", json={**BASE, **body}) for body in BODIES]

    verdicts = []
    for body, r in zip(BODIES, anyio.run(go)):
        full = {**BASE, **body}
        if valid(full):
            assert r.status_code == 200, (body, r.text)
        else:
            assert r.status_code == 422, (body, r.status_code)
            detail, field = r.json()["detail"], next(iter(body))
            # the engine's own checks (a zero up, a point past 1e100) name their group and the field
            engine_says = detail.startswith(("camera: ", "scene: ")) and _ENGINE_WORDS.get(field, field) in detail
            assert detail.startswith(field) or engine_says, (body, detail)
        verdicts.append(r.status_code)
    assert 200 in verdicts and 422 in verdicts
