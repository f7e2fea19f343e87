"""Numba options in one place, and the few intrinsics the kernels share.

Every kernel in the engine is compiled with these options:
- ``nogil``: the service renders from several threads at once;
- ``cache``: a second process starts warm (compiled code lives in __pycache__);
- ``error_model="numpy"``: division by zero gives IEEE infinities instead of raising,
  which the traversal relies on for axes the ray never crosses.

Concurrency: Numba's default ``workqueue`` threading layer is not safe when several
threads launch parallel kernels at once. We ask for a thread-safe layer (OpenMP or TBB)
unless the user chose one; if only workqueue is available, :func:`parallel_section`
serialises parallel launches with a lock (each launch already uses every core, so
serialising costs nothing in throughput).
"""
from __future__ import annotations

import os
import threading
from contextlib import contextmanager

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic

# libgomp's threads (the threading layer here) spin between parallel loops unless told
# otherwise, holding a core that another thread needs: the casts' lanes (``run_lanes``, Python
# threads) right after a prange kernel, other renders, the service's event loop. Measured on 2
# cores: a 640x480 frame under load took 260 ms with 2 spinning threads against 88 ms passive
# (h3); with the lanes, quiet, a sun-shadow frame through the k3tree at 1024^3 took 1.85-2.10x a
# prange cast's time with spinning threads and 0.77-1.14x passive (both passive: parity).
# libgomp reads it when it loads, on the first parallel kernel: before that, here.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "threadsafe"


def _source_digest() -> str:
    import hashlib
    import pathlib

    h = hashlib.sha256(numba.__version__.encode())
    root = pathlib.Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


# Numba's cache is keyed by each kernel's own file, not by the helpers it inlines from
# other modules (engine/dda.py...): an edit there would leave stale compiled kernels.
# So the cache lives in a folder named after a digest of the whole engine's source.
if "NUMBA_CACHE_DIR" not in os.environ:
    numba.config.CACHE_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                          "__pycache__", f"numba-{_source_digest()}")

def _lock_cache_saves() -> None:
    """Make Numba's cache saves take turns across processes (a file lock per cache folder).

    Numba saves a compiled signature by loading the function's index, picking the first free
    data file name (``<function>.1.nbc``, ``.2``...) and writing both back, with no lock. Two
    processes saving signatures of one function at once (the warm-up's two processes share
    helpers, a test's server compiles beside pytest, replicas start together) can then both
    pick ``.1``: the index keeps one signature pointing at the file the other wrote last, and a
    later process loads that machine code for the wrong signature. Under the lock the second
    save reads the index the first wrote. Cost: one open and flock a save (compiles only)."""
    try:
        import fcntl
        from numba.core.caching import IndexDataCacheFile
    except ImportError:  # not POSIX, or another Numba layout: its own behaviour
        return
    save = IndexDataCacheFile.save
    if getattr(save, "voxcast_locked", False):
        return

    def locked_save(self, key, data):
        try:
            lock = open(os.path.join(self._cache_path, ".voxcast-save.lock"), "a")
        except OSError:  # a folder it cannot write: the save below fails as it would have
            return save(self, key, data)
        with lock:  # closing the file releases the lock
            fcntl.flock(lock, fcntl.LOCK_EX)
            return save(self, key, data)

    locked_save.voxcast_locked = True
    IndexDataCacheFile.save = locked_save


_lock_cache_saves()

KERNEL_OPTIONS = dict(nogil=True, cache=True, error_model="numpy", fastmath=False)


