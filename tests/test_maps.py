"""Lane maps: AV2 JSON and AV1 vector-map XML readers, the spatial query, and candidate centerlines."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import require_path as _require
from ust_bench.datasets.argoverse.av1_map import av1_vector_map_name, read_av1_vector_map, write_av1_vector_map
from ust_bench.datasets.argoverse.av2 import read_av2_scenario
from ust_bench.datasets.argoverse.av2_map import read_av2_map
from ust_bench.datasets.argoverse.candidates import candidate_centerlines, candidate_lanes
from ust_bench.datasets.argoverse.lanes import LaneMap, LaneSegment
from ust_bench.datasets.argoverse.maps import read_lane_map
from ust_bench.errors import InputError
from ust_bench.geometry import polyline_length, to_frenet
from ust_bench.paths import real_data_root

DATA = real_data_root()
AV2_DIR = DATA / "argoverse2" / "forecasting_scenarios" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
AV2_MAP = AV2_DIR / "log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json"
AV2_SCENARIO = AV2_DIR / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
VEHICLE_LANES = {"VEHICLE", "BUS"}


@pytest.fixture(scope="module")
def av2_map() -> LaneMap:
    return read_av2_map(_require(AV2_MAP))


# ---------------------------------------------------------------------------------------------------------------
# Readers


def test_av2_map_real(av2_map: LaneMap) -> None:
    assert len(av2_map.lanes) == 71  # SOURCE.md: 34 VEHICLE, 37 BIKE
    types = [lane.lane_type for lane in av2_map.lanes.values()]
    assert types.count("VEHICLE") == 34 and types.count("BIKE") == 37
    raw = json.loads(AV2_MAP.read_text())["lane_segments"]
    for key, lane in av2_map.lanes.items():
        r = raw[str(key)]
        np.testing.assert_array_equal(lane.centerline, [[p["x"], p["y"]] for p in r["centerline"]])
        assert lane.successors == tuple(r["successors"]) and lane.predecessors == tuple(r["predecessors"])
        assert (lane.left_neighbor, lane.right_neighbor) == (r["left_neighbor_id"], r["right_neighbor_id"])
        assert lane.is_intersection == r["is_intersection"]
        for s in lane.successors:  # the graph is consistent both ways inside the local map
            if s in av2_map.lanes:
                assert key in av2_map.lanes[s].predecessors


def test_lanes_near_matches_brute_force(av2_map: LaneMap) -> None:
    rng = np.random.default_rng(0)
    pts = np.concatenate([lane.centerline for lane in av2_map.lanes.values()])
    lo, hi = pts.min(0) - 20, pts.max(0) + 20
    for _ in range(200):
        p, radius = rng.uniform(lo, hi), float(rng.choice([1.0, 2.5, 10.0, 40.0]))
        expect = {}
        for lane_id, lane in av2_map.lanes.items():  # independent reference: every segment of every lane
            a, b = lane.centerline[:-1], lane.centerline[1:]
            u = np.clip(((p - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1), 0, 1)
            d = np.hypot(*(a + u[:, None] * (b - a) - p).T).min()
            if d <= radius:
                expect[lane_id] = d
        ids, dists = av2_map.lane_distances(p, radius)
        assert set(ids.tolist()) == set(expect)
        np.testing.assert_allclose(dists, [expect[i] for i in ids.tolist()], atol=1e-9)
        assert np.all(np.diff(dists) >= 0)


AV1_XML = """<?xml version="1.0" encoding="UTF-8"?>
<ArgoverseVectorMap>
  <node id="0" x="0.0" y="0.0" />
  <node id="1" x="10.0" y="0.0" height="1.5" />
  <node id="2" x="20.0" y="0.0" />
  <node id="3" x="30.0" y="5.0" />
  <node id="4" x="0.0" y="3.5" />
  <node id="5" x="20.0" y="3.5" />
  <way lane_id="9604854">
    <tag k="has_traffic_control" v="False" />
    <tag k="turn_direction" v="NONE" />
    <tag k="is_intersection" v="False" />
    <tag k="l_neighbor_id" v="9604855" />
    <tag k="r_neighbor_id" v="None" />
    <nd ref="0" />
    <nd ref="1" />
    <nd ref="2" />
    <tag k="successor" v="9604856" />
  </way>
  <way lane_id="9604856">
    <tag k="has_traffic_control" v="True" />
    <tag k="turn_direction" v="LEFT" />
    <tag k="is_intersection" v="True" />
    <tag k="l_neighbor_id" v="None" />
    <tag k="r_neighbor_id" v="None" />
    <nd ref="2" />
    <nd ref="3" />
    <tag k="predecessor" v="9604854" />
    <tag k="predecessor" v="9609147" />
  </way>
  <way lane_id="9604855">
    <tag k="has_traffic_control" v="False" />
    <tag k="turn_direction" v="NONE" />
    <tag k="is_intersection" v="False" />
    <tag k="l_neighbor_id" v="None" />
    <tag k="r_neighbor_id" v="9604854" />
    <nd ref="4" />
    <nd ref="5" />
  </way>
