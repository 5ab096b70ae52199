"""Argoverse 1 CSV and Argoverse 2 parquet readers, on the real files and on tiny hand-written fixtures."""

from __future__ import annotations

import csv
import tracemalloc
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from conftest import require_path as _require
from ust_bench.data.spec import AgentType
from ust_bench.data.windows import Recording, WindowParams, window_recording
from ust_bench.datasets.argoverse.av1 import read_av1_csv
from ust_bench.datasets.argoverse.av2 import AV2_OBJECT_TYPES, av2_map_path, read_av2_scenario
from ust_bench.datasets.argoverse.reader import read_av1, read_av1_many
from ust_bench.datasets.argoverse.spec import ARGOVERSE1, ARGOVERSE2, AV2_TYPE_MAP
from ust_bench.errors import InputError, SkipRecording
from ust_bench.paths import real_data_root

DATA = real_data_root()
AV1_DIR = DATA / "argoverse1" / "forecasting_sample"
AV2_DIR = DATA / "argoverse2" / "forecasting_scenarios" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
AV2_SCENARIO = AV2_DIR / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


def _av1_files() -> list[Path]:
    return sorted(_require(AV1_DIR).glob("*.csv"), key=lambda p: int(p.stem))


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# ---------------------------------------------------------------------------------------------------------------
# Argoverse 1, real files


def test_av1_real_files_read_and_window_to_one_full_sample_each() -> None:
    files = _av1_files()
    assert len(files) == 200
    rows, cities, params = 0, Counter(), WindowParams()
    for path in files:
        rec, info = read_av1_csv(path)
        rows += len(rec)
        cities[info.city] += 1
        assert info.seq_id == path.stem and rec.name == path.stem
        assert info.num_steps == 50 and info.has_future
        assert rec.t.dtype == np.float64 and rec.t.min() == 0.0
        assert np.all(np.diff(np.unique(rec.t)) > 0)  # the step order is the time order
        samples = window_recording(rec, ARGOVERSE1, params)
        assert len(samples) == 1
        assert samples.hist_mask[0].all() and samples.fut_mask[0].all()
        assert samples.track_id[0][0] == info.target_track
        assert samples.agent_type[0][0] == AgentType.UNKNOWN
    assert rows == 175_863  # SOURCE.md
    assert cities == {"MIA": 104, "PIT": 96}


def test_av1_agent_trajectory_matches_an_independent_csv_read() -> None:
    path = _av1_files()[0]
    rows = _csv_rows(path)
    agent = [r for r in rows if r["OBJECT_TYPE"] == "AGENT"]
    agent.sort(key=lambda r: float(r["TIMESTAMP"]))
    xy = np.array([[float(r["X"]), float(r["Y"])] for r in agent])  # [50, 2]
    rec, info = read_av1_csv(path)
    assert info.target_id == agent[0]["TRACK_ID"]
    assert info.track_ids[info.target_track] == agent[0]["TRACK_ID"]
    assert info.t_origin == min(float(r["TIMESTAMP"]) for r in rows)
    s = window_recording(rec, ARGOVERSE1, WindowParams())
    origin = s.origin[0][0]
    np.testing.assert_allclose(origin, xy[19], atol=1e-9)
    np.testing.assert_allclose(s.hist[0][0] + origin, xy[:20], atol=1e-4)  # float32 storage
    np.testing.assert_allclose(s.fut[0][0] + origin, xy[20:], atol=1e-4)
    # Every track id maps back to its raw string.
    raw = {(r["TRACK_ID"], float(r["TIMESTAMP"])) for r in rows}
    back = {(info.track_ids[k], t + info.t_origin) for k, t in zip(rec.track.tolist(), rec.t.tolist(), strict=True)}
    assert {(k, round(t, 4)) for k, t in back} == {(k, round(t, 4)) for k, t in raw}


