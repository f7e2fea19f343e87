"""The deadline planner under a queue (service.costmodel.plan, queue_budget, the concurrency
kept with each measurement) and the render gate's view of its queue (admission.RenderGate).

The planner is driven through a discrete-event replay of closed-loop clients on a fake clock
(no sleeps, no threads): ``slots`` render slots first come first served, as the gate serves
them, a frame's true cost a function of its level and of the renders in flight (k renders
share the cores: k times the cost alone) with seeded noise, and every frame measured into the
model as the route does. A machine on which the targets are reachable (the level 32 fits 8
clients) must see them kept: 99 % within the deadline, p99 at most 1.2x of it, with one frame
in 50 stalling (twice its cost). The greedy planner before (the finest level within the frame's
own time left, blind to the frames queued behind it, its rates pooled over every concurrency)
settles where the queue's wait and its frame just fit the deadline, no margin left for a stall:
98.6 % within at 4 and 8 clients on this machine (p99 1.06x, 1.09x; 100 % without stalls).
"""

from __future__ import annotations

import asyncio
import heapq
import random
import threading
from collections import deque

import anyio
import numpy as np
import pytest

from service import costmodel
from service.admission import RenderGate
from service.costmodel import CostModel, Work

KEY, BUILD = ("bunny", "k3tree", "shaded"), ("bunny", "k3tree")
WORK = Work(pixels=640 * 480, samples=1, per_hit=0)
LEVELS = [(r, "built") for r in (256, 128, 64, 32, 16)]
#: ms of a 640x480 frame at each level with the cores to itself (the true cost, unknown to the model)
ALONE = {256: 40.0, 128: 24.0, 64: 14.0, 32: 9.0, 16: 6.0}
SLOTS, DEADLINE = 2, 100.0


#: the share of frames that stall (another process takes the core): twice their cost
STALLS = 0.02


def true_ms(r: int, k: int, rng: random.Random) -> float:
    """k renders sharing the cores: each k times as long as alone, +-10 %, and one frame in 50
    twice that (a shared machine's stall: the margin a planner leaves is what absorbs it)."""
    return ALONE[r] * k * rng.uniform(0.9, 1.1) * (2.0 if rng.random() < STALLS else 1.0)


def replay(phases, model: CostModel | None = None, seed: int = 0):
    """Closed-loop clients, ``phases`` a list of (clients, frames): each phase's clients ask a
    frame as soon as their last one is answered, until the phase's frames are asked; the next
    phase starts when the last one's frames are all answered. Returns, per phase, a list of
    (latency ms, level, budget ms, concurrency) in the order the frames finished."""
    model = model or CostModel()
    rng = random.Random(seed)
    out = []
    now = 0.0
    for clients, frames in phases:
        done, asked = [], 0
        queue: deque = deque()          # arrival times, first come first served
        events: list = []               # (time, seq, kind, payload)
        seq = 0
        running = 0

        def push(t, kind, payload):
            nonlocal seq
            seq += 1
            heapq.heappush(events, (t, seq, kind, payload))

        def start(t, arrived):
            nonlocal running
            running += 1
            waiting = [DEADLINE - (t - a) for a in queue]
            p = costmodel.plan(model, KEY, BUILD, LEVELS, [WORK], DEADLINE - (t - arrived), SLOTS, running,
                               waiting)
            k = running
            ms = true_ms(p.choice.resolution, k, rng)
            push(t + ms, "finish", (arrived, p, k, ms))

        for c in range(clients):
            if asked < frames:
                asked += 1
                push(now + c * 0.01, "arrive", None)
        while events:
            t, _, kind, payload = heapq.heappop(events)
            now = t
            if kind == "arrive":
                if running < SLOTS and not queue:
                    start(t, t)
                else:
                    queue.append(t)
                continue
            arrived, p, k, ms = payload
            model.observe(KEY, p.choice.resolution, WORK, primary_ms=ms, secondary_ms=0.0, other_ms=0.0,
                          secondary_rays=0, concurrency=k)
            done.append((t - arrived, p.choice.resolution, p.budget_ms, k))
            running -= 1
            if queue:
                start(t, queue.popleft())
            if asked < frames:  # the client asks its next frame at once
                asked += 1
                push(t, "arrive", None)
        out.append(done)
    return out


