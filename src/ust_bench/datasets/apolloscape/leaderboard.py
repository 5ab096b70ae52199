"""Leaderboard-file scoring: the ApolloScape trajectory metric exactly as the official evaluator computes it.

Implements the semantics of ApolloScapeAuto/dataset-api ``trajectory_prediction/evaluation.py`` (paper section
IV-A, WSADE/WSFDE), vectorised with numpy and runnable on Python 3 (the official script crashes there):

- Result and ground-truth files have 5 whitespace-separated columns ``frame_id object_id object_type x y``.
  A *frame* is a contiguous run of rows with one frame id, in file order. Result frames are matched to
  ground-truth frames by position in the file, never by frame id.
- Frames are walked in blocks of 6 (one test sequence each); block i scores only the object ids on line i of
  ``considered_objects.txt``.
- For every ground-truth row of a frame whose object id is considered: type 5 is skipped; the error is the
  Euclidean distance to the result row with the same object id in the same (positional) frame; a missing
  object costs 100 m. The class comes from the ground-truth type (vehicle 1+2, pedestrian 3, bicycle 4).
- ADE per class is the mean over every (object, frame) error pooled across all blocks; FDE per class the same
  over the 6th frame of each block only. WSADE = 0.20 ADEv + 0.58 ADEp + 0.22 ADEb, WSFDE likewise.

Where the official script would crash or silently misbehave, we raise ``InputError`` instead: files whose
frame counts differ or are not whole blocks, a considered-objects file with another number of lines than
blocks, malformed rows (column count, non-numeric, NaN/inf, non-integer ids, type codes outside 1-5),
duplicate (frame, object) rows and empty files. Blank lines in the 5-column files are ignored (the official
reader crashes on them). One deliberate difference: the official reader collects the *unique* frame ids first,
so a frame id that recurs non-contiguously (two sequences reusing ids) misaligns its frames; we always use the
contiguous runs, which is what the file format means. Both agree on every file where ids do not recur.
A class with no scored object gives NaN for that class and the weighted sum (the official script divides by
zero).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
from rich.table import Table

from ust_bench.atomic import atomic_write_text
from ust_bench.data.spec import AgentType
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE
from ust_bench.errors import InputError

__all__ = [
    "APOLLO_COLUMNS",
    "BLOCK_FRAMES",
    "MISS_ERROR",
    "read_apolloscape_rows",
    "read_considered",
    "score_apolloscape",
    "write_apolloscape_result",
    "write_considered",
]

#: Columns of the leaderboard result / ground-truth format.
APOLLO_COLUMNS: Final[tuple[str, ...]] = ("frame_id", "object_id", "object_type", "x", "y")
#: Frames per test sequence: the official ``predict_len`` (6 frames = 3 s at 2 Hz).
BLOCK_FRAMES: Final[int] = APOLLOSCAPE.fut_steps
#: Metres charged per frame for a considered object missing from the result (official ``miss_error``).
MISS_ERROR: Final[float] = 100.0
#: Type codes a leaderboard file may hold (dataset-api readme); 5 ("others") is never scored.
_VALID_TYPES: Final[frozenset[int]] = frozenset({1, 2, 3, 4, 5})
_SKIPPED_TYPE: Final[int] = int(AgentType.OTHER)


def _read_text(path: Path) -> str:
    if not path.exists():
        raise InputError(path, None, None, "no such file")
    if not path.is_file():
        raise InputError(path, None, None, "not a regular file")
    try:
        return path.read_text()
    except UnicodeDecodeError as exc:
        raise InputError(path, None, None, f"not a text file ({exc.reason})") from exc


def read_apolloscape_rows(path: str | os.PathLike[str]) -> np.ndarray:
    """Read and validate a 5-column ApolloScape result or ground-truth file.

    Args:
        path: the file; blank lines are ignored.

    Returns:
        [N, 5] float64 rows ``frame_id object_id object_type x y`` in file order (positions in metres).

    Raises:
        InputError: naming file, line and field, for a missing or empty file, a row without exactly 5
            columns, a non-numeric, NaN or infinite value, a non-integer frame or object id, a type outside 1-5,
            or a (frame, object) pair given twice within one frame.
    """
    path = Path(path)
    tokens = [line.split() for line in _read_text(path).splitlines()]
    kept = [i for i, row in enumerate(tokens) if row]  # 0-based line indices of non-blank lines
    if not kept:
        raise InputError(path, None, None, "empty file, no rows")
    for i in kept:
        if len(tokens[i]) != len(APOLLO_COLUMNS):
            raise InputError(
                path,
                i + 1,
                None,
                f"expected {len(APOLLO_COLUMNS)} columns ({' '.join(APOLLO_COLUMNS)}), got {len(tokens[i])}",
            )
    lines = np.asarray(kept, dtype=np.int64) + 1  # [N] 1-based line numbers
    flat = [tok for i in kept for tok in tokens[i]]
    try:
        rows = np.array(flat, dtype=np.float64).reshape(-1, len(APOLLO_COLUMNS))  # [N, 5]
    except ValueError:
        for n, tok in enumerate(flat):
            try:
                float(tok)
            except ValueError:
                row, col = divmod(n, len(APOLLO_COLUMNS))
                raise InputError(path, int(lines[row]), APOLLO_COLUMNS[col], f"not a number: {tok!r}") from None
        raise  # every token parsed one by one: numpy and float() disagree, let the original error through
    _check_rows(path, rows, lines)
    return rows


def _first_bad(path: Path, bad: np.ndarray, rows: np.ndarray, lines: np.ndarray, col: int, what: str) -> None:
    """Raise for the first row flagged in ``bad`` [N], naming column ``col``."""
    if bad.any():
        r = int(np.argmax(bad))
        raise InputError(path, int(lines[r]), APOLLO_COLUMNS[col], f"{what}, got {rows[r, col]!r}")


def _check_rows(path: Path, rows: np.ndarray, lines: np.ndarray) -> None:
    """Validate parsed rows [N, 5]; ``lines`` [N] are their 1-based line numbers."""
    finite = np.isfinite(rows)  # [N, 5]
    if not finite.all():
        r, c = (int(v) for v in np.argwhere(~finite)[0])
        raise InputError(path, int(lines[r]), APOLLO_COLUMNS[c], f"must be finite, got {rows[r, c]!r}")
    for col in (0, 1):
        _first_bad(path, rows[:, col] != np.round(rows[:, col]), rows, lines, col, "must be an integer")
    _first_bad(
        path, ~np.isin(rows[:, 2], sorted(_VALID_TYPES)), rows, lines, 2, f"must be one of {sorted(_VALID_TYPES)}"
    )
    frame = _frame_index(rows[:, 0])  # [N]
    order = np.lexsort((rows[:, 1], frame))  # [N], by frame run then object id
    same = (frame[order][1:] == frame[order][:-1]) & (rows[order, 1][1:] == rows[order, 1][:-1])  # [N-1]
    if same.any():
        j = int(np.argmax(same))
        first, second = sorted((int(lines[order[j]]), int(lines[order[j + 1]])))
        raise InputError(
            path, second, "object_id", f"object {int(rows[order[j], 1])} appears twice in one frame (also line {first})"
        )


def _frame_index(frame_ids: np.ndarray) -> np.ndarray:
    """[N] int64 position of each row's frame: frames are the contiguous runs of one frame id."""
    starts = np.ones(frame_ids.shape[0], dtype=bool)  # [N]
    starts[1:] = frame_ids[1:] != frame_ids[:-1]
    return np.cumsum(starts) - 1