def test_av1_test_split_file_is_accepted_without_future(tmp_path: Path) -> None:
    src = _av1_files()[1]
    rows = _csv_rows(src)
    first20 = sorted({float(r["TIMESTAMP"]) for r in rows})[:20]
    keep = [r for r in rows if float(r["TIMESTAMP"]) <= first20[-1]]
    out = tmp_path / f"{src.stem}.csv"
    with out.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=HEADER.split(","))
        w.writeheader()
        w.writerows(keep)
    rec, info = read_av1_csv(out)
    assert not info.has_future and info.num_steps == 20
    assert len(window_recording(rec, ARGOVERSE1, WindowParams())) == 0  # training needs the 30 future steps
    s = window_recording(rec, ARGOVERSE1, WindowParams(min_future=0))
    assert len(s) == 1 and not s.fut_mask[0].any() and s.hist_mask[0].all()


def test_av1_reading_streams_without_memory_growth() -> None:
    files = _av1_files()
    params = WindowParams()
    tracemalloc.start()
    try:
        for path in files[:20]:
            window_recording(read_av1_csv(path)[0], ARGOVERSE1, params)
        after_20 = tracemalloc.get_traced_memory()[0]
        for path in files[20:]:
            window_recording(read_av1_csv(path)[0], ARGOVERSE1, params)
        after_200 = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert after_200 - after_20 < 1 << 20  # < 1 MiB retained over 180 more files


# ---------------------------------------------------------------------------------------------------------------
# Argoverse 1, hand-written fixtures

AV = "00000000-0000-0000-0000-000000000000"
AG = "00000000-0000-0000-0000-00000000aaaa"
OT = "00000000-0000-0000-0000-00000000bbbb"


def _fixture_rows(n_steps: int = 50, agent_steps: int | None = None) -> list[str]:
    """Jittered 10 Hz timestamps; the AGENT moves 1 m per step along x; OTHERS misses step 3."""
    rng = np.random.default_rng(0)
    ts = 1000.0 + np.arange(n_steps) * 0.1 + rng.uniform(-0.02, 0.02, n_steps)
    lines = []
    for k, t in enumerate(ts.tolist()):
        lines.append(f"{t!r},{AV},AV,{k * 0.5},{-3.0},PIT")
        if agent_steps is None or k < agent_steps:
            lines.append(f"{t!r},{AG},AGENT,{float(k)},{0.0},PIT")
        if k != 3:
            lines.append(f"{t!r},{OT},OTHERS,{10.0},{float(k) * 0.2},PIT")
    return lines