def _within(done, skip: int = 0):
    lat = np.array([d[0] for d in done[skip:]])
    return float(np.mean(lat <= DEADLINE)), float(np.percentile(lat, 99)) / DEADLINE


@pytest.mark.parametrize("clients", [1, 2, 4, 8])
def test_the_targets_hold_at_every_count_of_clients_where_a_level_fits(clients):
    # after the viewer's first frames (the model's first measurements: 10 frames' worth)
    (done,) = replay([(clients, 300)])
    share, over = _within(done, skip=10)
    assert share >= 0.99 and over <= 1.2, (clients, share, over, _levels(done))
    levels = _levels(done[10:])
    if clients == 1:  # alone, the finest level fits: 40 ms
        assert max(levels, key=levels.get) == 256, levels
    if clients == 8:  # 8 frames in flight on 2 slots: 25 ms a frame at most, under 2 renders at once
        assert levels.get(32, 0) + levels.get(16, 0) >= 0.95 * sum(levels.values()), levels


def test_a_jump_from_one_client_to_eight_keeps_the_deadline():
    # the model fitted alone (k=1, the finest level) meets 8 clients at once
    alone, crowd = replay([(1, 100), (8, 200)])
    share, over = _within(crowd)
    assert share >= 0.99 and over <= 1.2, (share, over, crowd[:12])


def _levels(done):
    out: dict[int, int] = {}
    for d in done:
        out[d[1]] = out.get(d[1], 0) + 1
    return out


def test_queue_budget_holds_a_frame_to_what_the_waiters_behind_it_need():
    h = costmodel.HEADROOM
    assert costmodel.queue_budget(80.0, 2, []) == 80.0
    # 6 waiters with the whole deadline left, 2 slots: the last starts after 6/2 frames, ends 1 later
    assert costmodel.queue_budget(100.0, 2, [100.0] * 6) == pytest.approx(100.0 / 4)
    # the next in line, 30 ms left: it starts after half a frame, ends a frame later
    assert costmodel.queue_budget(100.0, 2, [30.0]) == pytest.approx(30.0 / 1.5)
    # its own wait left it less than any waiter needs: its own rules
    assert costmodel.queue_budget(10.0, 2, [100.0, 100.0]) == 10.0
    # a waiter without a deadline, or one lost whatever this frame does (under the floor), binds nothing
    assert costmodel.queue_budget(100.0, 1, [None, 60.0]) == pytest.approx(60.0 / 3)
    assert costmodel.queue_budget(100.0, 1, [3.0, 60.0], floor_ms=2.0) == pytest.approx(60.0 / 3)
    assert costmodel.queue_budget(100.0, 1, [4.0 * h, 60.0], floor_ms=2.0) == pytest.approx(2.0 * h)


def test_the_concurrency_a_frame_is_predicted_under():
    assert costmodel.expected_concurrency(2, 1, []) == 1
    assert costmodel.expected_concurrency(2, 2, []) == 2
    assert costmodel.expected_concurrency(4, 2, [50.0]) == 4  # waiters fill every slot freed
    model = CostModel()
    for _ in range(3):
        model.observe(KEY, 64, WORK, 10.0, 0.0, 0.0, 0, concurrency=1)
    assert model.predict(KEY, 64, WORK, concurrency=1) == pytest.approx(10.0)
    assert model.predict(KEY, 64, WORK, concurrency=2) == pytest.approx(20.0)  # from k=1: twice
    for _ in range(3):
        model.observe(KEY, 64, WORK, 15.0, 0.0, 0.0, 0, concurrency=2)
    assert model.predict(KEY, 64, WORK, concurrency=2) == pytest.approx(15.0)  # measured: its own
    assert model.predict(KEY, 64, WORK, concurrency=1) == pytest.approx(10.0)
    assert model.predict(KEY, 64, WORK, concurrency=3) == pytest.approx(15.0 * 3 / 2)
    p = costmodel.plan(model, KEY, BUILD, [(64, "built"), (32, "built"), (16, "built")], [WORK], 100.0, 2, 1,
                       [100.0] * 6)
    # 6 waiters: 25 ms at most, under k=2 (the 64's 15 ms * 1.25 fits), not alone
    assert (p.concurrency, p.budget_ms, p.choice.resolution) == (2, pytest.approx(25.0), 64)
    assert model.predict(KEY, 64, WORK, concurrency=2) * costmodel.HEADROOM <= p.budget_ms


