"""Replicas under load, on this machine: ``python -m bench.replicas_load`` (docs/load.md, "Replicas").

Starts moto's S3 server on loopback (in this process), then 1 and 2 uvicorn replicas over
it (``VOXCAST_STORE``, each with its own empty data directory), uploads a sample (so every
frame looks its metadata up through the store, revalidated every 0.25 s, as a user's mesh
would) and drives its frames from ``--clients`` closed-loop clients for ``--seconds``, spread round
robin over the replicas by the client itself (no balancer in the measurement): frames/s
and latency percentiles. Then, in this process, the stored grids (``--grids``) as v1 and v2:
bytes a voxel, write and read times (a local file, the store) against voxelizing and building
the k3tree, and what storing the built k3tree would give (``grid_costs``); ``--grids-only``
measures only those. Prints a Markdown section.
"""

from __future__ import annotations

import argparse
import io
import itertools
import os
import pickle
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
from service.grid_files import GridFiles  # noqa: E402
from service.store_s3 import _Bucket  # noqa: E402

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


def _median_ms(samples: list[float]) -> float:
    return 1000 * statistics.median(samples)


def grid_costs(s3_url: str, cases: list[tuple[str, int]], repeats: int) -> list[dict]:
    """Per (model, resolution): the grid as the service keeps it (``keep_pairs=True``) stored as
    v1 and v2 (engine.gridfile), its bytes, write time (``VoxelGrid.save`` into memory), read
    time from a local file (``GridFiles.load``) and from the store (a GET of the object and its
    parse), against voxelizing it and building its k3tree (with the frames' coarse blocks and
    skip map, as the service does); and what storing the built k3tree's arrays would give: its
    bytes and a GET of them plus unpickling (a measurement only, nothing the store keeps: see
    docs/load.md). Medians of ``repeats``, v1 and v2 measured in turn within each repeat."""
    client = boto3.client("s3", endpoint_url=s3_url, aws_access_key_id=AWS["AWS_ACCESS_KEY_ID"],
                          aws_secret_access_key=AWS["AWS_SECRET_ACCESS_KEY"], region_name=AWS["AWS_DEFAULT_REGION"])
    bucket = _Bucket(client, BUCKET, "grid-cost/")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        files = GridFiles(Path(tmp))
        for name, res in cases:
            mesh = engine.load_mesh(MODELS / f"{name}.stl")
            engine.voxelize(mesh, 16, keep_pairs=True).coarsen(8)  # compiled before anything is timed
            t = {k: [] for k in ("voxelize", "k3_build", "k3_read", "w1", "w2", "f1", "f2", "s1", "s2")}
            for _ in range(repeats):
                t0 = time.perf_counter()
                grid = engine.voxelize(mesh, res, keep_pairs=True)
                t["voxelize"].append(time.perf_counter() - t0)
            blobs = {}
            for i in range(repeats):
                for v in (1, 2):
                    buf = io.BytesIO()
                    t0 = time.perf_counter()
                    grid.save(buf, version=v)
                    t[f"w{v}"].append(time.perf_counter() - t0)
                    blobs[v] = buf.getvalue()
                    if i == 0:
                        path = files.root / f"{name}-v{v}" / f"r{res}{'.v2' if v == 2 else ''}.npz"
                        path.parent.mkdir(parents=True, exist_ok=True)
                        path.write_bytes(blobs[v])
                        bucket.put(f"{name}/r{res}.v{v}", blobs[v], exclusive=False)
            for _ in range(repeats):
                for v in (1, 2):
                    t0 = time.perf_counter()
                    loaded = files.load(f"{name}-v{v}", res)
                    t[f"f{v}"].append(time.perf_counter() - t0)
                    assert loaded is not None and len(loaded[0]) == len(grid)
                    t0 = time.perf_counter()
                    data, _ = bucket.get(f"{name}/r{res}.v{v}")
                    back = engine.VoxelGrid.load(io.BytesIO(data))
                    t[f"s{v}"].append(time.perf_counter() - t0)
                    assert back.normals.tobytes() == grid.normals.tobytes()
            for _ in range(repeats):
                t0 = time.perf_counter()
                k3 = engine.build(grid, "k3tree").prepare_frames()
                t["k3_build"].append(time.perf_counter() - t0)
            arrays = pickle.dumps({k: v for k, v in k3.__dict__.items() if k != "grid"}, protocol=5)
            bucket.put(f"{name}/r{res}.k3", arrays, exclusive=False)
            for _ in range(repeats):
                t0 = time.perf_counter()
                again = object.__new__(type(k3))
                again.__dict__.update(pickle.loads(bucket.get(f"{name}/r{res}.k3")[0]), grid=grid)
                t["k3_read"].append(time.perf_counter() - t0)
            m = len(grid)
            rows.append({"model": name, "resolution": res, "voxels": m, "pairs": len(grid.pairs.tri_ids),
                         "v1_bpv": len(blobs[1]) / m, "v2_bpv": len(blobs[2]) / m, "k3_bpv": len(arrays) / m,
                         "v1_mib": len(blobs[1]) / 2**20, "v2_mib": len(blobs[2]) / 2**20,
                         **{f"{k}_ms": _median_ms(v) for k, v in t.items()}})
            print(f"grid costs {name} {res}: {rows[-1]}", file=sys.stderr)
    return rows


