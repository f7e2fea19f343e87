"""The live server's PNG frames against ``engine.render`` of the same scene (issue 31, item 1).

Every scene parameter of the HTTP API (lights directional, point and several, shadows, AO,
its radius and blur, smooth normals, fog, colours, ambient, samples, secondary_origin, the
camera and the structure) is sent over GET and POST to the session's live server; the decoded
PNG must be, pixel for pixel, the engine's frame of an ``engine.Scene`` this module writes by
hand from the engine's own names (not through the service's request models or
``SCENE_PARAMS``), so a parameter the service drops, renames or maps wrongly shows.

Each case also asserts that its parameter changes the engine's picture (against the same
scene without it): a parameter that did nothing on this mesh could be dropped unseen.
Frames are 64x48 at resolution 32: the whole module renders in about a second.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

import engine

from service_support import MODELS

MESH = "teapot"
LIVE = {"resolution": 32, "width": 64, "height": 48}
SUN = (-1.0, -2.0, -1.0)     # down and towards -x/-z: the teapot shadows part of itself
SIDE = (1.0, -1.0, 0.0)
LAMP = (0.0, 40.0, 15.0)     # a point light above the teapot (its bounds: y in -19.7..19.7)


def q(v) -> str:
    return ",".join(f"{x:g}" for x in v)


def light(direction=None, position=None, intensity=1.0, shadows=False):
    return engine.Light(direction=direction, position=position, intensity=intensity, shadows=shadows)


#: (id, GET query (None: a body-only case), POST body, the engine's scene, the same scene
#: without the parameter under test, the camera (None: the default framing camera))
CASES = [
    ("headlight", {}, {}, engine.Scene(), engine.Scene(lights=()), None),
    ("sun", {"light": q(SUN)}, {"lights": [{"direction": list(SUN)}]},
     engine.Scene(lights=(light(SUN),)), engine.Scene(), None),
    ("sun-shadows", {"light": q(SUN), "shadows": "true"}, {"lights": [{"direction": list(SUN), "shadows": True}]},
     engine.Scene(lights=(light(SUN, shadows=True),)), engine.Scene(lights=(light(SUN),)), None),
    ("point-shadows", {"point_light": q(LAMP), "shadows": "true"},
     {"lights": [{"position": list(LAMP), "shadows": True}]},
     engine.Scene(lights=(light(position=LAMP, shadows=True),)), engine.Scene(lights=(light(position=LAMP),)), None),
    ("several", {"light": [q(SUN), q(SIDE)], "point_light": q(LAMP), "shadows": "true"},
     {"lights": [{"direction": list(SUN), "shadows": True}, {"direction": list(SIDE), "shadows": True},
                 {"position": list(LAMP), "shadows": True}]},
     engine.Scene(lights=(light(SUN, shadows=True), light(SIDE, shadows=True), light(position=LAMP, shadows=True))),
     engine.Scene(lights=(light(SUN, shadows=True),)), None),
    ("headlight-shadows", {"shadows": "true"}, {"lights": [{"shadows": True}]},
     engine.Scene(lights=(light(shadows=True),)), engine.Scene(), None),
    ("ambient-only", None, {"lights": []}, engine.Scene(lights=()), engine.Scene(), None),
    ("ao", {"ao": 4, "ao_radius": 5}, {"ao": 4, "ao_radius": 5},
     engine.Scene(ao_samples=4, ao_radius=5.0), engine.Scene(), None),
    ("ao-radius", {"ao": 4, "ao_radius": 2.5}, {"ao": 4, "ao_radius": 2.5},
     engine.Scene(ao_samples=4, ao_radius=2.5), engine.Scene(ao_samples=4), None),
    ("ao-blur", {"ao": 4, "ao_blur": 2}, {"ao": 4, "ao_blur": 2},
     engine.Scene(ao_samples=4, ao_blur=2), engine.Scene(ao_samples=4), None),
    ("fog-colours", {"fog": 2, "background": "0,0,64", "color": "250,200,100", "ambient": 0.3},
     {"fog": 2, "background": [0, 0, 64], "color": [250, 200, 100], "ambient": 0.3},
     engine.Scene(fog=2.0, background=(0, 0, 64), color=(250, 200, 100), ambient=0.3),
     engine.Scene(background=(0, 0, 64), color=(250, 200, 100), ambient=0.3), None),
    ("colour", {"color": "250,200,100"}, {"color": [250, 200, 100]},
     engine.Scene(color=(250, 200, 100)), engine.Scene(), None),
    ("ambient", {"ambient": 0.6}, {"ambient": 0.6}, engine.Scene(ambient=0.6), engine.Scene(), None),
    ("blocky", {"smooth": "false"}, {"smooth": False}, engine.Scene(smooth_normals=False), engine.Scene(), None),
    ("samples", {"samples": 4}, {"samples": 4}, engine.Scene(samples=4), engine.Scene(), None),
    ("samples-2-ao", {"samples": 2, "ao": 2}, {"samples": 2, "ao": 2},
     engine.Scene(samples=2, ao_samples=2), engine.Scene(ao_samples=2), None),
    ("face-origin", {"light": q(SUN), "shadows": "true", "ao": 4, "secondary_origin": "face"},
     {"lights": [{"direction": list(SUN), "shadows": True}], "ao": 4, "secondary_origin": "face"},
     engine.Scene(lights=(light(SUN, shadows=True),), ao_samples=4, secondary_origin="face"),
     engine.Scene(lights=(light(SUN, shadows=True),), ao_samples=4), None),
    ("intensity", None, {"lights": [{"direction": list(SUN), "intensity": 0.4}, {"position": list(LAMP)}]},
     engine.Scene(lights=(light(SUN, intensity=0.4), light(position=LAMP))),
     engine.Scene(lights=(light(SUN), light(position=LAMP))), None),
    ("camera-octree", {"eye": "40,30,50", "target": "0,5,0", "up": "0,0,1", "fov": 45, "structure": "octree",
                       "light": q(SUN), "shadows": "true"},
     {"eye": [40, 30, 50], "target": [0, 5, 0], "up": [0, 0, 1], "fov": 45, "structure": "octree",
      "lights": [{"direction": list(SUN), "shadows": True}]},
     engine.Scene(lights=(light(SUN, shadows=True),)), engine.Scene(lights=(light(SUN),)),
     {"eye": (40, 30, 50), "target": (0, 5, 0), "up": (0, 0, 1), "fov": 45}),
]


@pytest.fixture(scope="module")
def teapot():
    """The teapot's mesh and its structures at LIVE's resolution, built by the engine directly."""
    mesh = engine.load_mesh(MODELS / f"{MESH}.stl")
    grid = engine.voxelize(mesh, LIVE["resolution"])
    return mesh, {kind: engine.build(grid, kind) for kind in ("k3tree", "octree")}


def engine_frame(teapot, scene, camera, structure):
    mesh, structures = teapot
    w, h = LIVE["width"], LIVE["height"]
    if camera is None:
        cam = engine.Camera.framing(mesh.bounds, width=w, height=h)
    else:
        cam = engine.Camera(camera["eye"], camera["target"], up=camera["up"], fov=camera["fov"], width=w, height=h)
    return engine.render(structures[structure], cam, mode="shaded", scene=scene)


def decoded(r) -> np.ndarray:
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGB"))


@pytest.mark.usefixtures("check_alive")
@pytest.mark.parametrize("name, query, body, scene, without, camera", CASES, ids=[c[0] for c in CASES])
def test_live_png_is_the_engines_frame(client, teapot, name, query, body, scene, without, camera):
    structure = (query or body).get("structure", "k3tree")
    want = engine_frame(teapot, scene, camera, structure)
    # the parameter under test reaches the engine's pixels: without it, another picture
    other = engine_frame(teapot, without, camera, structure)
    assert (other.rgb != want.rgb).any(), f"{name}: the parameter does not change this frame"
    url = f"/meshes/{MESH}/frame"
    answers = []
    if query is not None:
        answers.append(("GET", client.get(url, params={**LIVE, **query})))
    answers.append(("POST", client.post(url, json={**LIVE, **body})))
    for method, r in answers:
        got = decoded(r)
        assert got.shape == want.rgb.shape, (method, got.shape)
        bad = (got != want.rgb).any(axis=2)
        assert not bad.any(), f"{method} {name}: {int(bad.sum())} of {bad.size} pixels differ from engine.render"
        for kind in engine.RAY_KINDS:
            assert int(r.headers[f"x-rays-{kind}"]) == int(want.stats["rays"][kind]), (method, kind)
        assert r.headers["x-effects"] == ",".join(map(str, want.stats["effects"])), method
