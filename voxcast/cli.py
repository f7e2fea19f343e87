"""``voxcast``: render, measure and voxelize meshes from a shell, or start the HTTP service.

Bad input ends with one line, ``voxcast: error: ...``, and a non-zero exit status (2 for a
bad command line, 1 for input the engine refused), never a traceback.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from typing import Callable, Sequence

import engine

from . import commands

EPILOG = """\
MESH is a mesh file (STL, OBJ, PLY, OFF, GLB) or a built-in sample: bunny, teapot, menger.

examples:
  voxcast render bunny -o bunny.png
  voxcast render bunny -o bunny.png -r 512 --light -0.6,-1,-0.5 --shadows --ao 16
  voxcast render part.stl -o depth.npy --width 320 --height 240     # float32, inf on a miss
  voxcast render part.stl -o top.png --view top --projection orthographic
  voxcast render teapot -o jumps.png --mode jumps --jumps-out jumps.npy --structure octree
  voxcast render bunny -o quick.png -r 512 --deadline-ms 300      # the finest level within 300 ms
  voxcast stats menger -r 128 > menger.json
  voxcast turntable bunny -o spin.webp --frames 36 --size 256
  voxcast thumbnails models/ parts/*.stl -o thumbs --size 256
  voxcast voxelize bunny -r 512 -o bunny512.npz
  voxcast serve --port 8000
"""

#: the surface a frame's rays hit unless --surface says otherwise (the service's default)
SURFACE = "voxel"

#: Options whose value may start with "-" (a vector such as -1,-2,-1).
VECTOR_OPTIONS = ("--eye", "--target", "--up", "--light", "--point-light")


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line instead of the whole usage."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"voxcast: error: {message} (see '{self.prog} --help')\n")


def vec3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected x,y,z (three comma-separated numbers), got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"coordinates must be finite numbers, got {text!r}")
    return values  # type: ignore[return-value]


def rgb(text: str) -> tuple[int, int, int]:
    try:
        values = tuple(int(p) for p in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(0 <= v <= 255 for v in values):
        raise argparse.ArgumentTypeError(f"expected r,g,b (three integers from 0 to 255), got {text!r}")
    return values  # type: ignore[return-value]


def deadline_ms(text: str) -> int:
    from service.schemas import MAX_DEADLINE_MS, MIN_DEADLINE_MS  # the service's bounds

    try:
        value = int(text)
    except ValueError:
        value = 0
    if not MIN_DEADLINE_MS <= value <= MAX_DEADLINE_MS:
        raise argparse.ArgumentTypeError(f"expected an integer from {MIN_DEADLINE_MS} to {MAX_DEADLINE_MS} "
                                         f"(milliseconds), got {text!r}")
    return value


def _mesh_options(resolution_help: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("mesh", metavar="MESH", help="mesh file, or a built-in sample name")
    p.add_argument("-r", "--resolution", type=int, default=256, help=resolution_help)
    return p


def _camera_options() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("camera (left out: the service's default framing of the whole mesh)")
    g.add_argument("--width", type=int, default=640, help="frame width in pixels (default 640)")
    g.add_argument("--height", type=int, default=480, help="frame height in pixels (default 480)")
    g.add_argument("--eye", type=vec3, metavar="X,Y,Z", help="camera position, in the mesh's coordinates")
    g.add_argument("--target", type=vec3, metavar="X,Y,Z", help="point looked at (default: the bounds' centre)")
    g.add_argument("--up", type=vec3, metavar="X,Y,Z", help="up vector (default 0,1,0)")
    g.add_argument("--fov", type=float, default=60.0, help="vertical field of view in degrees (default 60)")
    g.add_argument("--view", choices=list(engine.camera.VIEWS),
                   help="a named view, auto-framed (--eye, --target, --up given as well override its own)")
    g.add_argument("--projection", choices=engine.camera.PROJECTIONS, default="perspective",
                   help="perspective (default) or orthographic (parallel rays)")
    g.add_argument("--ortho-height", type=float, metavar="UNITS",
                   help="height of an orthographic frame in world units (default: auto-framed)")
    return p


def _add_scene_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scene (mode shaded; every effect is off unless asked for)")
    g.add_argument("--light", type=vec3, action="append", default=[], metavar="X,Y,Z",
                   help="a directional light, the direction its light travels; repeatable "
                        "(no light given: a headlight along the view)")
    g.add_argument("--point-light", type=vec3, action="append", default=[], metavar="X,Y,Z",
                   help="a point light at this position; repeatable")
    g.add_argument("--shadows", action="store_true", help="every light casts shadows")
    g.add_argument("--ao", type=int, default=0, metavar="N", help="ambient-occlusion rays per hit pixel (default 0: off)")
    g.add_argument("--ao-radius", type=float, metavar="VOXELS", help="how far AO rays look (default 8 voxels)")
    g.add_argument("--no-smooth", action="store_true", help="blocky normals: the face each ray entered")
    g.add_argument("--fog", type=float, metavar="DENSITY", help="fog density towards the background colour")
    g.add_argument("--background", type=rgb, metavar="R,G,B", help="background colour (default 255,255,255)")
    g.add_argument("--color", type=rgb, metavar="R,G,B", help="the model's colour (default 200,200,210)")
    g.add_argument("--ambient", type=float, help="constant light term, 0..1 (default 0.15)")
    g.add_argument("--secondary-origin", choices=engine.SECONDARY_ORIGINS, default=engine.SECONDARY_ORIGINS[0],
                   help="where shadow and AO rays start: offset (1 voxel off the surface, no acne; default) "
                        "or face (exactly on the voxel face: the exact voxel answer)")
    g.add_argument("--ao-blur", type=int, default=0, metavar="PIXELS",
                   help=f"depth- and normal-aware blur of the AO, 0..{engine.MAX_AO_BLUR} pixels (default 0)")
    g.add_argument("--samples", type=int, choices=sorted(engine.SAMPLE_PATTERNS), default=1,
                   help="primary rays per pixel (anti-aliasing; default 1)")


def build_parser() -> Parser:
    parser = Parser(prog="voxcast", description="Exact voxel ray casting: render, measure and voxelize meshes, "
                                                "or serve them over HTTP.",
                    epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"voxcast {engine.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)
    kinds = list(engine.KINDS)
    frame_grid = _mesh_options("voxel grid resolution, a power of two (default 256)")

    render = sub.add_parser("render", help="render a frame to PNG, or depth/jumps to .npy",
                            parents=[frame_grid, _camera_options()], epilog=EPILOG,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    render.add_argument("-o", "--output", required=True, metavar="FILE",
                        help="frame.png; or a .npy: the depth as float32, inf on a miss (with --mode jumps: "
                             "the jumps as int32); any other extension is written as PNG")
    render.add_argument("--structure", choices=kinds, default="k3tree", help="structure to cast through (default k3tree)")
    render.add_argument("--mode", choices=engine.MODES, default="shaded", help="what the pixels show (default shaded)")
    render.add_argument("--surface", choices=engine.SURFACES, default=SURFACE,
                        help="what a ray hits: the voxels' boxes, or their conservative contours (voxelized with "
                             f"them; the depth of a .npy and --mode depth follow it) (default {SURFACE})")
    render.add_argument("--jumps-out", metavar="FILE.npy", help="also write the traversal steps per ray, int32 .npy")
    render.add_argument("--deadline-ms", type=deadline_ms, metavar="N",
                        help="the finest level (16, 32, ... up to -r) rendered within N ms of the mesh being "
                             "loaded, as the service's deadline_ms chooses it; prints the resolution given, the "
                             "time and 'met' or 'missed' on stderr")
    _add_scene_options(render)
    render.set_defaults(run=commands.render)

    stats = sub.add_parser("stats", help="memory and traversal statistics of the structures, as JSON",
                           parents=[frame_grid, _camera_options()], epilog=EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    stats.add_argument("--structure", choices=kinds, action="append",
                       help="only this structure; repeatable (default: all three)")
    stats.set_defaults(run=commands.stats)

    spin = sub.add_parser("turntable", help="an animated turntable of the mesh: .webp, .png (APNG) or .gif",
                          epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    spin.add_argument("mesh", metavar="MESH", help="mesh file, or a built-in sample name")
    spin.add_argument("-o", "--output", required=True, metavar="FILE",
                      help="spin.webp, spin.png or spin.apng (lossless APNG), or spin.gif: the format is the "
                           "extension's")
    spin.add_argument("--frames", type=int, default=36, help="frames of one full turn (default 36)")
    spin.add_argument("--size", type=int, default=256, help="width and height of each frame (default 256)")
    spin.add_argument("--fps", type=float, default=12.0, help="frames a second (default 12)")
    spin.add_argument("-r", "--resolution", type=int,
                      help="voxel grid resolution (default: the next power of two >= size, at most 512)")
    spin.add_argument("--view", choices=list(engine.camera.VIEWS), default="iso",
                      help="the view the turn starts from (default iso); the camera turns about +y")
    spin.add_argument("--structure", choices=kinds, default="k3tree", help="structure to cast through (default k3tree)")
    spin.add_argument("--surface", choices=engine.SURFACES, default=SURFACE,
                      help="what a ray hits: the voxels' boxes, or their conservative contours (voxelized with "
                           f"them), as GET /meshes/{{id}}/turntable's surface (default {SURFACE})")
    spin.set_defaults(run=commands.turntable)

    thumbs = sub.add_parser("thumbnails", help="a square PNG thumbnail of every mesh in folders or files",
                            epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    thumbs.add_argument("inputs", nargs="+", metavar="DIR_OR_FILE",
                        help="mesh files, built-in sample names, or folders (their mesh files, not recursing)")
    thumbs.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                        help="folder to write NAME.png into (made if missing)")
    thumbs.add_argument("--size", type=int, default=256, help="width and height in pixels (default 256)")
    thumbs.add_argument("-r", "--resolution", type=int,
                        help="voxel grid resolution (default: the next power of two >= size, at most 512)")
    thumbs.add_argument("--view", choices=list(engine.camera.VIEWS), default="iso", help="the view (default iso)")
    thumbs.add_argument("--projection", choices=engine.camera.PROJECTIONS, default="perspective",
                        help="perspective (default) or orthographic")
    thumbs.add_argument("--structure", choices=kinds, default="k3tree", help="structure to cast through (default k3tree)")
    thumbs.add_argument("--surface", choices=engine.SURFACES, default=SURFACE,
                        help="what a ray hits: the voxels' boxes, or their conservative contours (voxelized with "
                             f"them), as GET /meshes/{{id}}/thumbnail's surface (default {SURFACE})")
    thumbs.add_argument("--transparent", action=argparse.BooleanOptionalAction, default=True,
                        help="an RGBA PNG whose alpha is each pixel's coverage (the default, as GET "
                             "/meshes/{id}/thumbnail's); --no-transparent: an opaque RGB PNG on the white background")
    thumbs.set_defaults(run=commands.thumbnails)

    vox = sub.add_parser("voxelize", help="voxelize a mesh into a grid file (.npz)",
                         parents=[_mesh_options("voxel grid resolution, a power of two (default 256)")],
                         epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    vox.add_argument("-o", "--output", required=True, metavar="FILE.npz", help="where to save the grid")
    vox.set_defaults(run=commands.voxelize)

    serve = sub.add_parser("serve", help="run the HTTP service and its viewer (uvicorn)", epilog=EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000, help="port to listen on (default 8000)")
    serve.set_defaults(run=commands.serve)
    return parser


_NEGATIVE = re.compile(r"-\.?\d")


def join_vector_values(argv: Sequence[str]) -> list[str]:
    """``--light -1,-2,-1`` -> ``--light=-1,-2,-1``.

    argparse (before Python 3.13) takes a value starting with "-" that is not a plain
    number for an option and refuses it; a light shining down is exactly such a value.
    """
    out: list[str] = []
    args = iter(argv)
    for arg in args:
        if arg in VECTOR_OPTIONS:
            value = next(args, None)
            if value is not None and _NEGATIVE.match(value):
                out.append(f"{arg}={value}")
                continue
            out.append(arg)
            if value is not None:
                out.append(value)
        else:
            out.append(arg)
    return out


def _fail(message: str, status: int = 1) -> int:
    print(f"voxcast: error: {message}", file=sys.stderr)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the exit status (the console script passes it to sys.exit)."""
    try:
        args = build_parser().parse_args(join_vector_values(sys.argv[1:] if argv is None else argv))
    except SystemExit as done:  # --help, --version, or a command-line error already printed
        return int(done.code or 0)
    run: Callable[[argparse.Namespace], None] = args.run
    engine.retain_freed_memory()  # a frame's arrays reuse the last frame's pages (engine.memory)
    try:
        run(args)
    except ValueError as e:  # the engine's errors (MeshError, CameraError, ...) and InputError
        return _fail(str(e) or type(e).__name__)
    except OSError as e:
        return _fail(f"{e.filename}: {e.strerror}" if e.filename else str(e))
    except MemoryError:
        return _fail("out of memory: try a lower resolution or a smaller frame")
    except KeyboardInterrupt:
        return _fail("interrupted", 130)
    return 0
