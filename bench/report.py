"""docs/study.md, written from the saved results (docs/results/*.json).

The page: a header (command, machine, method, models), the targets and "What this shows"
(gathered from the experiments' sections), each experiment's section in the order of
``bench.experiments.EXPERIMENTS``, the peers on the same work (what the experiments
measured of other tools) and the files. Each experiment writes its own section
(``report(page, saved)`` in its bench/exp_*.py) from its saved results; this module holds
what the sections share: number formatting, tables, the plot setup, the structures' labels
and colours. ``python -m bench --report-only`` rebuilds the page.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import engine

from .common import Folders


# ---------------------------------------------------------------- formatting

def f(x, nd=2):
    """A number as the tables print it: '-' for none, integers with thousands separators,
    about three significant digits otherwise (``nd`` decimals below 10)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return f"{int(x):,}"
    x = float(x)
    if x == 0:
        return "0"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    if abs(x) >= 100:
        return f"{x:.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    if abs(x) < 10 ** (-nd):
        return f"{x:.1e}"
    return f"{x:.{nd}f}"


def mib(b):
    return "-" if b is None else f(b / 2 ** 20, 3)


def table(headers, rows) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        out.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(out)


def load(results_dir: Path, name: str):
    p = results_dir / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


# ---------------------------------------------------------------- structures and plots

# How the page names and draws a structure variant (engine.variants() names; any other
# variant is shown by its name in matplotlib's next colour).
LABELS = {"array": "array (1 bit/cell)", "k3tree": "k3tree k=2", "k3tree-k4": "k3tree k=4"}
COLORS = {"array": "tab:gray", "octree": "tab:blue", "k3tree": "tab:red", "k3tree-k4": "tab:orange"}


def label(structure: str) -> str:
    return LABELS.get(structure, structure)


def color(structure: str):
    return COLORS.get(structure)


def structures() -> list[str]:
    """The variant names in the engine's order: the columns and row order of every table."""
    return [v.name for v in engine.variants()]


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"figure.dpi": 110, "font.size": 9, "axes.grid": True, "grid.alpha": 0.3})
    return plt


# ---------------------------------------------------------------- the page

@dataclass
class Page:
    """What the experiments' sections read and write: every experiment's saved results (None
    where it never ran), the run's meta.json, the folders; and what they add: their body
    lines, their target checks (name, met: True / False / None for n/a, figures), their
    sentences for "What this shows" and their paragraphs for the peers section."""

    results: dict
    meta: dict
    folders: Folders
    body: list = field(default_factory=list)
    targets: list = field(default_factory=list)
    shows: list = field(default_factory=list)
    peers: list = field(default_factory=list)

    def add(self, *blocks: str) -> None:
        """Append blocks of markdown to the body (a heading, a paragraph, a table), each
        followed by the blank line that ends it."""
        for block in blocks:
            self.body += [block, ""]


def write(folders: Folders, experiments) -> None:
    folders.out.mkdir(parents=True, exist_ok=True)
    folders.img.mkdir(parents=True, exist_ok=True)
    results = {e.NAME: load(folders.results, e.NAME) for e in experiments}
    page = Page(results, load(folders.results, "meta") or {}, folders)
    for e in experiments:
        e.report(page, results[e.NAME])
    lines = _header(page.meta) + _summary(page) + page.body
    if page.peers:
        lines += ["## 6. Peers on the same work", ""] + page.peers
    lines += _files(folders.results)
    (folders.out / "study.md").write_text("\n".join(lines) + "\n")


