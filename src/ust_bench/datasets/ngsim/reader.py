"""NGSIM US-101 / I-80 reader, following conv-social-pooling's ``preprocess_data.m`` (paper section IV-A, "NGSIM").

The paper evaluates on NGSIM "with the same experiment setting as" Deo and Trivedi's CS-LSTM
(nachiket92/conv-social-pooling). This module reads the raw trajectory text files and applies that protocol's
data rules; :mod:`ust_bench.datasets.ngsim.highway` cuts the samples. Every choice, and where we deviate:

- **Format.** 18 whitespace-separated numeric columns (:data:`COLUMNS`), no header, feet, 10 Hz. Any run of
  spaces or tabs separates columns; blank lines are skipped; ``\\r\\n`` is accepted.
- **Columns kept.** Vehicle_ID, Frame_ID, Local_X (lateral), Local_Y (longitudinal), Lane_ID, as the reference,
  plus v_Class for the point ``type`` feature (the reference has no types). All 18 columns must be finite numbers.
- **Units.** Feet become metres here and nowhere else: ``x = Local_X * 0.3048``, ``y = Local_Y * 0.3048``.
  The reference keeps feet and converts its RMSE at the end; the two are equal up to float rounding.
- **Dataset ids.** The six protocol files (:data:`PROTOCOL_FILES`, or NGSIM's own names :data:`OFFICIAL_NAMES`) are
  ids 1-6 by file stem. Any other ``*.txt``
  stem gets an id from 7 upwards, in sorted order of the other stems of the same call (so the derived I-80
  extract ``i80-0400-0415`` alone is id 7).
- **Lanes.** On US-101 (protocol stems starting ``us101``) Lane_ID >= 6 becomes 6: the auxiliary lane and the ramps are
  one lane, as in the reference.
- **Split.** Within each file, by vehicle id against ``max`` = the file's largest vehicle id: train id <=
  round(0.7 max), val <= round(0.8 max), test above. The reference computes ``0.7 * max`` in MATLAB single
  precision (its arrays are ``single``) and rounds halves away from zero; :func:`split_bounds` does the same
  (it matters, e.g. max 45: 0.7 * 45 is 31.5 in single precision, so the bound is 32, not double's 31).
- **Segments.** A vehicle's rows are sorted by frame and cut wherever the frame does not advance by exactly 1.
  The reference indexes tracks by row position and so silently bridges such jumps; we never do.
- **Sample rule.** A row (vehicle, frame t) is a sample when, in its segment, the 31st frame is <= t and the last
  frame is > t + 1 (the reference's ``tracks(1,31) <= t && tracks(1,end) > t+1``): 3 s of history and at least one
  future frame at 5 Hz.
- **5 Hz streams.** History t-30..t and future t+2..t+50 use every 2nd frame, so all frames of one window share
  t's parity. Each file/split is emitted as two parity streams (even and odd frames) whose integer ``step`` is
  ``frame // 2``: the window of raw frame t is the window of step ``t // 2`` in the parity ``t % 2`` stream.
- **Streaming.** A file (or archive member) is parsed in byte blocks (``block_bytes``; Arrow's CSV reader after
  whitespace normalisation, ``np.loadtxt`` as the fallback that finds bad lines) into compact columns (about 50
  bytes per row), one file at a time; :func:`iter_tables` can parse the blocks in a process pool, with the same
  result. It is emitted as one recording per split and parity (``chunk_frames=None``, what the
  prepared form :mod:`ust_bench.datasets.ngsim.store` stores), or in time chunks of ``chunk_frames`` anchor frames
  (plus the 30 frames before and 50 after that their windows need) when samples are materialised.
- **Bad input** raises :class:`~ust_bench.errors.InputError` naming the file, the 1-based line and the column:
  wrong column count, non-numeric or non-finite values, non-integral or out-of-range ids, lanes and classes,
  duplicate (vehicle, frame) rows, empty files, missing files or directories.
"""

from __future__ import annotations

import contextlib
import io
import os
import warnings
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv

from ust_bench.data.archives import ArchiveMember, Source, as_source, open_source, sort_sources
from ust_bench.data.files import discover_files
from ust_bench.data.pool import ordered_map
from ust_bench.data.windows import Recording
from ust_bench.datasets.ngsim.spec import FEET_TO_M
from ust_bench.errors import InputError, shown

