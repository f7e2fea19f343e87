"""Render the pictures in README.md and docs/ with the engine (python docs/make_pictures.py;
``python docs/make_pictures.py closeup`` renders the voxels-and-contours close-up alone)."""
from __future__ import annotations

import pathlib
import sys

import numpy as np

import engine
from engine.png import encode_png

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "img"


def closeup() -> None:
    """The bunny's head at 128^3, the same camera and light, through the voxels (left) and their
    conservative contours (right, ``surface="contour"``), side by side: docs/img/bunny_closeup_contours.png."""
    mesh = engine.load_mesh(ROOT / "models" / "bunny.stl")
    s = engine.build(engine.voxelize(mesh, 128, contours=True), "k3tree")
    target = np.array([-0.058, 0.14, 0.0])
    toward_eye = np.array([0.2, 0.35, 1.0]) / np.linalg.norm([0.2, 0.35, 1.0])  # the README's bunny view
    cam = engine.Camera(target + 0.24 * toward_eye, target, up=(0, 1, 0), fov=30, width=320, height=320)
    scene = engine.Scene(lights=(engine.Light(direction=(-0.6, -1.0, -0.5)),))
    halves = []
    for surface in engine.SURFACES:
        frame = engine.render(s, cam, "shaded", scene, surface=surface)
        halves.append(frame.rgb)
        print("closeup", surface, frame.stats["surface"], f"{frame.stats['seconds']:.3f} s")
    gap = np.full((cam.height, 6, 3), 255, np.uint8)
    (OUT / "bunny_closeup_contours.png").write_bytes(encode_png(np.concatenate([halves[0], gap, halves[1]], axis=1), 9))


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    if sys.argv[1:] == ["closeup"]:
        closeup()
        return
    mesh = engine.load_mesh(ROOT / "models" / "bunny.stl")
    grid = engine.voxelize(mesh, 512)
    s = engine.build(grid, "k3tree")
    cam = engine.Camera.framing(mesh.bounds, 640, 480, fov=40, direction=(0.2, 0.35, 1.0))
    sun = (-0.6, -1.0, -0.5)
    scenes = {
        "bunny_shaded": None,
        "bunny_lambert": engine.Scene(lights=(engine.Light(direction=sun),)),
        "bunny_shadows": engine.Scene(lights=(engine.Light(direction=sun, shadows=True),)),
        "bunny_ao": engine.Scene(lights=(engine.Light(direction=sun),), ambient=0.35,
                                 ao_samples=16, ao_radius=12.0),
    }
    for name, scene in scenes.items():
        frame = engine.render(s, cam, "shaded", scene)
        (OUT / f"{name}.png").write_bytes(frame.to_png(compress_level=9))
        print(name, frame.stats["effects"], frame.stats["rays"], f"{frame.stats['seconds']:.3f} s")
    for mode in ("depth", "normals", "jumps"):
        frame = engine.render(s, cam, mode)
        (OUT / f"bunny_{mode}.png").write_bytes(frame.to_png(compress_level=9))
    # The same model without and with shadows and ambient occlusion.
    menger = engine.load_mesh(ROOT / "models" / "menger.stl")
    ms = engine.build(engine.voxelize(menger, 256), "k3tree")
    mcam = engine.Camera.framing(menger.bounds, 640, 480, fov=40)
    light = (-0.5, -1.0, -0.8)
    for name, scene in {
        "menger_plain": engine.Scene(lights=(engine.Light(direction=light),), ambient=0.3),
        "menger_shadows_ao": engine.Scene(lights=(engine.Light(direction=light, shadows=True),),
                                          ambient=0.3, ao_samples=16, ao_radius=8.0),
    }.items():
        frame = engine.render(ms, mcam, "shaded", scene)
        (OUT / f"{name}.png").write_bytes(frame.to_png(compress_level=9))
        print(name, frame.stats["effects"], frame.stats["rays"], f"{frame.stats['seconds']:.3f} s")
    closeup()


if __name__ == "__main__":
    main()
