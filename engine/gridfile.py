"""The compact grid file, ``voxcast-grid-v2``: what :meth:`VoxelGrid.save` writes and
:meth:`VoxelGrid.load` reads (beside the ``.npz`` of raw arrays before it, "v1").

A v2 file is still an ``.npz`` (an uncompressed zip of arrays), holding the transform as v1
did, the key ``format`` = :data:`FORMAT`, the counts (``voxels``; ``pairs`` and ``triangles``
when the grid keeps its triangle pairs) and, for each array, a *blob*: a uint8 array whose
first byte is the element width (1, 2, 4 or 8) plus :data:`SHUFFLED` when the bytes were
transposed (all first bytes, then all second bytes, ...), the rest zlib (:data:`LEVEL`). What
each blob holds, chosen from measurements (docs/load.md, "Replicas"):

- ``cells``: the sorted linear keys ``(i*N + j)*N + k`` as differences (the first key itself,
  then each step, at least 1), *escaped*: each step as a byte, 255 standing for "at least
  255, in ``cells_big``", where those steps are in order, in the narrowest unsigned width,
  shuffled. A surface's steps are mostly 1 and under N (82-99.9 % of them under 255 on the
  built-in models): about 0.4 bytes a voxel against 12 of int32 cells, and inflating a byte a
  step took 40 % less time than the plain uint32 steps of the bunny at 512^3 (measured);
- ``normals``: the float32 normals, shuffled, *only when they are not the pairs' own*: a grid
  that keeps its triangle pairs (every grid the service stores) has the normals
  ``voxelize`` computed from them, so :func:`engine.voxelize.pair_normals` gives them again
  bit for bit (the same kernel over the same triangles in the same order: see
  :meth:`VoxelGrid.coarsen`); the writer checks that they are, and stores none. 0 bytes a
  voxel instead of 12, for one pass over the pairs on reading (41-90 ms for the bunny at
  512^3, against 30-66 to inflate its stored normals: no faster, and 3-5.7 bytes a voxel
  more; measured on the shared 2-core machine);
- ``pair_counts`` (each cell's triangle count, escaped as the steps, ``pair_counts_big``),
  ``pair_tris`` (the triangle ids, narrowest width, not shuffled: smaller so), ``tri_unit`` and ``tri_area``
  (float64, shuffled): the pairs exactly, as :class:`~engine.grid.TrianglePairs` has them;
- ``contours`` (``engine.contour``): the (m, 2) uint8 as they are, zlib'd.

Every value decoded is every value saved: a loaded grid equals the saved one array for array
(cells, normals, pairs, contours, transform), so its frames are the same bytes. Reading
validates as v1 does and more: the format string, each blob's width and exact inflated length
(a blob cannot inflate past what its counts allow), the steps (at least 1, the last key under
N^3: sorted and unique), then :meth:`TrianglePairs.check` *before* the normals are computed
from the pairs. Anything else is a :class:`~engine.errors.GridError`.

Cost: writing O(m + pairs), one pass of the normals over the pairs to check them plus zlib;
reading O(m + pairs), zlib's inflate plus that pass, more CPU than v1's raw arrays (which
it beats where its bytes travel: docs/load.md). Memory while reading: the arrays themselves
plus one inflated blob at a time.
"""
from __future__ import annotations

import zlib

import numpy as np

from .errors import GridError

#: the ``format`` key's value: a later layout takes a new one, and v1 files have none
FORMAT = "voxcast-grid-v2"
#: zlib's level for every blob: 1 wrote 2-3x faster than 6 for about 20 % more bytes
#: (the bunny at 512^3, measured before the steps were escaped: 2.2 against 1.8 bytes a
#: voxel), and inflated as fast
LEVEL = 1
#: flag in a blob's first byte: its bytes are shuffled (transposed by byte position)
SHUFFLED = 0x80
#: an escaped array's byte that says "this value is in the ``_big`` blob"
ESCAPE = 255
_WIDTHS = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}


def _narrow(values: np.ndarray) -> np.ndarray:
    """Non-negative integers in the narrowest unsigned type that holds them."""
    top = int(values.max()) if values.size else 0
    for t in _WIDTHS.values():
        if top <= np.iinfo(t).max:
            return values.astype(t)
    raise GridError(f"a value {top} does not fit 64 bits")  # unreachable for int64 input


