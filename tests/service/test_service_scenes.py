"""Scenes over HTTP (issue 5): lights, shadows, AO, smooth normals, fog and colours on
``GET /meshes/{id}/frame`` (query) and ``POST /meshes/{id}/frame`` (JSON body).

Most tests go through httpx's ASGI transport (fast); the last ones run against the live
server fixture. Frames are small (64x48) at resolution 32 so that all of this stays quick.
"""

from __future__ import annotations

import io
import json
from concurrent.futures import ThreadPoolExecutor

import anyio
import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st
from PIL import Image

import engine

from service.app import create_app
from service.rendering import ray_units
from service.schemas import FrameParams, SceneParams
from service.settings import Settings
from service_support import MODELS, assert_blames_a_suspect

MESH = "teapot"
BASE = {"resolution": 32, "width": 64, "height": 48}
SUN = "-1,-2,-1"  # travels down and towards -x/-z: the teapot shadows part of itself


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    settings = Settings(data=tmp_path_factory.mktemp("scenes") / "data", models=MODELS, warmup=False)
    return create_app(settings)


def run(app, *requests):
    """Send (method, params-or-body) requests through the ASGI transport; the responses in order."""

    async def go():
        out = []
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=300) as c:
            for method, arg in requests:
                if method == "GET":
                    out.append(await c.get(f"/meshes/{MESH}/frame", params=arg))
                else:
                    out.append(await c.post(f"/meshes/{MESH}/frame", json=arg))
        return out

    return anyio.run(go)


def get(app, **params):
    (r,) = run(app, ("GET", {**BASE, **params}))
    return r


def post(app, **body):
    (r,) = run(app, ("POST", {**BASE, **body}))
    return r


def rays(r: httpx.Response) -> tuple[int, int, int]:
    return int(r.headers["x-rays-primary"]), int(r.headers["x-rays-shadow"]), int(r.headers["x-rays-ao"])


def hit_pixels(r: httpx.Response) -> int:
    return round(float(r.headers["x-hit-ratio"]) * int(r.headers["x-rays-primary"]))


def effects(r: httpx.Response) -> list[str]:
    v = r.headers["x-effects"]
    return v.split(",") if v else []


def pixels(r: httpx.Response) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGB"))


# -- effects and ray counts -------------------------------------------------------

def test_default_scene_is_the_engine_default(app):
    plain = get(app)
    explicit = get(app, ambient=0.15, ao=0, smooth="true", background="255,255,255", color="200,200,210",
                   shadows="false")
    assert plain.status_code == explicit.status_code == 200, plain.text
    assert plain.content == explicit.content
    assert rays(plain) == (64 * 48, 0, 0)
    assert effects(plain) == ["lambert", "smooth_normals"]


def test_shadows_cast_rays_and_change_the_frame(app):
    lit = get(app, light=SUN, shadows="false")
    shadowed = get(app, light=SUN, shadows="true")
    assert lit.status_code == shadowed.status_code == 200, shadowed.text
    assert rays(lit)[1] == 0 and "shadows" not in effects(lit)
    primary, shadow, ao = rays(shadowed)
    assert primary == 64 * 48 and 0 < shadow <= hit_pixels(shadowed) and ao == 0
    assert "shadows" in effects(shadowed)
    assert shadowed.content != lit.content
    # Shadows only darken: no pixel gets brighter.
    assert (pixels(shadowed).astype(int) <= pixels(lit).astype(int)).all()


def test_shadows_apply_to_every_light_given(app):
    one = get(app, light=SUN, shadows="true")
    two = get(app, light=[SUN, "1,-2,1"], shadows="true")
    assert two.status_code == 200, two.text
    assert rays(two)[1] > rays(one)[1] > 0
    point = get(app, point_light="0,10,0", shadows="true")
    assert point.status_code == 200 and rays(point)[1] > 0, point.text
    # No light given: the default headlight casts the shadows.
    head = get(app, shadows="true")
    assert head.status_code == 200 and rays(head)[1] > 0 and "shadows" in effects(head)


@pytest.mark.parametrize("mode", ["depth", "normals", "jumps"])
def test_other_modes_cast_primary_rays_only(app, mode):
    r = get(app, mode=mode, light=SUN, point_light="0,10,0", shadows="true", ao=8, fog=1)
    assert r.status_code == 200, r.text
    assert rays(r) == (64 * 48, 0, 0)
    assert effects(r) == []