</ArgoverseVectorMap>
"""


def test_a_far_off_point_leaves_the_index_small_and_the_answers_exact() -> None:
    """A damaged map's point 1e30 m away (or non-finite) is not listed in grid cells but checked at every query."""
    near = np.stack([np.linspace(0.0, 50.0, 11), np.zeros(11)], axis=-1)
    far = np.array([[0.0, 5.0], [1e30, 5.0]])
    lanes = {1: LaneSegment(1, near), 2: LaneSegment(2, far), 3: LaneSegment(3, np.array([[0.0, -4.0], [2e9, -4.0]]))}
    m = LaneMap(lanes)
    assert len(m._keys) < 100  # the far segments are not listed cell by cell
    ids, dist = m.lane_distances(np.array([10.0, 1.0]), 6.0)
    assert ids.tolist() == [1, 2, 3] and np.allclose(dist, [1.0, 4.0, 5.0])
    assert m.lanes_near(np.array([1e30, 5.0]), 1.0) == [2]  # a query out of the grid's range
    assert m.lanes_near(np.array([25.0, 0.0]), 1e12) == [1, 3, 2]  # a radius wider than the map: 0, 4 and 5 m


def test_av1_vector_map_hand_written(tmp_path: Path) -> None:
    path = tmp_path / "pruned_argoverse_PIT_10314_vector_map.xml"
    path.write_text(AV1_XML)
    m = read_av1_vector_map(path)
    assert m.city == "PIT" and set(m.lanes) == {9604854, 9604855, 9604856}
    a, b = m.lanes[9604854], m.lanes[9604856]
    np.testing.assert_array_equal(a.centerline, [[0, 0], [10, 0], [20, 0]])  # height dropped
    assert a.successors == (9604856,) and a.predecessors == () and a.left_neighbor == 9604855
    assert a.right_neighbor is None and not a.is_intersection and a.turn_direction == "NONE"
    assert b.predecessors == (9604854, 9609147) and b.is_intersection and b.has_traffic_control
    assert b.turn_direction == "LEFT" and a.lane_type == "VEHICLE"
    assert m.lanes_near(np.array([12.0, 1.0]), 1.5) == [9604854]
    assert read_lane_map(path).lanes.keys() == m.lanes.keys()


def test_av1_vector_map_round_trip_of_the_real_av2_map(tmp_path: Path, av2_map: LaneMap) -> None:
    out = write_av1_vector_map(tmp_path, av2_map, "MIA")
    assert out.name == av1_vector_map_name("MIA") == "pruned_argoverse_MIA_10316_vector_map.xml"
    back = read_av1_vector_map(out)
    assert back.city == "MIA" and back.lanes.keys() == av2_map.lanes.keys()
    for lane_id, lane in av2_map.lanes.items():
        got = back.lanes[lane_id]
        np.testing.assert_array_equal(got.centerline, lane.centerline)  # exact float64 round trip
        assert (got.successors, got.predecessors) == (lane.successors, lane.predecessors)
        assert (got.left_neighbor, got.right_neighbor) == (lane.left_neighbor, lane.right_neighbor)
        assert got.is_intersection == lane.is_intersection
        assert (got.turn_direction, got.has_traffic_control) == (lane.turn_direction, lane.has_traffic_control)