def _blob(values: np.ndarray, shuffle: bool) -> np.ndarray:
    """One array (any numeric dtype of width 1-8) as a blob: width byte, zlib'd bytes."""
    a = np.ascontiguousarray(values).reshape(-1)
    width = a.dtype.itemsize
    raw = a.view(np.uint8)
    if shuffle and width > 1:
        raw = np.ascontiguousarray(raw.reshape(-1, width).T)
    head = width | (SHUFFLED if shuffle else 0)
    return np.frombuffer(bytes([head]) + zlib.compress(raw.tobytes(), LEVEL), dtype=np.uint8)


def _escaped(values: np.ndarray, name: str) -> dict[str, np.ndarray]:
    """Non-negative integers as blob ``name`` of bytes (``ESCAPE`` for any value >= ESCAPE) and
    blob ``name_big`` of those values, in order, narrowest width, shuffled."""
    big = values >= ESCAPE
    return {name: _blob(np.minimum(values, ESCAPE).astype(np.uint8), shuffle=False),
            f"{name}_big": _blob(_narrow(values[big]), shuffle=True)}


def _unescaped(z, name: str, count: int) -> np.ndarray:
    """The ``count`` uint64 values of :func:`_escaped`'s two blobs; a GridError if they do not fit."""
    values = _unblob(z, name, count, "u", widths=(1,)).astype(np.uint64)
    big = values == ESCAPE
    values[big] = _unblob(z, f"{name}_big", int(big.sum()), "u")
    if big.any() and values[big].min() < ESCAPE:
        raise GridError(f"the grid file's {name!r} escapes a value under {ESCAPE}")
    return values


def _unblob(z, name: str, count: int, kind: str, widths=(1, 2, 4, 8)) -> np.ndarray:
    """The ``count`` values of blob ``name``, as unsigned ints (``kind`` "u") or floats ("f")
    of the width the blob says (one of ``widths``); a GridError for anything else."""
    if name not in z.files:
        raise GridError(f"the grid file has no {name!r}")
    blob = z[name]
    if blob.dtype != np.uint8 or blob.ndim != 1 or len(blob) < 2:
        raise GridError(f"the grid file's {name!r} is not a blob")
    width, shuffled = int(blob[0]) & ~SHUFFLED, bool(blob[0] & SHUFFLED)
    if width not in widths:
        raise GridError(f"the grid file's {name!r} has a width of {width} bytes, not one of {widths}")
    size = count * width
    inflate = zlib.decompressobj()
    try:
        # bounded: a blob (damaged, or made to) cannot inflate past what its count allows
        raw = inflate.decompress(memoryview(blob)[1:], size + 1)
    except zlib.error as e:
        raise GridError(f"the grid file's {name!r} does not inflate: {e}") from None
    if len(raw) != size or not inflate.eof or inflate.unused_data or inflate.unconsumed_tail:
        raise GridError(f"the grid file's {name!r} does not hold {count} values of {width} bytes")
    a = np.frombuffer(raw, dtype=np.uint8)
    if shuffled and width > 1:
        a = a.reshape(width, count).T
    # a copy, C-contiguous and writable, as every array a grid is made with (a read-only one
    # would type a kernel anew); for a shuffled blob it is the transposing copy itself
    a = np.array(a, order="C").reshape(-1)
    dtype = _WIDTHS[width] if kind == "u" else {4: np.float32, 8: np.float64}[width]
    return a.view(dtype)


def _count(z, name: str, top: int) -> int:
    if name not in z.files:
        raise GridError(f"the grid file has no {name!r}")
    v = z[name]
    if v.shape != () or not np.issubdtype(v.dtype, np.integer) or not 0 <= int(v) <= top:
        raise GridError(f"the grid file's {name!r} must be a count in [0, {top}]")
    return int(v)


def _pair_normals(p) -> np.ndarray:
    """The normals of pairs ``p``, as ``coarsen`` computes them, with the argument types it
    passes (its own writable cells and ids, the pairs' read-only triangles), so that no
    kernel compiles a signature the warm-up did not (tests/engine/test_gridfile.py)."""
    from .voxelize import pair_normals

    return pair_normals(p.starts.copy(), p.tri_ids.copy(), p.tri_unit, p.tri_area)