def test_ao_rays_per_hit_pixel(app):
    r = get(app, ao=4)
    assert r.status_code == 200, r.text
    primary, shadow, ao = rays(r)
    assert shadow == 0 and ao > 0
    assert ao == 4 * hit_pixels(r)
    assert "ao" in effects(r)
    assert r.content != get(app).content
    # AO darkens the ambient term: with ambient 0 it has nothing to do and does not run.
    assert rays(get(app, ao=4, ambient=0))[2] == 0


def test_smooth_fog_background_color(app):
    smooth, blocky = get(app, smooth="true"), get(app, smooth="false")
    assert "smooth_normals" in effects(smooth) and "smooth_normals" not in effects(blocky)
    assert smooth.content != blocky.content
    fog = get(app, fog=3, background="0,0,64")
    assert "fog" in effects(fog)
    img = pixels(fog)
    assert (img[0, 0] == [0, 0, 64]).all()  # a corner misses the teapot: background colour
    hit = (img != [0, 0, 64]).any(axis=2)
    assert hit.any() and (img[hit][:, 2] > 0).all()  # the fog (the background colour) tints the hits
    red = pixels(get(app, color="255,0,0", ambient=1))
    assert (red[(red != 255).any(axis=2)] == [255, 0, 0]).all()  # ambient 1: every hit is its albedo


# -- raw frames (format=npy) ---------------------------------------------------------

@pytest.fixture(scope="module")
def engine_teapot():
    """The teapot's k3tree at BASE's resolution, built by the engine directly."""
    mesh = engine.load_mesh(MODELS / f"{MESH}.stl")
    return mesh, engine.build(engine.voxelize(mesh, BASE["resolution"]), "k3tree")


@pytest.mark.parametrize("mode, camera", [("depth", {}), ("shaded", {"eye": [40, 30, 50], "target": [0, 5, 0]}),
                                          ("jumps", {}), ("jumps", {"eye": [40, 30, 50], "fov": 30})])
def test_npy_is_the_engines_depth_or_jumps(app, engine_teapot, mode, camera):
    mesh, structure = engine_teapot
    framing = engine.Camera.framing(mesh.bounds, width=BASE["width"], height=BASE["height"],
                                    fov=camera.get("fov", 60.0))
    cam = engine.Camera(camera.get("eye", framing.eye), camera.get("target", framing.target), up=framing.up,
                        fov=camera.get("fov", 60.0), width=BASE["width"], height=BASE["height"])
    frame = engine.render(structure, cam, mode="depth")
    name, want = ("jumps", frame.jumps) if mode == "jumps" else ("depth", frame.depth)
    query = {k: ",".join(map(str, v)) if isinstance(v, list) else v for k, v in camera.items()}
    # a scene with AO and shadows: a raw frame casts camera rays only, whatever the scene says
    g, p = run(app, ("GET", {**BASE, **query, "mode": mode, "format": "npy", "ao": 4, "shadows": "true"}),
               ("POST", {**BASE, **camera, "mode": mode, "format": "npy", "ao": 4,
                         "lights": [{"shadows": True}]}))
    for r in (g, p):
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "application/octet-stream"
        assert r.headers["content-disposition"] == f'attachment; filename="{name}.npy"'
        got = np.load(io.BytesIO(r.content), allow_pickle=False)
        assert got.dtype == (np.int32 if mode == "jumps" else np.float32) == want.dtype
        np.testing.assert_array_equal(got, want)
        assert rays(r) == (BASE["width"] * BASE["height"], 0, 0) and effects(r) == []
    if mode != "jumps":
        assert np.isinf(want).any() and np.isfinite(want).any()  # misses and hits both checked
    assert get(app, format="tiff").json()["errors"][0]["loc"] == ["query", "format"]


# -- POST with a JSON body ----------------------------------------------------------

