"""Progress lines on stderr for the steps that take a while (voxelizing, building, rendering).

A step says what it is doing only once it has run for a second, so quick steps stay
silent, and nothing at all is written when stderr is not a terminal (a pipe, a log file,
a test), so scripts see only what they asked for.
"""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager
from typing import IO, Iterator

#: Seconds a step runs before it is announced.
ANNOUNCE_AFTER = 1.0


@contextmanager
def step(what: str, stream: IO[str] | None = None, after: float = ANNOUNCE_AFTER) -> Iterator[None]:
    """Run the body; if it lasts over ``after`` seconds, write ``voxcast: what ... 2.3 s``."""
    stream = stream or sys.stderr
    if not stream.isatty():
        yield
        return
    t0 = time.perf_counter()
    announced = threading.Event()

    def announce() -> None:
        announced.set()
        stream.write(f"voxcast: {what} ...")
        stream.flush()

    timer = threading.Timer(after, announce)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        timer.join()  # an announcement already under way finishes before the time is written
        if announced.is_set():
            stream.write(f" {time.perf_counter() - t0:.1f} s\n")
            stream.flush()
