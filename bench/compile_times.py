"""Where a cold compile goes: CPU seconds per kernel and signature of ``engine.warm_up`` on a
fresh Numba cache, from Numba's own compile events, each kernel's time without the helpers it
compiles on the way (those are counted at the helpers), and per compiler pass.

    PYTHONPATH=. python -m bench.compile_times [--first-frame | --cast] [--top 25] [--json out.json]
    PYTHONPATH=. python -m bench.compile_times --frames 7 [--json out.json]   # frame times instead

Runs in a fresh cache folder (``NUMBA_CACHE_DIR``, a temporary one unless set): a second run
in the same folder loads everything and measures the loads. CPU time is the process's
(``time.process_time``): the compiler holds one lock, so it is one thread's work.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from collections import defaultdict

if __name__ == "__main__" and "--frames" not in sys.argv:
    os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="voxcast-numba-"))

from numba.core import event  # noqa: E402


class _Profile(event.Listener):
    """Inclusive and exclusive CPU seconds per (function, signature) of the compiles it hears."""

    def __init__(self, key):
        self.key = key
        self.local = threading.local()
        self.own = defaultdict(float)
        self.total = defaultdict(float)
        self.count = defaultdict(int)

    def _stack(self):
        if not hasattr(self.local, "stack"):
            self.local.stack = []
        return self.local.stack

    def on_start(self, ev):
        self._stack().append([self.key(ev.data), time.process_time(), 0.0])

    def on_end(self, ev):
        stack = self._stack()
        name, t0, inner = stack.pop()
        spent = time.process_time() - t0
        self.total[name] += spent
        self.own[name] += spent - inner
        self.count[name] += 1
        if stack:
            stack[-1][2] += spent


def _dispatcher_key(data):
    d = data["dispatcher"]
    py = d.py_func
    return f"{py.__module__}.{py.__qualname__}", str(tuple(data["args"]))


def _pass_key(data):
    return data["name"]


def _time_phases(kernels: "_Profile"):
    """Wrap the LLVM steps of a compile so their CPU seconds are counted per phase, at the
    kernel compiling (its own, as the helpers it compiles first have finished by then), and
    the size of each library's optimized module (lines of LLVM IR)."""
    from numba.core import caching, codegen

    phases = defaultdict(float)
    per = defaultdict(float)
    lines = {}

    def wrap(cls, attr, phase, after=None):
        real = getattr(cls, attr)

        def timed(self, *a, **kw):
            t0 = time.process_time()
            try:
                return real(self, *a, **kw)
            finally:
                spent = time.process_time() - t0
                phases[phase] += spent
                stack = kernels._stack()
                if stack:
                    per[(stack[-1][0], phase)] += spent
                    if after:
                        after(self, stack[-1][0])
        setattr(cls, attr, timed)

    def size(lib, key):
        lines[key] = str(lib._final_module).count("\n")

    wrap(codegen.CPUCodeLibrary, "_optimize_functions", "llvm function passes")
    wrap(codegen.CPUCodeLibrary, "_optimize_final_module", "llvm module passes", size)
    wrap(codegen.JITCodeLibrary, "_finalize_specific", "machine code")
    wrap(caching.Cache, "save_overload", "cache save")
    return phases, per, lines


def _timed(run, repeats: int) -> dict:
    """Median CPU and wall ms of ``repeats`` calls of ``run`` (the caller warms it up), and every
    call's CPU ms."""
    import statistics

    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        run()
        cpu.append(1e3 * (time.process_time() - c0))
        wall.append(1e3 * (time.perf_counter() - w0))
    return {"cpu_ms": statistics.median(cpu), "wall_ms": statistics.median(wall), "cpu_all": cpu}