SAME = [
    ({}, {}),
    ({"light": SUN, "shadows": "true"}, {"lights": [{"direction": [-1, -2, -1], "shadows": True}]}),
    ({"light": [SUN, "1,-1,0"], "point_light": "0,10,0", "shadows": "true", "ao": 4, "ao_radius": 5,
      "smooth": "false", "fog": 0.5, "background": "10,20,30", "color": "250,200,100", "ambient": 0.3,
      "eye": "40,30,50", "target": "0,5,0", "up": "0,1,0", "fov": 45, "structure": "octree"},
     {"lights": [{"direction": [-1, -2, -1], "shadows": True}, {"direction": [1, -1, 0], "shadows": True},
                 {"position": [0, 10, 0], "shadows": True}],
      "ao": 4, "ao_radius": 5, "smooth": False, "fog": 0.5, "background": [10, 20, 30],
      "color": [250, 200, 100], "ambient": 0.3, "eye": [40, 30, 50], "target": [0, 5, 0], "up": [0, 1, 0],
      "fov": 45, "structure": "octree"}),
    ({"mode": "depth", "ao": 8}, {"mode": "depth", "ao": 8}),
    # anti-aliasing, the AO blur and the secondary rays' origin, each with what it acts on
    ({"samples": 4, "light": SUN, "shadows": "true"},
     {"samples": 4, "lights": [{"direction": [-1, -2, -1], "shadows": True}]}),
    ({"ao": 4, "ao_blur": 2}, {"ao": 4, "ao_blur": 2}),
    ({"ao": 2, "secondary_origin": "face", "point_light": "0,40,15", "shadows": "true", "samples": 2},
     {"ao": 2, "secondary_origin": "face", "lights": [{"position": [0, 40, 15], "shadows": True}], "samples": 2}),
]


@pytest.mark.parametrize("query, body", SAME, ids=range(len(SAME)))
def test_post_returns_the_get_frame(app, query, body):
    g, p = run(app, ("GET", {**BASE, **query}), ("POST", {**BASE, **body}))
    assert g.status_code == p.status_code == 200, (g.text, p.text)
    assert p.headers["content-type"] == "image/png"
    assert p.content == g.content
    assert rays(p) == rays(g) and effects(p) == effects(g)
    if query:  # the parameters reach the frame: not the default one
        (plain,) = run(app, ("GET", BASE))
        assert g.content != plain.content


def test_post_lights_options(app):
    # A light with neither direction nor position is a headlight; [] is ambient only.
    head = post(app, lights=[{"shadows": True}])
    assert head.status_code == 200 and rays(head)[1] > 0, head.text
    assert head.content == get(app, shadows="true").content
    none = post(app, lights=[])
    assert none.status_code == 200 and effects(none) == []
    assert len(np.unique(pixels(none).reshape(-1, 3), axis=0)) <= 2  # background and one flat colour
    dim = post(app, lights=[{"direction": [-1, -2, -1], "intensity": 0.25}])
    assert dim.status_code == 200 and dim.content != get(app, light=SUN).content


@pytest.mark.parametrize("ctype", [None, "text/plain", "application/x-www-form-urlencoded"])
def test_post_needs_json(app, ctype):
    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as c:
            headers = {"Content-Type": ctype} if ctype else {}
            return await c.post(f"/meshes/{MESH}/frame", content=json.dumps(BASE), headers=headers)

    r = anyio.run(go)
    assert r.status_code == 415 and r.json()["detail"].startswith("Content-Type"), r.text


# -- bad values: a 422 naming the field -------------------------------------------------

BAD_QUERY = [
    ({"light": "1,2"}, "light"),
    ({"light": "0,0,0"}, "light"),
    ({"light": "a,b,c"}, "light"),
    ({"light": [SUN, "1,inf,0"]}, "light"),
    ({"light": ["0,-1,0"] * 17}, "light"),
    ({"point_light": "nan,0,0"}, "point_light"),
    ({"point_light": "1,2,3,4"}, "point_light"),
    ({"shadows": "maybe"}, "shadows"),
    ({"ao": -1}, "ao"),
    ({"ao": 1000}, "ao"),
    ({"ao": 1.5}, "ao"),
    ({"ao_radius": 0}, "ao_radius"),
    ({"ao_radius": "inf"}, "ao_radius"),
    ({"smooth": "maybe"}, "smooth"),
    ({"fog": -1}, "fog"),
    ({"fog": "nan"}, "fog"),
    ({"background": "0,0"}, "background"),
    ({"background": "0,0,-1"}, "background"),
    ({"color": "300,0,0"}, "color"),
    ({"color": "1.5,0,0"}, "color"),
    ({"ambient": 2}, "ambient"),
    ({"ambient": -0.1}, "ambient"),
    ({"ambient": "nan"}, "ambient"),
    ({"samples": 3}, "samples"),
    ({"samples": 0}, "samples"),
    ({"samples": 32}, "samples"),
    ({"samples": "x"}, "samples"),
    ({"ao_blur": -1}, "ao_blur"),
    ({"ao_blur": 9}, "ao_blur"),
    ({"ao_blur": 1.5}, "ao_blur"),
    ({"secondary_origin": "edge"}, "secondary_origin"),
    ({"secondary_origin": ""}, "secondary_origin"),
    # the document's grammar of a query vector, no more: finite, a point within 1e100
    ({"eye": "8e876953540,0,0"}, "eye"),
    ({"eye": "1_0,0,0"}, "eye"),
    ({"target": "0x10,0,0"}, "target"),
    ({"point_light": "1e101,0,0"}, "point_light"),
    ({"light": "1e309,0,0"}, "light"),
    ({"color": "2.55e2,0,0"}, "color"),
    ({"color": "+5,0,0"}, "color"),
    ({"background": "\u0661,0,0"}, "background"),  # an Arabic-Indic digit: float() takes it, the grammar not
    ({"resolution": 48}, "resolution"),
]

