"""ApolloScape trajectory reader (ApolloScapeAuto/dataset-api, ``trajectory_prediction/readme.md``).

Raw format: one observation per line, space-separated, 10 fields
``frame_id object_id object_type position_x position_y position_z object_length object_width object_height
heading``; world metres at 2 Hz; ``position_z`` and the box are ignored (the task is 2-D). Frame ids step by 1
within continuous stretches and can jump: a jump is a run of missing frames, which the generic windowing never
bridges. The test input ``prediction_test.txt`` has the same fields (its readme says 5; the file has 10, and we
accept both), and every 6 consecutive frame ids form one independent sequence.

This module only reads the raw format; windowing, splits and shards are generic. Every function that reads takes a
file or an archive member (:mod:`ust_bench.data.archives`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Final

import numpy as np

from ust_bench.data.archives import ArchiveMember, Source, as_source, read_bytes
from ust_bench.data.files import discover_files, file_level_split
from ust_bench.data.windows import Recording
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE
from ust_bench.errors import InputError, first_duplicate, numeric_rows, one_of, shown

FIELDS: Final[tuple[str, ...]] = (
    "frame_id",
    "object_id",
    "object_type",
    "position_x",
    "position_y",
    "position_z",
    "object_length",
    "object_width",
    "object_height",
    "heading",
)
#: Column counts accepted: the 10-field train/test format and the 5-field leaderboard format.
ACCEPTED_COLUMNS: Final[tuple[int, ...]] = (10, 5)
#: Ids (frame_id, object_id) are integers in [0, MAX_ID]: int32, as the official files' are, so keys built from them
#: never overflow.
MAX_ID: Final[int] = 2**31 - 1
#: Frames one recording may span (first to last id): a training file is about a minute (at most 119 frames in the
#: real set) and a test sequence 6 frames, so 10,000 (83 min at 2 Hz) is generous; a damaged frame id far away would
#: otherwise make the windowing's dense (track, frame) grid that long.
MAX_FRAME_SPAN: Final[int] = 10_000


def parse_file(path: Path | ArchiveMember) -> np.ndarray:
    """Parse and validate one raw file.

    Args:
        path: a 10- or 5-column ApolloScape text file (or archive member).

    Returns:
        [R, 5] float64 array of ``frame_id, object_id, object_type, x, y``, in file order.

    Raises:
        InputError: on an empty file, a wrong column count, a non-numeric/NaN/inf field, an id that is not an
            integer in [0, :data:`MAX_ID`], an unknown type code or a duplicate (frame_id, object_id) row; the message
            names the file, line and field.
    """
    return _parse(path)[0]


def _parse(path: Path | ArchiveMember) -> tuple[np.ndarray, np.ndarray]:
    """:func:`parse_file`'s rows [R, 5] and the 1-based line of each [R]."""
    path = as_source(path)
    text = read_bytes(path).decode("utf-8", errors="replace")
    lines = text.splitlines()
    # keep the original 1-based line numbers of non-blank lines
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip()]
    if not numbered:
        raise InputError(path, None, None, "empty file: no observations")
    ncols = numbered[0][1].split().__len__()
    if ncols not in ACCEPTED_COLUMNS:
        raise InputError(
            path, numbered[0][0], None, f"expected {' or '.join(map(str, ACCEPTED_COLUMNS))} columns, got {ncols}"
        )
    rows: list[tuple[int, list[str]]] = []
    for lineno, ln in numbered:
        parts = ln.split()
        if len(parts) != ncols:
            raise InputError(
                path, lineno, None, f"expected {ncols} columns like line {numbered[0][0]}, got {len(parts)}"
            )
        rows.append((lineno, parts))
    values = numeric_rows(path, rows, FIELDS)  # [R, ncols]
    frame, obj, typ = values[:, 0], values[:, 1], values[:, 2]
    for col, arr in ((0, frame), (1, obj), (2, typ)):
        frac = arr != np.round(arr)
        if frac.any():
            row = int(np.argmax(frac))
            raise InputError(path, numbered[row][0], FIELDS[col], f"expected an integer, got {shown(arr[row])}")
    for col, arr in ((0, frame), (1, obj)):
        out = (arr < 0) | (arr > MAX_ID)
        if out.any():
            row = int(np.argmax(out))
            raise InputError(
                path, numbered[row][0], FIELDS[col], f"expected an id from 0 to {MAX_ID}, got {shown(arr[row])}"
            )
    known = np.isin(typ, np.array(sorted(APOLLOSCAPE.type_map)))
    if not known.all():
        row = int(np.argmin(known))
        raise InputError(
            path,
            numbered[row][0],
            "object_type",
            f"unknown type code {shown(typ[row])}; expected {one_of(sorted(APOLLOSCAPE.type_map))}",
        )
    dup = first_duplicate(frame.astype(np.int64) * (1 << 32) + obj.astype(np.int64))
    if dup is not None:
        first, second = dup
        raise InputError(
            path,
            numbered[second][0],
            "object_id",
            f"duplicate (frame_id, object_id) = ({int(frame[second])}, {int(obj[second])}), first on line "
            f"{numbered[first][0]}",
        )
    return values[:, [0, 1, 2, 3, 4]], np.array([n for n, _ in numbered], dtype=np.int64)


