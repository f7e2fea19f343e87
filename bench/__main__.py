"""The study runner: ``python -m bench --quick`` (make bench) or ``--full`` (make study).

Writes docs/study.md (every table from the data, with the command and machine it came
from), plots under docs/img/ and the raw results as JSON and CSV under docs/results/.
``--models-dir DIR`` adds models found there (the thesis's city.stl); never required.
Each experiment (bench/experiments.py) brings its own configuration for the two runs;
the runner only picks the models.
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

from . import common, report  # noqa: E402
from .experiments import EXPERIMENTS  # noqa: E402

# The models every experiment picks from (city-thesis only when --models-dir has it).
MODELS = {"quick": ["bunny", "city"], "full": ["bunny", "teapot", "menger", "city", "city-thesis"]}


def _clean(obj):
    """JSON-ready: NumPy scalars as Python numbers, NaN and inf as null."""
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


def save_results(results_dir: Path, name: str, payload: dict) -> None:
    """NAME.json (everything) and NAME.csv (the rows, every key any row has)."""
    results_dir.mkdir(parents=True, exist_ok=True)
    (results_dir / f"{name}.json").write_text(json.dumps(_clean(payload), indent=1))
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
    names = [e.NAME for e in EXPERIMENTS]
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="a quick pass (make bench, < 5 min)")
    g.add_argument("--full", action="store_true", help="the full study (make study, < 1 h)")
    ap.add_argument("--models-dir", default=os.environ.get("VOXCAST_MODELS_DIR") or None,
                    help="folder with extra models (the thesis's city.stl); default $VOXCAST_MODELS_DIR")
    ap.add_argument("--out", default=str(common.ROOT / "docs"), help="report folder (default docs/)")
    ap.add_argument("--only", default=",".join(names),
                    help=f"comma-separated experiments to run, of {','.join(names)}")
    ap.add_argument("--report-only", action="store_true",
                    help="rebuild study.md and the plots from the saved results")
    args = ap.parse_args(argv)
    mode = "full" if args.full else "quick"
    folders = common.Folders(Path(args.out))
    only = [x for x in args.only.split(",") if x]
    unknown = sorted(set(only) - set(names))
    if unknown:
        ap.error(f"unknown experiments {', '.join(unknown)}; choose from {', '.join(names)}")
    command = "python -m bench " + " ".join(a for a in (argv if argv is not None else sys.argv[1:]))
    if args.models_dir and "--models-dir" not in command:
        command = f"VOXCAST_MODELS_DIR={args.models_dir} " + command

    if args.report_only:
        report.write(folders, EXPERIMENTS)
        return 0

    t_start = time.time()
    log_lines = []

    def log(msg):
        line = f"[{time.time() - t_start:7.1f}s] {msg}"
        log_lines.append(line)
        print(line, file=sys.stderr, flush=True)

    # as the service runs: a frame's arrays reuse the last frame's pages (engine.memory)
    retained = engine.retain_freed_memory()
    machine = common.machine_info()
    log(f"machine: {machine}; freed memory retained for reuse: {retained}")
    models = common.load_models(MODELS[mode], args.models_dir)
    log("models: " + ", ".join(f"{m.name} ({len(m.mesh)} triangles)" for m in models))
    # compile (or load from Numba's cache) every kernel first, so none lands in a timing
    log(f"warm-up (JIT compile or cache load): {engine.warm_up():.1f}s")
    meta = {"command": command, "mode": mode, "machine": machine,
            "models": [{"name": m.name, "triangles": len(m.mesh), "source": m.source,
                        "camera_path": f"bench/thesis/camera_path_{m.path_file}.txt"} for m in models],
            "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(t_start))}
    folders.results.mkdir(parents=True, exist_ok=True)
    timings = {}
    loads = {}
    probes = {}
    for exp in EXPERIMENTS:
        if exp.NAME not in only:
            continue
        probe_before = common.host_probe()
        t0 = time.time()
        load_before = os.getloadavg()[0]
        cfg = exp.CONFIG[mode]
        payload = exp.run(cfg, models, log, folders)
        timings[exp.NAME] = time.time() - t0
        loads[exp.NAME] = (load_before, os.getloadavg()[0])
        probes[exp.NAME] = (probe_before, common.host_probe())
        log(f"{exp.NAME}: {timings[exp.NAME]:.0f}s, load average {loads[exp.NAME][0]:.1f} -> {loads[exp.NAME][1]:.1f}, "
            f"host probe {probes[exp.NAME][0]:.1f} -> {probes[exp.NAME][1]:.1f} ms")
        # the configuration goes with the results: a partial rerun keeps each section's own
        save_results(folders.results, exp.NAME, dict(payload, config=cfg))
    meta["seconds"] = timings
    meta["loadavg"] = loads
    meta["probe_ms"] = probes
    meta["total_seconds"] = time.time() - t_start
    meta["finished"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    mp = folders.results / "meta.json"
    meta["section_machines"] = {name: machine["cpu"] for name in timings}
    if mp.exists() and set(only) != set(names):
        prev = json.loads(mp.read_text())
        # which machine measured each section: a partial rerun elsewhere must not relabel the rest
        before = prev.get("section_machines") or {k: prev.get("machine", {}).get("cpu", "?")
                                                  for k in prev.get("seconds", {})}
        meta["section_machines"] = dict(before, **meta["section_machines"])
        meta["seconds"] = dict(prev.get("seconds", {}), **timings)
        meta["loadavg"] = dict(prev.get("loadavg", {}), **loads)
        meta["probe_ms"] = dict(prev.get("probe_ms", {}), **probes)
        # a partial run adds to the saved study: keep its command and say what was rerun
        meta["extra_commands"] = prev.get("extra_commands", []) + [f"{command} (at {meta['started']})"]
        # the models the kept sections measured stay named (a rerun without --models-dir loads no city-thesis)
        names = {m["name"] for m in meta["models"]}
        meta["models"] = meta["models"] + [m for m in prev.get("models", []) if m["name"] not in names]
        meta["command"] = prev.get("command", command)
        meta["started"] = prev.get("started", meta["started"])
        meta["total_seconds"] = prev.get("total_seconds", 0) + meta["total_seconds"]
    mp.write_text(json.dumps(_clean(meta), indent=1))
    (folders.results / "log.txt").write_text("\n".join(log_lines) + "\n")
    report.write(folders, EXPERIMENTS)
    log(f"wrote {folders.out / 'study.md'} in {time.time() - t_start:.0f}s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