def _write(tmp_path: Path, lines: list[str], header: str = HEADER, name: str = "7.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join([header, *lines]) + "\n")
    return p


def test_av1_fixture_steps_are_timestamp_ranks_and_t_is_real(tmp_path: Path) -> None:
    lines = _fixture_rows()
    lines.reverse()  # file order does not matter
    rec, info = read_av1_csv(_write(tmp_path, lines))
    ts = np.array(sorted({float(line.split(",")[0]) for line in lines}))
    np.testing.assert_array_equal(np.unique(rec.step), np.arange(50))
    np.testing.assert_allclose(np.unique(rec.t), ts - ts[0], atol=0)
    agent = rec.track == info.target_track
    np.testing.assert_allclose(rec.x[agent][np.argsort(rec.step[agent])], np.arange(50.0))
    assert info.target_id == AG and info.city == "PIT"
    other = rec.track == info.track_ids.index(OT)
    assert 3 not in rec.step[other] and other.sum() == 49
    assert set(rec.raw_type.tolist()) == {0}
    np.testing.assert_array_equal(rec.anchors, [19])
    np.testing.assert_array_equal(rec.targets, [info.target_track])


def test_av1_skips_sequences_without_a_usable_agent(tmp_path: Path) -> None:
    no_agent = [ln for ln in _fixture_rows() if ",AGENT," not in ln]
    with pytest.raises(SkipRecording, match="no AGENT track") as exc:
        read_av1_csv(_write(tmp_path, no_agent))
    assert exc.value.reason == "no AGENT track"
    with pytest.raises(SkipRecording, match="19 of the first 20"):
        read_av1_csv(_write(tmp_path, _fixture_rows(agent_steps=19)))


def _replace_field(line: str, field: str, value: str) -> str:
    parts = line.split(",")
    parts[HEADER.split(",").index(field)] = value
    return ",".join(parts)


BAD_AV1 = [
    ("missing column", 1, "Y", "missing column"),
    ("non-numeric X", 6, "X", "not a number"),
    ("NaN X", 6, "X", "NaN"),
    ("empty Y", 6, "Y", "missing"),
    ("infinite TIMESTAMP", 6, "TIMESTAMP", "finite"),
    ("duplicate row", 102, "TRACK_ID", "duplicate"),
    ("unknown OBJECT_TYPE", 6, "OBJECT_TYPE", "unknown value"),
    ("two cities", 6, "CITY_NAME", "several cities"),
    ("unknown city", 2, "CITY_NAME", 'unknown city "NYC"; expected MIA or PIT'),
    ("blank line, then NaN X", 7, "X", "NaN"),  # Arrow skips the blank line 6; the line named is the file's
    ("two AGENT tracks", 7, "OBJECT_TYPE", "several tracks"),
    ("short row", 6, None, "fields"),
    ("empty file", None, None, "empty file"),
    ("header only", None, None, "no data rows"),
]


def _bad_av1(tmp_path: Path, case: str, name: str = "7.csv") -> Path:
    """The fixture file with the defect ``case`` of :data:`BAD_AV1`."""
    lines, header = _fixture_rows(), HEADER
    j = 4  # data row index 4 is on line 6
    if case == "missing column":
        header = HEADER.replace(",Y", "")
        lines = [ln.rsplit(",", 2)[0] + "," + ln.rsplit(",", 1)[1] for ln in lines]
    elif case == "non-numeric X":
        lines[j] = _replace_field(lines[j], "X", "abc")
    elif case == "NaN X":
        lines[j] = _replace_field(lines[j], "X", "nan")
    elif case == "empty Y":
        lines[j] = _replace_field(lines[j], "Y", "")
    elif case == "infinite TIMESTAMP":
        lines[j] = _replace_field(lines[j], "TIMESTAMP", "inf")
    elif case == "duplicate row":
        lines.insert(100, lines[0])  # data row 100 is on line 102
    elif case == "unknown OBJECT_TYPE":
        lines[j] = _replace_field(lines[j], "OBJECT_TYPE", "CAR")
    elif case == "two cities":
        lines[j] = _replace_field(lines[j], "CITY_NAME", "MIA")
    elif case == "unknown city":
        lines = [_replace_field(ln, "CITY_NAME", "NYC") for ln in lines]
    elif case == "blank line, then NaN X":
        lines[j] = _replace_field(lines[j], "X", "nan")
        lines.insert(j, "")
    elif case == "two AGENT tracks":
        assert ",OTHERS," in lines[j + 1]  # data row 5, line 7
        lines[j + 1] = _replace_field(lines[j + 1], "OBJECT_TYPE", "AGENT")
    elif case == "short row":
        lines[j] = lines[j].rsplit(",", 1)[0]
    path = _write(tmp_path, lines, header, name)
    if case == "empty file":
        path.write_text("")
    elif case == "header only":
        path.write_text(HEADER + "\n")
    return path


@pytest.mark.parametrize(("case", "line", "field", "message"), BAD_AV1)
def test_av1_bad_input_names_file_line_and_field(
    tmp_path: Path, case: str, line: int | None, field: str | None, message: str
) -> None:
    path = _bad_av1(tmp_path, case)
    with pytest.raises(InputError, match=message) as exc:
        read_av1_csv(path)
    err = exc.value
    assert err.path == path and err.line == line and err.field == field
    assert str(path) in str(err)


@pytest.mark.parametrize(("case", "line", "field", "message"), BAD_AV1)
def test_av1_many_raises_the_first_bad_files_own_error(
    tmp_path: Path, case: str, line: int | None, field: str | None, message: str
) -> None:
    """Between good files, a bad one fails the batch read with the error reading it alone gives."""
    good = [_write(tmp_path, _fixture_rows(), name=f"{k}.csv") for k in (1, 3)]
    path = _bad_av1(tmp_path, case, "2.csv")
    with pytest.raises(InputError, match=message) as exc:
        read_av1_many([good[0], path, good[1]])
    err = exc.value
    assert err.path == path and err.line == line and err.field == field


def _same_recordings(a: list[Recording], b: list[Recording]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert (ra.name, ra.source, ra.map_key) == (rb.name, rb.source, rb.map_key)
        for f in ("step", "t", "track", "raw_type", "x", "y", "targets", "anchors"):
            va, vb = getattr(ra, f), getattr(rb, f)
            assert va.dtype == vb.dtype and np.array_equal(va, vb), f


def test_av1_many_equals_one_by_one_on_real_files_and_awkward_ones(tmp_path: Path) -> None:
    """The batch read gives each file's own recordings: real sequences (their track ids numbered as in the file
    alone), a skipped one, and files it cannot parse together (no final newline, a blank line, CRLF, reordered
    columns), which it reads one by one."""
    real = _av1_files()[:12]
    no_agent = _write(tmp_path, [ln for ln in _fixture_rows() if ",AGENT," not in ln], name="5.csv")
    rows = _fixture_rows()
    reordered = _write(
        tmp_path, [",".join(ln.split(",")[::-1]) for ln in rows], ",".join(HEADER.split(",")[::-1]), "6.csv"
    )
    no_newline = tmp_path / "8.csv"
    no_newline.write_text("\n".join([HEADER, *rows]))
    blank = tmp_path / "9.csv"
    blank.write_text("\n".join([HEADER, *rows[:10], "", *rows[10:]]) + "\n")
    crlf = tmp_path / "10.csv"
    crlf.write_bytes(("\r\n".join([HEADER, *reversed(rows)]) + "\r\n").encode())
    for batch in ([*real], [*real[:3], no_agent, *real[3:6]], [real[0], reordered, no_newline, blank, crlf], [crlf]):
        got = read_av1_many(batch)
        for src, g in zip(batch, got, strict=True):
            if src == no_agent:
                assert isinstance(g, SkipRecording) and g.reason == "no AGENT track"
            else:
                assert not isinstance(g, SkipRecording)
                _same_recordings(g, read_av1(src))
    np.testing.assert_array_equal(read_av1_many([crlf, real[0]])[0][0].track, read_av1(crlf)[0].track)


def test_av1_missing_file_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_av1_csv(tmp_path / "nope.csv")


def test_av1_spec() -> None:
    s = ARGOVERSE1
    assert (s.dt, s.hist_steps, s.fut_steps, s.window, s.min_future) == (0.1, 20, 30, "fixed", 30)
    assert not s.has_types and s.has_maps and s.splits == ("train", "val")
    assert s.type_map == {0: AgentType.UNKNOWN}


# ---------------------------------------------------------------------------------------------------------------
# Argoverse 2


def test_av2_real_scenario() -> None:
    path = _require(AV2_SCENARIO)
    rec, info = read_av2_scenario(path)
    assert len(rec) == 2434 and len(info.track_ids) == 58 and info.num_steps == 110  # SOURCE.md
    assert info.target_id == "138951" and info.track_ids[info.target_track] == "138951"
    assert info.city == "austin" and info.map_id == 74806 and info.has_future
    assert info.seq_id == "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
    np.testing.assert_allclose(rec.t, rec.step * 0.1)
    codes = Counter(rec.raw_type.tolist())
    assert codes == {
        AV2_OBJECT_TYPES["vehicle"]: 1774,
        AV2_OBJECT_TYPES["pedestrian"]: 329,
        AV2_OBJECT_TYPES["static"]: 167,
        AV2_OBJECT_TYPES["riderless_bicycle"]: 142,
        AV2_OBJECT_TYPES["background"]: 22,
    }
    table = pq.read_table(path)
    focal = table.filter(pa.compute.equal(table["track_id"], "138951")).sort_by("timestep")
    xy = np.stack([focal["position_x"].to_numpy(), focal["position_y"].to_numpy()], axis=-1)  # [110, 2]
    s = window_recording(rec, ARGOVERSE2, WindowParams())
    assert len(s) == 1 and s.agent_type[0][0] == AgentType.CAR
    assert s.hist_mask[0].all() and s.fut_mask[0].all()
    np.testing.assert_allclose(s.origin[0][0], xy[49], atol=1e-9)
    np.testing.assert_allclose(s.fut[0][0] + xy[49], xy[50:], atol=1e-4)
    assert av2_map_path(path).is_file()


def test_av2_type_mapping_covers_every_object_type() -> None:
    assert set(AV2_TYPE_MAP) == set(AV2_OBJECT_TYPES.values())
    expect = {
        "vehicle": AgentType.CAR,
        "bus": AgentType.TRUCK,
        "pedestrian": AgentType.PEDESTRIAN,
        "cyclist": AgentType.CYCLIST,
        "motorcyclist": AgentType.CYCLIST,
        "static": AgentType.OTHER,
        "background": AgentType.OTHER,
        "construction": AgentType.OTHER,
        "riderless_bicycle": AgentType.OTHER,
        "unknown": AgentType.OTHER,
    }
    assert {name: AV2_TYPE_MAP[code] for name, code in AV2_OBJECT_TYPES.items()} == expect
    assert ARGOVERSE2.type_map == AV2_TYPE_MAP
    assert (ARGOVERSE2.hist_steps, ARGOVERSE2.fut_steps, ARGOVERSE2.window) == (50, 60, "fixed")


def _av2_table(n_steps: int = 110, focal_steps: int = 110) -> pa.Table:
    rows: dict[str, list] = {k: [] for k in ("observed", "track_id", "object_type", "object_category", "timestep")}
    rows |= {k: [] for k in ("position_x", "position_y", "focal_track_id", "scenario_id", "city", "start_timestamp")}
    for k in range(n_steps):
        for tid, typ, cat in (("7", "vehicle", 3), ("AV", "vehicle", 1), ("9", "pedestrian", 1)):
            if tid == "7" and k >= focal_steps:
                continue
            rows["observed"].append(k < 50)
            rows["track_id"].append(tid)
            rows["object_type"].append(typ)
            rows["object_category"].append(cat)
            rows["timestep"].append(k)
            rows["position_x"].append(float(k))
            rows["position_y"].append(1.0 if tid == "9" else 0.0)
            rows["focal_track_id"].append("7")
            rows["scenario_id"].append("abc")
            rows["city"].append("miami")
            rows["start_timestamp"].append(1.5e18)
    return pa.table(rows)


def _set(table: pa.Table, name: str, row: int, value: object, typ: pa.DataType | None = None) -> pa.Table:
    col = table[name].to_pylist()
    col[row] = value
    return table.set_column(table.schema.get_field_index(name), name, pa.array(col, type=typ or table[name].type))


def test_av2_fixture_and_skip(tmp_path: Path) -> None:
    p = tmp_path / "scenario_abc.parquet"
    pq.write_table(_av2_table(), p)
    rec, info = read_av2_scenario(p)
    assert info.target_id == "7" and info.t_origin == pytest.approx(1.5e9) and info.map_id is None
    assert len(window_recording(rec, ARGOVERSE2, WindowParams())) == 1
    pq.write_table(_av2_table(focal_steps=49), p)
    with pytest.raises(SkipRecording, match="49 of the first 50"):
        read_av2_scenario(p)
    t = _av2_table()
    pq.write_table(t.filter(pa.compute.not_equal(t["track_id"], "7")), p)
    with pytest.raises(SkipRecording, match="no rows"):
        read_av2_scenario(p)


@pytest.mark.parametrize(
    ("case", "row", "field", "message"),
    [
        ("missing column", None, "position_y", "missing column"),
        ("wrong type", None, "position_x", "floating"),
        ("NaN", 5, "position_x", "finite"),
        ("null", 5, "track_id", "null"),
        ("duplicate", 5, "track_id", "duplicate"),
        ("unknown type", 5, "object_type", "unknown value"),
        ("two scenarios", 5, "scenario_id", "differs"),
        ("timestep past the scenario", 5, "timestep", "timestep 5000 is past the scenario's 110 steps"),
        ("map_id not an integer", 1, "map_id", 'expected an integer, got "abc"'),
        ("empty", None, None, "no rows"),
        ("not parquet", None, None, "not a readable parquet"),
    ],
)
def test_av2_bad_input_names_file_row_and_field(
    tmp_path: Path, case: str, row: int | None, field: str | None, message: str
) -> None:
    t = _av2_table()
    r = row - 1 if row else 0
    if case == "missing column":
        t = t.drop_columns(["position_y"])
    elif case == "wrong type":
        t = t.set_column(
            t.schema.get_field_index("position_x"),
            "position_x",
            pa.array([str(v) for v in t["position_x"].to_pylist()]),
        )
    elif case == "NaN":
        t = _set(t, "position_x", r, float("nan"))
    elif case == "null":
        t = _set(t, "track_id", r, None)
    elif case == "duplicate":
        t = _set(t, "track_id", r, t["track_id"][r - 1].as_py())  # row 5 duplicates row 4's (timestep, track)
        t = _set(t, "timestep", r, t["timestep"][r - 1].as_py())
    elif case == "unknown type":
        t = _set(t, "object_type", r, "spaceship")
    elif case == "two scenarios":
        t = _set(t, "scenario_id", r, "other")
    elif case == "timestep past the scenario":  # a damaged timestep would make the windowing's grid that long
        t = _set(t, "timestep", r, 5000)
    elif case == "map_id not an integer":
        t = t.append_column("map_id", pa.array(["abc"] * t.num_rows))
    elif case == "empty":
        t = t.slice(0, 0)
    p = tmp_path / "scenario_abc.parquet"
    pq.write_table(t, p)
    if case == "not parquet":
        p.write_text("TIMESTAMP,TRACK_ID\n1,2\n")
    with pytest.raises(InputError, match=message) as exc:
        read_av2_scenario(p)
    err = exc.value
    assert err.path == p and err.line == row and err.field == field


def test_prepared_samples_keep_the_split_rules_numeric_order(tmp_path: Path) -> None:
    """Each split's shards hold its sequences in the split rule's numeric order (2 before 10), as before archives
    were accepted, so seeded runs on a prepared directory do not move."""
    from ust_bench.data.datamodule import PointSetDataModule
    from ust_bench.datasets import DATASETS

    raw = tmp_path / "raw"
    raw.mkdir()
    for seq in (1, 2, 3, 10, 11, 20, 100):
        _write(raw, _fixture_rows(), name=f"{seq}.csv")
    dm = PointSetDataModule(DATASETS["argoverse"], raw=raw, cache_root=tmp_path / "cache", workers=2)
    directory, manifest, _ = dm.run_prepare()
    for split, files in dm.splits().items():
        names = pq.read_table(directory / split, columns=["recording"]).column("recording").to_pylist()
        assert names == [p.stem for p in files] and names == sorted(names, key=int)
    assert manifest["splits"]["train"]["samples"] + manifest["splits"]["val"]["samples"] == 7


def test_batch_reading_prepares_the_same_shards_as_one_by_one(tmp_path: Path) -> None:
    """``prepare`` with the reader's ``read_many`` (one parse per pool task) writes the bytes that reading each real
    sequence alone writes, with one process and with two."""
    import dataclasses

    from ust_bench.data.datamodule import PointSetDataModule
    from ust_bench.datasets import DATASETS

    entry = DATASETS["argoverse"]
    assert entry.reader.read_many is not None
    alone = dataclasses.replace(entry, reader=dataclasses.replace(entry.reader, read_many=None))
    raw = _require(AV1_DIR)
    shards = {}
    for name, e, workers in (("alone", alone, 1), ("many", entry, 1), ("many2", entry, 2)):
        directory, _, _ = PointSetDataModule(e, raw=raw, cache_root=tmp_path / name, workers=workers).run_prepare()
        shards[name] = {p.relative_to(directory): p.read_bytes() for p in sorted(directory.rglob("*.parquet"))}
    assert len(shards["alone"]) >= 2
    assert shards["many"] == shards["alone"] == shards["many2"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_timestamp_ranks_equal_np_unique(seed: int) -> None:
    from ust_bench.datasets.argoverse.av1 import timestamp_ranks

    rng = np.random.default_rng(seed)
    ts = np.repeat(np.cumsum(rng.uniform(0.05, 0.15, 50)), rng.integers(1, 5, 50))  # sorted, with repeats
    for values in (ts, rng.permutation(ts), ts[:1]):
        uniq, rank = timestamp_ranks(values)
        ref_u, ref_r = np.unique(values, return_inverse=True)
        np.testing.assert_array_equal(uniq, ref_u)
        np.testing.assert_array_equal(rank, ref_r.reshape(-1))
        assert rank.dtype == np.int64


def test_train_full_tracks_adds_fully_observed_targets_to_the_train_split_only(tmp_path: Path) -> None:
    """--train-full-tracks: every other track observed at all 50 steps becomes a training target; validation keeps
    the AGENT alone, and the cache key tells the two preparations apart."""
    from ust_bench.data.datamodule import PointSetDataModule
    from ust_bench.datasets import DATASETS
    from ust_bench.datasets.argoverse.synthetic import write_argoverse

    csv_dir, _ = write_argoverse(tmp_path / "av", n_sequences=10, seed=4)
    plain = PointSetDataModule(DATASETS["argoverse"], raw=csv_dir, cache_root=tmp_path / "c", workers=1)
    full = PointSetDataModule(
        DATASETS["argoverse"], raw=csv_dir, cache_root=tmp_path / "c", workers=1, train_full_tracks=True
    )
    d0, m0, _ = plain.run_prepare()
    d1, m1, _ = full.run_prepare()
    assert d0 != d1
    assert m0["splits"]["train"]["samples"] == len(plain.splits()["train"])  # the AGENT of each sequence
    assert m1["splits"]["train"]["samples"] > m0["splits"]["train"]["samples"]
    assert m1["splits"]["val"]["samples"] == m0["splits"]["val"]["samples"] == len(plain.splits()["val"])
    t = pq.read_table(d1 / "train", columns=["recording", "fut_mask", "hist_mask"])
    fut = np.asarray(t.column("fut_mask").combine_chunks().flatten()).reshape(t.num_rows, -1)
    hist = np.asarray(t.column("hist_mask").combine_chunks().flatten()).reshape(t.num_rows, -1)
    partial = ~(fut.all(axis=1) & hist.all(axis=1))  # [N] only an AGENT may miss a step of its window
    assert partial.sum() <= len(full.splits()["train"])
    assert pq.read_table(d1 / "val").equals(pq.read_table(d0 / "val"))