def grid_table(rows: list[dict]) -> str:
    out = [f"| grid | voxels | bytes a voxel v1 -> v2 | object MiB v1 -> v2 | write ms v1 / v2 | "
           "file read ms v1 / v2 | store read ms v1 / v2 | voxelize ms | k3tree build ms |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in rows:
        out.append(f"| {c['model']} {c['resolution']}^3 | {c['voxels']:,} | "
                   f"{c['v1_bpv']:.1f} -> **{c['v2_bpv']:.2f}** | "
                   f"{c['v1_mib']:.1f} -> {c['v2_mib']:.2f} | {c['w1_ms']:.0f} / {c['w2_ms']:.0f} | "
                   f"{c['f1_ms']:.0f} / {c['f2_ms']:.0f} | {c['s1_ms']:.0f} / **{c['s2_ms']:.0f}** | "
                   f"{c['voxelize_ms']:.0f} | {c['k3_build_ms']:.0f} |")
    out.append("")
    out.append("| grid | k3tree arrays, bytes a voxel | their GET + unpickle ms | k3tree build ms |")
    out.append("|---|---:|---:|---:|")
    for c in rows:
        out.append(f"| {c['model']} {c['resolution']}^3 | {c['k3_bpv']:.1f} | {c['k3_read_ms']:.0f} | "
                   f"{c['k3_build_ms']:.0f} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default="bunny")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--size", default="320x240", help="frame WIDTHxHEIGHT")
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--grids", default="bunny:256,bunny:512,menger:256",
                    help="MODEL:RESOLUTION,... whose stored grids are measured")
    ap.add_argument("--repeats", type=int, default=5, help="of each grid measurement (medians)")
    ap.add_argument("--grids-only", action="store_true", help="only the grids' table, no replicas")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    frame = {"resolution": args.resolution, "width": w, "height": h, "structure": "k3tree"}
    cases = [(c.split(":")[0], int(c.split(":")[1])) for c in args.grids.split(",")]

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
            for n in () if args.grids_only else (1, 2):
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
    costs = grid_costs(s3_url, cases, args.repeats)
    moto.stop()

    print("## Replicas\n")
    if results:
        print(f"`python -m bench.replicas_load` on this machine ({os.cpu_count()} cores, shared), moto's S3 server "
              f"on loopback as the store. Frames: `{args.mesh}` uploaded, k3tree at {args.resolution}^3, {w}x{h}, "
              f"shaded, {args.clients} closed-loop clients for {args.seconds:.0f} s, round robin over the replicas, "
              "every grid and structure already in each replica's memory.\n")
        print("| replicas | frames | errors | frames/s | p50 ms | p99 ms |\n|---|---|---|---|---|---|")
        for n, r in results.items():
            print(f"| {n} | {r['frames']} | {r['errors']} | {r['fps']:.1f} | {r['p50_ms']:.0f} | {r['p99_ms']:.0f} |")
    print(f"\nGrids as the service keeps them (with their triangle pairs), stored as v1 (raw arrays) and v2 "
          f"(engine.gridfile), median of {args.repeats}:\n")
    print(grid_table(costs))


if __name__ == "__main__":
    main()