#: NGSIM frame period: 10 Hz.
FRAME_DT: Final[float] = 0.1

#: Raw frames per model step: the protocol uses 5 Hz.
FRAME_STRIDE: Final[int] = 2

#: Raw frames of history before t (3 s) and of future after t (5 s), as in conv-social-pooling (t_h=30, t_f=50).
HIST_FRAMES: Final[int] = 30
FUT_FRAMES: Final[int] = 50

#: The 18 raw columns, in file order (the NGSIM trajectory data documentation, FHWA).
COLUMNS: Final[tuple[str, ...]] = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",  # ms since 1970
    "Local_X",  # ft, lateral, from the left-most edge of the section in the direction of travel
    "Local_Y",  # ft, longitudinal, from the entry edge (front centre of the vehicle)
    "Global_X",  # ft, state plane
    "Global_Y",
    "v_Length",  # ft
    "v_Width",  # ft
    "v_Class",  # 1 motorcycle, 2 auto, 3 truck
    "v_Vel",  # ft/s
    "v_Acc",  # ft/s^2
    "Lane_ID",  # 1 = left-most (median) lane; US-101: 6 auxiliary, 7-8 ramps
    "Preceding",  # vehicle id, 0 = none
    "Following",
    "Space_Headway",  # ft
    "Time_Headway",  # s
)
NUM_COLUMNS: Final[int] = len(COLUMNS)
_KEPT: Final[tuple[str, ...]] = ("Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Class", "Lane_ID")
C_VEHICLE, C_FRAME, C_X, C_Y, C_CLASS, C_LANE = (COLUMNS.index(c) for c in _KEPT)

#: conv-social-pooling's input files, in dataset-id order (id = position + 1).
PROTOCOL_FILES: Final[tuple[str, ...]] = (
    "us101-0750-0805",
    "us101-0805-0820",
    "us101-0820-0835",
    "i80-1600-1615",
    "i80-1700-1715",
    "i80-1715-1730",
)

#: NGSIM's own names of the same six files (the download's ``trajectories-*.txt``), by protocol stem: they get the
#: same dataset ids and US-101 lane clamping, so the files need not be renamed.
OFFICIAL_NAMES: Final[dict[str, str]] = {
    "trajectories-0750am-0805am": "us101-0750-0805",
    "trajectories-0805am-0820am": "us101-0805-0820",
    "trajectories-0820am-0835am": "us101-0820-0835",
    "trajectories-0400-0415": "i80-1600-1615",  # 4:00-4:15 pm
    "trajectories-0500-0515": "i80-1700-1715",
    "trajectories-0515-0530": "i80-1715-1730",
}


def protocol_stem(path: Path | ArchiveMember) -> str:
    """The file's protocol stem (:data:`PROTOCOL_FILES`) if it is one of the six under either name, else its stem."""
    stem = as_source(path).stem
    return OFFICIAL_NAMES.get(stem.lower(), stem)


#: US-101 lane ids at or above this are clamped to it (auxiliary lane and ramps), as ``preprocess_data.m`` does.
US101_MAX_LANE: Final[int] = 6

#: Fractions of the maximum vehicle id that bound train and val (70 / 10 / 20 %).
SPLIT_FRACTIONS: Final[tuple[float, float]] = (0.7, 0.8)
SPLITS: Final[tuple[str, ...]] = ("train", "val", "test")

#: Anchor frames per emitted chunk (40 s): about 20k samples (~70 MB of float32 points at ~110 points per sample)
#: per recording on a busy synthetic file. Bounds memory only; the samples do not depend on it.
DEFAULT_CHUNK_FRAMES: Final[int] = 400

#: Bytes of text parsed at once.
DEFAULT_BLOCK_BYTES: Final[int] = 1 << 24


