"""Replicas under load, on this machine: ``python -m bench.replicas_load`` (docs/load.md, "Replicas").

Starts moto's S3 server on loopback (in this process), then 1 and 2 uvicorn replicas over
it (``VOXCAST_STORE``, each with its own empty data directory), uploads a sample (so every
frame looks its metadata up through the store, revalidated every 0.25 s, as a user's mesh
would) and drives its frames from ``--clients`` closed-loop clients for ``--seconds``, spread round
robin over the replicas by the client itself (no balancer in the measurement): frames/s
and latency percentiles. Then, in this process, a grid read from the store against a
fresh voxelization of the same mesh. Prints a Markdown section.
"""

from __future__ import annotations

import argparse
import io
import itertools
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import boto3
import httpx
from moto.server import ThreadedMotoServer

import engine

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "service"))
from service_support import MODELS, Server, free_port  # noqa: E402

from service.loadtest import percentile  # noqa: E402
from service.store_s3 import S3Grids, _Bucket  # noqa: E402

BUCKET = "voxcast-load"
AWS = {"AWS_ACCESS_KEY_ID": "load", "AWS_SECRET_ACCESS_KEY": "load", "AWS_DEFAULT_REGION": "us-east-1"}


def drive(urls: list[str], frame: dict, mesh: str, clients: int, seconds: float) -> dict:
    turn = itertools.cycle(urls)
    lock = threading.Lock()
    latencies: list[float] = []
    errors = 0
    stop = time.monotonic() + seconds

    def client() -> None:
        nonlocal errors
        with httpx.Client(timeout=120) as c:
            while time.monotonic() < stop:
                with lock:
                    url = next(turn)
                t0 = time.perf_counter()
                r = c.get(f"{url}/meshes/{mesh}/frame", params=frame)
                dt = time.perf_counter() - t0
                with lock:
                    if r.status_code == 200:
                        latencies.append(dt)
                    else:
                        errors += 1

    t0 = time.monotonic()
    threads = [threading.Thread(target=client) for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.monotonic() - t0
    return {"frames": len(latencies), "errors": errors, "fps": len(latencies) / wall,
            "p50_ms": 1000 * percentile(latencies, 50), "p99_ms": 1000 * percentile(latencies, 99)}


def grid_costs(s3_url: str, mesh_path: Path, resolutions: list[int], repeats: int) -> list[dict]:
    client = boto3.client("s3", endpoint_url=s3_url, aws_access_key_id=AWS["AWS_ACCESS_KEY_ID"],
                          aws_secret_access_key=AWS["AWS_SECRET_ACCESS_KEY"], region_name=AWS["AWS_DEFAULT_REGION"])
    grids = S3Grids(_Bucket(client, BUCKET, "grid-cost/"))
    mesh = engine.load_mesh(mesh_path)
    engine.voxelize(mesh, 16)  # compiled before anything is timed
    rows = []
    for res in resolutions:
        vox = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            grid = engine.voxelize(mesh, res)
            vox.append(time.perf_counter() - t0)
        grids.save("cost", res, grid, 1000 * vox[0])
        reads = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            loaded = grids.load("cost", res)
            reads.append(time.perf_counter() - t0)
            assert loaded is not None and len(loaded[0].coords) == len(grid.coords)
        buf = io.BytesIO()
        grid.save(buf)
        rows.append({"resolution": res, "voxels": len(grid.coords), "object_mib": len(buf.getvalue()) / 2**20,
                     "voxelize_ms": 1000 * statistics.median(vox), "read_ms": 1000 * statistics.median(reads)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default="bunny")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--size", default="320x240", help="frame WIDTHxHEIGHT")
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--grid-resolutions", default="256,512")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    frame = {"resolution": args.resolution, "width": w, "height": h, "structure": "k3tree"}

    port = free_port()
    s3_url = f"http://127.0.0.1:{port}"
    moto = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    moto.start()
    boto3.client("s3", endpoint_url=s3_url, aws_access_key_id="load", aws_secret_access_key="load",
                 region_name="us-east-1").create_bucket(Bucket=BUCKET)
    env = {"VOXCAST_STORE": f"s3://{BUCKET}/load", "AWS_ENDPOINT_URL": s3_url, "VOXCAST_WARMUP": "false", **AWS}
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        servers = [Server(Path(tmp) / f"r{i}", Path(tmp) / f"r{i}.log", env=env) for i in range(2)]
        try:
            mesh_id = None
            for n in (1, 2):
                for srv in servers[:n]:
                    if not srv.alive():
                        srv.start()
                    if mesh_id is None:
                        up = httpx.post(f"{srv.url}/meshes", content=(MODELS / f"{args.mesh}.stl").read_bytes(),
                                        headers={"Content-Type": "model/stl"}, timeout=120)
                        assert up.status_code == 201, up.text
                        mesh_id = up.json()["id"]
                    # First frame: compile, voxelize (or read the grid from the store), build.
                    r = httpx.get(f"{srv.url}/meshes/{mesh_id}/frame", params=frame, timeout=300)
                    assert r.status_code == 200, srv.log()
                    print(f"replica {srv.url}: first frame {r.headers['X-Total-Ms']} ms, grid from "
                          f"{r.headers['X-Grid-Source']}", file=sys.stderr)
                results[n] = drive([s.url for s in servers[:n]], frame, mesh_id, args.clients, args.seconds)
        finally:
            for srv in servers:
                srv.stop()
    costs = grid_costs(s3_url, MODELS / f"{args.mesh}.stl", [int(r) for r in args.grid_resolutions.split(",")], 3)
    moto.stop()

    print("## Replicas\n")
    print(f"`python -m bench.replicas_load` on this machine ({os.cpu_count()} cores, shared), moto's S3 server "
          f"on loopback as the store. Frames: `{args.mesh}` uploaded, k3tree at {args.resolution}^3, {w}x{h}, shaded, "
          f"{args.clients} closed-loop clients for {args.seconds:.0f} s, round robin over the replicas, "
          "every grid and structure already in each replica's memory.\n")
    print("| replicas | frames | errors | frames/s | p50 ms | p99 ms |\n|---|---|---|---|---|---|")
    for n, r in results.items():
        print(f"| {n} | {r['frames']} | {r['errors']} | {r['fps']:.1f} | {r['p50_ms']:.0f} | {r['p99_ms']:.0f} |")
    print(f"\nA grid of `{args.mesh}`: read from the store (GET of its .npz and parse) against a fresh "
          "voxelization (median of 3 each):\n")
    print("| resolution | voxels | object MiB | voxelize ms | store read ms | ratio |\n|---|---|---|---|---|---|")
    for c in costs:
        print(f"| {c['resolution']} | {c['voxels']:,} | {c['object_mib']:.1f} | {c['voxelize_ms']:.0f} | "
              f"{c['read_ms']:.0f} | {c['voxelize_ms'] / c['read_ms']:.1f}x |")


if __name__ == "__main__":
    main()
