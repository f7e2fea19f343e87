"""What each subcommand does, on the public engine API only (``import engine``).

The camera and scene are built exactly as the HTTP service builds them from a query
string, so ``voxcast render`` and ``GET /meshes/{id}/frame`` with the same options give the
same pixels.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

import engine

from .progress import step

#: File types the engine reads; a built-in sample is such a file in the models folder.
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb")


class InputError(ValueError):
    """Bad input the engine never saw (a missing file, an output folder that does not exist)."""


def models_dir() -> Path:
    """The built-in samples, found as the service finds them: ``VOXCAST_MODELS``, else the
    checkout's ``models/`` (beside the package), else ``models/`` in the working directory."""
    configured = os.environ.get("VOXCAST_MODELS")
    if configured:
        return Path(configured)
    beside = Path(__file__).resolve().parent.parent / "models"
    return beside if beside.is_dir() else Path("models")


def builtins() -> dict[str, Path]:
    folder = models_dir()
    if not folder.is_dir():
        return {}
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in MESH_SUFFIXES}


def mesh_path(name: str) -> Path:
    """A path to a mesh file, or the name of a built-in sample (a file wins over a sample)."""
    path = Path(name)
    if path.is_file():
        return path
    samples = builtins()
    if name in samples:
        return samples[name]
    if path.exists():
        raise InputError(f"{name}: not a file")
    known = ", ".join(samples) or "none found"
    raise InputError(f"{name}: no such file, and not a built-in sample (built-ins: {known})")


def load(name: str) -> Any:
    path = mesh_path(name)
    with step(f"loading {path.name}"):
        try:
            return engine.load_mesh(path)
        except engine.MeshError as e:  # the engine's message does not say which file it was
            raise engine.MeshError(f"{name}: {e}") from None


def check_writable(output: str | None) -> None:
    """Refuse an output in a missing folder before minutes of voxelizing, not after."""
    if output is not None:
        folder = Path(output).parent
        if not folder.is_dir():
            raise InputError(f"{output}: cannot write there, folder {str(folder)!r} does not exist")


def voxelized(mesh: Any, resolution: int, contours: bool = False) -> Any:
    """The grid; ``contours``: with each voxel's contour (a contour frame's; 1.25-1.5x the time)."""
    with step(f"voxelizing {mesh.name} at {resolution}^3" + (" with contours" if contours else "")):
        return engine.voxelize(mesh, resolution, contours=contours)


def built(grid: Any, kind: str) -> Any:
    with step(f"building the {kind} ({len(grid)} voxels)"):
        return engine.build(grid, kind)


def camera(mesh: Any, args: argparse.Namespace) -> Any:
    """The service's camera: the default framing (of ``--view`` if given), with whichever of
    eye/target/up were given."""
    return engine.Camera.framing_with(mesh.bounds, args.eye, args.target, args.up, width=args.width,
                                      height=args.height, fov=args.fov, projection=args.projection,
                                      ortho_height=args.ortho_height, view=args.view)


def scene(args: argparse.Namespace) -> Any:
    """The service's scene: ``--shadows`` applies to every light, or to the default headlight."""
    lights = [engine.Light(direction=d, shadows=args.shadows) for d in args.light]
    lights += [engine.Light(position=p, shadows=args.shadows) for p in args.point_light]
    options: dict[str, Any] = {
        "lights": tuple(lights) or (engine.Light(shadows=args.shadows),),
        "ao_samples": args.ao,
        "smooth_normals": not args.no_smooth,
        "secondary_origin": args.secondary_origin,
        "ao_blur": args.ao_blur,
        "samples": args.samples,
    }
    for name, value in (("ambient", args.ambient), ("ao_radius", args.ao_radius),
                        ("background", args.background), ("color", args.color)):
        if value is not None:  # left out: the engine's default
            options[name] = value
    result = engine.Scene(**options)
    if args.fog is not None:  # the fog fades to the background, whichever it turned out to be
        result = dataclasses.replace(result, fog=(args.fog, result.background))
    return result


def save_npy(path: str, array: np.ndarray) -> None:
    # Through a file object: np.save given a name would append ".npy" to one without it.
    with open(path, "wb") as fh:
        np.save(fh, array)


