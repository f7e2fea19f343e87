"""A thread-safe LRU bounded by bytes, single-flight: one build per missing key.

When many requests want the same missing key at the same moment, one of them builds it
and the others wait for that result (a per-key future). A failed build is not cached:
the error goes to every waiter and the next request tries again.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from concurrent.futures import Future
from typing import Any, Callable, Hashable


def own_nbytes(value: Any) -> int:
    return int(value.nbytes)


class LRUCache:
    """Thread-safe LRU bounded by the sum of its entries' sizes, single-flight."""

    def __init__(self, budget_bytes: int):
        self.budget = int(budget_bytes)
        self._items: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()
        self._inflight: dict[Hashable, Future] = {}
        self._lock = threading.Lock()
        self.bytes = 0
        self.hits = 0
        self.misses = 0
        self.builds = 0
        self.evictions = 0

    def get_or_build(self, key: Hashable, build: Callable[[], Any],
                     size: Callable[[Any], int] = own_nbytes,
                     keep: Callable[[], bool] | None = None) -> tuple[Any, bool]:
        """Return ``(value, hit)``; ``hit`` is False only for the caller that built it.

        ``size(value)`` is the bytes the entry counts against the budget: the memory that
        keeping the value alive costs. ``keep()``, asked under the cache's lock just before
        a built value goes in, can refuse it (its source was deleted while it was built):
        the value still goes to this request and its waiters, but is not cached.
        """
        with self._lock:
            item = self._items.get(key)
            if item is not None:
                self._items.move_to_end(key)
                self.hits += 1
                return item[0], True
            fut = self._inflight.get(key)
            owner = fut is None
            if owner:
                fut = Future()
                self._inflight[key] = fut
                self.misses += 1
        if not owner:
            return fut.result(), True
        try:
            value = build()
            nbytes = int(size(value))
        except BaseException as e:
            with self._lock:
                self._inflight.pop(key, None)
            fut.set_exception(e)
            raise
        with self._lock:
            self._inflight.pop(key, None)
            self.builds += 1
            if keep is None or keep():
                self._insert(key, value, nbytes)
        fut.set_result(value)
        return value, False

    def _insert(self, key: Hashable, value: Any, size: int) -> None:
        if size > self.budget:
            return  # served once, never cached
        old = self._items.pop(key, None)
        if old is not None:
            self.bytes -= old[1]
        self._items[key] = (value, size)
        self.bytes += size
        while self.bytes > self.budget and len(self._items) > 1:
            _, (_, s) = self._items.popitem(last=False)
            self.bytes -= s
            self.evictions += 1

    def peek(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._items

    def discard(self, predicate: Callable[[Hashable], bool]) -> int:
        with self._lock:
            doomed = [k for k in self._items if predicate(k)]
            for k in doomed:
                self.bytes -= self._items.pop(k)[1]
        return len(doomed)

    def info(self) -> dict[str, int]:
        with self._lock:
            return {
                "entries": len(self._items),
                "bytes": self.bytes,
                "budget_bytes": self.budget,
                "hits": self.hits,
                "misses": self.misses,
                "evictions": self.evictions,
            }
