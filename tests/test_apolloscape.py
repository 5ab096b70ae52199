"""The ApolloScape reader and split (``datasets/apolloscape/reader.py``; format of ApolloScapeAuto/dataset-api
``trajectory_prediction/readme.md``), on hand-written raw fixtures and on the real files in ``../shared/data``.

The real-data sample counts are pinned to an independent pre-project prototype's (same split,
same windows, same targets): train 27,284 (vehicle 15,567, pedestrian 6,723, bicycle 4,994), val 5,712
(3,019 / 1,703 / 990).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ust_bench.data.shards import MANIFEST, ROW_GROUP, prepare, read_split
from ust_bench.data.spec import AgentType
from ust_bench.data.windows import WindowParams, window_recording
from ust_bench.datasets.apolloscape import reader as apolloscape
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE, METRIC_CLASSES
from ust_bench.errors import InputError

GOOD = [
    "10 1 1 1.0 2.0 0.5 4.0 2.0 1.5 0.1",
    "10 2 3 3.0 4.0 0.5 0.5 0.5 1.7 0.0",
    "11 1 1 1.5 2.5 0.5 4.0 2.0 1.5 0.1",
]


def write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + ("\n" if lines else ""))
    return path


def test_parse_ten_and_five_columns(tmp_path: Path) -> None:
    rows = apolloscape.parse_file(write(tmp_path / "a.txt", GOOD))
    np.testing.assert_array_equal(rows, [[10, 1, 1, 1.0, 2.0], [10, 2, 3, 3.0, 4.0], [11, 1, 1, 1.5, 2.5]])
    five = apolloscape.parse_file(write(tmp_path / "b.txt", [" ".join(ln.split()[:5]) for ln in GOOD]))
    np.testing.assert_array_equal(five, rows)
    blank = apolloscape.parse_file(write(tmp_path / "c.txt", [GOOD[0], "", "   ", GOOD[1]]))  # blank lines skipped
    assert blank.shape == (2, 5)
    (rec,) = apolloscape.read_train_file(tmp_path / "a.txt")
    assert rec.name == "a" and rec.source == tmp_path / "a.txt"
    np.testing.assert_array_equal(rec.step, [10, 10, 11])
    np.testing.assert_allclose(rec.t, [5.0, 5.0, 5.5])  # frame id x 0.5 s
    np.testing.assert_array_equal(rec.raw_type, [1, 3, 1])


#: (name, lines, expected line, expected field, a word of the message); line/field None where nothing narrower
#: than the file is at fault.
BAD: list[tuple[str, list[str], int | None, str | None, str]] = [
    ("columns_first_line", ["10 1 1 1.0 2.0 0.5 4.0"], 1, None, "columns"),
    ("columns_later_line", [*GOOD[:2], "11 1 1 1.5 2.5 0.5 4.0 2.0 1.5"], 3, None, "columns"),
    ("non_numeric", [GOOD[0], "10 2 3 abc 4.0 0.5 0.5 0.5 1.7 0.0"], 2, "position_x", "not a number"),
    ("nan", [*GOOD[:2], "11 1 1 1.5 nan 0.5 4.0 2.0 1.5 0.1"], 3, "position_y", "not finite"),
    ("inf", [GOOD[0], "10 2 3 3.0 4.0 inf 0.5 0.5 1.7 0.0"], 2, "position_z", "not finite"),
    ("neg_inf", ["10 1 1 -inf 2.0 0.5 4.0 2.0 1.5 0.1"], 1, "position_x", "not finite"),
    ("unknown_type", [GOOD[0], "10 2 7 3.0 4.0 0.5 0.5 0.5 1.7 0.0"], 2, "object_type", "unknown type code 7"),
    ("type_zero", [GOOD[0], GOOD[1], "11 2 0 3.0 4.0 0.5 0.5 0.5 1.7 0.0"], 3, "object_type", "unknown type code 0"),
    ("fractional_frame", ["10.5 1 1 1.0 2.0 0.5 4.0 2.0 1.5 0.1"], 1, "frame_id", "integer, got 10.5"),
    ("negative_frame", [GOOD[0], "-3 1 1 1.0 2.0 0.5 4.0 2.0 1.5 0.1"], 2, "frame_id", "id from 0"),
    ("huge_object_id", [GOOD[0], "10 1e34 1 1.0 2.0 0.5 4.0 2.0 1.5 0.1"], 2, "object_id", "got 1e+34"),
    # a damaged frame id far from the others ("206" -> "2e6") would make the windowing's grid two million frames long
    ("far_frame", [*GOOD, "2e6 1 1 1.0 2.0 0.5 4.0 2.0 1.5 0.1"], 4, "frame_id", "frame_id 2000000.0 makes one"),
    ("empty", [], None, None, "empty"),
    ("blank_only", ["", "  "], None, None, "empty"),
    ("duplicate", [*GOOD, "10 1 1 9.0 9.0 0.5 4.0 2.0 1.5 0.1"], 4, "object_id", "duplicate"),
]


@pytest.mark.parametrize("lines,line,field,word", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_names_file_line_field(
    tmp_path: Path, lines: list[str], line: int | None, field: str | None, word: str
) -> None:
    path = write(tmp_path / "result_0000_1_frame.txt", lines)
    with pytest.raises(InputError) as info:
        apolloscape.read(path)
    err = info.value
    assert err.path == path and err.line == line and err.field == field
    assert word in err.message
    text = str(err)
    assert text.startswith(str(path) + (f":{line}" if line else ""))
    if field:
        assert f"[{field}]" in text


def test_messages_show_values_without_python_reprs(tmp_path: Path) -> None:
    """Values are shown as the file has them: a number plainly, a token in double quotes, junk escaped and cut."""
    junk = "1.0\x1b" + "\xe9" * 60
    for bad, shown in (("211.5", "got 211.5"), (junk, '"1.0\\u001b' + "\xe9" * 36 + '\u2026"')):
        path = write(tmp_path / "r.txt", [f"{bad} 1 1 1.0 2.0 0.5 4.0 2.0 1.5 0.1"])
        with pytest.raises(InputError) as info:
            apolloscape.parse_file(path)
        text = str(info.value)
        assert shown in text and "np." not in text and "'" not in text and len(text.splitlines()) == 1, text


def test_a_test_sequence_spanning_too_many_frames_is_refused(tmp_path: Path) -> None:
    rows = [f"{f} 1 1 {f}.0 2.0 0.5 4.0 2.0 1.5 0.1" for f in (200, 201, 202, 203, 204)] + [
        "99999 1 1 9.0 2.0 0.5 4.0 2.0 1.5 0.1"  # frame 205, damaged: the sequence would span 99,800 frames
    ]
    path = write(tmp_path / "prediction_test.txt", rows)
    with pytest.raises(InputError, match="more than 10,000") as info:
        apolloscape.read(path)
    assert info.value.line == 6 and info.value.field == "frame_id"


def test_duplicate_names_both_lines(tmp_path: Path) -> None:
    path = write(tmp_path / "d.txt", [*GOOD, "10 1 1 9.0 9.0 0.5 4.0 2.0 1.5 0.1"])
    with pytest.raises(InputError, match=r"\(10, 1\), first on line 1"):
        apolloscape.parse_file(path)


def test_missing_directory_and_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such directory") as info:
        apolloscape.discover(tmp_path / "nope")
    assert info.value.path == tmp_path / "nope"
    with pytest.raises(InputError, match="no such file"):
        apolloscape.discover([tmp_path / "missing.txt"])
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(InputError, match=r"no ApolloScape files \(\*\.txt\)"):
        apolloscape.discover(tmp_path / "empty_dir")
    with pytest.raises(InputError, match="no such file"):
        apolloscape.parse_file(tmp_path / "missing.txt")


def test_discover_dir_file_and_list(tmp_path: Path) -> None:
    for name in ("b.txt", "a.txt", "sub/c.txt"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        write(tmp_path / name, GOOD)
    (tmp_path / "notes.md").write_text("x")
    assert apolloscape.discover(tmp_path) == [tmp_path / "a.txt", tmp_path / "b.txt", tmp_path / "sub" / "c.txt"]
    assert apolloscape.discover(tmp_path / "b.txt") == [tmp_path / "b.txt"]
    assert apolloscape.discover([tmp_path / "b.txt", tmp_path / "a.txt"]) == [tmp_path / "a.txt", tmp_path / "b.txt"]


def test_split_is_by_whole_file() -> None:
    files = [Path(f"d/result_{i:04d}_1_frame.txt") for i in range(12)][::-1]
    splits = apolloscape.split_files(files + [Path("t/prediction_test.txt")])
    assert [p.name for p in splits["val"]] == [f"result_{i:04d}_1_frame.txt" for i in (2, 7)]
    assert len(splits["train"]) == 10 and not set(splits["train"]) & set(splits["val"])
    assert splits["test"] == [Path("t/prediction_test.txt")]
    assert apolloscape.split_files(files[:1]) == {"train": files[:1], "val": []}  # one file trains


def test_test_file_sequences(tmp_path: Path) -> None:
    # two sequences of 6 frames; ids jump between them, and the second sequence reuses object ids
    lines = [f"{f} 1 1 {f}.0 0.0 0 1 1 1 0" for f in range(0, 6)]
    lines += [f"{f} 1 3 {f}.0 1.0 0 1 1 1 0" for f in range(40, 46)] + ["45 2 5 0.0 0.0 0 1 1 1 0"]
    recs = apolloscape.read(write(tmp_path / "prediction_test.txt", lines))
    assert [r.name for r in recs] == ["prediction_test#0000", "prediction_test#0001"]
    assert [r.anchors.tolist() for r in recs] == [[5], [45]]
    got = [window_recording(r, APOLLOSCAPE, WindowParams(min_future=0)) for r in recs]
    # every object of the last frame is a target, type 5 too (see read_test_file); the first sequence has one
    assert [np.concatenate(g.track_id).tolist() for g in got] == [[1], [1, 2]]
    np.testing.assert_array_equal(np.concatenate(got[1].fut_mask), np.zeros((2, 6), dtype=bool))
    with pytest.raises(InputError, match="not a multiple of 6") as info:
        apolloscape.read(write(tmp_path / "prediction_test_short.txt", lines[:-2]))
    assert info.value.field == "frame_id"


# --- the real data --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_prepared(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict[str, list[Path]]]:
    from conftest import require_data

    raw = require_data("apolloscape", "prediction_train")
    splits = apolloscape.split_files(apolloscape.discover(raw))
    root = tmp_path_factory.mktemp("real_cache")
    directory, manifest, reused = prepare(APOLLOSCAPE, apolloscape.read, splits, root, WindowParams())
    assert not reused
    return directory, manifest, splits


def test_real_train_totals(real_prepared: tuple[Path, dict, dict[str, list[Path]]], apollo_train: Path) -> None:
    _, m, _ = real_prepared
    assert m["totals"] == {"files": 53, "rows": 71_197, "frames": 5_593, "agents": 5_156}
    assert sum(len(p.read_text().splitlines()) for p in apollo_train.glob("*.txt")) == 71_197


def test_real_split_by_whole_file(real_prepared: tuple[Path, dict, dict[str, list[Path]]]) -> None:
    directory, m, splits = real_prepared
    names = sorted(p.name for ps in splits.values() for p in ps)
    assert [p.name for p in splits["val"]] == [n for i, n in enumerate(names) if i % 5 == 2]
    # 11 files, not the "10 of the 53" that an earlier docstring said: indices 2, 7, ..., 52
    assert len(splits["val"]) == 11 and len(splits["train"]) == 42
    recs = {s: set(pq.read_table(directory / s, columns=["recording"]).column(0).to_pylist()) for s in ("train", "val")}
    assert not recs["train"] & recs["val"]
    assert recs["val"] == {p.stem for p in splits["val"]}
    assert {s["path"] for s in m["sources"] if s["split"] == "val"} == {str(p.resolve()) for p in splits["val"]}


def per_class(per_type: dict[str, int]) -> dict[str, int]:
    """Manifest per-type counts pooled into the leaderboard classes."""
    return {
        name: sum(per_type[AgentType(t).name.lower()] for t in types) for name, (types, _) in METRIC_CLASSES.items()
    }


def test_real_sample_counts_match_the_prototype(real_prepared: tuple[Path, dict, dict[str, list[Path]]]) -> None:
    directory, m, _ = real_prepared
    train, val = m["splits"]["train"], m["splits"]["val"]
    assert train["samples"] == 27_284
    assert per_class(train["per_type"]) == {"vehicle": 15_567, "pedestrian": 6_723, "bicycle": 4_994}
    assert val["samples"] == 5_712
    assert per_class(val["per_type"]) == {"vehicle": 3_019, "pedestrian": 1_703, "bicycle": 990}
    assert train["per_type"]["other"] == val["per_type"]["other"] == 0
    for split in ("train", "val"):
        got = read_split(directory / split)
        assert len(got) == m["splits"][split]["samples"]
        assert got.fut_mask.all()  # min_future = 6: every target has the whole 3 s future
        assert got.hist_mask[:, -1].all()  # present in the last observed frame


def test_real_row_groups(real_prepared: tuple[Path, dict, dict[str, list[Path]]]) -> None:
    directory, _, _ = real_prepared
    meta = pq.read_metadata(directory / "train" / "part-00000.parquet")
    sizes = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
    assert sizes[:-1] == [ROW_GROUP] * (len(sizes) - 1) and sum(sizes) == 27_284
    assert (directory / MANIFEST).is_file()


def test_real_test_input_sequences_and_considered_objects(apollo_eval: Path) -> None:
    from conftest import require_data

    path = require_data("apolloscape", "prediction_test", "prediction_test.txt")
    recs = apolloscape.read(path)
    assert len(recs) == 415
    assert sum(len(r) for r in recs) == 29_333
    considered = [ln.split() for ln in (apollo_eval / "considered_objects.txt").read_text().splitlines()]
    assert len(considered) == 415
    for rec, line in zip(recs, considered, strict=True):
        frames = np.unique(rec.step)
        assert len(frames) == 6 and np.all(np.diff(frames) == 1)
        arrays = window_recording(rec, APOLLOSCAPE, WindowParams(min_future=0))
        targets = sorted(np.concatenate(arrays.track_id).tolist()) if len(arrays) else []
        last = rec.step == frames[-1]
        assert all(int(f) == frames[-1] for fs in arrays.frame for f in fs)
        # The shipped considered_objects.txt lists every object of the last observed frame, type 5 included (the
        # evaluator skips type 5 when scoring), and so do our targets: every sequence, including the 5 whose last
        # frame holds only type-5 objects, then gets its 6 frames in a submission.
        ids = sorted(int(x) for x in line)
        assert ids == sorted(rec.track[last].tolist()) == targets


@pytest.mark.parametrize("span", [50, 10**12])
def test_first_duplicate_finds_the_same_pair_on_both_paths(span: int) -> None:
    """Small key ranges are checked by counting, wide ones by sorting; both name the first repeated key's rows."""
    from ust_bench.errors import first_duplicate

    rng = np.random.default_rng(3)
    key = rng.choice(span, size=40, replace=False).astype(np.int64)
    assert first_duplicate(key) is None
    dup = key.copy()
    dup[30] = dup[7]
    assert first_duplicate(dup) == (7, 30)
    assert first_duplicate(key[:1]) is None
