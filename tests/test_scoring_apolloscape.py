"""The ApolloScape leaderboard scorer (datasets/apolloscape/leaderboard.py), official ``evaluation.py`` semantics."""

from __future__ import annotations

import math
import random
from itertools import groupby
from pathlib import Path

import numpy as np
import pytest

from ust_bench.datasets.apolloscape.leaderboard import (
    MISS_ERROR,
    read_apolloscape_rows,
    read_considered,
    score_apolloscape,
    write_apolloscape_result,
    write_considered,
)
from ust_bench.errors import InputError

# Outputs of the official evaluation.py (Python 3, with its one-line ``list(map(...))`` fix) on its own
# example files; issue 2 requires these pinned.
GOLDEN = {
    "wsade": 27.380131211732905,
    "wsfde": 8.608886278755866,
    "ade": {"vehicle": 29.21247044924983, "pedestrian": 26.711542721472274, "bicycle": 27.4770106519501},
    "fde": {"vehicle": 16.68349430637448, "pedestrian": 4.1972345621634926, "bicycle": 12.899051688300654},
}


# ---------------------------------------------------------------------------------------------------------------
# An independent reference: plain Python, dicts and loops, no numpy.
# ---------------------------------------------------------------------------------------------------------------


def _ref_frames(path: Path) -> list[dict[int, tuple[int, float, float]]]:
    """Frames (contiguous runs of one frame id) as {object id: (type, x, y)}, the first row of an id winning."""
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    frames = []
    for _, group in groupby(rows, key=lambda r: float(r[0])):
        objects: dict[int, tuple[int, float, float]] = {}
        for r in group:
            objects.setdefault(int(float(r[1])), (int(float(r[2])), float(r[3]), float(r[4])))
        frames.append(objects)
    return frames


def _ref_rows_per_frame(path: Path) -> list[list[tuple[int, int, float, float]]]:
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    return [
        [(int(float(r[1])), int(float(r[2])), float(r[3]), float(r[4])) for r in group]
        for _, group in groupby(rows, key=lambda r: float(r[0]))
    ]


def reference_score(result: Path, gt: Path, considered: Path) -> dict:
    res_frames = _ref_frames(result)
    gt_frames = _ref_rows_per_frame(gt)
    lines = [line.split() for line in considered.read_text().splitlines() if line.strip()]
    class_of = {1: "vehicle", 2: "vehicle", 3: "pedestrian", 4: "bicycle"}
    weights = {"vehicle": 0.2, "pedestrian": 0.58, "bicycle": 0.22}
    errs: dict[str, list[float]] = {c: [] for c in weights}
    finals: dict[str, list[float]] = {c: [] for c in weights}
    for seq, line in enumerate(lines):
        wanted = {int(v) for v in line}
        for step in range(6):
            frame = seq * 6 + step
            for oid, otype, x, y in gt_frames[frame]:
                if oid not in wanted or otype == 5:
                    continue
                hit = res_frames[frame].get(oid)
                e = 100.0 if hit is None else math.hypot(x - hit[1], y - hit[2])
                errs[class_of[otype]].append(e)
                if step == 5:
                    finals[class_of[otype]].append(e)
    ade = {c: math.fsum(v) / len(v) for c, v in errs.items()}
    fde = {c: math.fsum(v) / len(v) for c, v in finals.items()}
    return {
        "wsade": sum(weights[c] * ade[c] for c in weights),
        "wsfde": sum(weights[c] * fde[c] for c in weights),
        "ade": ade,
        "fde": fde,
    }


def _assert_scores_close(got: dict, want: dict, tol: float) -> None:
    assert set(got) == {"wsade", "wsfde", "ade", "fde"}
    for key in ("wsade", "wsfde"):
        assert got[key] == pytest.approx(want[key], abs=tol, rel=0, nan_ok=True), key
    for key in ("ade", "fde"):
        assert set(got[key]) == {"vehicle", "pedestrian", "bicycle"}
        for c in got[key]:
            assert got[key][c] == pytest.approx(want[key][c], abs=tol, rel=0, nan_ok=True), (key, c)


# ---------------------------------------------------------------------------------------------------------------
# Golden and reference comparisons
# ---------------------------------------------------------------------------------------------------------------


def test_golden_official_example_files(apollo_eval: Path) -> None:
    got = score_apolloscape(
        apollo_eval / "prediction_result.txt",
        apollo_eval / "prediction_gt.txt",
        apollo_eval / "considered_objects.txt",
    )
    _assert_scores_close(got, GOLDEN, 1e-9)
    assert all(isinstance(got[k], float) for k in ("wsade", "wsfde"))


def _read_lines(path: Path) -> list[list[str]]:
    return [line.split() for line in path.read_text().splitlines() if line.strip()]


