"""The synthetic NGSIM highway (datasets/ngsim/synthetic.py): determinism, size, lane changes, merges, columns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ust_bench.datasets.ngsim.reader import COLUMNS, FRAME_DT
from ust_bench.datasets.ngsim.synthetic import EPOCH_MS, HighwayConfig, simulate, write_ngsim


@pytest.fixture(scope="module")
def cols(tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    """The default file, read back from its text with plain numpy (not the reader under test)."""
    path = write_ngsim(tmp_path_factory.mktemp("hw"))
    arr = np.loadtxt(path)
    assert arr.shape[1] == 18
    return {c: arr[:, i] for i, c in enumerate(COLUMNS)}


def test_deterministic_and_seeded(tmp_path: Path) -> None:
    a = write_ngsim(tmp_path / "a", n_vehicles=60, duration_s=40.0, seed=7)
    b = write_ngsim(tmp_path / "b", n_vehicles=60, duration_s=40.0, seed=7)
    c = write_ngsim(tmp_path / "c", n_vehicles=60, duration_s=40.0, seed=8)
    assert a.name == "us101-0750-0805.txt"
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_default_size(cols: dict[str, np.ndarray]) -> None:
    n = len(cols["Vehicle_ID"])
    assert 50_000 <= n <= 150_000
    assert len(np.unique(cols["Vehicle_ID"])) > 300


def test_rows_scale_with_vehicles_and_duration() -> None:
    small = simulate(40, 30.0, 0)
    large = simulate(80, 60.0, 0)
    assert len(large["Frame_ID"]) > 2.5 * len(small["Frame_ID"])


def _tracks(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    o = np.lexsort((cols["Frame_ID"], cols["Vehicle_ID"]))
    same = cols["Vehicle_ID"][o][1:] == cols["Vehicle_ID"][o][:-1]
    return o, same


def test_sorted_contiguous_and_bookkeeping_columns(cols: dict[str, np.ndarray]) -> None:
    veh, frame = cols["Vehicle_ID"], cols["Frame_ID"]
    o, same = _tracks(cols)
    assert np.array_equal(o, np.arange(len(o)))  # written in NGSIM order: vehicle, then frame
    assert np.all(np.diff(frame)[same] == 1)  # every track is contiguous
    _, inv, counts = np.unique(veh, return_inverse=True, return_counts=True)
    assert np.array_equal(cols["Total_Frames"], counts[inv])
    cfg = HighwayConfig()
    assert np.array_equal(cols["Global_Time"], EPOCH_MS + (frame - cfg.first_frame) * 100)
    # Ids are given in order of entry.
    first_frame = np.array([frame[veh == v].min() for v in np.unique(veh)])
    assert np.all(np.diff(first_frame) >= 0)


def test_classes_and_sizes(cols: dict[str, np.ndarray]) -> None:
    cls, length = cols["v_Class"], cols["v_Length"]
    assert set(np.unique(cls).tolist()) == {1, 2, 3}
    assert length[cls == 1].max() < length[cls == 2].min() and length[cls == 2].max() < length[cls == 3].min()


def test_speed_matches_positions(cols: dict[str, np.ndarray]) -> None:
    o, same = _tracks(cols)
    dy = np.diff(cols["Local_Y"])[same] / FRAME_DT  # ft/s
    v = cols["v_Vel"]
    mean_v = ((v[1:] + v[:-1]) / 2)[same]  # ballistic update: displacement = mean speed * dt
    close = np.abs(dy - mean_v) < 0.05  # 3-decimal feet over 0.1 s: 0.01 ft/s of rounding each way
    assert close.mean() > 0.99
    assert np.all(dy > -1e-6)  # nobody reverses


def test_lane_changes_and_merges_occur(cols: dict[str, np.ndarray]) -> None:
    cfg = HighwayConfig()
    o, same = _tracks(cols)
    lane = cols["Lane_ID"]
    a, b = lane[:-1][same & (lane[1:] != lane[:-1])], lane[1:][same & (lane[1:] != lane[:-1])]
    main = (a <= cfg.n_lanes) & (b <= cfg.n_lanes)
    assert main.sum() > 50 and np.all(np.abs(a - b)[main] == 1)  # discretionary changes between main lanes
    assert ((a == b + 1) & main).sum() > 10 and ((b == a + 1) & main).sum() > 10  # both directions
    ramp, aux = cfg.n_lanes + 2, cfg.n_lanes + 1
    assert ((a == ramp) & (b == aux)).sum() > 10  # ramp joins the auxiliary lane
    merges = (a == aux) & (b == cfg.n_lanes)
    assert merges.sum() > 10  # auxiliary lane merges into the right-most main lane
    # Every vehicle entering from the ramp has merged before the auxiliary lane ends (or is still before it).
    y_aux = cols["Local_Y"][lane == aux] * 0.3048
    assert y_aux.max() <= cfg.aux_end + 1e-6


def test_preceding_following_consistent(cols: dict[str, np.ndarray]) -> None:
    veh, frame, lane, y = (cols[c].astype(np.int64) if c != "Local_Y" else cols[c]
                           for c in ("Vehicle_ID", "Frame_ID", "Lane_ID", "Local_Y"))  # fmt: skip
    key = {(int(v), int(f)): i for i, (v, f) in enumerate(zip(veh, frame, strict=True))}
    prec, foll = cols["Preceding"].astype(np.int64), cols["Following"].astype(np.int64)
    assert (prec > 0).mean() > 0.5
    for i in np.flatnonzero(prec > 0)[::7]:
        j = key[(int(prec[i]), int(frame[i]))]
        assert lane[j] == lane[i] and y[j] > y[i]
        assert foll[j] == veh[i]
        assert cols["Space_Headway"][i] == pytest.approx(y[j] - y[i], abs=2e-3)
    # Nearest: no vehicle of the same lane and frame strictly between a vehicle and its preceding one.
    o = np.lexsort((y, lane, frame))
    same = (frame[o][1:] == frame[o][:-1]) & (lane[o][1:] == lane[o][:-1])
    assert np.array_equal(prec[o][:-1][same], veh[o][1:][same])
    assert np.all(prec[o][:-1][~same] == 0) and prec[o][-1] == 0
    assert np.all(cols["Time_Headway"][prec == 0] == 0) and np.all(cols["Space_Headway"][prec == 0] == 0)


def test_vehicles_rarely_overlap_in_a_lane(cols: dict[str, np.ndarray]) -> None:
    """Bumper gaps are positive except briefly around lane changes: Lane_ID follows the lateral position, while car
    following switches to the target lane when a change starts, so a changing vehicle can share a band with a car
    it no longer follows."""
    prec = cols["Preceding"].astype(np.int64)
    has = np.flatnonzero(prec > 0)
    row = {(int(v), int(f)): i for i, (v, f) in enumerate(zip(cols["Vehicle_ID"], cols["Frame_ID"], strict=True))}
    lead = np.array([row[(int(prec[i]), int(cols["Frame_ID"][i]))] for i in has])
    bumper = cols["Space_Headway"][has] - cols["v_Length"][lead]  # ft, front-to-front minus the leader's length
    assert np.mean(bumper > 0) > 0.99
