"""The synthetic Argoverse 1 generator: CSV format, the lane map in both formats, lanes that fit the agents, forks."""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.datasets import DATASETS
from ust_bench.datasets.argoverse.av1 import read_av1_csv
from ust_bench.datasets.argoverse.av1_map import av1_vector_map_name, read_av1_vector_map
from ust_bench.datasets.argoverse.av2_map import read_av2_map
from ust_bench.datasets.argoverse.candidates import candidate_centerlines
from ust_bench.datasets.argoverse.lanes import LaneMap
from ust_bench.datasets.argoverse.spec import ARGOVERSE1
from ust_bench.datasets.argoverse.synthetic import (
    AV_TRACK_ID,
    CSV_HEADER,
    SEQ_STEPS,
    av2_map_json_name,
    write_argoverse,
)
from ust_bench.geometry import to_frenet

UUID = re.compile(r"^[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$")
TH, TF, DT = ARGOVERSE1.hist_steps, ARGOVERSE1.fut_steps, ARGOVERSE1.dt


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return write_argoverse(tmp_path_factory.mktemp("av1"), n_sequences=120, seed=0)


@pytest.fixture(scope="module")
def lane_map(generated: tuple[Path, Path]) -> LaneMap:
    return read_av1_vector_map(generated[1] / av1_vector_map_name("PIT"))


def _files(csv_dir: Path) -> list[Path]:
    return sorted(csv_dir.glob("*.csv"), key=lambda p: int(p.stem))


def _agent_xy(path: Path) -> np.ndarray:
    rec, info = read_av1_csv(path)
    agent = rec.track == info.target_track
    order = np.argsort(rec.step[agent])
    return np.stack([rec.x[agent][order], rec.y[agent][order]], axis=1)  # [50, 2]


# ---------------------------------------------------------------------------------------------------------------
# Files


def test_layout_and_determinism(tmp_path: Path) -> None:
    a_csv, a_map = write_argoverse(tmp_path / "a", n_sequences=12, seed=4)
    b_csv, b_map = write_argoverse(tmp_path / "b", n_sequences=12, seed=4)
    c_csv, _ = write_argoverse(tmp_path / "c", n_sequences=12, seed=5)
    assert a_csv == tmp_path / "a" / "data" and a_map == tmp_path / "a" / "map_files"
    assert [p.name for p in _files(a_csv)] == [f"{n}.csv" for n in range(1, 13)]
    assert sorted(p.name for p in a_map.iterdir()) == sorted([av1_vector_map_name("PIT"), av2_map_json_name("PIT")])
    for name in [p.name for p in a_csv.iterdir()]:
        assert (a_csv / name).read_bytes() == (b_csv / name).read_bytes()
    for name in [p.name for p in a_map.iterdir()]:
        assert (a_map / name).read_bytes() == (b_map / name).read_bytes()
    assert (a_csv / "1.csv").read_bytes() != (c_csv / "1.csv").read_bytes()
    # A smaller rerun into the same directory leaves exactly its own sequences.
    write_argoverse(tmp_path / "a", n_sequences=5, seed=4)
    assert [p.name for p in _files(a_csv)] == [f"{n}.csv" for n in range(1, 6)]
    assert (a_csv / "3.csv").read_bytes() == (b_csv / "3.csv").read_bytes()