WAY3 = '<way lane_id="9604855">'


@pytest.mark.parametrize(
    ("old", "new", "at", "field", "message"),
    [
        ('<node id="2" x="20.0" y="0.0" />', '<node id="2" x="abc" y="0.0" />', None, "node.x", "not a number"),
        ('<node id="2" x="20.0" y="0.0" />', '<node id="2" x="20.0" />', None, "node.y", "missing attribute"),
        ('<node id="3" x="30.0" y="5.0" />', '<node id="2" x="30.0" y="5.0" />', None, "node.id", "duplicate node"),
        ('<nd ref="3" />', '<nd ref="77" />', None, "nd.ref", "undefined node 77"),
        (
            '<tag k="is_intersection" v="True" />',
            '<tag k="is_intersection" v="yes" />',
            None,
            "tag is_intersection",
            "True or False",
        ),
        (
            '<tag k="turn_direction" v="LEFT" />',
            '<tag k="turn_direction" v="UP" />',
            None,
            "tag turn_direction",
            "expected NONE, LEFT or RIGHT",
        ),
        (
            '<tag k="l_neighbor_id" v="9604855" />',
            '<tag k="l_neighbor_id" v="x" />',
            None,
            "tag l_neighbor_id",
            "lane id or None",
        ),
        ('<tag k="successor" v="9604856" />', '<tag k="successor" v="next" />', None, "tag successor", "not a lane id"),
        ('<nd ref="4" />\n    <nd ref="5" />', '<nd ref="4" />', WAY3, "way.nd", "1 nodes"),
        (WAY3, '<way id="9604855">', WAY3, "way.lane_id", "missing attribute"),
        (WAY3, '<relation id="1" />' + WAY3, WAY3, "relation", "unknown element"),
        ("</ArgoverseVectorMap>", "</ArgoverseVectorMa>", "</ArgoverseVectorMap>", None, "malformed XML"),
    ],
)
def test_av1_vector_map_bad_input(
    tmp_path: Path, old: str, new: str, at: str | None, field: str | None, message: str
) -> None:
    assert old in AV1_XML
    line = AV1_XML[: AV1_XML.index(at or old)].count("\n") + 1  # the line of the offending element
    path = tmp_path / "map.xml"
    path.write_text(AV1_XML.replace(old, new, 1))
    with pytest.raises(InputError, match=message) as exc:
        read_av1_vector_map(path)
    assert (exc.value.path, exc.value.line, exc.value.field) == (path, line, field)


