"""``voxcast turntable`` and ``voxcast thumbnails`` (issue 30): the engine's orbit and views, pixel for pixel."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import engine
from voxcast.cli import main

from cli_support import RESOLUTION, ROOT, TEAPOT


def frames_of(path) -> list[np.ndarray]:
    im = Image.open(path)
    out = []
    for i in range(getattr(im, "n_frames", 1)):
        im.seek(i)
        out.append(np.asarray(im.convert("RGB")))
    return out


def test_apng_turntable_is_the_engines_orbit(tmp_path, teapot, teapot_grid):
    out = tmp_path / "spin.png"
    assert main(["turntable", "teapot", "-o", str(out), "--frames", "4", "--size", "20",
                 "-r", str(RESOLUTION)]) == 0
    assert Image.open(out).format == "PNG"  # an APNG: lossless, whatever the colours
    got = frames_of(out)
    structure = engine.build(teapot_grid, "k3tree")
    cams = engine.Camera.orbit(teapot.bounds, 4, 20, 20)
    assert len(got) == 4
    for frame, cam in zip(got, cams):
        assert np.array_equal(frame, engine.render(structure, cam).rgb)


@pytest.mark.parametrize("suffix, fmt", [(".webp", "WEBP"), (".gif", "GIF")])
def test_webp_and_gif_turntables_have_every_frame(tmp_path, suffix, fmt):
    out = tmp_path / f"spin{suffix}"
    assert main(["turntable", "teapot", "-o", str(out), "--frames", "3", "--size", "16", "-r", "16"]) == 0
    im = Image.open(out)
    assert im.format == fmt and im.size == (16, 16) and im.n_frames == 3


@pytest.mark.parametrize("args, words", [(["-o", "spin.tiff"], "extension"), (["-o", "s.gif", "--frames", "0"], "--frames"),
                                         (["-o", "s.gif", "--size", "0"], "width")])
def test_bad_turntable_options_are_one_error_line(tmp_path, capsys, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)
    assert main(["turntable", "teapot", "-r", "16", *args]) != 0
    err = capsys.readouterr().err
    assert err.startswith("voxcast: error:") and words in err and len(err.splitlines()) == 1, err
    assert not list(tmp_path.iterdir())


def test_thumbnails_of_a_folder_and_files_go_past_a_bad_file(tmp_path, capsys, teapot, teapot_grid):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "teapot.stl").write_bytes(TEAPOT.read_bytes())
    (meshes / "broken.stl").write_bytes(b"solid nothing\nthis is no mesh\n")
    (meshes / "notes.txt").write_text("not a mesh file: skipped")
    sphere = ROOT / "tests" / "data" / "sphereWithHole.stl"
    out = tmp_path / "thumbs"
    status = main(["thumbnails", str(meshes), str(sphere), "-o", str(out), "--size", "24", "-r", str(RESOLUTION),
                   "--view", "front"])
    err = capsys.readouterr().err
    assert status == 1
    lines = err.splitlines()
    assert len(lines) == 2 and "broken.stl" in lines[0] and "1 of 3 meshes failed" in lines[1], err
    assert sorted(p.name for p in out.iterdir()) == ["sphereWithHole.png", "teapot.png"]
    want = engine.render(engine.build(teapot_grid, "k3tree"), engine.Camera.view(teapot.bounds, "front", 24, 24)).rgb
    assert np.array_equal(np.asarray(Image.open(out / "teapot.png").convert("RGB")), want)
    sphere_mesh = engine.load_mesh(sphere)
    want = engine.render(engine.build(engine.voxelize(sphere_mesh, RESOLUTION), "k3tree"),
                         engine.Camera.view(sphere_mesh.bounds, "front", 24, 24)).rgb
    assert np.array_equal(np.asarray(Image.open(out / "sphereWithHole.png").convert("RGB")), want)


def test_thumbnails_default_resolution_follows_the_size(tmp_path, teapot):
    assert main(["thumbnails", "teapot", "-o", str(tmp_path), "--size", "20"]) == 0  # 20 px: a 32^3 grid
    want = engine.render(engine.build(engine.voxelize(teapot, 32), "k3tree"),
                         engine.Camera.view(teapot.bounds, "iso", 20, 20)).rgb
    assert np.array_equal(np.asarray(Image.open(tmp_path / "teapot.png").convert("RGB")), want)


@pytest.mark.parametrize("flag, transparent", [([], True), (["--transparent"], True), (["--no-transparent"], False)])
def test_thumbnails_are_transparent_by_default_as_the_route(tmp_path, teapot, teapot_grid, flag, transparent):
    assert main(["thumbnails", "teapot", "-o", str(tmp_path), "--size", "20", "-r", str(RESOLUTION), *flag]) == 0
    im = Image.open(tmp_path / "teapot.png")
    frame = engine.render(engine.build(teapot_grid, "k3tree"), engine.Camera.view(teapot.bounds, "iso", 20, 20),
                          alpha=transparent)
    assert im.mode == ("RGBA" if transparent else "RGB")
    assert np.array_equal(np.asarray(im), frame.rgba() if transparent else frame.rgb)
    if transparent:  # misses clear, covered pixels opaque: the alpha is there to be seen
        assert (frame.alpha == 0).any() and (frame.alpha == 255).any()


def test_thumbnails_help_says_the_default_is_transparent(capsys):
    assert main(["thumbnails", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--transparent, --no-transparent" in out and "(the default, as GET /meshes/{id}/thumbnail's)" in out


def test_surface_contour_thumbnails_and_turntables_are_the_engines_contour_frames(tmp_path, teapot):
    grid = engine.voxelize(teapot, RESOLUTION, contours=True)
    s = engine.build(grid, "octree")
    view = engine.render(s, engine.Camera.view(teapot.bounds, "iso", 20, 20), alpha=True, surface="contour")
    voxel = engine.render(s, engine.Camera.view(teapot.bounds, "iso", 20, 20), alpha=True)
    assert not np.array_equal(view.rgba(), voxel.rgba())  # the slabs change the teapot's picture at 32^3
    for surface, want in (("contour", view), ("voxel", voxel)):
        out = tmp_path / surface
        assert main(["thumbnails", "teapot", "-o", str(out), "--size", "20", "-r", str(RESOLUTION),
                     "--structure", "octree", "--surface", surface]) == 0
        assert np.array_equal(np.asarray(Image.open(out / "teapot.png")), want.rgba()), surface
    out = tmp_path / "spin.png"
    assert main(["turntable", "teapot", "-o", str(out), "--frames", "3", "--size", "20", "-r", str(RESOLUTION),
                 "--surface", "contour"]) == 0
    cams = engine.Camera.orbit(teapot.bounds, 3, 20, 20)
    got = frames_of(out)
    assert len(got) == 3
    for frame, cam in zip(got, cams):  # through the k3tree: the octree's pixels, as every structure's
        assert np.array_equal(frame, engine.render(s, cam, surface="contour").rgb)


@pytest.mark.parametrize("command", [["thumbnails", "teapot", "-o", "thumbs"], ["turntable", "teapot", "-o", "s.gif"]])
def test_a_bad_surface_is_a_usage_error(tmp_path, capsys, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    assert main([*command, "--size", "8", "-r", "16", "--surface", "mesh"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("voxcast: error:") and "--surface" in err and "contour" in err, err
    assert not list(tmp_path.iterdir())