def test_csvs_look_like_argoverse(generated: tuple[Path, Path]) -> None:
    csv_dir, _ = generated
    files = _files(csv_dir)
    assert len(files) == 120
    gaps, others_len, fragmented, rows = [], [], 0, []
    for path in files:
        assert path.read_text().splitlines()[0] == CSV_HEADER
        rec, info = read_av1_csv(path)
        assert info.num_steps == SEQ_STEPS and info.has_future and info.city == "PIT"
        assert all(UUID.match(t) for t in info.track_ids)
        roles = Counter()
        lines = path.read_text().splitlines()[1:]
        per_track = Counter(line.split(",")[1] for line in lines)
        for line in lines:
            roles[line.split(",")[2]] += 1
        assert roles["AGENT"] == SEQ_STEPS and roles["AV"] == SEQ_STEPS and roles["OTHERS"] > 0
        assert per_track[AV_TRACK_ID] == SEQ_STEPS and per_track[info.target_id] == SEQ_STEPS
        assert (rec.step[rec.track == info.target_track] == np.arange(SEQ_STEPS)).all()
        stamps = np.unique(rec.t)
        gaps.append(np.diff(stamps))
        for tid, n in per_track.items():
            if tid not in (AV_TRACK_ID, info.target_id):
                others_len.append(n)
                steps = rec.step[rec.track == info.track_ids.index(tid)]
                fragmented += int(steps.max() - steps.min() + 1 > len(steps))  # a hole inside one track
        assert 2000.0 < rec.x.min() and rec.x.max() < 5000.0 and 500.0 < rec.y.min()  # city frame, far from 0
        rows.append(len(rec))
    gaps = np.concatenate(gaps)
    assert 0.095 < gaps.mean() < 0.11 and 0.002 < gaps.std() < 0.03  # 10 Hz with jitter (real: mean 0.113)
    assert gaps.min() > 0.08 and (gaps > 0.15).any()  # an occasional missed sweep
    others_len = np.array(others_len)
    assert (others_len < SEQ_STEPS).mean() > 0.3 and (others_len == SEQ_STEPS).any()  # tracks come and go
    assert fragmented > 0
    assert 200 < np.mean(rows) < 3000  # the real sample averages 880 rows per file


def test_other_city(tmp_path: Path) -> None:
    csv_dir, map_dir = write_argoverse(tmp_path, n_sequences=3, seed=1, city="MIA")
    rec, info = read_av1_csv(csv_dir / "1.csv")
    assert info.city == "MIA" and rec.x.max() < 1500.0 and rec.y.min() > 1500.0  # the real MIA sample's region
    assert read_av1_vector_map(map_dir / av1_vector_map_name("MIA")).city == "MIA"
    with pytest.raises(ValueError, match="unknown Argoverse 1 city"):
        write_argoverse(tmp_path, n_sequences=3, city="NYC")
    with pytest.raises(ValueError, match="n_sequences"):
        write_argoverse(tmp_path, n_sequences=0)


# ---------------------------------------------------------------------------------------------------------------
# Lane map


def test_xml_and_json_agree(generated: tuple[Path, Path], lane_map: LaneMap) -> None:
    _, map_dir = generated
    json_path = map_dir / av2_map_json_name("PIT")
    av2 = read_av2_map(json_path)
    assert sorted(av2.lanes) == sorted(lane_map.lanes)
    for lane_id, a in lane_map.lanes.items():
        b = av2.lanes[lane_id]
        np.testing.assert_array_equal(a.centerline, b.centerline)
        assert (a.predecessors, a.successors) == (b.predecessors, b.successors)
        assert (a.left_neighbor, a.right_neighbor, a.is_intersection) == (
            b.left_neighbor,
            b.right_neighbor,
            b.is_intersection,
        )
        assert b.lane_type == "VEHICLE"
    raw = json.loads(json_path.read_text())
    assert raw["drivable_areas"] == {} and raw["pedestrian_crossings"] == {}
    seg = next(iter(raw["lane_segments"].values()))
    assert set(seg["centerline"][0]) == {"x", "y", "z"}
    assert len(seg["left_lane_boundary"]) == len(seg["centerline"]) == len(seg["right_lane_boundary"])
    left = np.array([[p["x"], p["y"]] for p in seg["left_lane_boundary"]])
    right = np.array([[p["x"], p["y"]] for p in seg["right_lane_boundary"]])
    np.testing.assert_allclose(np.hypot(*(left - right).T), 3.5, atol=0.05)  # lane width