def read_considered(path: str | os.PathLike[str]) -> list[np.ndarray]:
    """Read ``considered_objects.txt``: one line of space-separated object ids per test sequence.

    Args:
        path: the file; blank lines after the last sequence are ignored.

    Returns:
        One int64 array of object ids per line.

    Raises:
        InputError: for a missing or empty file, a blank line between sequences, or a non-integer id.
    """
    path = Path(path)
    lines = _read_text(path).splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise InputError(path, None, None, "empty file, no sequences")
    out = []
    for n, line in enumerate(lines, start=1):
        toks = line.split()
        if not toks:
            raise InputError(path, n, "object_id", "blank line: every sequence needs its considered object ids")
        try:
            out.append(np.array([int(t) for t in toks], dtype=np.int64))
        except ValueError:
            bad = next(t for t in toks if not _is_int(t))
            raise InputError(path, n, "object_id", f"not an integer: {bad!r}") from None
    return out


def _is_int(tok: str) -> bool:
    try:
        int(tok)
    except ValueError:
        return False
    return True


def _pooled_mean(errors: np.ndarray) -> float:
    """Mean of a 1-d error array (m), NaN when empty (the official script would divide by zero)."""
    return float(errors.sum() / errors.size) if errors.size else math.nan


def score_apolloscape(
    result: str | os.PathLike[str], gt: str | os.PathLike[str], considered: str | os.PathLike[str]
) -> dict[str, float | dict[str, float]]:
    """Score a leaderboard result file as the official ``evaluation.py`` does (see the module docstring).

    Args:
        result: the submission, 5 columns ``frame_id object_id object_type x y``, 6 frames per sequence.
        gt: the ground truth in the same format, with as many frames as ``result``.
        considered: ``considered_objects.txt``, one line of object ids per sequence.

    Returns:
        ``{"wsade": f, "wsfde": f, "ade": {"vehicle": f, "pedestrian": f, "bicycle": f}, "fde": {...}}``,
        all in metres; a class with no scored object is NaN, and so is the weighted sum.

    Raises:
        InputError: for any malformed file or mismatch between the three files.
    """
    result, gt, considered = Path(result), Path(gt), Path(considered)
    res = read_apolloscape_rows(result)  # [R, 5]
    ref = read_apolloscape_rows(gt)  # [G, 5]
    cons = read_considered(considered)
    res_frame, ref_frame = _frame_index(res[:, 0]), _frame_index(ref[:, 0])  # [R], [G]
    n_frames = int(ref_frame[-1]) + 1
    if int(res_frame[-1]) + 1 != n_frames:
        raise InputError(
            result, None, "frame_id", f"{int(res_frame[-1]) + 1} frames, but the ground truth {gt} has {n_frames}"
        )
    if n_frames % BLOCK_FRAMES:
        raise InputError(
            gt, None, "frame_id", f"{n_frames} frames is not a whole number of {BLOCK_FRAMES}-frame sequences"
        )
    n_blocks = n_frames // BLOCK_FRAMES
    if len(cons) != n_blocks:
        raise InputError(
            considered,
            None,
            None,
            f"{len(cons)} lines, but the files hold {n_blocks} sequences of {BLOCK_FRAMES} frames",
        )

    # Encode every object id densely so (frame, id) and (block, id) become single sortable int64 keys.
    cons_block = np.repeat(np.arange(n_blocks), [c.size for c in cons])  # [C]
    cons_ids = np.concatenate(cons)  # [C]
    ids, codes = np.unique(np.concatenate([ref[:, 1], res[:, 1], cons_ids]), return_inverse=True)
    n_ids = ids.size
    ref_code, res_code = codes[: len(ref)], codes[len(ref) : len(ref) + len(res)]  # [G], [R]
    cons_code = codes[len(ref) + len(res) :]  # [C]

    ref_type = ref[:, 2].astype(np.int64)  # [G]
    ref_block = ref_frame // BLOCK_FRAMES  # [G]
    scored = np.isin(ref_block * n_ids + ref_code, cons_block * n_ids + cons_code) & (ref_type != _SKIPPED_TYPE)
    g = np.flatnonzero(scored)  # [S] scored ground-truth rows

    res_key = res_frame * n_ids + res_code  # [R], unique: duplicates were rejected
    order = np.argsort(res_key)
    sorted_key = res_key[order]
    want = ref_frame[g] * n_ids + ref_code[g]  # [S]
    pos = np.minimum(np.searchsorted(sorted_key, want), sorted_key.size - 1)  # [S]
    found = sorted_key[pos] == want  # [S]
    match = order[pos]  # [S] result row, meaningful where found
    dx = ref[g, 3] - res[match, 3]
    dy = ref[g, 4] - res[match, 4]
    error = np.where(found, np.sqrt(dx * dx + dy * dy), MISS_ERROR)  # [S] metres
    final = ref_frame[g] % BLOCK_FRAMES == BLOCK_FRAMES - 1  # [S], 6th frame of its block

    classes = APOLLOSCAPE.metric_classes
    out_ade: dict[str, float] = {}
    out_fde: dict[str, float] = {}
    for name, (types, _) in classes.items():
        in_class = np.isin(ref_type[g], [int(t) for t in types])  # [S]
        out_ade[name] = _pooled_mean(error[in_class])
        out_fde[name] = _pooled_mean(error[in_class & final])
    weights = {name: w for name, (_, w) in classes.items()}
    return {
        "wsade": sum(weights[c] * out_ade[c] for c in classes),
        "wsfde": sum(weights[c] * out_fde[c] for c in classes),
        "ade": out_ade,
        "fde": out_fde,
    }


