"""The Argoverse 1 motion-forecasting CSV (argoverse-api ``ArgoverseForecastingLoader``; paper section IV-A, Table II).

One CSV per sequence with header ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME``; city-frame metres; nominally
10 Hz with jittered timestamps. The step index of a row is the rank of its timestamp among the file's sorted unique
timestamps (how the official loader groups rows); ``Recording.t`` keeps the real time in seconds relative to the
file's first timestamp. The target is the ``AGENT`` track; ``AV`` and ``OTHERS`` are context. There is no class
label, so every row has ``raw_type`` 0 (``AgentType.UNKNOWN``) and the spec says ``has_types=False``. ``CITY_NAME``
is ``PIT`` or ``MIA`` (:data:`~.av1_map.AV1_CITY_IDS`), which picks the city's vector map.

Track ids become int64 per file (:class:`~.sequence.SequenceInfo`). A sequence whose AGENT cannot be predicted (no
AGENT track, or one observed at fewer than ``hist_steps`` of the first steps) raises :class:`SkipRecording` with its
reason, which the converter counts in its manifest. Malformed files raise :class:`~ust_bench.errors.InputError`
naming the file, the 1-based line (header = line 1) and the field. Every reader takes a file or an archive member
(:mod:`ust_bench.data.archives`, named ``archive!member`` in errors).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from ust_bench.data.archives import ArchiveMember, Source, as_source, read_bytes
from ust_bench.data.spec import DatasetSpec
from ust_bench.data.windows import Recording
from ust_bench.datasets.argoverse.av1_map import AV1_CITY_IDS
from ust_bench.datasets.argoverse.sequence import SequenceInfo, dictionary_codes
from ust_bench.datasets.argoverse.spec import ARGOVERSE1, AV1_RAW_TYPE
from ust_bench.errors import InputError, SkipRecording, first_duplicate, one_of, shown

AV1_COLUMNS: Final[tuple[str, ...]] = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")
AV1_ROLES: Final[tuple[str, ...]] = ("AGENT", "AV", "OTHERS")
_AV1_NUMERIC: Final[tuple[str, ...]] = ("TIMESTAMP", "X", "Y")
_DICT = pa.dictionary(pa.int32(), pa.string())
_AV1_TYPES: Final = {
    "TIMESTAMP": pa.float64(),
    "TRACK_ID": _DICT,
    "OBJECT_TYPE": _DICT,
    "X": pa.float64(),
    "Y": pa.float64(),
    "CITY_NAME": _DICT,
}
# No thread pool: faster for small files (sequence CSVs are ~100 KiB, one default 1 MiB block; a larger file gets
# several chunks, whose dictionaries ``dictionary_codes`` unifies). A bigger block costs its allocation on every file.
_AV1_READ = pacsv.ReadOptions(use_threads=False)
_AV1_CONVERT = pacsv.ConvertOptions(
    column_types=_AV1_TYPES, strings_can_be_null=False, quoted_strings_can_be_null=False
)


def _by_first_appearance(codes: np.ndarray, values: list[str]) -> tuple[np.ndarray, list[str]]:
    """Dictionary codes [R] and values renumbered to the order of first appearance among the codes (the order in
    which Arrow's CSV reader builds a dictionary), keeping only the values that appear."""
    if len(codes) == 0:
        return codes, []
    seen, first = np.unique(codes, return_index=True)  # [U], [U]
    order = seen[np.argsort(first)]  # [U] codes in order of first appearance
    lut = np.zeros(len(values), dtype=np.int32)  # [V] old code -> new code
    lut[order] = np.arange(len(order), dtype=np.int32)
    return lut[codes], [values[int(c)] for c in order]


def timestamp_ranks(ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(ts, return_inverse=True)``: (sorted distinct timestamps [U], int64 rank of each row [R]).

    Sequence files list their rows in time order, which takes one linear pass instead of a sort; any other order
    sorts. The result is the same either way.
    """
    if len(ts) and bool((ts[1:] >= ts[:-1]).all()):
        new = np.empty(len(ts), dtype=bool)  # [R] the row starts a new timestamp
        new[0] = True
        np.not_equal(ts[1:], ts[:-1], out=new[1:])
        return ts[new], np.cumsum(new, dtype=np.int64) - 1
    uniq, rank = np.unique(ts, return_inverse=True)
    return uniq, rank.reshape(-1).astype(np.int64)


def _locate_csv_error(path: Source, data: bytes, message: str) -> InputError:
    """Slow path after pyarrow rejected a file: find the first bad line/field with the csv module."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        return InputError(path, line, None, f"not UTF-8 text ({exc.reason} at byte {exc.start})")
    with io.StringIO(text, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader, [])
            index = {name: j for j, name in enumerate(header)}
            for row in reader:
                lineno = reader.line_num  # the physical line the record ends on
                if len(row) != len(header):
                    return InputError(path, lineno, None, f"expected {len(header)} fields, got {len(row)}")
                for name in AV1_COLUMNS:
                    value = row[index[name]]
                    if value == "":
                        return InputError(path, lineno, name, "empty value")
                    if name in _AV1_NUMERIC:
                        try:
                            float(value)
                        except ValueError:
                            return InputError(path, lineno, name, f"not a number: {shown(value)}")
        except csv.Error as exc:
            return InputError(path, reader.line_num, None, f"cannot parse CSV: {exc}")
    return InputError(path, None, None, f"cannot parse CSV: {message}")


def _with_physical_line(err: InputError, data: bytes) -> InputError:
    """``err`` with its line counted in the file, when the file has empty lines: Arrow skips them, so data row
    ``r`` was named as line ``r + 2``."""
    if err.line is None or err.line < 2 or b"\n\n" not in data and b"\n\r\n" not in data:
        return err
    lines = [i + 1 for i, ln in enumerate(data.split(b"\n")) if ln.strip(b"\r")]  # [1 + R] non-empty lines
    row = err.line - 2
    if row + 1 >= len(lines):
        return err
    return InputError(err.path, lines[row + 1], err.field, err.message)


def _check_finite(path: Source, name: str, values: np.ndarray, line0: int) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        r = int(np.argmax(bad))
        raise InputError(path, r + line0, name, f"not a finite number: {shown(values[r])}")


def read_av1_csv(path: str | Path | ArchiveMember, spec: DatasetSpec = ARGOVERSE1) -> tuple[Recording, SequenceInfo]:
    """Read one Argoverse 1 forecasting CSV.

    Args:
        path: ``<seq_id>.csv`` with header ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME`` (a file or an archive
            member).
        spec: the dataset facts (``hist_steps`` is the number of observed steps the AGENT needs).

    Returns:
        The Recording (steps 0.., ``t`` in s from the first timestamp, x/y in city metres, ``raw_type`` 0,
        ``targets`` = [AGENT], ``anchors`` = [hist_steps - 1]) and its :class:`SequenceInfo`. A test-split file
        (only the observed steps) is accepted; then ``has_future`` is False.

    Raises:
        InputError: missing column, empty file, non-numeric/NaN/inf value, unknown OBJECT_TYPE, several cities or
            one that is not ``PIT`` or ``MIA``, duplicate (TIMESTAMP, TRACK_ID) rows, or several tracks labelled
            AGENT.
        SkipRecording: no AGENT track, or an AGENT observed at fewer than ``hist_steps`` of the first
            ``hist_steps`` timestamps.
    """
    path = as_source(path)
    table = _parse_av1(path)
    try:
        return _av1_from_table(path, table, spec)
    except InputError as err:
        raise _with_physical_line(err, read_bytes(path)) from None


def _av1_from_table(
    path: Source, table: pa.Table, spec: DatasetSpec, renumber: bool = False
) -> tuple[Recording, SequenceInfo]:
    """:func:`read_av1_csv` after the parse: ``table`` holds the file's rows (first data row = line 2).
    ``renumber``: its dictionary columns came from a parse of several files (:func:`read_av1_many`), so their codes
    are renumbered by first appearance, as Arrow numbers them for the file alone."""
    n = table.num_rows
    line0 = 2  # data row r (0-based) is on line r + 2: the header is line 1
    ts, x, y = _av1_numeric(path, table, line0)
    track, track_ids, role, role_names, cities = _av1_categories(path, table, line0, renumber)
    uniq, step = timestamp_ranks(ts)  # step = rank of the row's timestamp
    track = track.astype(np.int64)
    dup = first_duplicate(step * len(track_ids) + track)
    if dup is not None:
        r = dup[1]
        raise InputError(
            path, r + line0, "TRACK_ID", f"duplicate row for track {track_ids[track[r]]} at this TIMESTAMP"
        )
    agent = _av1_agent(path, track, step, role, role_names, spec.hist_steps, line0)
    th = spec.hist_steps
    rec = Recording(
        name=path.stem,
        source=path,
        step=step,
        t=ts - uniq[0],
        track=track,
        raw_type=np.full(n, AV1_RAW_TYPE, dtype=np.int16),
        x=x,
        y=y,
        targets=np.array([agent], dtype=np.int64),
        anchors=np.array([th - 1], dtype=np.int64),
    )
    info = SequenceInfo(
        seq_id=path.stem,
        city=cities[0],
        track_ids=tuple(track_ids),
        target_track=agent,
        target_id=track_ids[agent],
        t_origin=float(uniq[0]),
        num_steps=len(uniq),
        has_future=len(uniq) > th,
    )
    return rec, info


def _parse_av1(path: Source) -> pa.Table:
    """The CSV parsed by Arrow, with its columns present and at least one row; errors name the line and field."""
    data = read_bytes(path)  # the whole file (~100 KiB): arrow parses it from memory, errors are located in it
    if not data:
        raise InputError(path, None, None, "empty file")
    try:
        table = pacsv.read_csv(pa.py_buffer(data), read_options=_AV1_READ, convert_options=_AV1_CONVERT)
    except pa.ArrowInvalid as exc:
        header = data.split(b"\n", 1)[0].decode("utf-8", errors="replace").strip().split(",")
        missing = [c for c in AV1_COLUMNS if c not in header]
        if missing:
            raise InputError(path, 1, missing[0], f"missing column; header is {','.join(header)}") from None
        raise _locate_csv_error(path, data, str(exc)) from None
    names = table.column_names
    missing = [c for c in AV1_COLUMNS if c not in names]
    if missing:
        raise InputError(path, 1, missing[0], f"missing column; header is {','.join(names)}")
    if table.num_rows == 0:
        raise InputError(path, None, None, "no data rows")
    return table


def _av1_numeric(path: Source, table: pa.Table, line0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TIMESTAMP [R] s (absolute), X [R] m, Y [R] m, checked present and finite."""
    ts = table.column("TIMESTAMP").to_numpy()  # [R] float64 s, absolute
    x = table.column("X").to_numpy()  # [R] m
    y = table.column("Y").to_numpy()  # [R] m
    for name, values in (("TIMESTAMP", ts), ("X", x), ("Y", y)):
        if table.column(name).null_count:
            r = int(np.argmax(np.asarray(table.column(name).is_null())))
            raise InputError(path, r + line0, name, "missing or NaN value")
        _check_finite(path, name, values, line0)
    return ts, x, y


def _av1_categories(
    path: Source, table: pa.Table, line0: int, renumber: bool = False
) -> tuple[np.ndarray, list[str], np.ndarray, list[str], list[str]]:
    """(track codes [R], track ids, role codes [R], role names, cities), checked: no empty TRACK_ID, known
    OBJECT_TYPE values, one known city. ``renumber``: see :func:`_av1_from_table`."""
    codes = (lambda col: _by_first_appearance(*dictionary_codes(col))) if renumber else dictionary_codes
    track, track_ids = codes(table.column("TRACK_ID"))
    role, role_names = codes(table.column("OBJECT_TYPE"))
    city_codes, cities = codes(table.column("CITY_NAME"))
    if "" in track_ids:
        r = int(np.argmax(track == track_ids.index("")))
        raise InputError(path, r + line0, "TRACK_ID", "empty value")
    unknown = [j for j, v in enumerate(role_names) if v not in AV1_ROLES]
    if unknown:
        r = int(np.argmax(np.isin(role, unknown)))
        raise InputError(
            path,
            r + line0,
            "OBJECT_TYPE",
            f"unknown value {shown(role_names[role[r]])}; expected {one_of(AV1_ROLES)}",
        )
    if len(cities) != 1:
        r = int(np.argmax(city_codes != city_codes[0]))
        raise InputError(path, r + line0, "CITY_NAME", f"several cities in one sequence: {one_of(cities)}")
    if cities[0] not in AV1_CITY_IDS:
        raise InputError(
            path, line0, "CITY_NAME", f"unknown city {shown(cities[0])}; expected {one_of(sorted(AV1_CITY_IDS))}"
        )
    return track, track_ids, role, role_names, cities


def _av1_agent(
    path: Source,
    track: np.ndarray,
    step: np.ndarray,
    role: np.ndarray,
    role_names: list[str],
    th: int,
    line0: int,
) -> int:
    """The AGENT's track code; skips a sequence without one or with one observed at fewer than ``th`` of the first
    ``th`` steps, refuses several tracks labelled AGENT."""
    agent_code = role_names.index("AGENT") if "AGENT" in role_names else -1
    is_agent = role == agent_code
    if not is_agent.any():
        raise SkipRecording("no AGENT track", path)
    agent = int(track[np.argmax(is_agent)])  # the first AGENT row's track
    if (track[is_agent] != agent).any():
        r = int(np.flatnonzero(is_agent & (track != agent))[0])
        raise InputError(path, r + line0, "OBJECT_TYPE", "rows of several tracks are labelled AGENT")
    observed = int(np.count_nonzero((track == agent) & (step < th)))
    if observed < th:
        raise SkipRecording(f"AGENT observed at {observed} of the first {th} steps", path)
    return agent


def read_av1_csvs(
    paths: list[Source], spec: DatasetSpec = ARGOVERSE1
) -> list[tuple[Recording, SequenceInfo] | SkipRecording]:
    """:func:`read_av1_csv` of each source (its result, or the :class:`SkipRecording` it raises), from one Arrow
    parse of their rows together: each call of Arrow's CSV reader costs a fixed ~0.15 ms and a hand-off to its
    read-ahead thread, which is most of the parse of a ~100 KiB sequence file. The results are the same as
    :func:`read_av1_csv` gives, and so are the errors: sources that cannot be parsed together (different headers, a
    missing final newline, blank lines, anything Arrow rejects) are read one by one, and the first bad source in
    order raises its :class:`~ust_bench.errors.InputError`.
    """
    sources = [as_source(p) for p in paths]
    parsed = _parse_av1_together(sources)
    if parsed is None:
        return [_read_or_skip(s, spec) for s in sources]
    table, rows = parsed
    out: list[tuple[Recording, SequenceInfo] | SkipRecording] = []
    start = 0
    for src, n in zip(sources, rows, strict=True):
        try:
            out.append(_av1_from_table(src, table.slice(start, n), spec, renumber=True))
        except SkipRecording as skip:
            out.append(skip)
        start += n
    return out


def _read_or_skip(src: Source, spec: DatasetSpec) -> tuple[Recording, SequenceInfo] | SkipRecording:
    try:
        return read_av1_csv(src, spec)
    except SkipRecording as skip:
        return skip


def _parse_av1_together(sources: list[Source]) -> tuple[pa.Table, list[int]] | None:
    """One Arrow table of the sources' data rows, in order, and each source's row count; None when they cannot be
    parsed together row for row (then each is parsed alone, which names any bad line)."""
    datas = [read_bytes(s) for s in sources]
    header = datas[0].split(b"\n", 1)[0] + b"\n" if datas and datas[0] else b""
    if not header.strip() or not all(d.startswith(header) and d.endswith(b"\n") for d in datas):
        return None
    rows = [d.count(b"\n", len(header)) for d in datas]  # [S] one row per line: no blank line (checked below)
    if min(rows) == 0:
        return None
    body = header + b"".join(memoryview(d)[len(header) :] for d in datas)
    read = pacsv.ReadOptions(use_threads=False, block_size=min(len(body) + 1, 1 << 30))  # one block: one dictionary
    try:
        table = pacsv.read_csv(pa.py_buffer(body), read_options=read, convert_options=_AV1_CONVERT)
    except pa.ArrowInvalid:
        return None
    if table.num_rows != sum(rows) or any(c not in table.column_names for c in AV1_COLUMNS):
        return None  # blank lines (Arrow skips them) or a missing column
    return table, rows
