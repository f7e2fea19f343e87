"""The service freezes its long-lived objects out of the cyclic garbage collector's way
(``service.app.freeze_long_lived``): at startup, and after the warm-up. A full collection then
walks only what came after, instead of the 110,000-160,000 objects of the modules and the
loaded kernels (150-190 ms holding the GIL on 2 cores, every request stalled meanwhile);
``VOXCAST_GC_FREEZE=false`` leaves it off.

Run in a child process: a freeze is the whole process's, and the suite's own objects are not
this test's to freeze."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import asyncio, gc, json, os, tempfile, time
os.environ["VOXCAST_DATA"] = tempfile.mkdtemp()
from service.app import create_app, freeze_long_lived
from service.settings import Settings

async def main():
    off = create_app(Settings(warmup=False, gc_freeze=False))  # VOXCAST_GC_FREEZE=false
    async with off.router.lifespan_context(off):
        frozen_off = gc.get_freeze_count()
    app = create_app(Settings(warmup=False))
    tracked_before = len(gc.get_objects())
    async with app.router.lifespan_context(app):
        frozen = gc.get_freeze_count()
        tracked_after = len(gc.get_objects())
        junk = [[i] for i in range(1000)]  # objects made after the freeze are tracked as ever
        tracked_junk = len(gc.get_objects())
        again = freeze_long_lived("the test")
    print(json.dumps(dict(off=frozen_off, before=tracked_before, frozen=frozen, after=tracked_after,
                          junk=tracked_junk, again=again)))

asyncio.run(main())
"""


def test_startup_freezes_the_long_lived_objects():
    out = subprocess.run([sys.executable, "-c", CHILD], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    n = json.loads(out.stdout.strip().splitlines()[-1])
    assert n["off"] == 0, n  # switched off, nothing frozen
    # the modules' and the app's objects, all of them moved to the permanent generation
    assert n["before"] > 50_000, n
    assert n["frozen"] >= n["before"] - 1_000, n
    # a collection now walks next to nothing, and what comes after is tracked (and collected) as ever
    assert n["after"] < 0.05 * n["frozen"], n
    assert n["junk"] >= n["after"] + 1_000, n
    assert n["again"] >= n["frozen"] + 1_000, n