def write_apolloscape_result(path: str | os.PathLike[str], rows: Iterable[Sequence[float]] | np.ndarray) -> None:
    """Write a leaderboard result file atomically (temporary file, then rename).

    Args:
        path: destination; parent directories are created.
        rows: ``(frame_id, object_id, object_type, x, y)`` per row, grouped by frame in sequence order (the
            evaluator matches frames by position). Ids and type must be integers, x and y finite metres.
            Coordinates are written with ``repr`` precision, so reading the file back is exact.

    Raises:
        ValueError: a row with another field count, a non-integer id or type, a type outside 1-5, or a
            non-finite position; nothing is written then.
    """
    lines = []
    for n, row in enumerate(rows):
        if len(row) != len(APOLLO_COLUMNS):
            raise ValueError(f"row {n}: expected {len(APOLLO_COLUMNS)} fields {APOLLO_COLUMNS}, got {len(row)}")
        fields = [float(v) for v in row]
        for col in range(3):
            if not fields[col].is_integer():
                raise ValueError(f"row {n}: {APOLLO_COLUMNS[col]} must be an integer, got {row[col]!r}")
        if int(fields[2]) not in _VALID_TYPES:
            raise ValueError(f"row {n}: object_type must be one of {sorted(_VALID_TYPES)}, got {row[2]!r}")
        if not (math.isfinite(fields[3]) and math.isfinite(fields[4])):
            raise ValueError(f"row {n}: x and y must be finite, got {row[3]!r}, {row[4]!r}")
        lines.append(f"{int(fields[0])} {int(fields[1])} {int(fields[2])} {fields[3]!r} {fields[4]!r}\n")
    atomic_write_text(path, "".join(lines), fsync=True)  # a file users submit