@dataclass
class NgsimTable:
    """One raw file, parsed, converted to metres and annotated with the protocol's split, segments and samples.

    Rows are sorted by (vehicle, frame); all arrays are [R].

    Attributes:
        path: the raw file (or archive member).
        name: its stem.
        dataset_id: 1-6 for the protocol files, 7+ otherwise.
        vehicle: int64 Vehicle_ID.
        frame: int64 Frame_ID (10 Hz).
        x: float64 metres, Local_X (lateral).
        y: float64 metres, Local_Y (longitudinal).
        lane: int16 Lane_ID (US-101: clamped to 6).
        v_class: int16 v_Class.
        line: int64 1-based line of the row in the file.
        split: int8 index into ``SPLITS``.
        segment: int64 contiguous-segment id within the file (increasing along the row order).
        sample: bool, the row passes the sample rule.
    """

    path: Source
    name: str
    dataset_id: int
    vehicle: np.ndarray
    frame: np.ndarray
    x: np.ndarray
    y: np.ndarray
    lane: np.ndarray
    v_class: np.ndarray
    line: np.ndarray
    split: np.ndarray
    segment: np.ndarray
    sample: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)


@dataclass(kw_only=True)
class HighwayRecording(Recording):
    """A :class:`~ust_bench.data.windows.Recording` of one file, split and parity stream, with lanes.

    ``step`` is ``frame // 2``, ``t`` is ``frame * 0.1`` s, ``track`` the Vehicle_ID, ``raw_type`` the v_Class,
    ``x``/``y`` Local_X/Local_Y in metres, ``anchors`` the steps of this chunk's anchor frames. Rows are sorted by
    (segment, step). Extra [R] arrays:

    Attributes:
        frame: int64 raw Frame_ID (``step * 2 + parity``).
        lane: int16 Lane_ID (after clamping).
        segment: int64 contiguous-segment id (file-wide).
        sample: bool, the row is a sample of this chunk (passes the sample rule and its frame is an anchor here).
        split: "train", "val" or "test"; every row of the recording belongs to it.
        dataset_id: the file's dataset id.
        parity: 0 for the even-frame stream, 1 for the odd one.
    """

    frame: np.ndarray
    lane: np.ndarray
    segment: np.ndarray
    sample: np.ndarray
    split: str
    dataset_id: int
    parity: int

    @classmethod
    def from_frames(cls, *, frame: np.ndarray, **fields: object) -> HighwayRecording:
        """A recording whose ``step`` and ``t`` follow from the raw frames: ``frame // 2`` and ``frame * 0.1`` s."""
        frame = np.asarray(frame, dtype=np.int64)
        return cls(step=frame // FRAME_STRIDE, t=frame * FRAME_DT, frame=frame, **fields)


def split_bounds(max_id: int) -> tuple[int, int]:
    """The largest train and val vehicle ids of a file, exactly as ``preprocess_data.m`` computes them.

    ``round(0.7 * max)`` and ``round(0.8 * max)`` with the product in single precision (the reference's data is
    ``single``) and halves rounded away from zero (MATLAB ``round``).

    Args:
        max_id: the file's largest Vehicle_ID.

    Returns:
        (ul1, ul2): train is id <= ul1, val ul1 < id <= ul2, test id > ul2.
    """
    m = np.float32(max_id)
    out = []
    for frac in SPLIT_FRACTIONS:
        prod = float(np.float32(frac) * m)  # exact in float64
        out.append(int(np.sign(prod) * np.floor(abs(prod) + 0.5)))
    return out[0], out[1]


def dataset_ids(paths: Sequence[Source]) -> dict[Source, int]:
    """Dataset id of each file: the six protocol files 1-6 (by protocol or official name), other stems 7, 8, ...
    in sorted order of stem.

    Args:
        paths: raw files of one conversion.

    Returns:
        path -> dataset id.

    Raises:
        InputError: two files are the same protocol file (e.g. under both names).
    """
    ids: dict[Source, int] = {}
    stems = {as_source(p): protocol_stem(p) for p in paths}
    others = sorted({s for s in stems.values() if s not in PROTOCOL_FILES})
    seen: dict[str, Source] = {}
    for p, stem in stems.items():
        if stem in PROTOCOL_FILES:
            if stem in seen and seen[stem] != p:
                raise InputError(p, None, None, f"is protocol file {shown(stem)} again (already {seen[stem]})")
            seen[stem] = p
            ids[p] = PROTOCOL_FILES.index(stem) + 1
        else:
            ids[p] = len(PROTOCOL_FILES) + 1 + others.index(stem)
    return ids


def list_files(raw: Path) -> list[Source]:
    """The raw files of ``raw``: the file itself, or the ``*.txt`` files of a directory or archive, sorted.
    Subdirectories are not searched (in an archive: below one top folder): conv-social-pooling's ``raw/`` folder is
    flat, and other folders may hold unrelated text files.

    Raises:
        InputError: ``raw`` does not exist, or the directory holds no ``*.txt`` file.
    """
    return discover_files(raw, "*.txt", "NGSIM trajectory", recursive=False)


def _block_error(text: str, path: Path, first_line: int, cause: Exception) -> InputError:
    """Locate the first malformed line of a block that the fast parser rejected (slow, only on bad input)."""
    for i, line in enumerate(text.split("\n")):
        tokens = line.split()
        if not tokens:
            continue
        lineno = first_line + i
        if len(tokens) != NUM_COLUMNS:
            field = COLUMNS[len(tokens)] if len(tokens) < NUM_COLUMNS else f"column {NUM_COLUMNS + 1}"
            msg = f"expected {NUM_COLUMNS} whitespace-separated columns, found {len(tokens)}"
            return InputError(path, lineno, field, msg)
        for j, tok in enumerate(tokens):
            try:
                float(tok)
            except ValueError:
                return InputError(path, lineno, COLUMNS[j], f"not a number: {shown(tok)}")
    return InputError(path, first_line, None, f"cannot parse this block of lines: {cause}")


_TAB_CR_TO_SPACE: Final[bytes] = bytes.maketrans(b"\t\r", b"  ")


def _collapse_piece(block: bytes | memoryview) -> bytes:
    """:func:`_collapse_blanks` of whole lines without tabs or CRs (the piece starts at a line start)."""
    u = np.frombuffer(block, dtype=np.uint8)  # [n]
    blank = u == 32
    keep = ~blank
    keep[1:] |= ~blank[:-1] & (u[:-1] != 10)  # the first space after a token (the rest of its run goes)
    v = u[keep]
    blank = v == 32
    blank[:-1] &= v[1:] == 10  # ... unless the line ends there (trailing spaces)
    return v[~blank].tobytes()


#: Bytes of text one thread normalises at a time.
_COLLAPSE_PIECE: Final[int] = 1 << 22
_POOL: list[ThreadPoolExecutor] = []
# A forked child has none of its parent's threads: it must not submit to the parent's executor (it would wait
# forever), so a fork forgets it.
os.register_at_fork(after_in_child=_POOL.clear)


def _collapse_blanks(block: bytes, threads: bool = True) -> bytes:
    """Normalise whitespace so that columns are separated by exactly one space: tabs and carriage returns become
    spaces, every run of spaces becomes one, and leading and trailing ones go. Newlines (blank lines too) are kept,
    so line numbers are unchanged. Vectorised over the bytes, in pieces of whole lines on all cores (numpy releases
    the GIL): about 400 MB/s on 2 cores."""
    if b"\t" in block or b"\r" in block:
        block = block.translate(_TAB_CR_TO_SPACE)
    cuts = [0]
    while len(block) - cuts[-1] > _COLLAPSE_PIECE:
        nl = block.find(b"\n", cuts[-1] + _COLLAPSE_PIECE)
        if nl < 0:
            break
        cuts.append(nl + 1)
    if len(cuts) == 1 or not threads:
        return _collapse_piece(block)
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1), thread_name_prefix="ngsim-ws"))
    view = memoryview(block)
    pieces = [view[a:b] for a, b in zip(cuts, [*cuts[1:], len(block)], strict=True)]
    return b"".join(_POOL[0].map(_collapse_piece, pieces))