def _plain_calls(dispatcher):
    """Make calls of ``dispatcher`` from other kernels compile it for the arguments' plain types:
    a constant argument (``f(x, 0)``, ``g(.., True)``) is typed as a literal (``Literal[int](0)``)
    in the caller, and Numba compiles a callee once for each literal value and once more for
    the plain type: ``engine.dda.index_at`` three times, ``engine.contour._clip_stage`` six,
    each a whole compile (typing, LLVM, machine code, cache save) for the same machine code
    once LLVM has inlined the call and folded the constant (the callees here are inlined:
    ``inline``). A callee whose typing needs the literal (its value picks a type) still gets
    it: on a TypingError with the plain types the call compiles as before. Measured on a cold
    cache: see ``engine.warmup.warm_up``."""
    real = dispatcher.get_call_template

    def get_call_template(args, kws):
        plain = tuple(types.unliteral(a) for a in args)
        plain_kws = {k: types.unliteral(v) for k, v in kws.items()}
        if plain != tuple(args) or plain_kws != kws:
            try:
                return real(plain, plain_kws)
            except TypingError:
                pass
        return real(args, kws)

    dispatcher.get_call_template = get_call_template
    return dispatcher


def _jit(**options):
    def decorate(fn):
        return _plain_calls(numba.njit(**options)(fn))
    return decorate


kernel = _jit(**KERNEL_OPTIONS)
parallel_kernel = _jit(parallel=True, **KERNEL_OPTIONS)
# Small helpers on the traversal's hot path are inlined: calls between njit functions keep
# Numba's calling convention (tuples returned through memory, error checks), which doubled
# the cost of a traversal step. They are inlined by LLVM (forceinline: alwaysinline), not
# in Numba's IR (inline="always"): IR inlining re-types every nested helper at every call
# site, and cost 60 s of compile per structure's trace (12 s with LLVM inlining for the
# whole warm-up), for the same machine code. The trees' per-ray traces are inlined into
# their cast kernels too (5-12 % faster casts with the leaf bricks, measured side by side,
# for +7 s of cold compile); other per-ray functions stay calls.
inline = _jit(forceinline=True, **KERNEL_OPTIONS)
# The one helper that must be inlined in Numba's IR: the ray loop of the cast kernels, whose
# prange only runs in parallel inside the parallel kernel itself.
inline_loop = numba.njit(inline="always", **KERNEL_OPTIONS)
helper = _jit(**KERNEL_OPTIONS)

def read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (``a`` itself when it is read-only already): a wrapper hands a
    kernel one canonical flag for an array it only reads, as a kernel is compiled once per
    flag (and per dtype and layout) of each argument. O(1), no copy."""
    if not a.flags.writeable:
        return a
    v = a.view()
    v.flags.writeable = False
    return v


_launch_lock = threading.Lock()
_layer_checked = False
_layer_is_safe = True


def _check_layer() -> None:
    global _layer_checked, _layer_is_safe
    if _layer_checked:
        return
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet: the layer is chosen at first launch
        return
    _layer_is_safe = layer in ("omp", "tbb")
    _layer_checked = True


@contextmanager
def parallel_section():
    """Wrap every call of a parallel kernel: serialises launches only on an unsafe layer.

    (Numba's ``set_parallel_chunksize`` is not used: on the omp and workqueue layers its
    chunks are still handed out as static halves, measured; a kernel whose iterations cost
    unevenly shares its work out itself, as ``engine.structures.base.cast_chunks`` does.)
    """
    _check_layer()
    if _layer_checked and _layer_is_safe:
        yield
    else:
        with _launch_lock:
            yield
        _check_layer()


@intrinsic
def popcount64(typingctx, x):
    """Number of set bits of a 64-bit word (LLVM ctpop: one POPCNT instruction on x86-64).

    Takes the word as int64: the bitvectors are stored as uint64 and handed to kernels as an
    int64 view, which keeps Numba from promoting mixed uint64/int64 arithmetic to float.
    """
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [ir.IntType(64)])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.ctpop.i64")
        return builder.call(fn, [args[0]])

    return sig, codegen


@intrinsic
def fetch_add(typingctx, counter, value):
    """Atomically add ``value`` to ``counter[0]`` (a 1-D int64 array) and return what it held
    before: the threads of a parallel loop share work through it (``take_run``). One
    LOCK XADD; monotonic order (only the counter itself is shared through it)."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64 and counter.ndim == 1):
        raise TypingError(f"fetch_add takes a 1-D int64 array, not {counter}")
    sig = types.int64(counter, types.int64)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, value=args[0])
        return builder.atomic_rmw("add", ary.data, args[1], "monotonic")

    return sig, codegen