BAD_BODY = [
    ({"lights": [{"direction": [1, 2]}]}, "lights.0.direction"),
    ({"lights": [{"direction": [0, 0, 0]}]}, "lights.0.direction"),
    ({"lights": [{"direction": [0, -1, 0]}, {"position": ["nan", 0, 0]}]}, "lights.1.position"),
    ({"lights": [{"direction": [0, -1, 0], "position": [0, 0, 0]}]}, "lights.0"),
    ({"lights": [{"direction": [0, -1, 0], "intensity": -1}]}, "lights.0.intensity"),
    ({"lights": [{"direction": [0, -1, 0], "colour": [1, 2, 3]}]}, "lights.0.colour"),
    ({"lights": [{"direction": [0, -1, 0]}] * 33}, "lights"),
    ({"lights": "0,-1,0"}, "lights"),
    ({"ao": -1}, "ao"),
    ({"ao": 1000}, "ao"),
    ({"ao_radius": -3}, "ao_radius"),
    ({"fog": -1}, "fog"),
    ({"color": [300, 0, 0]}, "color"),
    ({"background": [1, 2]}, "background"),
    ({"ambient": 2}, "ambient"),
    ({"smooth": "maybe"}, "smooth"),
    ({"eye": [1, 2]}, "eye"),
    ({"eye": [5, 5, 5], "target": [5, 5, 5]}, "camera"),
    ({"resolution": 100}, "resolution"),
    ({"width": 3000, "height": 3000}, "width"),
    ({"mode": "xray"}, "mode"),
    ({"shadows": True}, "shadows"),  # not a body field: shadows belong to each light
    ({"samples": 3}, "samples"),
    ({"samples": "4"}, "samples"),
    ({"ao_blur": 9}, "ao_blur"),
    ({"ao_blur": -1}, "ao_blur"),
    ({"secondary_origin": "edge"}, "secondary_origin"),
    # a JSON body's numbers are JSON numbers, as the document says: no strings, no booleans
    ({"ao": "2"}, "ao"),
    ({"ao": True}, "ao"),
    ({"ambient": "0.5"}, "ambient"),
    ({"smooth": 1}, "smooth"),
    ({"eye": "40,30,50"}, "eye"),
    ({"eye": ["40", 30, 50]}, "eye"),
    ({"up": [True, 0, 0]}, "up"),
    ({"color": "250,200,100"}, "color"),
    ({"color": [250, 200, 100.5]}, "color"),
    ({"lights": [{"direction": [0, -1, 0], "intensity": "1"}]}, "lights.0.intensity"),
    ({"lights": [{"direction": [0, -1, 0], "shadows": "true"}]}, "lights.0.shadows"),
    ({"resolution": 48}, "resolution"),
]


@pytest.mark.parametrize("params, field", BAD_QUERY, ids=[str(p)[:40] for p, _ in BAD_QUERY])
def test_bad_scene_query_is_422(app, params, field):
    r = get(app, **params)
    assert r.status_code == 422, (params, r.status_code)
    detail = r.json()["detail"]
    assert detail.startswith(field), detail