_CSV_READ = pa_csv.ReadOptions(column_names=list(COLUMNS), block_size=1 << 22, use_threads=True)
#: A pool worker's: one block per worker is the parallelism, and Arrow's threads would only contend with it.
_CSV_READ_1 = pa_csv.ReadOptions(column_names=list(COLUMNS), block_size=1 << 22, use_threads=False)
_CSV_PARSE = pa_csv.ParseOptions(delimiter=" ", quote_char=False, ignore_empty_lines=True)
#: No null markers: an empty field (a doubled separator) is an error, not a NaN; "nan"/"inf" parse as floats and are
#: then rejected as non-finite by name.
_CSV_CONVERT = pa_csv.ConvertOptions(
    column_types=dict.fromkeys(COLUMNS, pa.float64()), null_values=[], strings_can_be_null=False
)


def _single_spaced(block: bytes) -> bool:
    """Whether the block's first line is already normalised (one space between columns, none around), as the
    synthetic files are; then the block is parsed as it is, and only a parse error falls back to normalising.
    Padded files (NGSIM's own) are normalised at once."""
    end = block.find(b"\n")
    line = block[: end if end >= 0 else len(block)]
    return bool(line) and line[:1] != b" " and line[-1:] != b" " and not any(c in line for c in (b"  ", b"\t", b"\r"))


