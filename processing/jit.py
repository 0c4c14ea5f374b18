"""Compiled kernels: the one place the project meets numba.

Stages 4–5 made hundreds of numpy calls per frame on arrays of a few dozen to a few thousand elements,
stage 1 a dozen on 256-entry tables, and the tracker dozens on 6×6 matrices, where each call's fixed
cost (1–20 µs) was most of the work. Their inner loops are compiled with numba
instead, through :func:`jit`: compiled on first use (not on import), cached on disk
beside the module (so a process pays the compilation once per machine and then only loads it), IEEE
arithmetic as written (no fast-math: no reassociation, no contraction into fused multiply-adds), and
numpy's error model (a division by zero gives inf or nan, as the array code it replaces did, rather
than raising).

Where a kernel replaces a numpy reduction, it reproduces numpy's own order of operations
(:func:`add_reduce`), so the compiled kernel gives the same floats as the array code it replaced (dot and
matrix products excepted: they are summed in index order, where BLAS sums CPU-dependent blocks).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba
import numpy as np

__all__ = ["jit", "add_reduce"]

F = TypeVar("F", bound=Callable[..., Any])


def jit(fn: F) -> F:
    """Compile ``fn`` with numba on its first call: nopython, cached, no fast-math, numpy's error model."""
    return numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)(fn)  # type: ignore[no-any-return]


_PW_BLOCKSIZE = 128
"""numpy's pairwise-summation block (``PW_BLOCKSIZE`` in its loops_utils.h)."""


@jit
def _block(a: np.ndarray, lo: int, n: int) -> float:
    # numpy's pairwise_sum (numpy/_core/src/umath/loops_utils.h.src) on n ≤ 128 elements, operation for
    # operation and in the array's own precision: sequential below 8, else eight interleaved partial sums
    if n < 8:  # (numpy starts from 0.0; from the first element, the same but for the sign of a zero)
        if n == 0:
            return 0.0
        res = a[lo]
        for i in range(lo + 1, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    m = n - n % 8
    while i < m:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@jit
def add_reduce(a: np.ndarray, lo: int, hi: int) -> float:
    """``float(np.add.reduce(a[lo:hi]))`` of a contiguous 1-D float64 or float32 array, bit for bit (float32
    arrays summed in float32, as numpy does; 0.0 when empty).

    numpy sums blocks of up to 128 elements (:func:`_block`) and above that splits the range at half its
    length, rounded down to a multiple of 8, and adds the two halves' sums. Here that recursion is walked
    with an explicit stack (numba's on-disk cache mishandles recursive functions)."""
    n = hi - lo
    if n <= _PW_BLOCKSIZE:
        return 0.0 + _block(a, lo, n)
    # post-order walk: a node is (first, count, state), state 0 = new, 1 = left half summed, 2 = both
    first = np.empty(64, np.int64)
    count = np.empty(64, np.int64)
    state = np.zeros(64, np.int64)
    sums = np.empty(64, a.dtype)
    first[0], count[0], sp, vp = lo, n, 1, 0
    while sp > 0:
        t = sp - 1
        f, m = first[t], count[t]
        if m <= _PW_BLOCKSIZE:
            sums[vp] = _block(a, f, m)
            vp += 1
            sp -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if state[t] == 0:
            state[t] = 1
            first[sp], count[sp], state[sp] = f, n2, 0
            sp += 1
        elif state[t] == 1:
            state[t] = 2
            first[sp], count[sp], state[sp] = f + n2, m - n2, 0
            sp += 1
        else:  # both halves summed: left + right
            vp -= 1
            sums[vp - 1] = sums[vp - 1] + sums[vp]
            sp -= 1
    return 0.0 + sums[0]