@pytest.mark.parametrize("body, field", BAD_BODY, ids=[str(b)[:40] for b, _ in BAD_BODY])
def test_bad_body_is_422(app, body, field):
    r = post(app, **body)
    assert r.status_code == 422, (body, r.status_code)
    detail = r.json()["detail"]
    assert detail.startswith(field), detail


def test_body_not_an_object_is_422(app):
    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as c:
            h = {"Content-Type": "application/json"}
            return [await c.post(f"/meshes/{MESH}/frame", content=b, headers=h) for b in (b"{bad", b"[1]", b"")]

    for r in anyio.run(go):
        assert r.status_code == 422 and r.json()["detail"].startswith("body"), r.text


def test_ray_limit_counts_primary_shadow_and_ao_rays(tmp_path):
    # 64x48 pixels, each with one probe ray and its AO rays: ao=8 is 10 rays a pixel
    app = create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False, max_rays=64 * 48 * 10))
    assert get(app, ao=8).status_code == 200
    for r in (get(app, ao=9), post(app, ao=9)):
        assert r.status_code == 422 and r.json()["detail"].startswith("rays:"), r.text
        assert "VOXCAST_MAX_RAYS" in r.json()["detail"]
    assert get(app, ao=9, mode="depth").status_code == 200  # depth casts no AO rays


def test_ray_units_bound_what_a_frame_holds():
    p = FrameParams(width=10, height=10)
    assert ray_units(p, None, "shaded") == (100, 0)
    # Every secondary ray the scene may cast counts (engine.Scene.rays_per_hit): with offset
    # origins (the default) one probe ray per hit, then the AO rays and a shadow ray per light.
    assert ray_units(p, SceneParams(ao=4), "shaded") == (600, 400)
    assert ray_units(p, SceneParams(ao=4, secondary_origin="face"), "shaded") == (500, 400)
    assert ray_units(p, SceneParams(ao=4, ambient=0), "shaded") == (100, 0)
    assert ray_units(p, SceneParams(lights=[{"direction": [0, 1, 0], "shadows": True}] * 3), "shaded") == (500, 0)
    assert ray_units(p, SceneParams(ao=4, lights=[{"shadows": True}]), "shaded") == (700, 400)
    assert ray_units(p, SceneParams(ao=4, lights=[{"shadows": True}]), "depth") == (100, 0)
    # anti-aliasing: every sample is a primary ray with its own secondary rays
    assert ray_units(p, SceneParams(ao=4, samples=4), "shaded") == (2400, 1600)


def test_openapi_documents_the_scene(app):
    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as c:
            return (await c.get("/openapi.json")).json()

    spec = anyio.run(go)
    path = spec["paths"]["/meshes/{mesh_id}/frame"]
    names = {p["name"]: p for p in path["get"]["parameters"]}
    for n in ("light", "point_light", "shadows", "ao", "ao_radius", "smooth", "fog", "background", "color",
              "ambient", "samples", "ao_blur", "secondary_origin"):
        assert n in names and names[n].get("description"), n
    assert names["samples"]["schema"]["enum"] == sorted(engine.SAMPLE_PATTERNS)
    assert names["secondary_origin"]["schema"]["enum"] == list(engine.SECONDARY_ORIGINS)
    assert names["light"]["schema"]["anyOf"][0]["type"] == "array"  # repeatable
    assert names["ao"]["schema"]["maximum"] == 256
    assert names["format"]["schema"]["enum"] == ["png", "npy", *engine.png.LOSSY_FORMATS]
    assert names["format"]["schema"]["default"] == "png"
    for method in ("get", "post"):
        responses = path[method]["responses"]
        assert {"200", "401", "404", "422"} <= set(responses)
        assert {"image/png", "application/octet-stream"} <= set(responses["200"]["content"])  # format=npy
        assert {"X-Rays-Primary", "X-Rays-Shadow", "X-Rays-AO", "X-Effects", "X-Render-Ms", "X-Encode-Ms"} <= set(
            responses["200"]["headers"])
    assert "415" in path["post"]["responses"]
    ref = path["post"]["requestBody"]["content"]["application/json"]["schema"]["$ref"].rsplit("/", 1)[1]
    schemas = spec["components"]["schemas"]
    props = schemas[ref]["properties"]
    for n in ("structure", "resolution", "width", "height", "eye", "target", "up", "fov", "mode",
              "lights", "ambient", "ao", "ao_radius", "smooth", "fog", "background", "color", "format",
              "samples", "ao_blur", "secondary_origin"):
        assert props[n].get("description"), n
    light = schemas["LightSpec"]["properties"]
    for n in ("direction", "position", "intensity", "shadows"):
        assert light[n].get("description"), n


