"""Backpressure: a bounded number of renders and builds at once, a bounded queue before
them, and a 503 with ``Retry-After`` beyond it, so that no burst of requests can pile up
unbounded work or memory.

:class:`Slots` bounds holders in threads (the builds, inside a render's thread): at most
``slots`` at once, and at most ``capacity`` units (bytes) held together; at most ``queue`` wait, and the next one is :class:`Busy`.

:class:`RenderGate` bounds the renders from the event loop: a request waits for a slot
there, not in a thread, so while it waits it holds no thread and it notices its client
leaving (it then gives up its place); it then runs on the gate's own threads, never on
the threadpool the other routes (and ``/health``) share. Its waiters are served first come
first, and a slot's holder can see them (:class:`GateLoad`: what a deadline frame's plan
needs of the queue behind it).

:class:`ArrivalClock` stamps each request as it reaches the app: a frame's ``deadline_ms``
counts from there, so every wait above is part of it.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator, TypeVar

from starlette.requests import Request

T = TypeVar("T")

#: What a 503 tells a client to wait before it tries again: about the time one render takes.
RETRY_AFTER_S = 1
#: How often a render waiting for a slot asks whether its client is still there (a slot freed
#: wakes it at once).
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


class _Waiter:
    """One request waiting for a render slot: its loop and future (set when the slot is handed
    to it), and its deadline, if any (when it arrived, perf_counter seconds; its deadline_ms)."""

    __slots__ = ("loop", "future", "arrived", "deadline_ms", "granted")

    def __init__(self, loop: asyncio.AbstractEventLoop, arrived: float | None, deadline_ms: float | None):
        self.loop, self.future = loop, loop.create_future()
        self.arrived, self.deadline_ms = arrived, deadline_ms
        self.granted = False


@dataclass(frozen=True)
class GateLoad:
    """What a render slot's holder sees of the gate (:meth:`RenderGate.load`): the slots, the
    renders running (itself included) and the remaining milliseconds of the requests waiting
    behind it, first in line first (None for one without a deadline)."""

    slots: int
    running: int
    waiting: tuple[float | None, ...]


class RenderGate:
    """At most ``slots`` renders at once on the gate's own threads, ``queue`` waiting on the loop.

    The waiters form a queue, first come first served: a slot freed is handed to the first of
    them at once (its future set on its own loop), not taken by whichever looks next (a poll of
    20 ms left a slot idle up to 20 ms, a 100 ms deadline's fifth). The slot is freed on the
    render thread as its work ends, before the event loop hears of it. The gate keeps the time
    integral of the renders running (:meth:`busy`), from which a render learns the mean
    concurrency it ran under, and lets a slot's holder see the queue behind it (:meth:`load`)."""

    def __init__(self, slots: int, queue: int, clock: Callable[[], float] = time.perf_counter):
        self.slots, self.queue = slots, queue
        self.running = 0
        self._waiters: deque[_Waiter] = deque()
        self._lock = threading.Lock()  # the test client may drive requests from several loops
        self._clock = clock
        self._busy, self._since = 0.0, clock()
        self._executor = ThreadPoolExecutor(max_workers=slots, thread_name_prefix="voxcast-render")

    @property
    def waiting(self) -> int:
        return len(self._waiters)

    def _account(self) -> None:  # under the lock, before ``running`` changes
        now = self._clock()
        self._busy += self.running * (now - self._since)
        self._since = now

    def busy(self) -> float:
        """Seconds of renders so far, summed over the slots (the integral of ``running``): over
        an interval, its increase divided by the interval's length is the mean concurrency."""
        with self._lock:
            self._account()
            return self._busy

    def load(self, now: float | None = None) -> GateLoad:
        """The gate as a slot's holder sees it now (``now``: a perf_counter time). O(waiting)."""
        now = self._clock() if now is None else now
        with self._lock:
            left = tuple(None if w.deadline_ms is None or w.arrived is None
                         else w.deadline_ms - (now - w.arrived) * 1000.0 for w in self._waiters)
            return GateLoad(self.slots, self.running, left)

    def _release(self) -> None:
        """Free a slot: hand it to the first waiter, else one fewer running. Any thread."""
        with self._lock:
            while self._waiters:
                w = self._waiters.popleft()
                try:
                    w.loop.call_soon_threadsafe(_grant, w.future)
                except RuntimeError:  # its loop is closed: no one is waiting there any more
                    continue
                w.granted = True  # ``running`` unchanged: the slot passes on
                return
            self._account()
            self.running -= 1

    async def _enter(self, request: Request, arrived: float | None, deadline_ms: float | None) -> None:
        with self._lock:
            if self.running < self.slots and not self._waiters:
                self._account()
                self.running += 1
                return
            if len(self._waiters) >= self.queue:
                raise Busy(f"{len(self._waiters)} renders", "VOXCAST_RENDER_QUEUE", self.queue)
            w = _Waiter(asyncio.get_running_loop(), arrived, deadline_ms)
            self._waiters.append(w)
        try:
            while True:
                done, _ = await asyncio.wait({w.future}, timeout=_POLL_S)
                if done:
                    return
                if await request.is_disconnected():
                    raise ClientGone()
        except BaseException:  # gone, or cancelled: give up the place, or the slot if it came meanwhile
            with self._lock:
                granted = w.granted
                if not granted:
                    self._waiters.remove(w)
            if granted:
                self._release()
            raise

    async def run(self, request: Request, fn: Callable[[], T], arrived: float | None = None,
                  deadline_ms: float | None = None) -> T:
        """``fn()`` on a render thread once a slot is free; Busy when the queue is full. ``arrived``
        and ``deadline_ms``: the request's deadline, which the slot holders ahead see in :meth:`load`."""
        await self._enter(request, arrived, deadline_ms)

        def work() -> T:
            try:
                return fn()
            finally:
                self._release()

        try:
            future = asyncio.get_running_loop().run_in_executor(self._executor, work)
        except BaseException:  # not started (the executor shut down): its slot back
            self._release()
            raise
        return await future

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


def _grant(future: asyncio.Future) -> None:
    if not future.done():
        future.set_result(None)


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