def _parse_block(
    block: bytes, n_newlines: int, path: Path, first_line: int, *, threads: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Parse whole lines of text into a [n, 18] float64 array and the 1-based line number of each row.

    The fast path is Arrow's multi-threaded CSV parser on the block, whitespace-normalised unless it is single-spaced
    already (about 1.5M rows/s on 2 cores, 1M with normalising); anything it rejects is re-parsed by ``np.loadtxt``
    and, if that fails too, the bad line is located.
    """
    read_options = _CSV_READ if threads else _CSV_READ_1
    norm = block if _single_spaced(block) else _collapse_blanks(block, threads)
    if len(norm) <= 4 * n_newlines + 64 and not norm.strip():  # only a short or sparse block can be all blank
        return np.zeros((0, NUM_COLUMNS)), np.zeros(0, dtype=np.int64)
    try:
        try:
            table = pa_csv.read_csv(pa.py_buffer(norm), read_options, _CSV_PARSE, _CSV_CONVERT)
        except pa.ArrowInvalid:
            if norm is not block:
                raise
            norm = _collapse_blanks(block, threads)  # a padded or tabbed line further down
            table = pa_csv.read_csv(pa.py_buffer(norm), read_options, _CSV_PARSE, _CSV_CONVERT)
        cols = np.empty((NUM_COLUMNS, table.num_rows))  # column-major: each column is one contiguous copy
        for j, col in enumerate(table.columns):
            cols[j] = col.to_numpy()
        arr = cols.T  # [n, 18]
    except (pa.ArrowInvalid, ValueError):
        text = block.decode("latin-1")
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
                arr = np.loadtxt(io.StringIO(text), dtype=np.float64, comments=None, ndmin=2)
        except ValueError as exc:
            raise _block_error(text, path, first_line, exc) from None
        if arr.shape[1] != NUM_COLUMNS:
            raise _block_error(text, path, first_line, ValueError(f"{arr.shape[1]} columns")) from None
        norm = _collapse_blanks(block, threads)  # for the line numbering below
    n_lines = n_newlines + (0 if block.endswith(b"\n") else 1)
    if n_lines == len(arr):
        lines = first_line + np.arange(len(arr), dtype=np.int64)
    else:  # blank lines present: number the non-blank ones
        starts = np.flatnonzero(np.frombuffer(norm, dtype=np.uint8) == 10) + 1  # [n_newlines] line starts
        starts = np.concatenate([[0], starts])
        ends = np.append(starts[1:] - 1, len(norm))
        filled = np.flatnonzero(ends > starts)
        lines = first_line + filled.astype(np.int64)
    return arr, lines


def _check_values(arr: np.ndarray, lines: np.ndarray, path: Path) -> None:
    """Finite values everywhere; integral, in-range ids, lanes and classes."""
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InputError(path, int(lines[r]), COLUMNS[c], f"not a finite number: {shown(arr[r, c])}")
    rules = (
        (C_VEHICLE, 1, 2**31 - 1, "a positive integer vehicle id"),
        (C_FRAME, 0, 2**31 - 1, "a non-negative integer frame id"),
        (C_LANE, 1, 2**15 - 1, "a positive integer lane id"),
        (C_CLASS, 1, 3, "1 (motorcycle), 2 (auto) or 3 (truck)"),
    )
    for c, lo, hi, what in rules:
        v = arr[:, c]
        bad = (v != np.floor(v)) | (v < lo) | (v > hi)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            raise InputError(path, int(lines[r]), COLUMNS[c], f"expected {what}, found {shown(v[r])}")


#: A parsed block: (is the file's end, newlines, the rows' kept columns with their 1-based line within the block,
#: or the block's error as (line within the block, column, message)).
_Parsed = tuple[bool, int, tuple[np.ndarray, ...] | None, tuple[int, str | None, str] | None]


#: A block to parse: its bytes (an archive member's, read by the parent), or the byte range [start, end) of a file
#: on disk that the parser reads itself, or None at the end of a file.
_Block = bytes | tuple[int, int] | None


def _parse_task(threads: bool, task: tuple[str, _Block]) -> _Parsed:
    """Parse one block of whole lines (in a pool worker, or here with one worker) into the kept columns, in metres.

    Args:
        threads: let Arrow and the whitespace normaliser use threads (not in a pool worker: the pool is the
            parallelism there, and a forked worker must not use its parent's thread pool).
        task: (the file's label, for errors and to read a byte range; the block).
    """
    label, block = task
    if block is None:
        return True, 0, None, None
    if isinstance(block, tuple):
        start, end = block
        with open(label, "rb") as fh:
            fh.seek(start)
            block = fh.read(end - start)
    n_newlines = block.count(b"\n")
    try:
        arr, lines = _parse_block(block, n_newlines, Path(label), 1, threads=threads)
        if len(arr) == 0:
            return False, n_newlines, None, None
        _check_values(arr, lines, Path(label))
    except InputError as err:
        return False, n_newlines, None, (err.line or 1, err.field, err.message)
    cols = (
        arr[:, C_VEHICLE].astype(np.int64),
        arr[:, C_FRAME].astype(np.int64),
        arr[:, C_X] * FEET_TO_M,  # the one feet -> metres conversion
        arr[:, C_Y] * FEET_TO_M,
        arr[:, C_LANE].astype(np.int16),
        arr[:, C_CLASS].astype(np.int16),
        lines,
    )
    return False, n_newlines, cols, None


def _blocks(files: Sequence[Source], block_bytes: int) -> Iterator[tuple[str, _Block]]:
    """Every file's blocks of whole lines (``block_bytes``, the last line completed), each file closed by a None
    block (so an empty file is reported too). A file on disk is cut into byte ranges that the parser reads itself,
    so its text never passes through this process; an archive member's bytes are read here."""
    for src in files:
        if isinstance(src, Path) and src.exists() and not src.is_file():
            raise InputError(src, None, None, "not a file (expected an NGSIM trajectory text file)")
        with open_source(src) as fh:
            if isinstance(src, Path):
                size, start = os.fstat(fh.fileno()).st_size, 0
                while start < size:
                    end = min(start + block_bytes, size)
                    fh.seek(end - 1)
                    if fh.read(1) != b"\n":
                        end += len(fh.readline())
                    yield str(src), (start, end)
                    start = end
            else:
                while block := fh.read(block_bytes):
                    if not block.endswith(b"\n"):
                        block += fh.readline()
                    yield str(src), block
        yield str(src), None


def iter_tables(
    files: Sequence[Source],
    *,
    ids: dict[Source, int] | None = None,
    block_bytes: int = DEFAULT_BLOCK_BYTES,
    workers: int = 1,
) -> Iterator[NgsimTable]:
    """Parse raw NGSIM files one after another, their text blocks on ``workers`` processes, into tables.

    This process reads each file's byte blocks (a file or an archive member, streamed) and a pool parses them
    (:func:`~ust_bench.data.pool.ordered_map`: results in order, a bounded number of blocks in flight), so the next
    file's blocks are parsed while this process finishes a table (sort, protocol rules) and its caller writes it.
    The tables are the same for any number of workers.

    Args:
        files: raw trajectory files (or archive members).
        ids: each file's dataset id (default: :func:`dataset_ids` of ``files``).
        block_bytes: bytes of text parsed at once (the last line of a block is completed).
        workers: parsing processes; 1 parses here (with Arrow's threads), starting no process.

    Yields:
        One :class:`NgsimTable` per file, in order.

    Raises:
        InputError: missing or empty file, malformed line, duplicate (vehicle, frame).
    """
    files = [as_source(p) for p in files]
    ids = ids if ids is not None else dataset_ids(files)
    parsed = ordered_map(_parse_task, _blocks(files, block_bytes), workers=workers, context=workers <= 1)
    index, first_line = 0, 1
    parts: list[tuple[np.ndarray, ...]] = []
    with contextlib.closing(parsed):
        for is_end, n_newlines, cols, err in parsed:
            path = files[index]
            if is_end:
                index, first_line = index + 1, 1
                yield _finish_table(path, _drain(parts), ids[path])  # held nowhere here while the caller writes it
                continue
            if err is not None:
                line, field, message = err
                raise InputError(path, first_line + line - 1, field, message)
            if cols is not None:
                parts.append((*cols[:-1], cols[-1] + (first_line - 1)))
            first_line += n_newlines


def _drain(items: list[Any]) -> list[Any]:
    """The items of a list, which is left empty."""
    out = items[:]
    items.clear()
    return out


def read_table(
    path: Source, *, dataset_id: int | None = None, block_bytes: int = DEFAULT_BLOCK_BYTES, workers: int = 1
) -> NgsimTable:
    """Parse one raw NGSIM trajectory file, streaming it in byte blocks, and apply the protocol's data rules.

    Args:
        path: raw text file (18 columns, feet), or an archive member.
        dataset_id: overrides the id taken from the stem (see :func:`dataset_ids`).
        block_bytes: bytes of text parsed at once (the last line of a block is completed).
        workers: processes parsing blocks (:func:`iter_tables`); the table does not depend on it.

    Returns:
        The file's rows in metres, sorted by (vehicle, frame), with split, segment and sample annotations.

    Raises:
        InputError: missing or empty file, malformed line, duplicate (vehicle, frame).
    """
    src = as_source(path)
    ids = {src: dataset_ids([src])[src] if dataset_id is None else dataset_id}
    return next(iter_tables([src], ids=ids, block_bytes=block_bytes, workers=workers))


def _finish_table(path: Source, parts: list[tuple[np.ndarray, ...]], ds_id: int) -> NgsimTable:
    """One file's parsed blocks -> its table: sorted by (vehicle, frame), duplicates rejected, lanes clamped, and
    the protocol's split, segments and sample rule applied."""
    if not parts:
        raise InputError(path, None, None, "empty file: no trajectory rows")
    vehicle, frame, x, y, lane, v_class, line = (np.concatenate(c) for c in zip(*parts, strict=True))
    del parts

    # Sort by (vehicle, frame) unless the file already is (NGSIM's files are), then reject duplicates.
    dv, df = np.diff(vehicle), np.diff(frame)
    if not np.all((dv > 0) | ((dv == 0) & (df > 0))):
        order = np.lexsort((frame, vehicle))
        vehicle, frame, x, y, lane, v_class, line = (a[order] for a in (vehicle, frame, x, y, lane, v_class, line))
        dv, df = np.diff(vehicle), np.diff(frame)
    dup = np.flatnonzero((dv == 0) & (df == 0))
    if len(dup):
        i = int(dup[0])
        first, second = sorted((int(line[i]), int(line[i + 1])))
        msg = f"duplicate row for vehicle {vehicle[i]} frame {frame[i]} (first on line {first})"
        raise InputError(path, second, "Frame_ID", msg)

    stem = path.stem
    if protocol_stem(path).lower().startswith("us101"):
        np.minimum(lane, US101_MAX_LANE, out=lane)

    ul1, ul2 = split_bounds(int(vehicle.max()))
    split = np.where(vehicle <= ul1, 0, np.where(vehicle <= ul2, 1, 2)).astype(np.int8)

    # Contiguous segments: a new one wherever the vehicle changes or its frame does not advance by exactly 1.
    start = np.ones(len(frame), dtype=bool)
    start[1:] = (dv != 0) | (df != 1)
    segment = np.cumsum(start) - 1
    seg_first = np.flatnonzero(start)  # row of each segment's first frame
    seg_last = np.append(seg_first[1:], len(frame)) - 1
    pos_in_seg = np.arange(len(frame)) - seg_first[segment]
    # Sample rule: the segment's 31st frame <= t (i.e. 30 frames of contiguous history) and its last frame > t + 1.
    sample = (pos_in_seg >= HIST_FRAMES) & (frame[seg_last[segment]] > frame + 1)

    return NgsimTable(path=path, name=stem, dataset_id=ds_id, vehicle=vehicle, frame=frame, x=x, y=y, lane=lane,
                      v_class=v_class, line=line, split=split, segment=segment, sample=sample)  # fmt: skip


def iter_recordings(
    table: NgsimTable,
    *,
    splits: Sequence[str] = SPLITS,
    chunk_frames: int | None = DEFAULT_CHUNK_FRAMES,
) -> Iterator[HighwayRecording]:
    """Emit a table as parity-stream recordings, one per (split, parity, time chunk) that holds samples.

    A chunk's samples are the sample rows whose frame lies in ``[f0, f0 + chunk_frames)``; its rows are every row of
    the split and parity with a frame in ``[f0 - 30, f0 + chunk_frames + 50)``, which is all that those windows
    read (history and context 30 frames back, future 50 ahead). Chunks without samples are not emitted.

    Args:
        table: one parsed file.
        splits: which of ``SPLITS`` to emit.
        chunk_frames: anchor frames per chunk (bounds memory; the samples do not depend on it); None emits one
            recording per (split, parity), without chunks: every row once, as the lazy cache stores them.

    Yields:
        Recordings in split, parity, then time order.
    """
    if chunk_frames is not None and chunk_frames < 1:
        raise ValueError(f"chunk_frames must be >= 1, got {chunk_frames}")
    for name in splits:
        if name not in SPLITS:
            raise ValueError(f"unknown split {name!r}; expected one of {SPLITS}")
    for code, name in enumerate(SPLITS):
        if name not in splits:
            continue
        for parity in (0, 1):
            sel = np.flatnonzero((table.split == code) & (table.frame % FRAME_STRIDE == parity))
            frames = table.frame[sel]
            samp = table.sample[sel]
            if not samp.any():
                continue
            if chunk_frames is None:
                yield _recording(table, sel, samp, name, parity, anchors=None)
                continue
            lo, hi = int(frames[samp].min()), int(frames[samp].max())
            for f0 in range(lo, hi + 1, chunk_frames):
                f1 = f0 + chunk_frames
                is_anchor = samp & (frames >= f0) & (frames < f1)
                if not is_anchor.any():
                    continue
                keep = (frames >= f0 - HIST_FRAMES) & (frames < f1 + FUT_FRAMES)
                first_anchor = f0 + (parity - f0) % FRAME_STRIDE
                anchors = np.arange(first_anchor, f1, FRAME_STRIDE, dtype=np.int64) // FRAME_STRIDE
                yield _recording(table, sel[keep], is_anchor[keep], name, parity, anchors=anchors)


def _recording(
    table: NgsimTable, rows: np.ndarray, sample: np.ndarray, split: str, parity: int, anchors: np.ndarray | None
) -> HighwayRecording:
    """The rows ``rows`` of a table (one split and parity, sorted by segment and frame) as a recording."""
    return HighwayRecording.from_frames(
        frame=table.frame[rows],
        name=table.name,
        source=table.path,
        track=table.vehicle[rows],
        raw_type=table.v_class[rows],
        x=table.x[rows],
        y=table.y[rows],
        anchors=anchors,
        lane=table.lane[rows],
        segment=table.segment[rows],
        sample=sample,
        split=split,
        dataset_id=table.dataset_id,
        parity=parity,
    )


def read_ngsim(
    raw: Path,
    *,
    splits: Sequence[str] = SPLITS,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    block_bytes: int = DEFAULT_BLOCK_BYTES,
) -> Iterator[HighwayRecording]:
    """Read a raw NGSIM file or directory, one file in memory at a time, as parity-stream recordings.

    Args:
        raw: one trajectory file, or a directory of them (``*.txt``, sorted by name).
        splits: which splits to emit.
        chunk_frames: anchor frames per emitted recording.
        block_bytes: bytes of text parsed at once.

    Yields:
        :class:`HighwayRecording` s, file by file (see :func:`iter_recordings`).

    Raises:
        InputError: on any malformed, empty or missing input.
    """
    files = list_files(Path(raw))
    ids = dataset_ids(files)
    for path in files:
        table = read_table(path, dataset_id=ids[path], block_bytes=block_bytes)
        yield from iter_recordings(table, splits=splits, chunk_frames=chunk_frames)
        del table


def discover(raw: Any) -> list[Source]:
    """``--raw``: a directory, archive or file (:func:`list_files`), or a list of them."""
    if isinstance(raw, (list, tuple)):
        return sort_sources(p for r in raw for p in list_files(Path(r)))
    return list_files(Path(raw))


#: The one split key of every NGSIM file: the split is by vehicle id within each file (conv-social-pooling), so
#: the store applies it while parsing.
READER_SPLITS: Final[str] = "(by reader)"


def split_files(files: list[Source]) -> dict[str, list[Source]]:
    """Every file under :data:`READER_SPLITS` (the store splits by vehicle id while parsing)."""
    return {READER_SPLITS: sort_sources(files)}