# -- fuzzing the scene query and the POST body: a 200 or a 422 naming a field that could be wrong --

def tagged(good, other):
    """(value, known good): values of ``good`` are valid on their own, ``other`` may be or not."""
    return st.one_of(st.sampled_from(good).map(lambda v: (v, True)), other.map(lambda v: (v, False)))


def _lists(item, **kw):
    """A list of tagged items, itself tagged: known good when every item is."""
    return st.lists(item, **kw).map(lambda items: ([v for v, _ in items], all(g for _, g in items)))


_num = st.one_of(st.integers(-300, 300).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                 st.sampled_from(["", "nan", "inf", "-0", "1e400", "abc", " 3 ", "0.5"]))
_vec = st.one_of(st.lists(_num, min_size=0, max_size=4).map(",".join), st.text(max_size=10))
_bool = tagged(["true", "false", "1", "0", "yes"], st.sampled_from(["maybe", "", "2"]))
_SCENE_FIELDS = {
    "light": _lists(tagged(["-1,-2,-1", "0,-1,0"], st.one_of(st.just("0,0,0"), _vec)), min_size=1, max_size=3),
    "point_light": _lists(tagged(["0,10,0", "5,5,5"], _vec), min_size=1, max_size=2),
    "shadows": _bool,
    "ao": tagged(["0", "2"], st.one_of(st.sampled_from(["-1", "257", "1.5"]), _num)),
    "ao_radius": tagged(["4", "0.5"], st.one_of(st.sampled_from(["0", "-1"]), _num)),
    "smooth": _bool,
    "fog": tagged(["0", "1.5"], st.one_of(st.just("-1"), _num)),
    "background": tagged(["0,0,0", "255,255,255"], st.one_of(st.just("256,0,0"), _vec)),
    "color": tagged(["200,200,210"], st.one_of(st.just("0,0,-1"), _vec)),
    "ambient": tagged(["0", "1", "0.3"], st.one_of(st.just("1.1"), _num)),
    "mode": st.sampled_from(["shaded", "shaded", "depth"]).map(lambda v: (v, True)),
    "samples": tagged(["1", "2", "4"], st.one_of(st.sampled_from(["3", "0", "32", "1.5"]), _num)),
    "ao_blur": tagged(["0", "2"], st.one_of(st.sampled_from(["-1", "9", "1.5"]), _num)),
    "secondary_origin": tagged(list(engine.SECONDARY_ORIGINS), st.text(max_size=8)),
    # views and projections (issue 30); an ortho_height is good only with projection=orthographic
    "view": tagged(list(engine.camera.VIEWS), st.text(max_size=6)),
    "projection": tagged(list(engine.camera.PROJECTIONS), st.text(max_size=6)),
    "ortho_height": st.one_of(st.sampled_from(["40", "0.5", "0", "-1", "nan", "inf"]), _num).map(lambda v: (v, False)),
}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.fixed_dictionaries({}, optional=_SCENE_FIELDS))
def test_fuzz_scene_query(app, sent):
    if sent.get("ao", ("",))[0].strip().isdigit() and int(sent["ao"][0]) > 8:
        sent["ao"] = ("8", True)  # keep the frames that would render fast
    r = get(app, resolution=16, width=16, height=12, **{name: value for name, (value, _) in sent.items()})
    event(str(r.status_code))
    assert r.status_code in (200, 422), (sent, r.status_code, r.text)
    if r.status_code == 422:
        assert_blames_a_suspect(r, sent, "query")


# JSON has no nan or inf (httpx refuses to send them): finite floats, of every size
_json_num = st.one_of(st.integers(-300, 300), st.floats(allow_nan=False, allow_infinity=False),
                      st.sampled_from(["1", "x", None, True, [], {}]))