#: Python threads that run the extra lanes of ``run_lanes`` (made on first use, again
#: after a fork: a forked child has none of its parent's threads)
_lane_pool = None
_lane_pool_lock = threading.Lock()


def _forget_lane_pool() -> None:
    global _lane_pool
    _lane_pool = None


os.register_at_fork(after_in_child=_forget_lane_pool)


def _pool():
    global _lane_pool
    with _lane_pool_lock:
        if _lane_pool is None:
            from concurrent.futures import ThreadPoolExecutor
            _lane_pool = ThreadPoolExecutor(max_workers=max(1, numba.config.NUMBA_NUM_THREADS - 1),
                                            thread_name_prefix="voxcast-lane")
        return _lane_pool


def run_lanes(serial_kernel, *args) -> None:
    """Run ``serial_kernel(*args, taken)`` on ``numba.get_num_threads()`` threads at once: the
    calling one and pooled Python threads, all on one work counter ``taken`` (a fresh int64[1])
    from which the kernel takes its work items (``take_run``) until none are left.

    Why not a ``prange``: the casts' kernels inline a whole traversal, and Numba's parallel
    lowering of that loop cost 40 s of compile for one of them against 24 s serial (the k3-tree's,
    CPU time, cold cache); the kernels are ``nogil``, so Python threads run them side by side,
    sharing the work exactly as the prange's lanes did. A lane still queued behind another
    launch's when the caller has taken every item is cancelled, not waited for, so concurrent
    launches (the service renders from several threads) never wait on each other's work.
    Cost: one pool submission a thread beyond the caller (tens of microseconds).
    """
    taken = np.zeros(1, np.int64)
    lanes = numba.get_num_threads()
    if lanes <= 1:
        serial_kernel(*args, taken)
        return
    pool = _pool()
    extra = [pool.submit(serial_kernel, *args, taken) for _ in range(lanes - 1)]
    try:
        serial_kernel(*args, taken)
    finally:
        for f in extra:
            if not f.cancel():  # running (or done): it holds items it took, wait for them
                f.result()


#: lanes of a parallel loop that shares its work out through ``take_run``: at least the
#: threads (each lane more costs one atomic add); and the share of what is left a lane takes
SHARE_LANES = 256
SHARE_PART = 16