def encode(grid) -> dict[str, np.ndarray]:
    """The arrays of ``grid``'s v2 file, for ``np.savez``. O(m + pairs)."""

    m = len(grid)
    keys = grid.keys()
    steps = np.diff(keys, prepend=np.int64(0))
    out = dict(format=np.array(FORMAT), resolution=np.int64(grid.resolution), origin=grid.origin,
               voxel_size=np.float64(grid.voxel_size), voxelize_seconds=np.float64(grid.voxelize_seconds),
               voxels=np.int64(m), **_escaped(steps, "cells"))
    p = grid.pairs
    derived = False
    if p is not None:
        out.update(pairs=np.int64(len(p.tri_ids)), triangles=np.int64(len(p.tri_area)),
                   **_escaped(np.diff(p.starts), "pair_counts"),
                   pair_tris=_blob(_narrow(p.tri_ids), shuffle=False),
                   tri_unit=_blob(p.tri_unit, shuffle=True), tri_area=_blob(p.tri_area, shuffle=True))
        # the pairs' own normals (what voxelize and coarsen give) are not stored: the same bits again
        again = _pair_normals(p)
        derived = np.array_equal(again.view(np.uint32), grid.normals.view(np.uint32))
    if not derived:
        out["normals"] = _blob(grid.normals, shuffle=True)
    if grid.contours is not None:
        out["contours"] = _blob(grid.contours, shuffle=False)
    return out


def decode(z, cls):
    """The grid (a ``cls``, :class:`VoxelGrid`) of an open v2 ``.npz``, validated (the module
    docstring). O(m + pairs)."""
    from .grid import TrianglePairs, check_resolution

    if str(z["format"]) != FORMAT:
        raise GridError(f"unknown grid file format {str(z['format'])[:40]!r} (this engine reads {FORMAT!r} and v1)")
    n = check_resolution(int(z["resolution"]))
    cube = n ** 3
    m = _count(z, "voxels", cube)
    steps = _unescaped(z, "cells", m)
    if m:
        # the float sum bounds the exact one: no step list can wrap the uint64 sum below past this
        if steps.max() >= cube or float(steps.sum(dtype=np.float64)) >= cube or (m > 1 and steps[1:].min() < 1):
            raise GridError("the grid's cells are not sorted, unique and inside the grid")
    keys = np.cumsum(steps, dtype=np.uint64).astype(np.int64)
    b = n.bit_length() - 1
    coords = np.empty((m, 3), dtype=np.int32)
    coords[:, 0] = keys >> (2 * b)
    coords[:, 1] = (keys >> b) & (n - 1)
    coords[:, 2] = keys & (n - 1)
    pairs = None
    if "pairs" in z.files:
        total = _count(z, "pairs", 2**40)
        tris = _count(z, "triangles", 2**31 - 1)
        counts = _unescaped(z, "pair_counts", m)
        # bounded first, as the cells' steps: no int64 sum below can wrap round to the total
        if m and (int(counts.max()) > total or float(counts.sum(dtype=np.float64)) > 2.0**62):
            raise GridError("the grid's triangle pairs do not match its cells")
        starts = np.zeros(m + 1, dtype=np.int64)
        np.cumsum(counts.astype(np.int64), out=starts[1:])
        ids = _unblob(z, "pair_tris", total, "u", widths=(1, 2, 4))
        if total and int(ids.max()) >= tris:  # then each fits int32
            raise GridError("the grid's triangle pairs name triangles it does not have")
        unit = _unblob(z, "tri_unit", 3 * tris, "f", widths=(8,)).reshape(tris, 3)
        area = _unblob(z, "tri_area", tris, "f", widths=(8,))
        pairs = TrianglePairs(starts, ids.astype(np.int32), unit, area)
        pairs.check(m)  # before the normals are computed from them: they index by these
    if "normals" in z.files:
        normals = _unblob(z, "normals", 3 * m, "f", widths=(4,)).reshape(m, 3)
        if not np.isfinite(normals).all():
            raise GridError(f"normals must be ({m}, 3) finite values")
    elif pairs is not None:
        normals = _pair_normals(pairs)
    else:
        raise GridError("the grid file has neither normals nor the triangle pairs they come from")
    # the transform validated by the constructor on no cells, then the cells and normals, checked
    # above, put in: the constructor's own checks would copy the cells twice more (int64 and back)
    grid = cls(np.zeros((0, 3), np.int32), n, z["origin"], float(z["voxel_size"]))
    grid.coords, grid.normals = coords, normals
    if "contours" in z.files:
        from .contour import check_contours

        grid.contours = check_contours(_unblob(z, "contours", 2 * m, "u", widths=(1,)).reshape(m, 2), m)
    grid.voxelize_seconds = float(z["voxelize_seconds"])
    grid.pairs = pairs
    return grid