def _perturb(rows: list[list[str]], kind: str, rng: random.Random) -> list[list[str]]:
    """A perturbed copy of result rows; frames keep their order and never become empty."""
    frames = [list(g) for _, g in groupby(rows, key=lambda r: r[0])]
    out: list[list[str]] = []
    next_id = 10_000_000
    for frame in frames:
        frame = [list(r) for r in frame]
        if kind in ("noise", "all"):
            for r in frame:
                r[3] = repr(float(r[3]) + rng.gauss(0.0, 2.0))
                r[4] = repr(float(r[4]) + rng.gauss(0.0, 2.0))
        if kind in ("drop", "all"):
            kept = [r for r in frame if rng.random() > 0.15]
            frame = kept or frame[:1]
        if kind in ("extra", "all"):
            for _ in range(rng.randint(0, 3)):
                # Objects the ground truth does not hold: the scorer must ignore them.
                frame.append([frame[0][0], str(next_id), str(rng.randint(1, 5)), "1.0", "2.0"])
                next_id += 1
        if kind in ("shuffle", "all"):
            rng.shuffle(frame)
        out.extend(frame)
    return out


@pytest.mark.parametrize("kind", ["noise", "drop", "extra", "shuffle", "all"])
def test_matches_reference_on_perturbed_results(apollo_eval: Path, tmp_path: Path, kind: str) -> None:
    rng = random.Random(kind)  # str seeds are deterministic across runs
    rows = _perturb(_read_lines(apollo_eval / "prediction_result.txt"), kind, rng)
    result = tmp_path / "result.txt"
    result.write_text("".join(" ".join(r) + "\n" for r in rows))
    gt, considered = apollo_eval / "prediction_gt.txt", apollo_eval / "considered_objects.txt"
    got = score_apolloscape(result, gt, considered)
    _assert_scores_close(got, reference_score(result, gt, considered), 1e-9)
    if kind == "drop":
        assert got["wsade"] > GOLDEN["wsade"]  # dropped objects cost 100 m each
    if kind in ("noise", "all"):
        assert abs(got["wsade"] - GOLDEN["wsade"]) > 1e-3


def test_reference_reproduces_golden(apollo_eval: Path) -> None:
    """The reference itself agrees with the official numbers, so the perturbation tests mean something."""
    got = reference_score(
        apollo_eval / "prediction_result.txt",
        apollo_eval / "prediction_gt.txt",
        apollo_eval / "considered_objects.txt",
    )
    _assert_scores_close(got, GOLDEN, 1e-9)


def _write(path: Path, rows: list[tuple]) -> Path:
    path.write_text("".join(" ".join(str(v) for v in r) + "\n" for r in rows))
    return path


def _tiny_case(tmp_path: Path) -> tuple[Path, Path, Path]:
    """One 6-frame sequence, hand-checkable.

    gt: vehicle 1 (type 2) and pedestrian 2 in all frames, bicycle 3 in frames 0-4 only, type-5 object 4 and
    unconsidered vehicle 5 everywhere. result (frame ids 0-5, gt ids 100-105: matched by position):
    vehicle 1 off by (3, 4) = 5 m, pedestrian 2 exact but missing in frame 2 (100 m), bicycle 3 off by 1 m,
    object 4 and 5 absent (ignored), and an extra object 9.
    """
    gt, res = [], []
    for f in range(6):
        gt += [(100 + f, 1, 2, 10.0, 10.0), (100 + f, 2, 3, 0.0, f * 1.0)]
        if f < 5:
            gt.append((100 + f, 3, 4, 5.0, 5.0))
        gt += [(100 + f, 4, 5, 1.0, 1.0), (100 + f, 5, 1, 7.0, 7.0)]
        res += [(f, 9, 1, 0.0, 0.0), (f, 3, 4, 6.0, 5.0), (f, 1, 1, 13.0, 14.0)]
        if f != 2:
            res.append((f, 2, 3, 0.0, f * 1.0))
    cons = tmp_path / "considered.txt"
    cons.write_text("1 2 3 4\n")
    return _write(tmp_path / "res.txt", res), _write(tmp_path / "gt.txt", gt), cons


def test_hand_checked_case(tmp_path: Path) -> None:
    got = score_apolloscape(*_tiny_case(tmp_path))
    assert got["ade"] == {"vehicle": 5.0, "pedestrian": pytest.approx(MISS_ERROR / 6), "bicycle": 1.0}
    # The bicycle is absent from the 6th gt frame, so it has no final error at all.
    assert got["fde"]["vehicle"] == 5.0 and got["fde"]["pedestrian"] == 0.0
    assert math.isnan(got["fde"]["bicycle"]) and math.isnan(got["wsfde"])
    assert got["wsade"] == pytest.approx(0.2 * 5.0 + 0.58 * 100 / 6 + 0.22 * 1.0)


