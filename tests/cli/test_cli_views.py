"""``voxcast render --view/--projection/--ortho-height`` (issue 30): the engine's named views, pixel for pixel."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import engine
from voxcast.cli import main

from cli_support import SMALL

W, H = 48, 36


def png(path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))


@pytest.mark.parametrize("view, projection", [("front", "orthographic"), ("iso", "perspective"),
                                              ("top", "orthographic")])
def test_view_is_the_engines_view(tmp_path, teapot, teapot_grid, view, projection):
    out = tmp_path / "view.png"
    assert main(["render", "teapot", *SMALL, "--view", view, "--projection", projection, "-o", str(out)]) == 0
    cam = engine.Camera.view(teapot.bounds, view, W, H, projection=projection)
    want = engine.render(engine.build(teapot_grid, "k3tree"), cam).rgb
    assert np.array_equal(png(out), want)


def test_ortho_height_and_an_explicit_eye_override_the_view(tmp_path, teapot, teapot_grid):
    out = tmp_path / "o.png"
    assert main(["render", "teapot", *SMALL, "--view", "right", "--projection", "orthographic",
                 "--ortho-height", "70", "--eye", "80,10,20", "-o", str(out)]) == 0
    cam = engine.Camera.framing_with(teapot.bounds, eye=(80.0, 10.0, 20.0), width=W, height=H,
                                     projection="orthographic", ortho_height=70.0, view="right")
    assert np.array_equal(png(out), engine.render(engine.build(teapot_grid, "k3tree"), cam).rgb)
    plain = tmp_path / "plain.png"
    assert main(["render", "teapot", *SMALL, "--view", "right", "--projection", "orthographic",
                 "-o", str(plain)]) == 0
    assert not np.array_equal(png(out), png(plain))


@pytest.mark.parametrize("args, words", [(["--view", "diagonal"], "--view"),
                                         (["--projection", "fisheye"], "--projection"),
                                         (["--ortho-height", "10"], "ortho_height"),
                                         (["--projection", "orthographic", "--ortho-height", "-1"], "ortho_height")])
def test_bad_view_options_are_one_error_line(tmp_path, capsys, args, words):
    status = main(["render", "teapot", *SMALL, *args, "-o", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert status != 0 and err.startswith("voxcast: error:") and words in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "x.png").exists()
