"""HTTP: a cached frame through the service, as a browser or a script gets it.

Starts the service (uvicorn on 127.0.0.1, an empty data directory, the shipped models),
waits for its engine warm-up, then asks for 640x480 frames of the built-in bunny at the
configured grid: per structure, mode and camera (the default framing camera and poses of
the thesis's bunny path, passed as eye / target / up / fov), one request that builds or
loads the structure, then ``frames`` more. Each frame's server-side time is its
``X-Total-Ms`` (the whole request in the server, the render and the PNG's encoding
included), beside ``X-Render-Ms``, ``X-Encode-Ms`` and the client's wall time (loopback
HTTP included). Medians; a frame's requests run one after another.
"""
from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import engine

from .common import ROOT, path_poses, pose_camera, progress
from .report import f, label, table

NAME = "http"
_QUICK = {"grid": 256, "structures": ["k3tree"], "modes": ["shaded"], "poses": 1, "frames": 5,
          "width": 640, "height": 480}
CONFIG = {"quick": _QUICK,
          "full": dict(_QUICK, grid=512, structures=["octree", "k3tree"], modes=["shaded", "depth"], poses=3,
                       frames=9)}
#: the issue's bound on a cached frame's server-side time
TARGET_MS = 30.0


def _server(tmp: Path):
    sys.path.insert(0, str(ROOT / "tests" / "service"))
    from service_support import Server  # the tests' loopback uvicorn launcher

    return Server(tmp / "data", tmp / "server.log")


def _vec(v) -> str:
    return ",".join(repr(float(x)) for x in v)


def _cameras(model, cfg) -> list[tuple[str, dict]]:
    grid = engine.voxelize(model.mesh, cfg["grid"])  # the service voxelizes the same mesh alike
    cams = [("framing", {})]
    for i, pose in enumerate(path_poses(model.path_file, cfg["poses"])):
        c = pose_camera(grid, pose, cfg["width"], cfg["height"])
        cams.append((f"path {i}", {"eye": _vec(c.eye), "target": _vec(c.target), "up": _vec(c.up), "fov": c.fov}))
    return cams


def run(cfg, models, log, folders) -> dict:
    import httpx  # a test extra, as the launcher is: only this run needs them

    model = next(m for m in models if m.name == "bunny")
    cams = _cameras(model, cfg)
    rows = []
    bar = progress(total=len(cfg["structures"]) * len(cams) * len(cfg["modes"]), desc="http")
    with tempfile.TemporaryDirectory() as tmp:
        server = _server(Path(tmp))
        server.start()
        try:
            server.wait_warm()
            with httpx.Client(base_url=server.url, timeout=600.0) as client:
                for structure in cfg["structures"]:
                    for cam_name, cam in cams:
                        for mode in cfg["modes"]:
                            q = {"structure": structure, "resolution": cfg["grid"], "width": cfg["width"],
                                 "height": cfg["height"], "mode": mode, **cam}
                            first = client.get("/meshes/bunny/frame", params=q)  # builds, or loads, the structure
                            if first.status_code != 200:
                                raise RuntimeError(f"frame {q}: {first.status_code} {first.text}")
                            got = {"total": [], "render": [], "encode": [], "wall": []}
                            for _ in range(cfg["frames"]):
                                t0 = time.perf_counter()
                                r = client.get("/meshes/bunny/frame", params=q)
                                got["wall"].append(1e3 * (time.perf_counter() - t0))
                                r.raise_for_status()
                                got["total"].append(float(r.headers["X-Total-Ms"]))
                                got["render"].append(float(r.headers["X-Render-Ms"]))
                                got["encode"].append(float(r.headers["X-Encode-Ms"]))
                            rows.append({"structure": structure, "camera": cam_name, "mode": mode,
                                         "grid": cfg["grid"], "width": cfg["width"], "height": cfg["height"],
                                         "cache": r.headers["X-Cache"], "png_bytes": len(r.content),
                                         **{f"{k}_ms": v for k, v in got.items()}})
                            bar.update(1)
        finally:
            server.stop()
    bar.close()
    log(f"http bunny {cfg['grid']} done")
    return {"rows": rows}


def report(page, saved) -> None:
    if not (saved and saved.get("rows")):
        return
    rows = saved["rows"]
    r0 = rows[0]
    grid, w, h = r0["grid"], r0["width"], r0["height"]
    med = statistics.median
    page.add(f"## HTTP: a cached frame through the service, bunny {grid}^3, {w}x{h}")
    page.add("The service on loopback (uvicorn, one process), the built-in bunny, each frame asked for "
             f"{len(r0['total_ms'])} times after the request that built its structure (`X-Cache: hit` from then "
             "on). `X-Total-Ms` is the whole request in the server, the PNG's encoding included; the client's "
             "wall time adds loopback HTTP. Medians (range of `X-Total-Ms`), ms.")
    tab = [[label(r["structure"]), r["camera"], r["mode"],
            f"{f(med(r['total_ms']), 1)} ({f(min(r['total_ms']), 1)}-{f(max(r['total_ms']), 1)})",
            f(med(r["render_ms"]), 1), f(med(r["encode_ms"]), 1), f(med(r["wall_ms"]), 1),
            str(round(r["png_bytes"] / 1024))] for r in rows]
    page.add(table(["structure", "camera", "mode", "X-Total-Ms", "X-Render-Ms", "X-Encode-Ms", "client wall",
                    "PNG KiB"], tab))
    shaded = [r for r in rows if r["mode"] == "shaded"]
    framing = [r for r in shaded if r["camera"] == "framing"]
    if grid == 512 and (w, h) == (640, 480) and framing:
        # the service's default camera, as the issue measured it; the path's poses beside it
        path = [r for r in shaded if r["camera"] != "framing"]
        page.targets.append((
            f"a cached 640x480 HTTP frame of the bunny at 512 at most {TARGET_MS:g} ms server side "
            "(X-Total-Ms, median, shaded, the default camera)",
            all(med(r["total_ms"]) <= TARGET_MS for r in framing),
            ", ".join(f"{label(r['structure'])} {f(med(r['total_ms']), 1)} ms" for r in framing)
            + (f"; along the thesis's path {f(min(med(r['total_ms']) for r in path), 1)}-"
               f"{f(max(med(r['total_ms']) for r in path), 1)} ms" if path else "")))
    if shaded:
        page.shows.append(f"Over HTTP (bunny {grid}^3, {w}x{h}, cached): shaded frames take "
                          f"{f(min(med(r['total_ms']) for r in shaded), 1)}-"
                          f"{f(max(med(r['total_ms']) for r in shaded), 1)} ms in the server, of which the PNG "
                          f"{f(min(med(r['encode_ms']) for r in shaded), 1)}-"
                          f"{f(max(med(r['encode_ms']) for r in shaded), 1)} ms.")