def test_frames_match_by_position_not_id(tmp_path: Path) -> None:
    res, gt, cons = _tiny_case(tmp_path)
    base = score_apolloscape(res, gt, cons)
    # Renumber the result frames to ids that collide with nothing in gt; the score must not move.
    rows = _read_lines(res)
    renumbered = tmp_path / "renumbered.txt"
    renumbered.write_text("".join(" ".join([str(int(r[0]) * 7 + 500), *r[1:]]) + "\n" for r in rows))
    _assert_scores_close(score_apolloscape(renumbered, gt, cons), base, 0.0)


def test_blocks_use_their_own_considered_line(tmp_path: Path) -> None:
    """Object 1 is considered only in the second sequence; its 100 m misses in the first must not count."""
    gt = tmp_path / "gt.txt"
    gt.write_text("".join(line + "\n" for f in range(12) for line in (f"{f} 1 1 0.0 0.0", f"{f} 2 3 0.0 0.0")))
    res = _write(tmp_path / "res.txt", [(f, 2 if f < 6 else 1, 3, 0.0, 0.0) for f in range(12)])
    cons = tmp_path / "cons.txt"
    cons.write_text("2\n1\n")
    got = score_apolloscape(res, gt, cons)
    assert got["ade"]["vehicle"] == 0.0  # object 1 scored only in frames 6-11, where it is present
    assert got["ade"]["pedestrian"] == 0.0  # object 2 scored only in frames 0-5
    assert math.isnan(got["ade"]["bicycle"]) and math.isnan(got["wsade"])


# ---------------------------------------------------------------------------------------------------------------
# Writers
# ---------------------------------------------------------------------------------------------------------------


