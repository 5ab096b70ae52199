"""bench/compare.py: the breakdown of two models' errors on matched samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ust_bench.bench.compare import SampleErrors, align, breakdown
from ust_bench.data.spec import AgentType


def _errors(keys: list[tuple[str, int, int]], ade: list[float], neigh: list[int], types: list[int]) -> SampleErrors:
    step = np.repeat(np.asarray(ade, dtype=np.float64)[:, None], 6, axis=1)  # [N, 6] constant error per sample
    return SampleErrors(keys, step, np.asarray(neigh), np.asarray(types))


def test_breakdown_matches_samples_by_id_and_groups_them() -> None:
    keys = [("r", i, 10) for i in range(4)]
    a = _errors(keys, [1.0, 2.0, 3.0, 4.0], [0, 10, 60, 500], [1, 1, 3, 3])
    b = _errors(keys[::-1], [8.0, 6.0, 4.0, 2.0], [0, 0, 0, 0], [1, 1, 3, 3])  # reversed order: b's ADE of i is 2 + 2i
    ia, ib = align(a, b)
    assert ia.tolist() == [0, 1, 2, 3] and ib.tolist() == [3, 2, 1, 0]
    rows = breakdown(a, b, dt=0.5)
    density = {r["group"]: (r["n"], r["a"], r["b"]) for r in rows["density"]}
    assert density == {"0": (1, 1.0, 2.0), "1-49": (1, 2.0, 4.0), "50-99": (1, 3.0, 6.0), ">=400": (1, 4.0, 8.0)}
    classes = {r["group"]: r for r in rows["class"]}
    assert set(classes) == {AgentType.CAR.name.lower(), AgentType.PEDESTRIAN.name.lower()}
    assert classes["pedestrian"]["a"] == 3.5 and classes["pedestrian"]["ratio"] == pytest.approx(0.5)
    assert [r["group"] for r in rows["horizon"]] == ["1 s", "2 s", "3 s"]


def test_missing_future_steps_are_left_out_and_no_common_sample_is_an_error() -> None:
    a = _errors([("r", 0, 1), ("r", 1, 1)], [1.0, 2.0], [5, 5], [1, 1])
    a.step_err[1, :] = np.nan  # no ground truth at all: not counted
    rows = breakdown(a, a, dt=0.5)
    assert rows["class"][0]["n"] == 1 and math.isclose(rows["class"][0]["ratio"], 1.0)
    with pytest.raises(ValueError, match="share no sample"):
        align(a, _errors([("other", 0, 1)], [1.0], [0], [1]))