def write_considered(path: str | os.PathLike[str], ids: Iterable[Iterable[int]]) -> None:
    """Write ``considered_objects.txt`` atomically: one line of space-separated object ids per sequence.

    Args:
        path: destination; parent directories are created.
        ids: per sequence, the ids of the objects present in its last observed frame.

    Raises:
        ValueError: a sequence with no id (the evaluator cannot read a blank line) or a non-integer id.
    """
    lines = []
    for n, seq in enumerate(ids):
        seq = list(seq)
        if not seq:
            raise ValueError(f"sequence {n}: no considered object id")
        for v in seq:
            if not float(v).is_integer():
                raise ValueError(f"sequence {n}: object id must be an integer, got {v!r}")
        lines.append(" ".join(str(int(v)) for v in seq) + "\n")
    atomic_write_text(path, "".join(lines), fsync=True)  # a file users submit


# ------------------------------------------------------------------------------------------------ submission
def write_submission(world: np.ndarray, prob: np.ndarray, meta: Any, spec: Any, out_dir: Path) -> list[Path]:
    """The official 5-column result file (6 future frames per test sequence) plus considered_objects.txt."""
    rec = meta.column("recording").to_pylist()
    track = meta.column("track_id").to_numpy()
    frame = meta.column("frame").to_numpy()
    raw_type = meta.column("raw_type").to_numpy()
    rows: list[tuple[int, int, int, float, float]] = []
    considered: list[list[int]] = []
    order: dict[str, list[int]] = {}
    for i, r in enumerate(rec):
        order.setdefault(r, []).append(i)
    for _, idx in sorted(order.items()):  # recording names carry the sequence number, zero-padded
        idx_sorted = sorted(idx, key=lambda i: track[i])
        considered.append([int(track[i]) for i in idx_sorted])
        last = int(frame[idx_sorted[0]])
        for k in range(spec.fut_steps):
            for i in idx_sorted:
                x, y = world[i, 0, k]
                rows.append((last + 1 + k, int(track[i]), int(raw_type[i]), float(x), float(y)))
    out_dir.mkdir(parents=True, exist_ok=True)
    result = out_dir / "prediction_result.txt"
    cons = out_dir / "considered_objects.txt"
    write_apolloscape_result(result, np.array(rows, dtype=np.float64))
    write_considered(cons, considered)
    return [result, cons]


def render_scores(scores: dict[str, Any], options: dict[str, Any]) -> Table:
    """``score apolloscape``'s table: ADE/FDE per class and the weighted sums."""
    t = Table(title=f"ApolloScape leaderboard metric: {Path(options['result']).name}")
    for col in ("", "vehicle", "pedestrian", "bicycle", "weighted"):
        t.add_column(col, justify="right")
    for m in ("ade", "fde"):
        t.add_row(
            m.upper(), *(f"{scores[m][c]:.4f}" for c in ("vehicle", "pedestrian", "bicycle")), f"{scores['ws' + m]:.4f}"
        )
    return t