def render(args: argparse.Namespace) -> None:
    check_writable(args.output)
    check_writable(args.jumps_out)
    mesh = load(args.mesh)
    cam = camera(mesh, args)  # a bad camera or scene fails before anything is built
    frame_scene = scene(args)
    if getattr(args, "deadline_ms", None) is not None:
        frame = deadline_frame(mesh, cam, frame_scene, args)
    else:
        structure = built(voxelized(mesh, args.resolution, args.surface == "contour"), args.structure)
        with step(f"rendering {cam.width}x{cam.height} ({args.mode}, {args.surface})"):
            frame = engine.render(structure, cam, args.mode, frame_scene, surface=args.surface)
    if Path(args.output).suffix.lower() == ".npy":
        save_npy(args.output, frame.jumps if args.mode == "jumps" else frame.depth)
    else:
        Path(args.output).write_bytes(frame.to_png())
    if args.jumps_out is not None:
        save_npy(args.jumps_out, frame.jumps)


#: the coarsest level a deadline frame starts from (the service's lowest resolution)
DEADLINE_START = 16


def deadline_frame(mesh: Any, cam: Any, frame_scene: Any, args: argparse.Namespace) -> Any:
    """The finest frame within ``args.deadline_ms`` of the mesh being loaded: the coarsest level
    first (voxelized, built, rendered and measured), then each next finer one while the service's
    cost model (``service.costmodel``, fitted from the levels measured so far) predicts it within
    what is left, up to ``args.resolution``. Writes one line to stderr: the resolution given,
    the time taken and whether it was within the deadline. Cost: the levels' voxelizations
    and renders, each about a quarter of the next."""
    import time

    from service.costmodel import HEADROOM, CostModel, Work

    t0 = time.perf_counter()
    deadline = float(args.deadline_ms)
    model, key = CostModel(), "frame"
    samples = frame_scene.samples if args.mode == "shaded" else 1
    per_hit = sum(frame_scene.rays_per_hit().values()) if args.mode == "shaded" else 0
    work = Work(cam.width * cam.height, samples, per_hit)
    r = min(DEADLINE_START, args.resolution)
    frame = None
    while True:
        t_build = time.perf_counter()
        structure = engine.build(engine.voxelize(mesh, r, contours=args.surface == "contour"), args.structure)
        t_render = time.perf_counter()
        frame = engine.render(structure, cam, args.mode, frame_scene, surface=args.surface)
        done = time.perf_counter()
        st, rays = frame.stats, frame.stats["rays"]
        engine_ms, primary_ms = st["seconds"] * 1000.0, st["primary_seconds"] * 1000.0
        model.observe_build(key, "voxelize", r, (t_render - t_build) * 1000.0)
        model.observe(key, r, work, primary_ms, engine_ms - primary_ms, (done - t_render) * 1000.0 - engine_ms,
                      rays["shadow"] + rays["ao"])
        given, elapsed = r, (done - t0) * 1000.0
        if r * 2 > args.resolution:
            break
        predicted = model.predict_build(key, "voxelize", r * 2) + model.predict(key, r * 2, work)
        if elapsed + predicted * HEADROOM > deadline:
            break
        r *= 2
    verdict = "met" if elapsed <= deadline else "missed"
    print(f"voxcast: deadline {args.deadline_ms} ms: resolution {given} (asked {args.resolution}), "
          f"{elapsed:.1f} ms, {verdict}", file=sys.stderr)
    return frame


def stats(args: argparse.Namespace) -> None:
    mesh = load(args.mesh)
    cam = camera(mesh, args)
    grid = voxelized(mesh, args.resolution)
    structures = {}
    for kind in args.structure or engine.KINDS:
        structure = built(grid, kind)
        with step(f"casting {cam.width}x{cam.height} rays through the {kind}"):
            frame = engine.render(structure, cam, "jumps")
        structures[kind] = {**structure.stats(), "jumps": frame.jump_summary()}
    report = {
        "mesh": mesh.name,
        "triangles": len(mesh),
        "resolution": grid.resolution,
        "voxels": len(grid),
        "voxelize_seconds": grid.voxelize_seconds,
        "camera": {"eye": cam.eye.tolist(), "target": cam.target.tolist(), "up": cam.up.tolist(),
                   "fov": cam.fov, "width": cam.width, "height": cam.height},
        "structures": structures,
    }
    print(json.dumps(report, indent=2))


#: an animation's format by the output's extension
ANIMATION_SUFFIXES = {".webp": "webp", ".png": "apng", ".apng": "apng", ".gif": "gif"}