@pytest.mark.parametrize(
    ("edit", "line", "field", "message"),
    [
        ("syntax", 1, None, "invalid JSON"),
        ("no lanes", None, "lane_segments", "missing"),
        ("point", None, "lane_segments.{id}.centerline[1]", "x and y"),
        ("number", None, "lane_segments.{id}.centerline[0].x", "finite number"),
        ("short", None, "lane_segments.{id}.centerline", "at least 2"),
        ("successors", None, "lane_segments.{id}.successors", "lane id"),
        ("missing", None, "lane_segments.{id}.is_intersection", "missing field"),
        ("lane type", None, "lane_segments.{id}.lane_type", 'unknown lane type "TRAM"; expected VEHICLE, BIKE or BUS'),
        ("infinite id", None, "lane_segments.{id}.successors", "expected a lane id, got inf"),
        ("fractional id", None, "lane_segments.{id}.id", "expected a lane id, got 1.5"),
        ("huge id", None, "lane_segments.{id}.id", "beyond int64"),
        ("duplicate id", None, "lane_segments.{id}.id", "duplicate lane id"),
        ("not UTF-8", 1, None, "not UTF-8 text"),
    ],
)
def test_av2_map_bad_input(tmp_path: Path, edit: str, line: int | None, field: str | None, message: str) -> None:
    doc = json.loads(_require(AV2_MAP).read_text())
    key = next(iter(doc["lane_segments"]))
    lane = doc["lane_segments"][key]
    if edit == "no lanes":
        del doc["lane_segments"]
    elif edit == "point":
        del lane["centerline"][1]["y"]
    elif edit == "number":
        lane["centerline"][0]["x"] = "12.5"
    elif edit == "short":
        lane["centerline"] = lane["centerline"][:1]
    elif edit == "successors":
        lane["successors"] = ["abc"]
    elif edit == "missing":
        del lane["is_intersection"]
    elif edit == "lane type":
        lane["lane_type"] = "TRAM"
    elif edit == "infinite id":
        lane["successors"] = [float("inf")]  # JSON's Infinity, which Python's json reads
    elif edit == "fractional id":
        lane["id"] = 1.5
    elif edit == "huge id":
        lane["id"] = 2**70
    elif edit == "duplicate id":
        key = list(doc["lane_segments"])[1]  # the second lane takes the first one's id
        doc["lane_segments"][key]["id"] = lane["id"]
    path = tmp_path / "log_map_archive_x.json"
    path.write_text("{" if edit == "syntax" else json.dumps(doc))
    if edit == "not UTF-8":
        path.write_bytes(b'{"lane_segments": {"1\xff": {}}}')
    with pytest.raises(InputError, match=message) as exc:
        read_av2_map(path)
    assert exc.value.line == line and exc.value.field == (field.format(id=key) if field else None)


# ---------------------------------------------------------------------------------------------------------------
# Candidate centerlines


def _fork_map() -> LaneMap:
    """A 60 m trunk along +x forking into a left turn and a straight lane, plus an opposite-direction lane."""
    trunk = np.stack([np.linspace(0, 60, 13), np.zeros(13)], axis=-1)
    straight = np.stack([np.linspace(60, 120, 13), np.zeros(13)], axis=-1)
    a = np.linspace(0, np.pi / 2, 13)
    left = np.stack([60 + 20 * np.sin(a), 20 - 20 * np.cos(a)], axis=-1)
    opposite = np.stack([np.linspace(120, 0, 25), np.full(25, 3.5)], axis=-1)
    return LaneMap(
        {
            1: LaneSegment(1, trunk, successors=(2, 3), left_neighbor=None),
            2: LaneSegment(2, straight, predecessors=(1,)),
            3: LaneSegment(3, left, predecessors=(1,), is_intersection=True),
            4: LaneSegment(4, opposite),
        }
    )


def test_candidates_on_a_fork() -> None:
    m = _fork_map()
    hist = np.stack([np.linspace(20, 39, 20), np.full(20, 1.5)], axis=-1)  # 10 m/s along the trunk, 1.5 m left
    cands = candidate_lanes(m, hist, fut_steps=30, dt=0.1)
    seqs = [c.lane_ids for c in cands]
    assert set(seqs[:2]) == {(1, 2), (1, 3)}  # both branches first: aligned, all 20 points in the lane
    assert all(c.score == 20 and c.aligned for c in cands[:2])
    assert seqs[2:] == [(4,)] and not cands[2].aligned  # the opposite lane is 2 m away: found, ranked last
    for c in cands[:2]:
        sd = to_frenet(hist, c.centerline)
        np.testing.assert_allclose(sd[:, 1], 1.5, atol=1e-9)
        assert polyline_length(c.centerline) - sd[-1, 0] >= 1.5 * 10.0 * 3.0 - 1e-6  # covers the horizon
        assert sd[0, 0] >= 0.0  # starts before the history
    assert len(candidate_centerlines(m, hist, 30, 0.1, max_candidates=1)) == 1


