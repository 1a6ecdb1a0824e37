"""The per-map memo: a result is reused only for the very arrays it came from."""

from __future__ import annotations

import gc
import threading
from concurrent.futures import ThreadPoolExecutor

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


def test_a_result_being_computed_is_waited_for_not_computed_again() -> None:
    """Two threads asking at once (a rule's prepare on its thread and the rule itself): one
    computes, the other gets that very result; a failed computation lets the next one run."""
    a = np.zeros((4, 4))
    started, release = threading.Event(), threading.Event()
    calls: list[int] = []

    def slow() -> np.ndarray:
        calls.append(1)
        started.set()
        assert release.wait(10.0)
        return np.ones(3)

    with ThreadPoolExecutor(max_workers=2) as pool:
        first = pool.submit(memo.derived, (a,), ("slow",), slow)
        assert started.wait(10.0)
        second = pool.submit(memo.derived, (a,), ("slow",), slow)
        release.set()
        assert first.result(10.0) is second.result(10.0)
    assert len(calls) == 1

    def fails() -> np.ndarray:
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        memo.derived((a,), ("fails",), fails)
    assert memo.derived((a,), ("fails",), lambda: np.zeros(2)).shape == (2,)
    for _ in range(3):  # hits leave nothing behind
        memo.derived((a,), ("fails",), lambda: np.zeros(2))
    assert not memo._computing