def _header(meta: dict) -> list[str]:
    mach = meta.get("machine", {})
    L = ["# The study: what accuracy costs in time, and the thesis redone", "",
         "*Written by `python -m bench` from the data in [`docs/results/`](results/); "
         "do not edit by hand (rerun `make study`).*", ""]
    L.append(f"- **Command**: `{meta.get('command', '?')}` ({meta.get('mode', '?')} run), "
             f"started {meta.get('started', '?')}, {f(meta.get('total_seconds', 0) / 60, 1)} minutes in all "
             f"({', '.join(f'{k} {v / 60:.1f} min' for k, v in meta.get('seconds', {}).items())}).")
    for extra in meta.get("extra_commands", []):
        L.append(f"- **Also run, adding to the results above**: `{extra}`.")
    L.append(f"- **Machine**: {mach.get('nproc')} CPUs ({mach.get('cpu')}), Numba threads "
             f"{mach.get('numba_threads')}, Python {mach.get('python')}, NumPy {mach.get('numpy')}, "
             f"Numba {mach.get('numba')}, trimesh {mach.get('trimesh')}, Open3D {mach.get('open3d')}; "
             f"{mach.get('platform')}; git {mach.get('git')}.")
    where = meta.get("section_machines", {})
    if len(set(where.values())) > 1:  # sections measured on different machines: say which where
        by = {}
        for name, cpu in where.items():
            by.setdefault(cpu, []).append(name)
        L.append("- **Sections by machine** (a partial rerun ran on another machine; the Machine line "
                 "is the latest run's): " + "; ".join(f"{cpu}: {', '.join(names)}" for cpu, names in by.items())
                 + ".")
    if meta.get("loadavg"):
        L.append("- **Load** (1-minute load average before -> after each experiment; 2 means both cores "
                 "busy; other sessions share this machine): "
                 + ", ".join(f"{k} {a:.1f} -> {b:.1f}" for k, (a, b) in meta["loadavg"].items()) + ".")
    if meta.get("probe_ms"):
        L.append("- **Host probe** (ms of a fixed two-thread loop, `bench.common.host_probe`, before -> after "
                 "each experiment, recorded since 2026-12-18: alike on a quiet host, higher when other machines' "
                 "work shares these cores or memory, which the load average does not see): "
                 + ", ".join(f"{k} {a:.1f} -> {b:.1f}" for k, (a, b) in meta["probe_ms"].items()) + ".")
    L.append("- **Method**: each timing is the median of the repeats after one warm-up call (JIT "
             "compiled, caches warm); contenders of one comparison run interleaved in the same loop "
             "on the same rays, so every ratio is measured side by side. A frame's time is the mean "
             "over the camera poses of those medians; Mrays/s counts every ray of the frame. "
             "Cameras: the thesis's own paths (`bench/thesis/camera_path_*.txt`, waypoints and points "
             "interpolated between them), vertical field of view 60 degrees. Other work on this "
             "shared 2-core machine adds noise; the ratios, measured interleaved, are the robust figures.")
    models = meta.get("models", [])
    if models:
        L.append("- **Models**: " + "; ".join(f"{m['name']} ({m['triangles']:,} triangles, {m['source']}, "
                                               f"camera `{m['camera_path']}`)" for m in models) + ".")
    L.append("")
    return L


def _summary(page: Page) -> list[str]:
    """The targets table and "What this shows", first on the page, from what the sections found."""
    targets = page.targets
    L = ["## Targets", "",
         table(["target", "met?", "figures"],
               [[t, "**yes**" if ok else ("**no**" if ok is False else "n/a"), fig] for t, ok, fig in targets]),
         "", "## What this shows", ""]
    met = [t for t, ok, _ in targets if ok]
    notmet = [t for t, ok, _ in targets if ok is False]
    if targets:
        L.append(f"Of {len(targets)} target checks, {len(met)} are met and {len(notmet)} are not"
                 + (": not met are " + "; ".join(notmet) + "." if notmet else "."))
        L.append("")
    L += [f"- {s}" for s in page.shows]
    L.append("")
    return L


def _files(results_dir: Path) -> list[str]:
    return ["## Files", "",
            "Raw results: " + ", ".join(f"[`{p.name}`](results/{p.name})" for p in sorted(results_dir.glob("*"))
                                        if p.suffix in (".csv", ".json", ".txt")) + ".",
            ""]