def test_the_gate_serves_first_come_first_and_shows_the_queue_behind(tmp_path):
    """On a fake clock: a slot freed goes to the first waiter, whatever its loop's timing; the holder
    sees the waiters' deadlines left, in order, and the busy integral counts the slots held."""
    now = [0.0]
    gate = RenderGate(1, 8, clock=lambda: now[0])
    release = threading.Event()
    order, seen = [], []

    class Req:
        async def is_disconnected(self) -> bool:
            return False

    def work(name):
        def fn():
            order.append(name)
            if name == "first":
                release.wait(10)
            return name
        return fn

    async def go():
        first = asyncio.create_task(gate.run(Req(), work("first")))
        while not order:
            await asyncio.sleep(0.001)
        waiters = []
        for i, (arrived, deadline) in enumerate([(0.0, 100), (0.010, 100), (0.020, None), (0.030, 50)]):
            waiters.append(asyncio.create_task(gate.run(Req(), work(f"w{i}"), arrived=arrived, deadline_ms=deadline)))
            while gate.waiting <= i:
                await asyncio.sleep(0.001)
        now[0] = 0.040
        seen.append(gate.load())
        assert gate.busy() == pytest.approx(0.040)  # one slot held 40 ms
        release.set()
        assert await first == "first"
        assert [await w for w in waiters] == ["w0", "w1", "w2", "w3"]

    anyio.run(go)
    gate.close()
    two = RenderGate(2, 0, clock=lambda: now[0])  # two slots held 40 ms: 80 ms of renders
    free = threading.Event()

    async def both():
        tasks = [asyncio.create_task(two.run(Req(), lambda: free.wait(10))) for _ in range(2)]
        while two.running < 2:
            await asyncio.sleep(0.001)
        t0 = two.busy()
        now[0] += 0.040
        assert two.busy() - t0 == pytest.approx(0.080)
        free.set()
        await asyncio.gather(*tasks)

    anyio.run(both)
    two.close()
    load = seen[0]
    assert (load.slots, load.running) == (1, 1)
    assert load.waiting == (pytest.approx(60.0), pytest.approx(70.0), None, pytest.approx(40.0))
    assert order == ["first", "w0", "w1", "w2", "w3"]
    assert gate.running == 0 and gate.waiting == 0


def _frames(app, *queries):
    """GET /meshes/teapot/frame with each query in turn, in-process (the ASGI app itself: a
    response's background task has run when its call returns)."""
    import httpx

    async def go():
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test",
                                     timeout=300) as c:
            return [await c.get("/meshes/teapot/frame", params=q) for q in queries]

    return asyncio.run(go())


@pytest.mark.parametrize("refused", [False, True])
def test_a_deadline_frame_prepares_the_coarsest_level_it_found_unbuilt(tmp_path, monkeypatch, refused):
    """The planner's floor (the cheapest frame on offer, from which it judges which waiters it
    can still save) is the coarsest level's render once that level is built, and its build as
    well until then: a deadline frame that found it unbuilt builds it once answered (the
    response's background task), that level only; a build refused there fails nothing."""
    from service.app import create_app
    from service.schemas import MAX_DEADLINE_MS
    from service.settings import Settings
    from service_support import MODELS

    app = create_app(Settings(data=tmp_path / "data", models=MODELS, warmup=False))
    pipeline, record = app.state.pipeline, app.state.store.get("teapot")
    frame = {"resolution": 64, "width": 48, "height": 36, "structure": "octree"}
    if refused:
        real = pipeline.structure

        def structure(rec, resolution, *args, **kwargs):
            if resolution == 16:
                raise MemoryError("refused in the test")
            return real(rec, resolution, *args, **kwargs)

        monkeypatch.setattr(pipeline, "structure", structure)
    plain, timed = _frames(app, frame, {**frame, "deadline_ms": MAX_DEADLINE_MS})
    assert plain.status_code == timed.status_code == 200, timed.text
    assert (timed.headers["X-Resolution"], timed.headers["X-Deadline-Choice"]) == ("64", "model")
    how = pipeline.holdings(record, "octree", [64, 32, 16])
    assert how == {64: "built", 32: "level", 16: "level" if refused else "built"}, how