def frames(repeats: int = 7, resolution: int = 512) -> dict:
    """Median CPU and wall ms of ``repeats`` renders (after one unmeasured) of the bunny at
    ``resolution``, 640x480, the framing camera, shaded and depth, octree and k3tree: what a
    change to the kernels' compile must not slow. CPU time (every thread's) is the figure that
    holds under load; compare runs of two trees interleaved on one machine."""
    import engine
    from bench.common import load_models

    mesh = load_models(["bunny"])[0].mesh
    out = {}
    from bench.first_frame import scan_like
    for name, m in (("bunny", mesh), ("scan 270k", engine.Mesh(scan_like(150)))):
        for res in (512,):
            engine.voxelize(m, 64, keep_pairs=True)
            t = out[f"voxelize {name} {res}"] = _timed(
                lambda: engine.voxelize(m, res, keep_pairs=True, contours=True).coarsen(res // 4, keep_pairs=True), 3)
            print(f"  voxelize+coarsen {name} {res}: median {t['cpu_ms']:8.1f} ms CPU, {t['wall_ms']:8.1f} ms wall")
    grid = engine.voxelize(mesh, resolution)
    cam = engine.Camera.framing(mesh.bounds, width=640, height=480)
    for kind in ("octree", "k3tree"):
        s = engine.build(grid, kind).prepare_frames()
        for mode in ("shaded", "depth"):
            engine.render(s, cam, mode=mode)
            t = out[f"{kind} {mode}"] = _timed(lambda: engine.render(s, cam, mode=mode), repeats)
            print(f"  {kind:7s} {mode:7s} median {t['cpu_ms']:7.2f} ms CPU, {t['wall_ms']:7.2f} ms wall")
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, metavar="REPEATS",
                    help="time frames instead (``frames``; in the engine's own warm cache)")
    ap.add_argument("--first-frame", action="store_true", help="warm_up(first_frame_only=True) only")
    ap.add_argument("--cast", action="store_true", help="the first frame's cast kernel only (warmup._first_cast)")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    if a.frames:
        out = frames(a.frames)
        if a.json:
            with open(a.json, "w") as f:
                json.dump(out, f, indent=1)
        return out
    import engine  # after NUMBA_CACHE_DIR

    kernels = _Profile(_dispatcher_key)
    passes = _Profile(_pass_key)
    event.register("numba:compile", kernels)
    event.register("numba:run_pass", passes)
    phases, per_phase, lines = _time_phases(kernels)
    steps = []
    c0 = time.process_time()
    w0 = time.perf_counter()
    if a.cast:
        from engine.warmup import _first_cast
        _first_cast()
    else:
        engine.warm_up(log=lambda name, s: steps.append((name, s, time.process_time() - c0)),
                       first_frame_only=a.first_frame)
    cpu = time.process_time() - c0
    wall = time.perf_counter() - w0
    per_kernel = defaultdict(float)
    sigs = defaultdict(int)
    for (name, sig), s in kernels.own.items():
        per_kernel[name] += s
        sigs[name] += 1
    print(f"{'_first_cast()' if a.cast else 'warm_up(first_frame_only=True)' if a.first_frame else 'warm_up()'}: {cpu:.1f} s CPU, {wall:.1f} s wall; "
          f"{len(kernels.own)} signatures of {len(per_kernel)} kernels, "
          f"compiling {sum(kernels.own.values()):.1f} s CPU; cache {os.environ.get('NUMBA_CACHE_DIR')}")
    for name, s, c in steps:
        print(f"  step {name:40s} {s:7.2f} s wall (CPU so far {c:6.1f} s)")
    print(f"top {a.top} kernels (own CPU s: without the helpers compiled inside; signatures):")
    for name, s in sorted(per_kernel.items(), key=lambda kv: -kv[1])[:a.top]:
        print(f"  {s:7.2f}  {sigs[name]:3d}  {name}")
    print(f"top {a.top} signatures (own CPU s):")
    for (name, sig), s in sorted(kernels.own.items(), key=lambda kv: -kv[1])[:a.top]:
        print(f"  {s:7.2f}  {name}{sig[:160]}")
    by_pass = defaultdict(float)
    for name, s in passes.own.items():
        by_pass[name.split(" [")[0]] += s
    print("Numba compiler passes (own CPU s, LLVM steps inside native_lowering):")
    for name, s in sorted(by_pass.items(), key=lambda kv: -kv[1])[:10]:
        print(f"  {s:7.2f}  {name}")
    print("LLVM phases (CPU s):", ", ".join(f"{k} {v:.1f}" for k, v in phases.items()))
    print(f"top {a.top} signatures by LLVM module passes + machine code (lines of optimized IR):")
    llvm = defaultdict(float)
    for (key, phase), s in per_phase.items():
        if phase in ("llvm module passes", "machine code"):
            llvm[key] += s
    for key, s in sorted(llvm.items(), key=lambda kv: -kv[1])[:a.top]:
        print(f"  {s:7.2f}  {lines.get(key, 0):7d}  {key[0]}{key[1][:100]}")
    out = {"cpu_s": cpu, "wall_s": wall, "steps": steps,
           "kernels": {k: {"own_s": v, "signatures": sigs[k]} for k, v in per_kernel.items()},
           "signatures": [[k[0], k[1], v] for k, v in kernels.own.items()],
           "passes": dict(by_pass), "phases": dict(phases),
           "llvm": [[k[0], k[1], v, lines.get(k, 0)] for k, v in llvm.items()]}
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    sys.exit(main() and 0)
