"""The cost model behind ``deadline_ms``: what a frame at each level will cost, fitted from
the frames the server has measured, and the choice of the finest level within a deadline.

No HTTP and no engine here: keys, resolutions, ray counts and milliseconds in, predictions
and a :class:`Choice` out (``service.rendering.plan_deadline`` is the glue).

**Render.** A frame's key is what changes its cost per ray besides the resolution and the
ray counts: the mesh, the structure, the mode and the scene's passes (``frame_key``). For
each key and resolution r the model keeps the last ``WINDOW`` frames' rates: engine
milliseconds per primary ray, per secondary ray (shadow and AO), the share of the upper
bound of secondary rays that were cast (the hit share), and the rest (camera, shading
glue, encoding) per pixel. A frame of ``Work`` at r is predicted as

    primary_rays * primary(r) + primary_rays * per_hit * share(r) * secondary(r) + pixels * other(r)

each rate the ``QUANTILE`` of its window. A resolution measured more than ``STALE`` frames of
the key ago counts as not measured (under another load, its rates say little of now): the
levels not chosen any more are predicted from the one chosen. A resolution not measured
takes the nearest measured one's rates, the per-ray ones scaled by (r / r0)^e: e fitted
(least squares of log rate over log r) once two resolutions are measured, clamped to
[0, 2]; before that the prior ``PRIOR_UP`` (1: per-ray cost proportional to r, conservative going finer) or
``PRIOR_DOWN`` (0.5: less saving than proportional, conservative going coarser).

**Concurrency.** The render rates are kept apart for each count of renders in flight that a
frame ran under (k: the mean over its render, rounded, itself included): two renders sharing
two cores with a Numba thread each cost each about twice one alone with both, and the event
loop's share of the GIL grows with them. A frame is predicted under the k it will meet
(``expected_concurrency``: every slot once frames wait behind it) from that k's rates, else
from the nearest k measured times (k / k0) ** ``SLOWDOWN_UP`` (busier) or ** ``SLOWDOWN_DOWN``
(calmer); a k not measured within ``STALE`` frames of the key counts as not measured.

**Queue.** The deadline a frame is held to (``queue_budget``) is what its wait left of its
own, and no more than the frames queued behind it can afford: with ``slots`` renders at once
each taking b, the waiter at place p starts after about (p + 1) b / slots and ends b later,
so b <= left_p / (1 + (p + 1) / slots) for each waiter whose deadline that can still keep
(one past even the cheapest frame on offer binds nothing). A greedy choice (the finest level
within its own time left) let 8 clients on 2 slots each take a level that alone fit 100 ms,
so that the frames behind waited it 3 times over: at 8 clients 146 of 300 frames got the
coarsest level too late to keep their deadline. ``plan`` puts the two together.

**Build.** A level that is not built costs its build too, kept per (mesh, structure, how
it would come: ``HOWS``, cheapest first) and scaled across resolutions the same way (prior
exponents 2 up, 1 down: a grid's cells grow as the surface, r^2). A way never measured
takes the measurements of a costlier way of the same mesh and structure (a voxelization
measured bounds a level's coarsening), else is unknown: a level whose cost is unknown is
not predicted within any deadline.

**Choice.** The levels are tried finest first, each with the request's effects and then
its lowered variants (``rendering.deadline_variants``); the first whose prediction times ``HEADROOM``
fits the budget is chosen (``basis`` "model"). With no render measured for the key the
coarsest level and the last variant are chosen (``basis`` "prior"), as when none fits
(``basis`` "fallback"). Cost: O(levels x variants), variants at most 6.

Memory: at most ``MAX_KEYS`` keys of each table (least recently used dropped), each at most
one entry a resolution (16..2048: 8) and a concurrency (1..render slots) of ``WINDOW`` floats
a rate. Thread-safe.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import Hashable, Sequence

WINDOW = 16
#: a resolution's rates older than this many frames of its key, with fresher ones, are not used
STALE = 4 * WINDOW
QUANTILE = 0.75
HEADROOM = 1.25
MAX_KEYS = 512
PRIOR_UP = 1.0
PRIOR_DOWN = 0.5
BUILD_PRIOR_UP = 2.0
BUILD_PRIOR_DOWN = 1.0
EXPONENT_RANGE = (0.0, 2.0)
#: a frame's cost with k renders in flight predicted from frames measured with k0: times
#: (k / k0) ** this, busier (linear: k renders share the cores, each with cores / k Numba
#: threads; over-predicts as long as one frame's threads are not perfectly parallel) or calmer
#: (no saving assumed until measured)
SLOWDOWN_UP = 1.0
SLOWDOWN_DOWN = 0.0
#: how a level's structure comes, cheapest first: built (cached: free), from its grid held in
#: memory, its grid read from the store, coarsened from a finer grid held or stored, voxelized
HOWS = ("built", "grid", "stored", "level", "voxelize")


@dataclass(frozen=True)
class Work:
    """What a frame asks of the engine, known before it renders."""

    pixels: int    # width * height
    samples: int   # primary rays a pixel
    per_hit: int   # secondary rays a hit primary ray may cast (shadowed lights + AO rays)

    @property
    def primary(self) -> int:
        return self.pixels * self.samples


@dataclass(frozen=True)
class Choice:
    resolution: int
    variant: int          # index into the variants given to choose()
    predicted_ms: float | None
    basis: str            # "model" | "prior" | "fallback"


def _quantile(values: Sequence[float], q: float = QUANTILE) -> float:
    s = sorted(values)
    if not s:
        raise ValueError("no values")
    pos = q * (len(s) - 1)
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def fitted_exponent(points: Sequence[tuple[int, float]]) -> float | None:
    """Least-squares slope of log(rate) against log(resolution) over (resolution, rate) points
    of at least two resolutions, clamped to ``EXPONENT_RANGE``; None with fewer."""
    pts = [(math.log(r), math.log(v)) for r, v in points if v > 0]
    if len({x for x, _ in pts}) < 2:
        return None
    mx = sum(x for x, _ in pts) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    sxx = sum((x - mx) ** 2 for x, _ in pts)
    slope = sum((x - mx) * (y - my) for x, y in pts) / sxx
    return min(max(slope, EXPONENT_RANGE[0]), EXPONENT_RANGE[1])


def _nearest(measured: Sequence[int], r: int) -> int:
    """The measured resolution nearest r on a log scale (the finer of two as near)."""
    return min(measured, key=lambda m: (abs(math.log2(m / r)), -m))


class _Rates:
    """Windows of one rate per resolution, for one key, each with the tick (the key's count of
    measurements) of its last one: a window more than ``STALE`` ticks old counts as not measured
    (the load it was measured under has passed) while a fresher one exists."""

    def __init__(self) -> None:
        self.by_res: dict[int, deque] = {}
        self.last: dict[int, int] = {}

    def add(self, r: int, value: float, tick: int = 0) -> None:
        self.by_res.setdefault(r, deque(maxlen=WINDOW)).append(float(value))
        self.last[r] = tick

    def at(self, r: int, up: float, down: float, scale: bool = True) -> float | None:
        if not self.by_res:
            return None
        newest = max(self.last.values())
        fresh = {m: w for m, w in self.by_res.items() if newest - self.last[m] <= STALE}
        if r in fresh:
            return _quantile(fresh[r])
        r0 = _nearest(list(fresh), r)
        base = _quantile(fresh[r0])
        if not scale:
            return base
        e = fitted_exponent([(m, _quantile(w)) for m, w in fresh.items()])
        if e is None:
            e = up if r > r0 else down
        return base * (r / r0) ** e


class _Under:
    """The rates of one key measured under one concurrency (renders in flight)."""

    def __init__(self) -> None:
        self.primary, self.secondary, self.other = _Rates(), _Rates(), _Rates()
        self.last = 0  # the key's tick of its last measurement


class _Frames:
    def __init__(self) -> None:
        self.under: dict[int, _Under] = {}
        self.share = _Rates()  # the hit share: the scene's, whatever the concurrency
        self.tick = 0

    def nearest(self, k: int) -> int | None:
        """The concurrency measured (fresh: within ``STALE`` ticks of the newest) nearest ``k`` on
        a log scale, the busier of two as near; None before any measurement."""
        fresh = [m for m, u in self.under.items() if u.primary.by_res and self.tick - u.last <= STALE]
        if not fresh:
            fresh = [m for m, u in self.under.items() if u.primary.by_res]
        return min(fresh, key=lambda m: (abs(math.log2(m / k)), -m)) if fresh else None


class CostModel:
    """See the module docstring."""

    def __init__(self, max_keys: int = MAX_KEYS):
        self.max_keys = max_keys
        self._frames: OrderedDict[Hashable, _Frames] = OrderedDict()
        self._builds: OrderedDict[Hashable, _Rates] = OrderedDict()
        self._lock = threading.Lock()

    def _entry(self, table: OrderedDict, key: Hashable, make):
        value = table.get(key)
        if value is None:
            value = table[key] = make()
            while len(table) > self.max_keys:
                table.popitem(last=False)
        table.move_to_end(key)
        return value

    # -- measurements --------------------------------------------------------------------
    def observe(self, key: Hashable, resolution: int, work: Work, primary_ms: float, secondary_ms: float,
                other_ms: float, secondary_rays: int, concurrency: int = 1) -> None:
        """One frame rendered at ``resolution``: its engine time for the primary rays and for the
        secondary ones (``secondary_rays`` of them), and the rest of its time in the server, with
        ``concurrency`` renders in flight (itself included: the mean over its render, rounded)."""
        with self._lock:
            f = self._entry(self._frames, key, _Frames)
            f.tick += 1
            t = f.tick
            u = f.under.setdefault(max(1, int(concurrency)), _Under())
            u.last = t
            if work.primary > 0:
                u.primary.add(resolution, max(primary_ms, 0.0) / work.primary, t)
                if work.per_hit > 0:
                    f.share.add(resolution, secondary_rays / (work.primary * work.per_hit), t)
            if secondary_rays > 0:
                u.secondary.add(resolution, max(secondary_ms, 0.0) / secondary_rays, t)
            if work.pixels > 0:
                u.other.add(resolution, max(other_ms, 0.0) / work.pixels, t)

    def observe_build(self, key: Hashable, how: str, resolution: int, ms: float) -> None:
        """A structure built at ``resolution`` the way ``how`` (one of ``HOWS``) in ``ms``."""
        with self._lock:
            self._entry(self._builds, (key, how), _Rates).add(resolution, max(ms, 0.0))  # builds never stale

    def measured(self, key: Hashable) -> bool:
        """Whether a frame of ``key`` was measured (else the prior rules)."""
        with self._lock:
            f = self._frames.get(key)
            return f is not None and f.nearest(1) is not None

    # -- predictions ---------------------------------------------------------------------
    def predict(self, key: Hashable, resolution: int, work: Work, concurrency: int = 1) -> float | None:
        """Milliseconds a frame of ``work`` at ``resolution`` will take once built, with
        ``concurrency`` renders in flight; None before any frame of ``key`` was measured."""
        k = max(1, int(concurrency))
        with self._lock:
            f = self._frames.get(key)
            k0 = None if f is None else f.nearest(k)
            if k0 is None:
                return None
            u = f.under[k0]
            primary = u.primary.at(resolution, PRIOR_UP, PRIOR_DOWN)
            other = u.other.at(resolution, 0.0, 0.0, scale=False) or 0.0
            ms = work.primary * primary + work.pixels * other
            if work.per_hit > 0:
                share = f.share.at(resolution, 0.0, 0.0, scale=False)
                share = 1.0 if share is None else share  # never measured: every hit casts them all
                secondary = u.secondary.at(resolution, PRIOR_UP, PRIOR_DOWN)
                secondary = primary if secondary is None else secondary
                ms += work.primary * work.per_hit * share * secondary
            return ms * (k / k0) ** (SLOWDOWN_UP if k > k0 else SLOWDOWN_DOWN)

    def predict_build(self, key: Hashable, how: str, resolution: int) -> float | None:
        """Milliseconds to build the structure of ``key`` at ``resolution`` the way ``how``: 0 for
        ``built``; from this way's measurements, else a costlier way's; None when none was measured."""
        if how == "built":
            return 0.0
        with self._lock:
            for way in HOWS[HOWS.index(how):]:
                rates = self._builds.get((key, way))
                if rates is not None and rates.by_res:
                    return rates.at(resolution, BUILD_PRIOR_UP, BUILD_PRIOR_DOWN)
        return None

    # -- the choice ----------------------------------------------------------------------
    def floor(self, key: Hashable, build_key: Hashable, levels: Sequence[tuple[int, str]],
              variants: Sequence[Work], concurrency: int = 1) -> float | None:
        """The predicted milliseconds of the cheapest frame on offer (the coarsest level, the last
        variant) with ``concurrency`` renders in flight; None when not predicted."""
        r, how = levels[-1]
        build = self.predict_build(build_key, how, r)
        render = self.predict(key, r, variants[-1], concurrency)
        return None if build is None or render is None else build + render

    def choose(self, key: Hashable, build_key: Hashable, levels: Sequence[tuple[int, str]],
               variants: Sequence[Work], remaining_ms: float, concurrency: int = 1) -> Choice:
        """The finest of ``levels`` ((resolution, how), finest first) and the first of
        ``variants`` (the request's work first, then its lowered ones) predicted within
        ``remaining_ms`` (times ``HEADROOM``) with ``concurrency`` renders in flight; see the
        module docstring."""
        coarsest, last = levels[-1][0], len(variants) - 1
        if not self.measured(key):
            return Choice(coarsest, last, None, "prior")
        for r, how in levels:
            build = self.predict_build(build_key, how, r)
            if build is None:
                continue
            for i, work in enumerate(variants):
                render = self.predict(key, r, work, concurrency)
                if render is not None and (build + render) * HEADROOM <= remaining_ms:
                    return Choice(r, i, build + render, "model")
        return Choice(coarsest, last, self.floor(key, build_key, levels, variants, concurrency), "fallback")


def queue_budget(remaining_ms: float, slots: int, waiting: Sequence[float | None],
                 floor_ms: float | None = None) -> float:
    """The milliseconds a frame that just took a render slot may spend so that the frames queued
    behind it keep their deadlines too: ``remaining_ms`` (its own deadline less its wait), and for
    the waiter at place p (0: next in line) with ``left`` ms of its deadline, ``left / (1 + (p + 1)
    / slots)``: with every slot's frame taking the budget b, a slot frees every b / slots on
    average, so that waiter starts after (p + 1) b / slots and ends b later. A waiter without a
    deadline (None), or one whose bound is under ``floor_ms`` times ``HEADROOM`` (the cheapest frame
    on offer: lost whatever this frame does), binds nothing. Cost: O(waiting)."""
    budget = remaining_ms
    least = None if floor_ms is None else floor_ms * HEADROOM
    for place, left in enumerate(waiting):
        if left is None:
            continue
        bound = left / (1.0 + (place + 1) / max(1, slots))
        if least is not None and bound < least:
            continue
        budget = min(budget, bound)
    return budget


def expected_concurrency(slots: int, running: int, waiting: Sequence[float | None]) -> int:
    """The renders a frame that just took its slot will share the cores with, itself included:
    every slot once frames wait (a slot freed is taken at once), else those ``running`` now."""
    return max(1, slots) if waiting else max(1, min(running, slots))


@dataclass(frozen=True)
class Plan:
    choice: Choice
    budget_ms: float   # what the choice was held to (queue_budget)
    concurrency: int   # the renders in flight it was predicted under, itself included


def plan(model: CostModel, key: Hashable, build_key: Hashable, levels: Sequence[tuple[int, str]],
         variants: Sequence[Work], remaining_ms: float, slots: int = 1, running: int = 1,
         waiting: Sequence[float | None] = ()) -> Plan:
    """A deadline frame's choice once it holds a render slot: ``remaining_ms`` of its deadline
    left, ``running`` renders in flight on ``slots`` (itself included) and ``waiting`` (the ms
    left of each request queued behind it, first in line first: ``admission.GateLoad``): the
    finest level and variant predicted within ``queue_budget`` under ``expected_concurrency``.
    Cost: O(levels x variants + waiting)."""
    k = expected_concurrency(slots, running, waiting)
    budget = remaining_ms
    if waiting:
        budget = queue_budget(remaining_ms, slots, waiting, model.floor(key, build_key, levels, variants, k))
    return Plan(model.choose(key, build_key, levels, variants, budget, k), budget, k)