def test_lane_graph_is_consistent(lane_map: LaneMap) -> None:
    lanes = lane_map.lanes
    lengths = np.array([lane.length for lane in lanes.values()])
    assert lengths.min() > 15.0 and lengths.max() < 60.0  # real maps: a few tens of metres per segment
    turns = Counter(lane.turn_direction for lane in lanes.values())
    assert turns["LEFT"] > 0 and turns["RIGHT"] > 0
    forks = 0
    for lane_id, lane in lanes.items():
        for nxt in lane.successors:
            assert lane_id in lanes[nxt].predecessors
            np.testing.assert_allclose(lanes[nxt].centerline[0], lane.centerline[-1], atol=1e-6)  # joined end to end
        for prev in lane.predecessors:
            assert lane_id in lanes[prev].successors
        forks += len(lane.successors) > 1
        for side, other in (("left", lane.left_neighbor), ("right", lane.right_neighbor)):
            if other is not None:
                back = lanes[other].right_neighbor if side == "left" else lanes[other].left_neighbor
                assert back == lane_id
                gap = np.hypot(*(lanes[other].centerline[[0, -1]] - lane.centerline[[0, -1]]).T)
                np.testing.assert_allclose(gap, 3.5, atol=0.05)  # the adjacent same-direction lane
    assert forks == turns["LEFT"] + turns["RIGHT"]  # every turn lane leaves a fork of the main road
    merges = sum(len(lane.predecessors) == 2 for lane in lanes.values())
    assert merges == forks // 2  # a side street's outbound lane takes a right and a left turn


# ---------------------------------------------------------------------------------------------------------------
# Agents and lanes


def test_agent_futures_follow_a_candidate_centerline(generated: tuple[Path, Path], lane_map: LaneMap) -> None:
    csv_dir, _ = generated
    offsets, several = [], 0
    for path in _files(csv_dir):
        xy = _agent_xy(path)
        cands = candidate_centerlines(lane_map, xy[:TH], TF, DT)
        several += len(cands) > 1
        best = min((float(np.abs(to_frenet(xy[TH:], c)[:, 1]).max()) for c in cands), default=np.inf)
        offsets.append(best)
    offsets = np.array(offsets)
    # Measured at 120 sequences: every future within 0.5 m of a candidate; 2 candidates for about 40%.
    assert (offsets <= 1.5).mean() >= 0.9
    assert np.median(offsets) < 0.5
    assert several >= 0.2 * len(offsets)  # the agents face a fork often


def test_both_branches_of_the_forks_are_taken(generated: tuple[Path, Path], lane_map: LaneMap) -> None:
    """Classify each AGENT's last position by the nearer lane: a turn (or side street) lane, or the main road."""
    csv_dir, _ = generated
    branch = {i for i, lane in lane_map.lanes.items() if lane.turn_direction != "NONE"}
    frontier = set(branch)
    while frontier:
        frontier = {s for i in frontier for s in lane_map.lanes[i].successors} - branch
        branch |= frontier
    taken = Counter()
    for path in _files(csv_dir):
        xy = _agent_xy(path)
        ids, dist = lane_map.lane_distances(xy[-1], 5.0)
        near_branch = min((d for i, d in zip(ids, dist, strict=True) if i in branch), default=np.inf)
        near_main = min((d for i, d in zip(ids, dist, strict=True) if i not in branch), default=np.inf)
        if near_branch < near_main - 0.5:
            taken["turn"] += 1
            heading = [np.arctan2(*(xy[k + 4] - xy[k])[::-1]) for k in (TH - 5, SEQ_STEPS - 5)]
            taken["turned_visibly"] += abs((heading[1] - heading[0] + np.pi) % (2 * np.pi) - np.pi) > np.radians(20)
        elif near_main < near_branch - 0.5:
            taken["straight"] += 1
    assert taken["turn"] >= 0.05 * 120 and taken["straight"] >= 0.5 * 120
    assert taken["turned_visibly"] >= 0.5 * taken["turn"]


def test_datamodule_prepares_lanes(tmp_path: Path) -> None:
    csv_dir, map_dir = write_argoverse(tmp_path / "raw", n_sequences=30, seed=2)
    dm = PointSetDataModule(
        DATASETS["argoverse"], raw=csv_dir, map_dir=map_dir, cache_root=tmp_path / "cache", batch_size=8
    )
    dm.prepare_data()
    dm.setup()
    assert dm.manifest["splits"]["train"]["samples"] + dm.manifest["splits"]["val"]["samples"] == 30
    batch = next(iter(dm.train_dataloader()))
    assert batch.lanes is not None and batch.lane_mask is not None
    assert batch.lanes.shape[:2] == (8, 6)
    assert batch.lane_mask[:, 0].all() and batch.has_oracle.all()
    # The oracle centerline (ranked with the whole trajectory) follows the target's future, in the target frame.
    sd = to_frenet(batch.fut.double(), batch.oracle_lane.double())  # [B, Tf, 2]
    assert float(sd[..., 1].abs().max()) < 1.0
