"""processing.jit: numpy's summation reproduced bit for bit, and compiled kernels that load from the cache."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from processing.jit import add_reduce

ROOT = Path(__file__).resolve().parents[2]


def _bits(x: float) -> bytes:
    return np.float64(x).tobytes()


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 15, 16, 127, 128, 129, 255, 256, 257, 1000, 4099])
def test_add_reduce_is_numpys_sum_bit_for_bit(dtype: type, n: int) -> None:
    rng = np.random.default_rng(n)
    # values over seven decades, so that the order of the additions shows in the last bits
    a = (rng.normal(size=n + 3) * 10.0 ** rng.uniform(-3, 4, size=n + 3)).astype(dtype)
    assert _bits(add_reduce(a, 3, n + 3)) == _bits(float(np.add.reduce(a[3:]))), n


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, width=32), max_size=600), st.sampled_from([np.float64, np.float32]))
def test_add_reduce_matches_numpy_on_any_values(values: list[float], dtype: type) -> None:
    a = np.array(values, dtype=dtype)
    assert _bits(add_reduce(a, 0, a.size)) == _bits(float(np.add.reduce(a)))


def test_add_reduce_of_a_2d_product_is_the_flat_sum() -> None:
    # what segment's tail strength sums: a mask × response block, numpy summing it as one flat array
    rng = np.random.default_rng(3)
    prod = (rng.random((31, 17)) < 0.6).astype(np.uint8) * rng.random((31, 17)).astype(np.float32)
    assert _bits(add_reduce(prod.ravel(), 0, prod.size)) == _bits(float(np.add.reduce(prod, axis=None)))


def test_kernels_load_from_the_on_disk_cache_in_a_new_process(tmp_path: Path) -> None:
    # the first process compiles (or loads) and writes the cache; the second must load it and run.
    # (numba's cache once crashed a second process loading a recursive kernel: add_reduce walks its
    # halves with a stack for that reason, and > 128 elements take that path)
    code = (
        "import numpy as np; from processing.jit import add_reduce; from processing import features as f; "
        "a = np.arange(1000.0); print(add_reduce(a, 0, 1000), f.fit_line(np.arange(300.0), 2 * np.arange(300.0)).slope)"
    )
    outs = [
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
        for _ in range(2)
    ]
    assert outs[0] == outs[1] == "499500.0 2.0\n"
