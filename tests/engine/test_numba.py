"""The kernels' Numba intrinsics: ``borrow`` (arrays as raw pointers), ``local_buffer``, and
``fetch_add`` with ``take_run`` (the atomic counter the cast kernels share their work through),
and ``run_lanes``, which runs a serial kernel on every thread at once over that counter."""
from __future__ import annotations

import re

import numba
import numpy as np
import pytest
from numba import prange
from numba.core.errors import TypingError

from engine._numba import borrow, fetch_add, inline, kernel, local_buffer, parallel_kernel, run_lanes, take_run


@kernel
def _read_and_write_through(data, out_i, out_f, out_b):
    words, scale, values, small = borrow(data)
    for i in range(out_i.shape[0]):
        out_i[i] = words[i]
    for i in range(out_f.shape[0]):
        out_f[i] = values[np.uint64(i)] * scale
    for i in range(out_b.shape[0]):
        out_b[i] = small[i]
    words[0] = -7  # a write through the pointer is a write to the array


def test_borrow_reads_and_writes_the_arrays_themselves():
    rng = np.random.default_rng(5)
    words = rng.integers(-2**62, 2**62, 37)
    values = rng.random(11)
    small = rng.integers(0, 256, 13).astype(np.uint8)
    out_i, out_f, out_b = np.zeros(37, np.int64), np.zeros(11), np.zeros(13, np.uint8)
    expected = words.copy()
    _read_and_write_through((words, 2.0, values, small), out_i, out_f, out_b)
    assert np.array_equal(out_i, expected)
    assert np.array_equal(out_f, values * 2.0)
    assert np.array_equal(out_b, small)
    assert words[0] == -7 and np.array_equal(words[1:], expected[1:])


def test_borrow_takes_only_flat_contiguous_arrays_and_numbers():
    @numba.njit
    def first(data):
        return borrow(data)[0][0]

    assert first((np.arange(4.0), 1)) == 0.0
    for bad in [(np.zeros((2, 2)), 1), (np.arange(8.0)[::2], 1), (np.arange(3.0), "x")]:
        with pytest.raises(TypingError, match="borrow takes"):
            first(bad)


@inline
def _scan(words, m, steps):
    """A helper with a loop and two exits that reads an array, as the walks are."""
    s = 0
    i = 0
    while True:
        v = words[(i * 7) % m]
        if v == steps:
            return s, i
        s += v
        i += 1
        if i > steps:
            return -s, i


@inline
def _trace(data, steps, stack):
    """A per-ray function as the traces are: a tuple of data, a stack, loops over a helper."""
    words, m = data
    a, i = _scan(words, m, steps)
    while i < steps:
        stack[i % 3] = a
        a, i = _scan(words, m, i + 1)
        if a < 0:
            return a
    return a + stack[0]


def _with_arrays(words, out):
    stack = np.zeros(3, np.int64)
    for r in range(out.shape[0]):
        out[r] = _trace((words, words.shape[0]), r, stack)


def _with_pointers(words, out):
    stack = np.zeros(3, np.int64)
    held = borrow(stack)
    for r in range(out.shape[0]):
        out[r] = _trace(borrow((words, words.shape[0])), r, held)
    stack[0] = 0  # a use after the loop: the stack lives until then


def test_pointers_keep_reference_counts_out_of_the_ray_loop():
    """The reason for ``borrow``: arrays handed to a per-ray function like the traces have
    their reference counts incremented and decremented around every call (atomics that
    Numba's pruning leaves in); through raw pointers only the kernel's own two arguments
    are counted, once a call. Compiled here without a cache, so its code can be read."""
    counts = {}
    results = {}
    words = np.arange(50, dtype=np.int64)
    for name, body in (("arrays", _with_arrays), ("pointers", _with_pointers)):
        f = numba.njit(body)
        results[name] = np.zeros(40, np.int64)
        f(words, results[name])
        counts[name] = len(re.findall(r"call void @NRT_incref", f.inspect_llvm(f.signatures[0])))
    assert np.array_equal(results["arrays"], results["pointers"])
    assert counts["pointers"] <= 2 < counts["arrays"], counts


