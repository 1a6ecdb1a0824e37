"""The per-map memo: a result is reused only for the very arrays it came from."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from saferoute import memo


def test_reused_for_the_same_array_and_key_only() -> None:
    calls: list[int] = []
    a = np.zeros((4, 4))

    def compute() -> np.ndarray:
        calls.append(1)
        return np.ones(3)

    first = memo.derived((a,), ("k", 1), compute)
    assert memo.derived((a,), ("k", 1), compute) is first
    memo.derived((a,), ("k", 2), compute)  # another key
    memo.derived((a.copy(),), ("k", 1), compute)  # equal values, another array
    assert len(calls) == 3
    with pytest.raises(ValueError, match="read-only"):
        first[0] = 2.0


def test_a_dead_source_never_hands_its_result_to_a_new_array() -> None:
    a = np.zeros(8)
    memo.derived((a,), ("x",), lambda: "of a")
    del a
    gc.collect()
    hits = [memo.derived((np.zeros(8),), ("x",), lambda: "fresh") for _ in range(50)]
    assert set(hits) == {"fresh"}
