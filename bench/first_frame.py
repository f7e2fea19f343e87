"""Where a fresh upload's first frame goes: a scan-like mesh made here (a noise-displaced
cube-sphere, ``scan_like(n)``: 12 n^2 triangles, 270,000 at n=150), each step of its first
frame in this process (parse, voxelize at the coarse level, build, render, encode), then over
HTTP against a loopback server started here: the upload, and the frames the viewer asks next.

    PYTHONPATH=. python -m bench.first_frame [--n 150] [--resolution 64] [--http]
"""

from __future__ import annotations

import argparse
import io
import struct
import time

import numpy as np


def scan_like(n: int = 150, seed: int = 7) -> np.ndarray:
    """(12 n^2, 3, 3) float32 triangles: a unit cube's six faces, each an n x n grid of quads
    split in two, pushed out to a sphere and displaced along the radius by a few seeded
    sinusoids (bumps of a few percent: no two triangles alike, a closed surface, as a scan
    of a rounded part is)."""
    rng = np.random.default_rng(seed)
    u = np.linspace(-1.0, 1.0, n + 1)
    a, b = np.meshgrid(u, u, indexing="ij")
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.empty((n + 1, n + 1, 3))
            p[..., axis] = sign
            p[..., (axis + 1) % 3] = a * sign  # flipped with the sign: every face wound outwards alike
            p[..., (axis + 2) % 3] = b
            faces.append(p)
    pts = np.stack(faces)  # (6, n+1, n+1, 3)
    d = pts / np.linalg.norm(pts, axis=-1, keepdims=True)
    r = np.ones(d.shape[:-1])
    for _ in range(6):
        k = rng.normal(size=3) * rng.uniform(2, 9)
        r += 0.02 * np.sin(d @ k + rng.uniform(0, 2 * np.pi))
    v = d * r[..., None]
    q00, q10, q01, q11 = v[:, :-1, :-1], v[:, 1:, :-1], v[:, :-1, 1:], v[:, 1:, 1:]
    t1 = np.stack([q00, q10, q11], axis=-2).reshape(-1, 3, 3)
    t2 = np.stack([q00, q11, q01], axis=-2).reshape(-1, 3, 3)
    return np.concatenate([t1, t2]).astype(np.float32)


def stl_bytes(tris: np.ndarray) -> bytes:
    """A binary STL of ``tris`` (zero facet normals: readers recompute them)."""
    rec = np.zeros(len(tris), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tris
    return b"scan_like".ljust(80, b"\0") + struct.pack("<I", len(tris)) + rec.tobytes()


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


def in_process(data: bytes, resolution: int, width: int, height: int, repeats: int = 3) -> None:
    import engine

    engine.retain_freed_memory()
    rows: dict[str, list[float]] = {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        mesh = engine.load_mesh(io.BytesIO(data))  # noqa: the engine reads a file-like object
        rows.setdefault("parse", []).append(_ms(t0))
        for label, kw in [("voxelize (pairs, contours)", dict(keep_pairs=True, contours=True)),
                          ("voxelize (pairs)", dict(keep_pairs=True)), ("voxelize (plain)", {})]:
            t0 = time.perf_counter()
            grid = engine.voxelize(mesh, resolution, **kw)
            rows.setdefault(label, []).append(_ms(t0))
        grid = engine.voxelize(mesh, resolution, keep_pairs=True, contours=True)
        t0 = time.perf_counter()
        s = engine.build(grid, "k3tree").prepare_frames()
        rows.setdefault("build k3tree + prepare_frames", []).append(_ms(t0))
        cam = engine.Camera.framing(mesh.bounds, width=width, height=height)
        for surface in ("voxel", "contour"):
            t0 = time.perf_counter()
            frame = engine.render(s, cam, "shaded", surface=surface)
            rows.setdefault(f"render {surface}", []).append(_ms(t0))
        t0 = time.perf_counter()
        frame.encode("png")
        rows.setdefault("encode png", []).append(_ms(t0))
    print(f"{len(mesh.triangles)} triangles, {grid.resolution}^3: {len(grid.coords)} voxels, {width}x{height}")
    for k, v in rows.items():
        print(f"  {k:32s} min {min(v):8.1f} ms   (all {', '.join(f'{x:.0f}' for x in v)})")


VIEWER_FRAME = {"structure": "k3tree", "mode": "shaded", "width": 460, "height": 273, "fov": 60}


def over_http(data: bytes, root: str, uploads: int, chosen: int, surface: str) -> None:
    """A loopback server (the code under ``root``), warmed up; then ``uploads`` fresh uploads of
    ``data`` (each its own header, so its own id and grids), each followed at once by the
    viewer's two frames (64^3 then ``chosen``), timed from the client."""
    import os
    import subprocess
    import sys
    import tempfile

    import httpx

    from service.loadtest import wait_healthy

    with tempfile.TemporaryDirectory() as tmp:
        port = 18000 + os.getpid() % 1000
        env = {k: v for k, v in os.environ.items() if not k.startswith("VOXCAST_")}
        env.update(VOXCAST_DATA=tmp, PYTHONPATH=root)
        proc = subprocess.Popen([sys.executable, "-m", "uvicorn", "service.app:app", "--port", str(port),
                                 "--log-level", "warning"], cwd=root, env=env)
        url = f"http://127.0.0.1:{port}"
        try:
            assert wait_healthy(url, proc, 120), "no /health"
            while httpx.get(url + "/health").json().get("engine") == "warming":
                time.sleep(0.5)
            with httpx.Client(base_url=url, timeout=120) as c:
                for i in range(uploads):
                    body = f"scan_like {i} {time.time()}".encode().ljust(80, b"\0") + data[80:]
                    t0 = time.perf_counter()
                    # prepare=64, as the viewer asks (a server that predates it ignores it)
                    info = c.post("/meshes", content=body, headers={"Content-Type": "model/stl"},
                                  params={"prepare": 64, "prepare_structure": "k3tree"}).json()
                    t_up = _ms(t0)
                    rows = []
                    for r in (64, chosen):
                        t1 = time.perf_counter()
                        f = c.get(f"/meshes/{info['id']}/frame",
                                  params={**VIEWER_FRAME, "resolution": r, "surface": surface})
                        rows.append((r, _ms(t1), _ms(t0), f.headers.get("x-cache"), f.headers.get("x-grid-source"),
                                     f.headers.get("x-total-ms"), f.headers.get("x-render-ms")))
                    print(f"upload {t_up:6.0f} ms | " + " | ".join(
                        f"{r}^3: {ms:5.0f} ms after the answer ({total:5.0f} from the upload's start) "
                        f"cache {cache} grid {src} server {float(tot):.0f} render {float(ren):.0f}"
                        for r, ms, total, cache, src, tot, ren in rows))
        finally:
            proc.terminate()
            proc.wait(30)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=150)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--width", type=int, default=460)
    ap.add_argument("--height", type=int, default=273)
    ap.add_argument("--http", action="store_true", help="over HTTP too, against a server started here")
    ap.add_argument("--root", default=".", help="the checkout whose service --http starts")
    ap.add_argument("--uploads", type=int, default=3)
    ap.add_argument("--chosen", type=int, default=256)
    ap.add_argument("--surface", default="contour")
    ap.add_argument("--skip-engine", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    data = stl_bytes(scan_like(args.n))
    print(f"made {len(data)} bytes in {_ms(t0):.0f} ms")
    if not args.skip_engine:
        in_process(data, args.resolution, args.width, args.height)
    if args.http:
        over_http(data, args.root, args.uploads, args.chosen, args.surface)


if __name__ == "__main__":
    main()