@parallel_kernel
def _per_thread_buffers(iterations, out):
    for i in prange(iterations):
        buf = local_buffer(21)
        for k in range(21):
            buf[k] = i * 100 + k
        s = 0
        for _ in range(200):  # give another thread time to write its own buffer
            for k in range(21):
                s += buf[k]
        out[i] = s


def test_local_buffer_is_one_per_parallel_iteration():
    out = np.zeros(64, np.int64)
    _per_thread_buffers(64, out)
    expected = np.array([200 * sum(i * 100 + k for k in range(21)) for i in range(64)])
    assert np.array_equal(out, expected)


def test_local_buffer_needs_a_constant_size():
    @numba.njit
    def make(m):
        return local_buffer(m)[0]

    with pytest.raises(TypingError, match="constant"):
        make(3)


@parallel_kernel
def _share_out(items, lanes, take, part, claims, owner):
    """Every lane takes runs of items from one shared counter until none are left
    (``take_run``, as ``cast_chunks`` does): claims[item] counts how often an item was taken."""
    taken = np.zeros(1, np.int64)
    for lane in prange(lanes):
        end = 0  # where this lane's last run ended
        while True:
            first, end = take_run(taken, items, take, part, end)
            if first >= end:  # none left
                break
            for item in range(first, end):
                claims[item] += 1
                owner[item] = lane
                s = 0.0
                for k in range(2000):  # some work, so that the lanes' turns interleave
                    s += np.sqrt(k + item)
                if s < 0.0:
                    claims[item] += 1


@pytest.mark.parametrize("items, lanes, take, part", [(1000, 64, 4, 16), (7, 256, 4, 16), (1000, 3, 1, 1),
                                                      (5000, 8, 1, 2), (0, 8, 4, 16)])
def test_take_run_hands_every_item_to_exactly_one_lane(items, lanes, take, part):
    claims = np.zeros(items, np.int64)
    owner = np.full(items, -1, np.int64)
    _share_out(items, lanes, take, part, claims, owner)
    assert (claims == 1).all()
    assert ((owner >= 0) & (owner < lanes)).all()


@kernel
def _claim_lane(items, take, part, claims, taken):
    """One lane of ``run_lanes``: runs of items from the shared counter until none are left."""
    end = 0
    while True:
        first, end = take_run(taken, items, take, part, end)
        if first >= end:
            break
        for item in range(first, end):
            claims[item] += 1
            s = 0.0
            for k in range(2000):  # some work, so that the threads' turns interleave
                s += np.sqrt(k + item)
            if s < 0.0:
                claims[item] += 1


@pytest.mark.parametrize("threads", [1, 2, 5])
@pytest.mark.parametrize("items, take, part", [(3000, 4, 16), (3, 4, 16), (0, 4, 16), (2000, 1, 1)])
def test_run_lanes_hands_every_item_to_exactly_one_thread(items, take, part, threads):
    """Each launch gets its own counter: launches from several Python threads at once, each
    on its own items, still see every one of their items taken exactly once."""
    import threading

    launches = [np.zeros(items, np.int64) for _ in range(4)]
    errors = []

    def launch(claims):
        try:
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            run_lanes(_claim_lane, items, take, part, claims)
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    workers = [threading.Thread(target=launch, args=(c,)) for c in launches]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=120)
    assert not errors and not any(w.is_alive() for w in workers)
    for claims in launches:
        assert (claims == 1).all()


def test_casts_from_several_threads_at_once_equal_one_thread_casts():
    """The cast kernels run on ``run_lanes``: four Python threads casting different rays
    through one structure at once get, ray for ray, what a one-thread cast of the same rays gets."""
    import threading

    import engine
    from engine.grid import VoxelGrid

    rng = np.random.default_rng(7)
    cells = np.unique(rng.integers(0, 32, (3000, 3)), axis=0)
    g = VoxelGrid(cells, 32)
    batches = []
    for _ in range(4):
        o = rng.uniform(-8, 40, (20000, 3))
        d = rng.normal(size=(20000, 3))
        batches.append((o, d))
    for kind in ("array", "octree", "k3tree"):
        s = engine.build(g, kind)
        before = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            want = [engine.cast_grid(s, o, d) for o, d in batches]
        finally:
            numba.set_num_threads(before)
        got = [None] * len(batches)

        def cast(i):
            got[i] = engine.cast_grid(s, *batches[i])

        workers = [threading.Thread(target=cast, args=(i,)) for i in range(len(batches))]
        for w in workers:
            w.start()
        for w in workers:
            w.join(timeout=120)
        for w_, g_ in zip(want, got):
            assert g_ is not None
            np.testing.assert_array_equal(g_.t, w_.t)
            np.testing.assert_array_equal(g_.voxel, w_.voxel)
            np.testing.assert_array_equal(g_.face, w_.face)
            np.testing.assert_array_equal(g_.jumps, w_.jumps)