def test_candidates_grow_the_radius_and_handle_no_lane_and_cycles() -> None:
    m = _fork_map()
    hist = np.stack([np.linspace(20, 39, 20), np.full(20, -12.0)], axis=-1)  # 12 m off the trunk
    assert [c.lane_ids for c in candidate_lanes(m, hist, 30, 0.1)][0] == (1, 2)
    assert candidate_lanes(m, hist + 500.0, 30, 0.1) == []  # nothing within 50 m: the caller falls back
    ring = LaneMap(
        {
            0: LaneSegment(0, np.array([[0.0, 0.0], [10.0, 0.0]]), successors=(1,), predecessors=(1,)),
            1: LaneSegment(1, np.array([[10.0, 0.0], [0.0, 0.0001]]), successors=(0,), predecessors=(0,)),
        }
    )
    hist = np.stack([np.linspace(0, 9.5, 20), np.zeros(20)], axis=-1)
    cands = candidate_lanes(ring, hist, 30, 0.1)  # the cycle ends the search instead of looping forever
    assert cands and cands[0].lane_ids[0] in (0, 1)


def _av2_windows(step_every: int = 10) -> list[tuple[np.ndarray, np.ndarray]]:
    """(history [20, 2], future [30, 2]) of every moving vehicle of the real AV2 scenario, AV1-length windows."""
    rec, _ = read_av2_scenario(_require(AV2_SCENARIO))
    out = []
    for tr in np.unique(rec.track):
        sel = (rec.track == tr) & (rec.raw_type == 0)
        st, xy = rec.step[sel], np.stack([rec.x[sel], rec.y[sel]], axis=-1)
        for a in range(19, 80, step_every):
            h, f = (st > a - 20) & (st <= a), (st > a) & (st <= a + 30)
            if h.sum() == 20 and f.sum() == 30 and np.hypot(*(xy[f][-1] - xy[h][-1])) > 3.0:
                out.append((xy[h], xy[f]))
    return out


def test_candidates_on_the_real_av2_map_contain_the_true_future(av2_map: LaneMap) -> None:
    # The focal track with its real 5 s history and 6 s future.
    rec, info = read_av2_scenario(_require(AV2_SCENARIO))
    sel = rec.track == info.target_track
    xy = np.stack([rec.x[sel], rec.y[sel]], axis=-1)[np.argsort(rec.step[sel])]  # [110, 2]
    cands = candidate_centerlines(av2_map, xy[:50], 60, 0.1, lane_types=VEHICLE_LANES)
    assert 1 <= len(cands) <= 6
    top = np.abs(to_frenet(xy[50:], cands[0])[:, 1]).mean()
    assert top < 0.5  # measured 0.12 m
    # Training ("oracle") centerline: ranked with the whole trajectory, it fits all 110 steps.
    oracle = candidate_lanes(av2_map, xy, 0, 0.1, 1, lane_types=VEHICLE_LANES)[0]
    assert oracle.score == 110 and np.abs(to_frenet(xy, oracle.centerline)[:, 1]).mean() < 0.5
    # Every moving vehicle of the scene at several anchors: the top-ranked candidate follows the true future.
    windows = _av2_windows()
    assert len(windows) >= 15
    tops = []
    for hist, fut in windows:
        cands = candidate_centerlines(av2_map, hist, 30, 0.1, lane_types=VEHICLE_LANES)
        if not cands:  # one track drives outside the local map
            assert (
                np.hypot(*(hist[-1] - np.concatenate([la.centerline for la in av2_map.lanes.values()])).T).min() > 2.5
            )
            continue
        tops.append(np.abs(to_frenet(fut, cands[0])[:, 1]).mean())
    assert len(tops) >= 15
    assert max(tops) < 1.5 and np.median(tops) < 0.5  # measured: max 0.51 m, median 0.27 m
