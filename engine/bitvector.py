"""Plain bitvectors as uint64 words with a constant-time rank1 directory.

Layout: bit p lives in word p >> 6 at bit p & 63. The directory has
- one uint64 absolute count per superblock of 65536 bits (1024 words): 0.1 %;
- one uint16 count per 64-bit word, relative to its superblock: 25 %.
So the directory costs 25.1 % of the bits (as sdsl's rank_support_v), and
rank1(p) = super[p >> 16] + word_rank[p >> 6] + popcount(word & mask): two table loads
and one POPCNT, no loop. :func:`bit_rank` reads a bit and the rank just past it from a
single word load, which is what a k^3-tree step needs. One zero word of padding lets
rank1(length) read safely.
"""
from __future__ import annotations

import numpy as np

from ._numba import inline, kernel, popcount64

SUPER_BITS = 65536
SUPER_WORDS = SUPER_BITS // 64


def ones_before(words: np.ndarray) -> np.ndarray:
    """The set bits in the 64-bit words before each one, as int32 (the counts must stay below
    2^31): a one-level rank directory, word by word (the skip map's top words, the octree's
    bricks). O(words)."""
    counts = np.bitwise_count(np.ascontiguousarray(words).view(np.uint64)).astype(np.int64)
    return (np.cumsum(counts) - counts).astype(np.int32)


@kernel
def _set_bits(words, positions):
    for p in positions:
        words[p >> 6] |= np.int64(1) << (p & 63)


@kernel
def _build_directory(words, sup, rel):
    total = 0
    for w in range(words.shape[0]):
        if w % SUPER_WORDS == 0:
            sup[w // SUPER_WORDS] = total
        rel[w] = total - sup[w // SUPER_WORDS]
        total += popcount64(words[w])
    return total


@inline
def rank1(words, sup, rel, p):
    """Number of ones in bits [0, p)."""
    w = np.uint64(p >> 6)  # p >= 0: an unsigned index skips the negative-index wraparound
    r = sup[np.uint64(p >> 16)] + np.int64(rel[w])
    off = p & 63
    if off != 0:
        r += popcount64(words[w] & ((np.int64(1) << off) - 1))
    return r


@inline
def bit_rank(words, sup, rel, p):
    """(bit p, rank1(p + 1)) from one word load."""
    w = np.uint64(p >> 6)
    word = words[w]
    off = p & 63
    bit = (word >> off) & 1
    # bits 0..off inclusive; (2 << 63) wraps to 0 and 0 - 1 is all ones
    r = sup[np.uint64(p >> 16)] + np.int64(rel[w]) + popcount64(word & ((np.int64(2) << off) - 1))
    return bit, r


@inline
def get_bit(words, p):
    return (words[np.uint64(p >> 6)] >> (p & 63)) & 1


def _words(length: int) -> int:
    return (int(length) + 63) // 64 + 1  # +1: padding word for rank1(length)


def sizes(length: int) -> tuple[int, int]:
    """(bits_bytes, directory_bytes) a BitVector of ``length`` bits takes, without building it."""
    nwords = _words(length)
    return nwords * 8, (nwords // SUPER_WORDS + 1) * 8 + nwords * 2


class BitVector:
    """A read-only bitvector of ``length`` bits with rank1. Space: length bits + 25.1 %."""

    def __init__(self, length: int, positions: np.ndarray):
        self.length = int(length)
        nwords = _words(self.length)
        words = np.zeros(nwords, dtype=np.uint64)
        pos = np.ascontiguousarray(positions, dtype=np.int64)
        if pos.size:
            _set_bits(words.view(np.int64), pos)
        self.words = words
        self.super = np.zeros(nwords // SUPER_WORDS + 1, dtype=np.int64)
        self.block = np.zeros(nwords, dtype=np.uint16)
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
    """rank1 at every position 0..length, and bit_rank agreeing with it (tests, diagnostics)."""
    for p in range(length + 1):
        out[p] = rank1(words, sup, blk, p)
        if p < length:
            b, r = bit_rank(words, sup, blk, p)
            if r != rank1(words, sup, blk, p + 1) or b != get_bit(words, p):
                out[p] = -1