def test_fetch_add_returns_the_value_before_the_add():
    @numba.njit
    def twice(counter):
        a = fetch_add(counter, np.int64(5))
        b = fetch_add(counter, np.int64(-2))
        return a, b

    counter = np.array([10], np.int64)
    assert twice(counter) == (10, 15)
    assert counter[0] == 13


def test_fetch_add_takes_only_a_flat_int64_array():
    @numba.njit
    def add(counter):
        return fetch_add(counter, np.int64(1))

    with pytest.raises(TypingError, match="int64 array"):
        add(np.zeros(1, np.int32))


def test_cache_saves_of_one_function_take_turns(tmp_path, monkeypatch):
    """Two saves of different signatures of one function at once (two processes compiling it):
    each reads the index the other wrote, so the two keep distinct data files. Forced here with
    two threads whose index loads wait for each other (bounded): without engine._numba's lock
    both load an empty index, both pick ``.1``, and one signature is lost or points at the other's
    code."""
    import threading

    from numba.core.caching import IndexDataCacheFile

    f = IndexDataCacheFile(str(tmp_path), "kernel-1.py311", ("stamp", 1))
    loaded = [threading.Event(), threading.Event()]
    real_load = IndexDataCacheFile._load_index
    me = threading.local()

    def racing_load(self):
        overloads = real_load(self)
        if getattr(me, "who", None) is not None and not getattr(me, "raced", False):
            me.raced = True
            loaded[me.who].set()
            loaded[1 - me.who].wait(timeout=2.0)  # the other's load, unless a lock keeps it out
        return overloads

    monkeypatch.setattr(IndexDataCacheFile, "_load_index", racing_load)

    def save(who):
        me.who = who
        f.save(("sig", who), b"code of %d" % who)

    workers = [threading.Thread(target=save, args=(w,)) for w in (0, 1)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=30)
    assert not any(w.is_alive() for w in workers)
    index = real_load(f)
    assert set(index) == {("sig", 0), ("sig", 1)}
    assert len(set(index.values())) == 2
    for who in (0, 1):
        assert f.load(("sig", who)) == b"code of %d" % who


def test_calls_between_kernels_compile_the_callee_for_plain_types_not_once_per_literal():
    """A kernel's call with constant arguments (``f(x, 2, True)``) compiles the callee once, for
    the arguments' plain types (``engine._numba._plain_calls``), not once per literal value
    and again for the plain types; a callee whose typing needs the literal (a stack buffer's
    slot count) still gets it. Kernels made here, not cached: each run compiles them afresh,
    so the signatures are this run's own."""
    from engine._numba import KERNEL_OPTIONS, _jit, local_floats

    opts = {**KERNEL_OPTIONS, "cache": False}

    @_jit(forceinline=True, **opts)
    def scaled(x, k, flag):
        return x * k if flag else x

    @_jit(forceinline=True, **opts)
    def first_slot(count):
        slots = local_floats(count)
        slots[0] = 2.0
        return slots[0]

    @_jit(**opts)
    def caller(x, k):
        return scaled(x, 2, True) + scaled(x, 3, False) + scaled(x, k, True) + first_slot(3)

    assert caller(1.5, 4) == 1.5 * 2 + 1.5 + 1.5 * 4 + 2.0
    assert [tuple(str(t) for t in sig) for sig in scaled.signatures] == [("float64", "int64", "bool")]
    assert [tuple(str(t) for t in sig) for sig in first_slot.signatures] == [("Literal[int](3)",)]
