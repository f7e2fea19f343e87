"""The study runner: ``python -m bench --quick`` (make bench) or ``--full`` (make study).

Writes docs/study.md (every table from the data, with the command and machine it came
from), plots under docs/img/ and the raw results as JSON and CSV under docs/results/.
``--models-dir DIR`` adds models found there (the thesis's city.stl); never required.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import engine  # noqa: E402

from . import common  # noqa: E402

QUICK = {
    "mode": "quick",
    "models": ["bunny", "city"],
    "grids": [64, 256],
    "resolutions": [(256, 144), (640, 480)],
    "peer_resolution": (640, 480),
    "poses": 2,
    "repeats": 2,
    "traversal_models": ["bunny"],
    "traversal_grids": [256],
    "vox_models": ["bunny", "cad-pocket"],
    "vox_grids": [256],
    "vox_repeats": 2,
    "vox_poses": 2,
    "vox_resolution": (320, 240),
    "vox_frame_model": "bunny",
    "trimesh_max_grid": {"default": 256, "cad-pocket": 0},
    "trimesh_timeout": 60,
    "sample_densities": [1, 4, 16],
    "sample_max_points": 60_000_000,
    "fidelity_models": ["bunny"],
    "fidelity_grids": [64, 256, 512],
    "effect_grids": [256],
    "effect_poses": 1,
    "headline_grids": [256],
    "headline_poses": 2,
    "headline_repeats": 3,
}

FULL = dict(QUICK, **{
    "mode": "full",
    "models": ["bunny", "teapot", "menger", "city", "city-thesis"],
    "grids": [64, 128, 256, 512, 1024],
    "poses": 3,
    "repeats": 3,
    "traversal_models": ["bunny", "menger"],
    "traversal_grids": [256, 512],
    "vox_models": ["bunny", "menger", "cad-pocket"],
    "vox_grids": [256, 1024],
    "vox_repeats": 3,
    "vox_poses": 3,
    "trimesh_max_grid": {"default": 256, "bunny": 1024, "cad-pocket": 1024},
    "trimesh_timeout": 420,
    "fidelity_models": ["bunny", "teapot"],
    "fidelity_grids": [64, 128, 256, 512, 1024],
    "effect_grids": [256, 512, 1024],
    "effect_poses": 2,
    "headline_grids": [256, 512, 1024],
    "headline_poses": 4,
    "headline_repeats": 5,
})

EXPERIMENTS = ["thesis", "headline", "traversal", "voxelize", "fidelity", "effects"]


def _clean(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and not hasattr(obj, "shape"):
        return obj.item()
    if hasattr(obj, "tolist") and getattr(obj, "ndim", 1) == 0:
        return obj.tolist()
    return obj


def save_rows(results_dir: Path, name: str, payload: dict) -> None:
    results_dir.mkdir(parents=True, exist_ok=True)
    data = {k: v for k, v in payload.items() if k != "frames"}
    (results_dir / f"{name}.json").write_text(json.dumps(_clean(data), indent=1))
    rows = payload.get("rows") or []
    if rows:
        keys = []
        for r in rows:
            keys += [k for k in r if k not in keys]
        with open(results_dir / f"{name}.csv", "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=keys)
            wr.writeheader()
            for r in rows:
                wr.writerow({k: ("" if v is None else v) for k, v in _clean(r).items()})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="a quick pass (make bench, < 5 min)")
    g.add_argument("--full", action="store_true", help="the full study (make study, < 1 h)")
    ap.add_argument("--models-dir", default=os.environ.get("VOXCAST_MODELS_DIR") or None,
                    help="folder with extra models (the thesis's city.stl); default $VOXCAST_MODELS_DIR")
    ap.add_argument("--out", default=str(common.ROOT / "docs"), help="report folder (default docs/)")
    ap.add_argument("--only", default=",".join(EXPERIMENTS),
                    help=f"comma-separated experiments to run, of {','.join(EXPERIMENTS)}")
    ap.add_argument("--report-only", action="store_true",
                    help="rebuild study.md and the plots from the saved results")
    args = ap.parse_args(argv)
    cfg = dict(FULL if args.full else QUICK)
    out = Path(args.out)
    results_dir = out / "results"
    img_dir = out / "img"
    only = [x for x in args.only.split(",") if x]
    command = "python -m bench " + " ".join(a for a in (argv if argv is not None else sys.argv[1:]))
    if args.models_dir and "--models-dir" not in command:
        command = f"VOXCAST_MODELS_DIR={args.models_dir} " + command

    from . import report

    if args.report_only:
        report.write(out, results_dir, img_dir)
        return 0

    t_start = time.time()
    log_lines = []

    def log(msg):
        line = f"[{time.time() - t_start:7.1f}s] {msg}"
        log_lines.append(line)
        print(line, file=sys.stderr, flush=True)

    machine = common.machine_info()
    log(f"machine: {machine}")
    models = common.load_models(cfg["models"], args.models_dir)
    log("models: " + ", ".join(f"{m.name} ({len(m.mesh)} triangles)" for m in models))
    # compile (or load from Numba's cache) every kernel first, so none lands in a timing
    log(f"warm-up (JIT compile or cache load): {engine.warm_up():.1f}s")
    meta = {"command": command, "mode": cfg["mode"], "machine": machine,
            "models": [{"name": m.name, "triangles": len(m.mesh), "source": m.source,
                        "camera_path": f"bench/thesis/camera_path_{m.path_file}.txt"} for m in models],
            "config": cfg, "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(t_start))}
    results_dir.mkdir(parents=True, exist_ok=True)
    timings = {}
    loads = {}
    from . import exp_effects, exp_fidelity, exp_headline, exp_thesis, exp_traversal, exp_voxelize
    mods = {"thesis": exp_thesis, "headline": exp_headline, "traversal": exp_traversal, "voxelize": exp_voxelize,
            "fidelity": exp_fidelity, "effects": exp_effects}
    for name in EXPERIMENTS:
        if name not in only:
            continue
        t0 = time.time()
        load_before = os.getloadavg()[0]
        ecfg = dict(cfg, img_dir=str(img_dir))
        if name == "fidelity":
            ecfg["grids"] = cfg["fidelity_grids"]
        payload = mods[name].run(ecfg, models, log)
        timings[name] = time.time() - t0
        loads[name] = (load_before, os.getloadavg()[0])
        log(f"{name}: {timings[name]:.0f}s, load average {loads[name][0]:.1f} -> {loads[name][1]:.1f}")
        save_rows(results_dir, name, payload)
        if name == "voxelize" and payload.get("frames"):
            import numpy as np
            np.savez_compressed(results_dir / "voxelize_frames.npz",
                                **{k.replace("/", "_"): np.stack([v["depth"], v["leak"].astype(float)])
                                   for k, v in payload["frames"].items()})
    meta["seconds"] = timings
    meta["loadavg"] = loads
    meta["total_seconds"] = time.time() - t_start
    meta["finished"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    prev = {}
    mp = results_dir / "meta.json"
    if mp.exists() and set(only) != set(EXPERIMENTS):
        prev = json.loads(mp.read_text())
        meta["seconds"] = dict(prev.get("seconds", {}), **timings)
        meta["loadavg"] = dict(prev.get("loadavg", {}), **loads)
        # a partial run adds to the saved study: keep its command and say what was rerun
        meta["extra_commands"] = prev.get("extra_commands", []) + [f"{command} (at {meta['started']})"]
        meta["command"] = prev.get("command", command)
        meta["started"] = prev.get("started", meta["started"])
        meta["total_seconds"] = prev.get("total_seconds", 0) + meta["total_seconds"]
    mp.write_text(json.dumps(_clean(meta), indent=1))
    (results_dir / "log.txt").write_text("\n".join(log_lines) + "\n")
    report.write(out, results_dir, img_dir)
    log(f"wrote {out / 'study.md'} in {time.time() - t_start:.0f}s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