def _picture_resolution(args: argparse.Namespace) -> int:
    from engine.animation import picture_resolution

    return args.resolution if args.resolution is not None else picture_resolution(args.size)


def turntable(args: argparse.Namespace) -> None:
    """The service's turntable: ``engine.Camera.orbit``'s frames through one structure."""
    from engine.animation import encode_animation

    fmt = ANIMATION_SUFFIXES.get(Path(args.output).suffix.lower())
    if fmt is None:
        raise InputError(f"{args.output}: the extension must be one of {', '.join(ANIMATION_SUFFIXES)}")
    if not 1 <= args.frames <= 3600:
        raise InputError(f"--frames must be from 1 to 3600, got {args.frames}")
    if not args.fps > 0:
        raise InputError(f"--fps must be > 0, got {args.fps}")
    check_writable(args.output)
    mesh = load(args.mesh)
    cams = engine.Camera.orbit(mesh.bounds, args.frames, args.size, args.size, view=args.view)
    structure = built(voxelized(mesh, _picture_resolution(args), args.surface == "contour"), args.structure)
    rgbs = []
    with step(f"rendering {args.frames} frames of {args.size}x{args.size} ({args.surface})"):
        for cam in cams:
            rgbs.append(engine.render(structure, cam, "shaded", surface=args.surface).rgb)
    Path(args.output).write_bytes(encode_animation(rgbs, fmt, fps=args.fps))


def _thumbnail_inputs(inputs: list[str]) -> list[str]:
    """Every mesh named: a folder's mesh files (sorted), a file, or a built-in's name; a name
    that is none of these is kept, to fail on its own."""
    out = []
    for name in inputs:
        path = Path(name)
        if path.is_dir():
            out += [str(p) for p in sorted(path.iterdir()) if p.is_file() and p.suffix.lower() in MESH_SUFFIXES]
        else:
            out.append(name)
    return out


def thumbnails(args: argparse.Namespace) -> None:
    """One ``OUTDIR/<stem>.png`` per mesh (the service's thumbnail: RGBA, the alpha the
    coverage, unless ``--no-transparent``); a mesh that fails is one ``voxcast: error:`` line
    and the rest go on; InputError at the end if any failed."""
    engine.Camera.view(((0, 0, 0), (1, 1, 1)), args.view, args.size, args.size)  # a bad --size fails once
    names = _thumbnail_inputs(args.inputs)
    if not names:
        raise InputError("no mesh files found in " + ", ".join(args.inputs))
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    failed = []
    bar = sys.stderr.isatty()
    for i, name in enumerate(names, 1):
        if bar:
            done = 30 * (i - 1) // len(names)
            sys.stderr.write(f"\rvoxcast: [{'#' * done}{'.' * (30 - done)}] {i - 1}/{len(names)} {Path(name).name}")
            sys.stderr.flush()
        try:
            mesh = load(name)
            cam = engine.Camera.view(mesh.bounds, args.view, args.size, args.size, projection=args.projection)
            grid = engine.voxelize(mesh, _picture_resolution(args), contours=args.surface == "contour")
            frame = engine.render(engine.build(grid, args.structure), cam, "shaded", alpha=args.transparent,
                                  surface=args.surface)
            (out / f"{Path(name).stem}.png").write_bytes(frame.to_png())
        except (ValueError, OSError, MemoryError) as e:
            failed.append(name)
            if bar:
                sys.stderr.write("\n")
            msg = str(e) or type(e).__name__
            print(f"voxcast: error: {msg if msg.startswith(name) else f'{name}: {msg}'}", file=sys.stderr)
    if bar:
        sys.stderr.write(f"\rvoxcast: [{'#' * 30}] {len(names)}/{len(names)}\n")
    if failed:
        raise InputError(f"{len(failed)} of {len(names)} meshes failed: {', '.join(failed)}")


def voxelize(args: argparse.Namespace) -> None:
    check_writable(args.output)
    grid = voxelized(load(args.mesh), args.resolution)
    # A file object for the same reason as save_npy: np.savez appends ".npz" to a bare name.
    with open(args.output, "wb") as fh:
        grid.save(fh)


def serve(args: argparse.Namespace) -> None:
    import uvicorn  # only this subcommand needs the server stack

    uvicorn.run("service.app:app", host=args.host, port=args.port)