@inline
def take_run(taken, items, fewest, part, seen):
    """(first, end) of the next run of ``items`` work items a parallel lane takes from the
    counter ``taken`` (``fetch_add``): max(fewest >= 1, what was left / part) of them, an empty
    run (first >= end) when none are left. Lanes that loop on it until then share the
    items out in order: long runs first (a thread stays on neighbouring items and their
    data), shorter ones towards the end (no thread waits long for another). ``seen`` is
    where the lane's last run ended (its ``end``; 0 before its first): what is left is
    judged from it, an overestimate when other lanes have taken runs since, so no load of
    the counter races with their adds. O(1), one atomic add."""
    size = max(fewest, (items - seen) // part)
    first = fetch_add(taken, np.int64(size))
    return first, min(items, first + size)


@intrinsic
def bit_length64(typingctx, x):
    """Bits needed to write a non-negative int64 (0 for 0): 64 - LZCNT."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [ir.IntType(64), ir.IntType(1)])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.ctlz.i64")
        lz = builder.call(fn, [args[0], ir.Constant(ir.IntType(1), 0)])
        return builder.sub(ir.Constant(ir.IntType(64), 64), lz)

    return sig, codegen


@intrinsic
def float_bits(typingctx, x):
    """The IEEE-754 bits of a float64 as an int64 (a bitcast: no rounding, no call)."""
    sig = types.int64(types.float64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return sig, codegen


@intrinsic
def bits_float(typingctx, x):
    """The float64 whose IEEE-754 bits are the int64 x (the inverse of :func:`float_bits`)."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


def _borrowed(t):
    """The type ``borrow`` gives a value of type t (see ``borrow``)."""
    if isinstance(t, types.Array):
        if t.ndim != 1 or t.layout != "C":
            raise TypingError(f"borrow takes 1-D C-contiguous arrays, not {t}")
        return types.CPointer(t.dtype)
    if isinstance(t, (types.Number, types.Boolean)):
        return t
    raise TypingError(f"borrow takes arrays and numbers, not {t}")


@intrinsic
def borrow(typingctx, value):
    """``value`` (an array, or a tuple of arrays and numbers) with each array replaced by a raw
    pointer to its first element (``types.CPointer``): indexed as the array is (``p[i]``,
    with no bounds, shape or wraparound of negative indices), but never reference-counted.

    Why: Numba counts the references of every array a function receives, an atomic
    increment where it gets it and an atomic decrement after its last use, and its pass
    that removes such pairs gives up on a function with loops. The trees' per-ray traces
    and the skip in them are such functions, inlined into the ray loop: 9 pairs of atomic
    operations a ray in the octree's trace (more in the k^3-tree's), on cache lines that
    every thread shares. Through pointers there are none. The pointers are valid while the
    arrays live (the cast kernels' arguments do, for the whole call). Only 1-D C-contiguous
    arrays: a pointer has no shape or strides (an array's length, where a walk needs it,
    travels as a number beside it). O(1), no copy.
    """
    if isinstance(value, types.BaseTuple):
        out = types.Tuple([_borrowed(t) for t in value.types])
    else:
        out = _borrowed(value)

    def codegen(context, builder, signature, args):
        def one(ty, val):
            if isinstance(ty, types.Array):
                return context.make_array(ty)(context, builder, value=val).data
            return val

        if isinstance(value, types.BaseTuple):
            vals = [one(t, builder.extract_value(args[0], i)) for i, t in enumerate(value.types)]
            return context.make_tuple(builder, signature.return_type, vals)
        return one(value, args[0])

    return out(value), codegen


@intrinsic
def local_buffer(typingctx, count):
    """A pointer to ``count`` (a constant) uninitialised int64 slots on the native stack of the
    function it is lowered in: a traversal stack with no heap allocation and no reference
    count. Valid until that function returns; lowered inside a kernel's prange, that is the
    parallel loop's body, one buffer per thread. O(1)."""
    return _stack_slots(count, "local_buffer", ir.IntType(64), types.int64)


@intrinsic
def local_floats(typingctx, count):
    """As :func:`local_buffer`, ``count`` float64 slots. A kernel's per-block scratch (the
    shading normals of a block of pixels) lives there rather than in a heap array because
    LLVM knows a stack slot aliases none of the kernel's arguments: with heap scratch it
    needs a run-time overlap check per pair of arrays and gives up vectorising the loops
    that write it. O(1)."""
    return _stack_slots(count, "local_floats", ir.DoubleType(), types.float64)


@intrinsic
def float_view(typingctx, slots):
    """The int64 slots ``slots`` (a ``local_buffer``) as float64 slots: the same memory, so one
    buffer (one traversal stack a chunk, with the caches a walk keeps beside it) holds both
    kinds; a slot is read as the kind it was last written as. O(1)."""
    if not (isinstance(slots, types.CPointer) and slots.dtype == types.int64):
        raise TypingError("float_view needs a local_buffer's int64 pointer")

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType().as_pointer())

    return types.CPointer(types.float64)(slots), codegen


def _stack_slots(count, name, llvm_type, numba_type):
    if not isinstance(count, types.IntegerLiteral):
        raise TypingError(f"{name} needs a constant slot count")
    slots = int(count.literal_value)

    def codegen(context, builder, signature, args):
        return cgutils.alloca_once(builder, llvm_type, size=slots, name=name)

    return types.CPointer(numba_type)(count), codegen