def test_writer_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    rows = [
        (f // 3, 1000 + f % 3, 1 + f % 5, float(x), float(y)) for f, (x, y) in enumerate(rng.normal(size=(36, 2)) * 300)
    ]
    path = tmp_path / "sub" / "result.txt"
    write_apolloscape_result(path, rows)
    np.testing.assert_array_equal(read_apolloscape_rows(path), np.array(rows, dtype=np.float64))
    write_apolloscape_result(tmp_path / "from_array.txt", np.array(rows))
    assert (tmp_path / "from_array.txt").read_text() == path.read_text()
    assert sorted(p.name for p in path.parent.iterdir()) == ["result.txt"]  # no temporary file left behind


def test_writer_scores_like_the_original(apollo_eval: Path, tmp_path: Path) -> None:
    rows = read_apolloscape_rows(apollo_eval / "prediction_result.txt")
    out = tmp_path / "rewritten.txt"
    write_apolloscape_result(out, rows)
    cons = tmp_path / "considered.txt"
    write_considered(cons, [ids.tolist() for ids in read_considered(apollo_eval / "considered_objects.txt")])
    got = score_apolloscape(out, apollo_eval / "prediction_gt.txt", cons)
    _assert_scores_close(got, GOLDEN, 1e-9)


@pytest.mark.parametrize(
    "bad_row",
    [(0, 1, 1, 0.0), (0, 1.5, 1, 0.0, 0.0), (0, 1, 7, 0.0, 0.0), (0, 1, 1, math.nan, 0.0), (0, 1, 1, 0.0, math.inf)],
)
def test_writer_rejects_bad_rows_and_keeps_old_file(tmp_path: Path, bad_row: tuple) -> None:
    path = tmp_path / "result.txt"
    path.write_text("old\n")
    with pytest.raises(ValueError, match="row 1"):
        write_apolloscape_result(path, [(0, 1, 1, 0.0, 0.0), bad_row])
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["result.txt"]


def test_write_considered_round_trip_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "considered.txt"
    write_considered(path, [[3, 1, 2], [7]])
    assert path.read_text() == "3 1 2\n7\n"
    assert [ids.tolist() for ids in read_considered(path)] == [[3, 1, 2], [7]]
    with pytest.raises(ValueError, match="sequence 1: no considered"):
        write_considered(path, [[1], []])
    with pytest.raises(ValueError, match="integer"):
        write_considered(path, [[1.5]])
    assert path.read_text() == "3 1 2\n7\n"


# ---------------------------------------------------------------------------------------------------------------
# Bad input: each case names file, line and field
# ---------------------------------------------------------------------------------------------------------------

_GOOD = "0 1 1 0.0 0.0\n0 2 3 1.0 1.0\n"


@pytest.mark.parametrize(
    ("text", "line", "field", "match"),
    [
        ("0 1 1 0.0\n", 1, None, "expected 5 columns"),
        (_GOOD + "1 1 1 0 0 0 1 1 1 0\n", 3, None, "got 10"),
        (_GOOD + "1 1 abc 0.0 0.0\n", 3, "object_type", "not a number"),
        (_GOOD + "1 1 1 0.0 zz\n", 3, "y", "not a number"),
        (_GOOD + "1 1 1 nan 0.0\n", 3, "x", "finite"),
        (_GOOD + "1 1 1 0.0 -inf\n", 3, "y", "finite"),
        (_GOOD + "1.5 1 1 0.0 0.0\n", 3, "frame_id", "integer"),
        (_GOOD + "1 1.25 1 0.0 0.0\n", 3, "object_id", "integer"),
        (_GOOD + "1 1 6 0.0 0.0\n", 3, "object_type", "one of"),
        (_GOOD + "1 1 0 0.0 0.0\n", 3, "object_type", "one of"),
        (_GOOD + "0 1 4 3.0 3.0\n", 3, "object_id", "twice"),
        ("", None, None, "empty"),
        ("\n  \n", None, None, "empty"),
    ],
)
def test_rows_reader_rejects(tmp_path: Path, text: str, line: int | None, field: str | None, match: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_apolloscape_rows(path)
    err = info.value
    assert isinstance(err, ValueError)
    assert (err.path, err.line, err.field) == (path, line, field)
    assert str(path) in str(err)


def test_duplicate_across_frames_is_fine_and_blank_lines_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "ok.txt"
    path.write_text("0 1 1 0.0 0.0\n\n1 1 1 0.5 0.0\n")
    assert read_apolloscape_rows(path).shape == (2, 5)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file") as info:
        read_apolloscape_rows(tmp_path / "nope.txt")
    assert info.value.line is None
    with pytest.raises(InputError, match="no such file"):
        read_considered(tmp_path / "missing_dir" / "considered.txt")
    with pytest.raises(InputError, match="not a regular file"):
        read_apolloscape_rows(tmp_path)


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [("1 2\n\n3\n", 2, "blank line"), ("1 2\n3 x\n", 2, "not an integer"), ("1 2.0\n", 1, "not an integer")],
)
def test_considered_reader_rejects(tmp_path: Path, text: str, line: int, match: str) -> None:
    path = tmp_path / "considered.txt"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_considered(path)
    assert (info.value.path, info.value.line, info.value.field) == (path, line, "object_id")


def test_considered_reader_tolerates_trailing_spaces_and_newlines(tmp_path: Path) -> None:
    path = tmp_path / "considered.txt"
    path.write_text("1 2 \n3 \n\n")
    assert [ids.tolist() for ids in read_considered(path)] == [[1, 2], [3]]
    path.write_text("\n\n")
    with pytest.raises(InputError, match="empty"):
        read_considered(path)


def _frames(n: int) -> list[tuple]:
    return [(f, 1, 1, 0.0, 0.0) for f in range(n)]


def test_score_rejects_frame_count_mismatch(tmp_path: Path) -> None:
    gt = _write(tmp_path / "gt.txt", _frames(12))
    res = _write(tmp_path / "res.txt", _frames(11))
    cons = tmp_path / "c.txt"
    cons.write_text("1\n1\n")
    with pytest.raises(InputError, match="11 frames, but the ground truth") as info:
        score_apolloscape(res, gt, cons)
    assert info.value.path == res and info.value.field == "frame_id"


def test_score_rejects_partial_block(tmp_path: Path) -> None:
    gt = _write(tmp_path / "gt.txt", _frames(8))
    res = _write(tmp_path / "res.txt", _frames(8))
    cons = tmp_path / "c.txt"
    cons.write_text("1\n")
    with pytest.raises(InputError, match="not a whole number") as info:
        score_apolloscape(res, gt, cons)
    assert info.value.path == gt


@pytest.mark.parametrize("n_lines", [1, 3])
def test_score_rejects_considered_line_count(tmp_path: Path, n_lines: int) -> None:
    gt = _write(tmp_path / "gt.txt", _frames(12))
    res = _write(tmp_path / "res.txt", _frames(12))
    cons = tmp_path / "c.txt"
    cons.write_text("1\n" * n_lines)
    with pytest.raises(InputError, match=f"{n_lines} lines, but the files hold 2 sequences") as info:
        score_apolloscape(res, gt, cons)
    assert info.value.path == cons


def test_score_names_the_bad_file(tmp_path: Path) -> None:
    gt = _write(tmp_path / "gt.txt", _frames(6))
    res = tmp_path / "res.txt"
    res.write_text("0 1 1 0.0 0.0\n1 1 1 0.0\n")
    cons = tmp_path / "c.txt"
    cons.write_text("1\n")
    with pytest.raises(InputError) as info:
        score_apolloscape(res, gt, cons)
    assert (info.value.path, info.value.line) == (res, 2)
    assert str(info.value).startswith(f"{res}:2: ")
