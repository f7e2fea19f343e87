"""Backpressure: a bounded number of renders and builds at once, a bounded queue before
them, and a 503 with ``Retry-After`` beyond it, so that no burst of requests can pile up
unbounded work or memory.

:class:`Slots` bounds holders in threads (the builds, inside a render's thread): at most
``slots`` at once, and at most ``capacity`` units (bytes) held together; at most ``queue`` wait, and the next one is :class:`Busy`.

:class:`RenderGate` bounds the renders from the event loop: a request waits for a slot
there, not in a thread, so while it waits it holds no thread and it notices its client
leaving (it then gives up its place); it then runs on the gate's own threads, never on
the threadpool the other routes (and ``/health``) share.

:class:`ArrivalClock` stamps each request as it reaches the app: a frame's ``deadline_ms``
counts from there, so every wait above is part of it.
"""

from __future__ import annotations

import asyncio
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager, contextmanager
from typing import Any, AsyncIterator, Callable, Iterator, TypeVar

from starlette.requests import Request

T = TypeVar("T")

#: What a 503 tells a client to wait before it tries again: about the time one render takes.
RETRY_AFTER_S = 1
#: How often a render waiting for a slot looks again (and asks whether its client is still there).
_POLL_S = 0.02


class Busy(Exception):
    """The work's slots and queue are full: a 503 with Retry-After."""

    def __init__(self, what: str, setting: str, limit: int):
        super().__init__(f"busy: {what} already waiting, the limit of {limit} ({setting}); retry later")
        self.retry_after = RETRY_AFTER_S


class ClientGone(Exception):
    """The client disconnected while its request waited: its work is not started."""


class Slots:
    """At most ``slots`` holders and ``capacity`` units at once, ``queue`` waiting (thread-safe)."""

    def __init__(self, what: str, slots: int, queue: int, capacity: int, setting: str):
        self.what, self.setting = what, setting
        self.slots, self.queue, self.capacity = slots, queue, capacity
        self.running = self.waiting = self.units = 0
        self._cond = threading.Condition()

    def _fits(self, units: int) -> bool:
        if self.running >= self.slots:
            return False
        # alone, a holder always fits: the caller refused beforehand what exceeds the capacity
        return self.running == 0 or self.units + units <= self.capacity

    @contextmanager
    def hold(self, units: int = 0) -> Iterator[None]:
        with self._cond:
            if not self._fits(units):
                if self.waiting >= self.queue:
                    raise Busy(f"{self.waiting} {self.what}", self.setting, self.queue)
                self.waiting += 1
                try:
                    self._cond.wait_for(lambda: self._fits(units))
                finally:
                    self.waiting -= 1
            self.running += 1
            self.units += units
        try:
            yield
        finally:
            with self._cond:
                self.running -= 1
                self.units -= units
                self._cond.notify_all()


class RenderGate:
    """At most ``slots`` renders at once on the gate's own threads, ``queue`` waiting on the loop."""

    def __init__(self, slots: int, queue: int):
        self.slots, self.queue = slots, queue
        self.running = self.waiting = 0
        self._lock = threading.Lock()  # the test client may drive requests from several loops
        self._executor = ThreadPoolExecutor(max_workers=slots, thread_name_prefix="voxcast-render")

    def _try_enter(self) -> bool:
        with self._lock:
            if self.running < self.slots:
                self.running += 1
                return True
            return False

    @asynccontextmanager
    async def _slot(self, request: Request) -> AsyncIterator[None]:
        if not self._try_enter():
            with self._lock:
                if self.waiting >= self.queue:
                    raise Busy(f"{self.waiting} renders", "VOXCAST_RENDER_QUEUE", self.queue)
                self.waiting += 1
            try:
                while not self._try_enter():
                    await asyncio.sleep(_POLL_S)
                    if await request.is_disconnected():
                        raise ClientGone()
            finally:
                with self._lock:
                    self.waiting -= 1
        try:
            yield
        finally:
            with self._lock:
                self.running -= 1

    async def run(self, request: Request, fn: Callable[[], T]) -> T:
        """``fn()`` on a render thread once a slot is free; Busy when the queue is full."""
        async with self._slot(request):
            return await asyncio.get_running_loop().run_in_executor(self._executor, fn)

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


#: where :class:`ArrivalClock` keeps a request's arrival (``request.state``)
ARRIVED = "voxcast_arrived"


class ArrivalClock:
    """ASGI middleware: the ``time.perf_counter()`` at which a request reached the app, in
    ``request.state`` (:data:`ARRIVED`), so a deadline counts the time the request waited for
    the event loop and was parsed and validated, not only its time in the route."""

    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            scope.setdefault("state", {})[ARRIVED] = time.perf_counter()
        await self.app(scope, receive, send)


def arrived(request: Request) -> float:
    """When the request reached the app (:class:`ArrivalClock`), else now."""
    return getattr(request.state, ARRIVED, None) or time.perf_counter()
