"""Morton (Z-order) codes, tree depths and per-level node codes of k-ary trees (k = 2**kbits).

Shared by the grid (node counts, dimensionality) and the trees (their builds); it imports
nothing else from the engine, so neither depends on the other through it.
"""
from __future__ import annotations

import numpy as np

from ._numba import inline, kernel


def tree_depth(n: int, kbits: int) -> int:
    """Levels below the root so that k^depth >= n (at least 1). O(1)."""
    bits = max(1, (n - 1).bit_length())
    return max(1, -(-bits // kbits))


@inline
def octant(x, y, z, h):
    """The binary digit (x*2 + y)*2 + z of cell (x, y, z) at bit h: which half-side child of
    its node of side 2**(h + 1) holds it."""
    return (((x >> h) & 1) << 2) | (((y >> h) & 1) << 1) | ((z >> h) & 1)


@kernel
def morton_codes(coords, kbits, depth):
    """k-ary Morton codes (k = 2**kbits): per level the digit (x*k + y)*k + z, root first.

    O(m * depth) time, 8 bytes a cell.
    """
    m = coords.shape[0]
    out = np.empty(m, np.int64)
    mask = (1 << kbits) - 1
    for i in range(m):
        x = np.int64(coords[i, 0]); y = np.int64(coords[i, 1]); z = np.int64(coords[i, 2])
        code = np.int64(0)
        for lvl in range(depth - 1, -1, -1):
            sh = lvl * kbits
            digit = (((x >> sh) & mask) << (2 * kbits)) | (((y >> sh) & mask) << kbits) | ((z >> sh) & mask)
            code = (code << (3 * kbits)) | digit
        out[i] = code
    return out


def level_codes(codes: np.ndarray, kbits: int, depth: int) -> list[np.ndarray]:
    """Sorted unique node codes per depth 0 (root) .. depth (voxels), from sorted voxel codes.

    O(m * depth) time; the levels together hold at most m * (depth + 1) codes.
    """
    levels = [None] * (depth + 1)
    levels[depth] = codes
    for d in range(depth - 1, -1, -1):
        child = levels[d + 1] >> (3 * kbits)
        if child.size:
            keep = np.empty(child.size, dtype=bool)
            keep[0] = True
            np.not_equal(child[1:], child[:-1], out=keep[1:])
            child = child[keep]
        levels[d] = child
    levels[0] = np.zeros(1, dtype=np.int64)  # the root exists even in an empty grid
    return levels


def sorted_levels(coords: np.ndarray, kbits: int, depth: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """(order, levels): the permutation that sorts the cells by Morton code, and level_codes.

    O(m log m) for the sort.
    """
    codes = morton_codes(coords, kbits, depth)
    order = np.argsort(codes, kind="stable")
    return order, level_codes(codes[order], kbits, depth)
