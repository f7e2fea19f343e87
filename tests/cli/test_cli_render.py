"""``voxcast render``: the pixels, depth and jumps are the engine's for the same camera and scene."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import engine
from voxcast.cli import join_vector_values, main

from cli_support import SMALL


def engine_frame(grid, kind, cam, mode="shaded", scene=None):
    return engine.render(engine.build(grid, kind), cam, mode, scene)


def test_png_is_the_engine_frame_of_the_default_framing(tmp_path, teapot, teapot_grid, capsys):
    out = tmp_path / "frame.png"
    assert main(["render", "teapot", *SMALL, "-o", str(out)]) == 0
    cam = engine.Camera.framing(teapot.bounds, width=48, height=36)
    expected = engine_frame(teapot_grid, "k3tree", cam)
    png = np.asarray(Image.open(out).convert("RGB"))
    assert png.shape == (36, 48, 3)
    assert np.array_equal(png, expected.rgb)
    assert capsys.readouterr().err == ""  # stderr is not a terminal: no progress lines


def test_depth_npy_is_float32_and_exactly_the_engine_depth(tmp_path, teapot_grid):
    out = tmp_path / "depth.npy"
    eye, target = (60.0, 20.0, 40.0), (0.0, 5.0, 15.0)
    args = ["render", "teapot", *SMALL, "--structure", "octree", "--eye", "60,20,40", "--target", "0,5,15",
            "--fov", "40", "-o", str(out)]
    assert main(args) == 0
    cam = engine.Camera(eye, target, width=48, height=36, fov=40)
    expected = engine_frame(teapot_grid, "octree", cam).depth
    depth = np.load(out)
    assert depth.dtype == np.float32 and depth.shape == (36, 48)
    assert np.isinf(depth).any() and np.isfinite(depth).any()  # the frame has misses and hits
    assert np.array_equal(depth, expected)


def test_jumps_as_output_and_beside_a_png(tmp_path, teapot, teapot_grid):
    cam = engine.Camera.framing(teapot.bounds, width=48, height=36)
    expected = engine_frame(teapot_grid, "array", cam, "jumps")
    as_output, beside = tmp_path / "jumps.npy", tmp_path / "beside.npy"
    assert main(["render", "teapot", *SMALL, "--structure", "array", "--mode", "jumps", "-o", str(as_output)]) == 0
    assert main(["render", "teapot", *SMALL, "--structure", "array", "--mode", "jumps",
                 "-o", str(tmp_path / "heat.png"), "--jumps-out", str(beside)]) == 0
    for path in (as_output, beside):
        jumps = np.load(path)
        assert jumps.dtype == np.int32 and jumps.shape == (36, 48)
        assert np.array_equal(jumps, expected.jumps)
    heat = np.asarray(Image.open(tmp_path / "heat.png").convert("RGB"))
    assert np.array_equal(heat, expected.rgb)


def test_scene_options_build_the_services_scene(tmp_path, teapot, teapot_grid):
    out = tmp_path / "lit.png"
    args = ["render", "teapot", *SMALL, "--light", "-1,-2,-1", "--point-light", "10,40,10", "--shadows",
            "--ao", "2", "--ao-radius", "4", "--fog", "0.5", "--background", "10,20,30", "--color", "250,0,0",
            "--ambient", "0.3", "--no-smooth", "--secondary-origin", "face", "--ao-blur", "1", "--samples", "2",
            "-o", str(out)]
    assert main(args) == 0
    scene = engine.Scene(
        lights=(engine.Light(direction=(-1, -2, -1), shadows=True), engine.Light(position=(10, 40, 10), shadows=True)),
        ambient=0.3, ao_samples=2, ao_radius=4.0, smooth_normals=False, fog=(0.5, (10, 20, 30)),
        background=(10, 20, 30), color=(250, 0, 0), secondary_origin="face", ao_blur=1, samples=2)
    cam = engine.Camera.framing(teapot.bounds, width=48, height=36)
    expected = engine_frame(teapot_grid, "k3tree", cam, scene=scene)
    assert expected.stats["effects"] == ["lambert", "shadows", "ao", "ao_blur", "fog"]
    assert expected.stats["samples"] == 2
    assert np.array_equal(np.asarray(Image.open(out).convert("RGB")), expected.rgb)


def test_shadows_without_a_light_shadow_the_headlight(tmp_path, teapot, teapot_grid):
    out = tmp_path / "head.png"
    assert main(["render", "teapot", *SMALL, "--shadows", "-o", str(out)]) == 0
    cam = engine.Camera.framing(teapot.bounds, width=48, height=36)
    expected = engine_frame(teapot_grid, "k3tree", cam, scene=engine.Scene(lights=(engine.Light(shadows=True),)))
    assert np.array_equal(np.asarray(Image.open(out).convert("RGB")), expected.rgb)


@pytest.mark.parametrize("argv, joined", [
    (["--light", "-1,-2,-1"], ["--light=-1,-2,-1"]),
    (["--eye", "-.5,1,2", "--up", "0,1,0"], ["--eye=-.5,1,2", "--up", "0,1,0"]),
    (["--light", "--shadows"], ["--light", "--shadows"]),  # a missing value stays an argparse error
    (["-o", "-1,2,3.png"], ["-o", "-1,2,3.png"]),  # only the vector options are touched
])
def test_negative_vectors_reach_argparse_as_values(argv, joined):
    assert join_vector_values(argv) == joined


def test_surface_contour_is_the_engines_contour_frame(tmp_path, teapot, teapot_grid):
    eye, target = (60.0, 20.0, 40.0), (0.0, 5.0, 15.0)
    cam = engine.Camera(eye, target, width=48, height=36)
    s = engine.build(engine.voxelize(teapot, teapot_grid.resolution, contours=True), "octree")
    want = {surface: engine.render(s, cam, surface=surface).depth for surface in engine.SURFACES}
    assert not np.array_equal(want["voxel"], want["contour"])  # the camera tells the surfaces apart
    for surface in engine.SURFACES:
        out = tmp_path / f"{surface}.npy"
        args = ["render", "teapot", *SMALL, "--structure", "octree", "--eye", "60,20,40", "--target", "0,5,15",
                "--surface", surface, "-o", str(out)]
        assert main(args) == 0
        assert np.array_equal(np.load(out), want[surface]), surface
    out = tmp_path / "default.npy"
    assert main(["render", "teapot", *SMALL, "--structure", "octree", "--eye", "60,20,40", "--target", "0,5,15",
                 "-o", str(out)]) == 0
    assert np.array_equal(np.load(out), want["voxel"])  # the default: the voxels
    assert main(["render", "teapot", *SMALL, "--surface", "mesh", "-o", str(out)]) == 2  # argparse's usage error
