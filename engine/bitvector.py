"""Plain bitvectors as uint64 words with a two-level rank directory (constant-time rank1).

Layout: bit p lives in word p >> 6 at bit p & 63. The directory has
- one uint64 absolute count per superblock of 2048 bits (32 words): 64/2048 = 3.125 %;
- one uint16 count per block of 256 bits (4 words), relative to its superblock: 6.25 %.
So the directory costs 9.375 % of the bits (sdsl's rank_support_v costs 25 %), and
rank1(p) = super[p >> 11] + block[p >> 8] + popcount of at most 3 whole words + one masked
word: O(1) time, at most 4 POPCNTs. One zero word of padding lets rank1(len) read safely.
"""
from __future__ import annotations

import numpy as np

from ._numba import inline, kernel, popcount64

SUPER_BITS = 2048
BLOCK_BITS = 256


@kernel
def _set_bits(words, positions):
    for p in positions:
        words[p >> 6] |= np.int64(1) << (p & 63)


@kernel
def _build_directory(words, sup, blk):
    total = 0
    for w in range(words.shape[0]):
        if w % 32 == 0:
            sup[w // 32] = total
        if w % 4 == 0:
            blk[w // 4] = total - sup[w // 32]
        total += popcount64(words[w])
    return total


@inline
def rank1(words, sup, blk, p):
    """Number of ones in bits [0, p)."""
    w = p >> 6
    r = sup[p >> 11] + np.int64(blk[p >> 8])
    for j in range((p >> 8) << 2, w):
        r += popcount64(words[j])
    off = p & 63
    if off != 0:
        r += popcount64(words[w] & ((np.int64(1) << off) - 1))
    return r


@inline
def get_bit(words, p):
    return (words[p >> 6] >> (p & 63)) & 1


class BitVector:
    """A read-only bitvector of ``length`` bits with rank1. Space: length bits + 9.375 %."""

    def __init__(self, length: int, positions: np.ndarray):
        self.length = int(length)
        nwords = (self.length + 63) // 64 + 1  # +1: padding word for rank1(length)
        words = np.zeros(nwords, dtype=np.uint64)
        pos = np.ascontiguousarray(positions, dtype=np.int64)
        if pos.size:
            _set_bits(words.view(np.int64), pos)
        self.words = words
        self.super = np.zeros(nwords // 32 + 1, dtype=np.int64)
        self.block = np.zeros(nwords // 4 + 1, dtype=np.uint16)
        self.ones = int(_build_directory(self.words.view(np.int64), self.super, self.block))

    @property
    def words_i64(self) -> np.ndarray:
        return self.words.view(np.int64)

    @property
    def bits_bytes(self) -> int:
        return int(self.words.nbytes)

    @property
    def directory_bytes(self) -> int:
        return int(self.super.nbytes + self.block.nbytes)

    def rank1(self, p: int) -> int:
        """Ones in [0, p) (Python-side convenience; kernels use the inline rank1)."""
        if not 0 <= p <= self.length:
            raise IndexError(p)
        return int(_rank_one(self.words_i64, self.super, self.block, p))

    def __getitem__(self, p: int) -> int:
        if not 0 <= p < self.length:
            raise IndexError(p)
        return int((int(self.words[p >> 6]) >> (p & 63)) & 1)


@kernel
def _rank_one(words, sup, blk, p):
    return rank1(words, sup, blk, p)


@kernel
def rank_all(words, sup, blk, length, out):
    """rank1 at every position 0..length (for tests and diagnostics)."""
    for p in range(length + 1):
        out[p] = rank1(words, sup, blk, p)