def _check_span(path: Source, rows: np.ndarray, lines: np.ndarray) -> None:
    """Refuse rows [R, 5] of one recording whose frame ids span more than :data:`MAX_FRAME_SPAN` frames, naming the
    line of the id farther from the median (the likely damaged one)."""
    frame = rows[:, 0]
    lo, hi = float(frame.min()), float(frame.max())
    if hi - lo < MAX_FRAME_SPAN:
        return
    mid = float(np.median(frame))
    row = int(np.argmax(frame) if hi - mid >= mid - lo else np.argmin(frame))
    raise InputError(
        path,
        int(lines[row]),
        "frame_id",
        f"frame_id {shown(frame[row])} makes one recording span frames {int(lo)} to {int(hi)}, more than "
        f"{MAX_FRAME_SPAN:,} (a damaged frame id?)",
    )


def _recording(name: str, path: Source, rows: np.ndarray, anchors: np.ndarray | None = None) -> Recording:
    return Recording(
        name=name,
        source=path,
        step=rows[:, 0].astype(np.int64),
        t=rows[:, 0] * APOLLOSCAPE.dt,
        track=rows[:, 1].astype(np.int64),
        raw_type=rows[:, 2].astype(np.int16),
        x=rows[:, 3].copy(),
        y=rows[:, 4].copy(),
        anchors=anchors,
    )


def read_train_file(path: Source) -> list[Recording]:
    """Read one training file (one recording of about a minute) for sliding-window samples.

    Raises:
        InputError: as :func:`parse_file`, or frame ids spanning more than :data:`MAX_FRAME_SPAN` frames.
    """
    path = as_source(path)
    rows, lines = _parse(path)
    _check_span(path, rows, lines)
    return [_recording(path.stem, path, rows)]


def test_sequences(rows: np.ndarray) -> list[np.ndarray]:
    """Split test-format rows into sequences of ``hist_steps`` consecutive distinct frame ids (file order)."""
    return [rows[a:b] for a, b in _sequence_bounds(rows)]


def _sequence_bounds(rows: np.ndarray) -> list[tuple[int, int]]:
    """(first row, end row) of each test sequence of :func:`test_sequences`."""
    frame = rows[:, 0]
    starts = np.flatnonzero(np.r_[True, frame[1:] != frame[:-1]])  # first row of each contiguous frame run
    th = APOLLOSCAPE.hist_steps
    bounds = [int(b) for b in starts[::th]] + [len(rows)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def read_test_file(path: Source) -> list[Recording]:
    """Read ``prediction_test.txt``: every 6 consecutive frames are one sequence, anchored at its last frame.

    Every object of the last frame is a target, type 5 included: the official ``considered_objects.txt`` lists them
    all (the evaluator then skips type 5), and a submission must give each sequence its 6 frames, which a sequence
    whose last frame holds only type-5 objects (5 of the 415 real ones) would otherwise lack.

    Raises:
        InputError: as :func:`parse_file`, when the number of frames is not a multiple of 6, or a sequence's frame
            ids span more than :data:`MAX_FRAME_SPAN` frames.
    """
    path = as_source(path)
    rows, lines = _parse(path)
    seqs = []
    for a, b in _sequence_bounds(rows):
        _check_span(path, rows[a:b], lines[a:b])
        seqs.append(rows[a:b])
    th = APOLLOSCAPE.hist_steps
    n_frames = int(np.count_nonzero(np.r_[True, rows[1:, 0] != rows[:-1, 0]]))
    if n_frames % th:
        raise InputError(path, None, "frame_id", f"{n_frames} frames is not a multiple of {th} (one sequence each)")
    width = max(4, int(math.log10(max(len(seqs), 1))) + 1)
    recs = []
    for i, seq in enumerate(seqs):
        rec = _recording(f"{path.stem}#{i:0{width}d}", path, seq, anchors=np.array([int(seq[-1, 0])]))
        rec.targets = np.unique(seq[seq[:, 0] == seq[-1, 0], 1]).astype(np.int64)
        recs.append(rec)
    return recs


def is_test_file(path: Source) -> bool:
    """The official test input is recognised by name (``prediction_test*.txt``)."""
    return as_source(path).name.startswith("prediction_test")


def discover(raw: Path | list[Path]) -> list[Source]:
    """The raw files under a directory or in an archive (``*.txt``, sorted), or an explicit list of files.

    Raises:
        InputError: for a missing directory or file, or a directory without ``.txt`` files.
    """
    return discover_files(raw, "*.txt", "ApolloScape")


def split_files(files: list[Source]) -> dict[str, list[Source]]:
    """The file-level split (:func:`~ust_bench.data.files.file_level_split`: sorted by name, i % 5 == 2 is
    validation). Test-input files (``prediction_test*``) form their own ``test`` split.
    """
    test = [p for p in files if is_test_file(p)]
    out = file_level_split([p for p in files if not is_test_file(p)])
    if test:
        out["test"] = test
    return out


def read(path: Source) -> list[Recording]:
    """Read any ApolloScape raw file: the test input as fixed sequences, anything else as one recording."""
    return read_test_file(path) if is_test_file(path) else read_train_file(path)