_json_vec = st.one_of(st.lists(_json_num, min_size=0, max_size=4), st.text(max_size=8), _json_num)
_good_vec = [[40, 30, 50], [5, 5, 5], [0, 0, 0], [-1, -2.5, 1e3]]
_light = st.one_of(
    st.fixed_dictionaries({"direction": st.sampled_from([[-1, -2, -1], [0, -1, 0]])},
                          optional={"intensity": st.sampled_from([0, 0.5, 2]), "shadows": st.booleans()}),
    st.fixed_dictionaries({"position": st.sampled_from([[0, 10, 0], [5, 5, 5]])},
                          optional={"shadows": st.booleans()}),
    st.just({}), st.just({"shadows": True}),
).map(lambda light: (light, True))
_any_light = st.one_of(_light, st.fixed_dictionaries({}, optional={
    "direction": _json_vec, "position": _json_vec, "intensity": _json_num, "shadows": _json_num,
    "colour": _json_vec}).map(lambda light: (light, False)), _json_num.map(lambda v: (v, False)))
_BODY_FIELDS = {
    "structure": tagged(list(engine.KINDS), st.one_of(st.text(max_size=8), _json_num)),
    "resolution": tagged([16, 32], st.sampled_from([8, 100, 4096, 0, -16, 16.5, "16", None, "x", [16]])),
    "width": tagged([1, 8, 16], st.sampled_from([0, -3, 5000, 8.5, "8", None, "x"])),
    "height": tagged([1, 8, 12], st.sampled_from([0, -3, 5000, 8.5, "12", None])),
    "fov": tagged([60, 1.5, 178.9], st.one_of(st.sampled_from([1, 179, 0]), _json_num)),
    # each a valid point on its own; eye == target or up along the view is the camera's error
    "eye": tagged(_good_vec, _json_vec),
    "target": tagged(_good_vec, _json_vec),
    "up": tagged([[0, 1, 0], [0, 0, 1], [1, 0, 0], [0, 0, 0]], _json_vec),
    "mode": tagged(list(engine.MODES), st.one_of(st.text(max_size=8), _json_num)),
    "format": tagged(["png", "npy", *engine.png.LOSSY_FORMATS], st.one_of(st.text(max_size=5), _json_num)),
    "lights": st.one_of(_lists(_light, max_size=3), st.just((None, True)),
                        _lists(_any_light, min_size=1, max_size=3).map(lambda v: (v[0], False)),
                        _json_vec.map(lambda v: (v, False))),
    "ambient": tagged([0, 0.3, 1], _json_num),
    "ao": tagged([0, 2], st.sampled_from([-1, 257, 1.5, "2", None, True])),
    "ao_radius": tagged([4, 0.5], _json_num),
    "smooth": tagged([True, False], st.sampled_from(["maybe", 2, None, "true", [True]])),
    "fog": tagged([None, 0, 1.5], _json_num),
    "background": tagged([[0, 0, 0], [255, 255, 255]], _json_vec),
    "color": tagged([[200, 200, 210]], _json_vec),
    "shadows": st.just((True, False)),  # not a body field (shadows belong to each light): a 422
    "samples": tagged([1, 2, 4], st.one_of(st.sampled_from([3, 0, 32, "4", None, True]), _json_num)),
    "ao_blur": tagged([0, 2], st.one_of(st.sampled_from([-1, 9, 1.5, "2", None, True]), _json_num)),
    "secondary_origin": tagged(list(engine.SECONDARY_ORIGINS), st.one_of(st.text(max_size=8), _json_num)),
    "view": tagged(list(engine.camera.VIEWS), st.one_of(st.text(max_size=6), _json_num)),
    "projection": tagged(list(engine.camera.PROJECTIONS), st.one_of(st.text(max_size=6), _json_num)),
    "ortho_height": st.one_of(st.sampled_from([40, 0.5, 0, -1, "40"]), _json_num).map(lambda v: (v, False)),
}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.fixed_dictionaries({}, optional=_BODY_FIELDS))
def test_fuzz_frame_body(app, sent):
    sent.setdefault("width", (16, True))
    sent.setdefault("height", (12, True))
    sent.setdefault("resolution", (16, True))
    (r,) = run(app, ("POST", {name: value for name, (value, _) in sent.items()}))
    event(str(r.status_code))
    assert r.status_code in (200, 422), (sent, r.status_code, r.text)
    if r.status_code == 422:
        assert_blames_a_suspect(r, sent, "body")


# -- against the live server ------------------------------------------------------------

LIVE = {"resolution": 32, "width": 64, "height": 48}


