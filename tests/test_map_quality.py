"""Map quality (``bench/map_quality.py``): point-to-polyline distance against a brute-force reference, and the
candidate recall of the rebuilt Argoverse 1 maps on the real validation sequences of ``tnt_val``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import require_data
from ust_bench.bench.map_quality import candidate_recall, polyline_distance
from ust_bench.bench.runner import make_datamodule
from ust_bench.data.centerlines import LaneArrays


def test_polyline_distance_matches_a_dense_sampling() -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(5, 2)) * 5  # [N, 2]
    lanes = np.cumsum(rng.normal(size=(5, 3, 6, 2)), axis=2)  # [N, L, S, 2]
    got = polyline_distance(points, lanes)  # [N, L]
    t = np.linspace(0, 1, 2001)[:, None]
    for n in range(5):
        for ln in range(3):
            segs = [lanes[n, ln, i] + t * (lanes[n, ln, i + 1] - lanes[n, ln, i]) for i in range(5)]
            dense = np.concatenate(segs)  # every segment sampled finely
            assert got[n, ln] == pytest.approx(np.linalg.norm(dense - points[n], axis=1).min(), abs=1e-2)


def test_recall_counts_only_existing_candidates() -> None:
    lanes = np.zeros((2, 2, 2, 2))
    lanes[:, :, 1, 0] = 10.0  # every candidate: the x axis from 0 to 10
    table = LaneArrays(lanes=lanes, num_lanes=np.array([1, 0]), oracle=lanes[:, 0], has_oracle=np.ones(2, bool))
    fut = np.zeros((2, 3, 2))
    fut[:, -1] = [5.0, 1.0]  # 1 m off the axis
    r = candidate_recall(table, fut, np.ones((2, 3), bool), radius=2.0)
    assert (r.samples, r.with_candidates, r.any, r.top) == (2, 1, 0.5, 0.5)  # the second sample has no candidate


def test_rebuilt_maps_give_every_tnt_val_agent_a_candidate(tmp_path: Path) -> None:
    raw = require_data("argoverse1", "tnt_val.tar.xz")
    maps = require_data("argoverse1", "map_files_reconstructed")
    dm = make_datamodule("argoverse", [raw], None, cache=tmp_path, map_dir=maps)
    dm.prepare_data()
    dm.setup()
    data = dm.dataset("all").data
    r = candidate_recall(data.lanes, data.fut, data.fut_mask)
    assert r.samples == 932 and r.with_candidates == 932
    assert 0.7 < r.top <= r.any < 0.95  # benchmarks/map_recall.py reports the figures