@pytest.mark.usefixtures("check_alive")
def test_live_scene_frames(client, spider_id):
    url = f"/meshes/{spider_id}/frame"
    lit = client.get(url, params={**LIVE, "light": "0,-1,0.3", "shadows": "false"})
    shadowed = client.get(url, params={**LIVE, "light": "0,-1,0.3", "shadows": "true"})
    assert lit.status_code == shadowed.status_code == 200, shadowed.text
    assert int(lit.headers["x-rays-shadow"]) == 0 < int(shadowed.headers["x-rays-shadow"])
    assert lit.content != shadowed.content
    ao = client.get(url, params={**LIVE, "ao": 4})
    assert ao.status_code == 200 and int(ao.headers["x-rays-ao"]) == 4 * hit_pixels(ao)
    depth = client.get(url, params={**LIVE, "mode": "depth", "light": "0,-1,0", "shadows": "true", "ao": 4})
    assert depth.status_code == 200
    h = depth.headers
    assert (h["x-rays-shadow"], h["x-rays-ao"], h["x-effects"]) == ("0", "0", "")
    body = {**LIVE, "lights": [{"direction": [0, -1, 0.3], "shadows": True}]}
    p = client.post(url, json=body)
    assert p.status_code == 200 and p.content == shadowed.content
    assert p.headers["x-rays-shadow"] == shadowed.headers["x-rays-shadow"]


LIVE_BAD = [
    ("light", "1,2", {"lights": [{"direction": [1, 2]}]}, "lights.0.direction"),
    ("light", "0,0,0", {"lights": [{"direction": [0, 0, 0]}]}, "lights.0.direction"),
    ("ao", "-1", {"ao": -1}, "ao"),
    ("ao", "1000", {"ao": 1000}, "ao"),
    ("fog", "-1", {"fog": -1}, "fog"),
    ("color", "300,0,0", {"color": [300, 0, 0]}, "color"),
    ("ambient", "2", {"ambient": 2}, "ambient"),
    ("smooth", "maybe", {"smooth": "maybe"}, "smooth"),
    ("point_light", "nan,0,0", {"lights": [{"position": ["nan", 0, 0]}]}, "lights.0.position"),
]


@pytest.mark.usefixtures("check_alive")
@pytest.mark.parametrize("field, value, body, body_field", LIVE_BAD, ids=[f"{f}={v}" for f, v, _, _ in LIVE_BAD])
def test_live_bad_scene_values(client, spider_id, field, value, body, body_field):
    r = client.get(f"/meshes/{spider_id}/frame", params={**LIVE, field: value})
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith(field), r.json()
    r = client.post(f"/meshes/{spider_id}/frame", json={**LIVE, **body})
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith(body_field), r.json()


@pytest.mark.usefixtures("check_alive")
def test_live_concurrent_scenes_match_sequential(client, spider_id):
    """A burst of scene frames (GET and POST, every structure) at once: the same bytes and ray
    counts as one at a time, and the same frame through every structure (exact traversal)."""
    scenes = {
        "shadows": ({"light": "0,-1,0.3", "shadows": "true"},
                    {"lights": [{"direction": [0, -1, 0.3], "shadows": True}]}),
        "ao": ({"ao": 4, "ao_radius": 4}, {"ao": 4, "ao_radius": 4}),
        "point": ({"point_light": "0,60,0", "shadows": "true", "fog": 1},
                  {"lights": [{"position": [0, 60, 0], "shadows": True}], "fog": 1}),
    }
    jobs = [(s, name, method) for s in engine.KINDS for name in scenes
            for method in ("GET", "POST")]

    def fetch(job):
        s, name, method = job
        query, body = scenes[name]
        url = f"/meshes/{spider_id}/frame"
        if method == "GET":
            r = client.get(url, params={**LIVE, "structure": s, **query})
        else:
            r = client.post(url, json={**LIVE, "structure": s, **body})
        assert r.status_code == 200, r.text
        return r.content, rays(r)

    with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
        burst = dict(zip(jobs, pool.map(fetch, jobs)))
    for job in jobs:
        assert burst[job] == fetch(job), job
    for name in scenes:
        frames = {burst[(s, name, m)] for s in engine.KINDS for m in ("GET", "POST")}
        assert len(frames) == 1, name
    assert burst[("k3tree", "shadows", "GET")][1][1] > 0 and burst[("k3tree", "ao", "GET")][1][2] > 0
    assert burst[("k3tree", "point", "GET")][1][1] > 0
