"""ETH/UCY reader and split rule (the files of Social-GAN / Trajectron++, ``raw/all_data/*.txt``).

Raw format: one observation per line, 4 tab-separated fields ``frame ped x y``; world metres; frame ids step by 10
at 25 fps, i.e. one step is 0.4 s, with a few jumps (see :mod:`ust_bench.datasets.ethucy.sequences`, which also
holds Social-GAN's window rule). Any whitespace separates fields (the real files use tabs). Frame and pedestrian
ids are written as floats (``780.0``, ``1.0``) and must be integral. Every function that reads takes a file or an
archive member (:mod:`ust_bench.data.archives`).

Bad input raises :class:`~ust_bench.errors.InputError` naming the file, line and field: a missing or empty file, text
that is not UTF-8, a line without exactly 4 fields, a non-numeric, NaN or infinite value, an id that is not an
integer in [0, :data:`MAX_ID`], or a pedestrian given twice in one frame (Social-GAN's loader would crash on it).

Split rule (leave one scene out, Social-GAN's ``datasets/<fold>/test``): the fold's test files form ``test``; every
other file is cut into ``train`` (its first 80 % of frame indices) and ``val`` (the last 20 %), see
``spec.VAL_FRACTION``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

import numpy as np

from ust_bench.data.archives import Source, as_source, read_bytes
from ust_bench.data.files import discover_files
from ust_bench.data.windows import Recording
from ust_bench.datasets.ethucy.sequences import grid, window_recordings
from ust_bench.datasets.ethucy.spec import TEST_FILES
from ust_bench.errors import InputError, first_duplicate, numeric_rows, shown

FIELDS: Final[tuple[str, ...]] = ("frame", "ped", "x", "y")
#: Frame and pedestrian ids are integers in [0, MAX_ID] (int32; the real files' ids are small and non-negative), so
#: the keys built from them never overflow.
MAX_ID: Final[int] = 2**31 - 1


def parse_file(path: Source) -> np.ndarray:
    """Parse and validate one raw file.

    Args:
        path: a 4-column ETH/UCY text file, or an archive member (:mod:`ust_bench.data.archives`).

    Returns:
        [R, 4] float64 rows ``frame, ped, x, y`` in file order (positions in metres, as written).

    Raises:
        InputError: see the module docstring; the message names the file, line and field.
    """
    path = as_source(path)
    data = read_bytes(path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(path, line, None, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    numbered = [(i + 1, ln.split()) for i, ln in enumerate(text.splitlines()) if ln.strip()]
    if not numbered:
        raise InputError(path, None, None, "empty file: no observations")
    for lineno, parts in numbered:
        if len(parts) != len(FIELDS):
            raise InputError(path, lineno, None, f"expected 4 fields ({' '.join(FIELDS)}), got {len(parts)}")
    lines = np.array([n for n, _ in numbered], dtype=np.int64)  # [R] 1-based line numbers
    values = numeric_rows(path, numbered, FIELDS)  # [R, 4]
    for col in (0, 1):
        v = values[:, col]
        bad = (v != np.round(v)) | (v < 0) | (v > MAX_ID)
        if bad.any():
            row = int(np.argmax(bad))
            raise InputError(
                path, int(lines[row]), FIELDS[col], f"expected an integer id from 0 to {MAX_ID}, got {shown(v[row])}"
            )
    ids = values[:, :2].astype(np.int64)
    _, ped = np.unique(ids[:, 1], return_inverse=True)
    dup = first_duplicate(ids[:, 0] * (int(ped.max()) + 1) + ped.reshape(-1))
    if dup is not None:
        first, second = dup
        raise InputError(
            path,
            int(lines[second]),
            "ped",
            f"pedestrian {ids[second, 1]} appears twice in frame {ids[second, 0]} (first on line {lines[first]})",
        )
    return values


def read(path: Source, split: str | None = None) -> list[Recording]:
    """One Recording per Social-GAN window of one file (``sequences.window_recordings``).

    Args:
        path: the raw file.
        split: ``"train"`` or ``"val"`` for the training or validation part of a training scene; ``"test"`` (or
            None) for every window of the file.
    """
    path = as_source(path)
    return window_recordings(path.stem, path, grid(parse_file(path)), split)


def discover(raw: Path | list[Path]) -> list[Source]:
    """The ``*.txt`` files under a directory or in an archive (recursively, sorted), or an explicit list of files.

    Raises:
        InputError: a missing file or directory, a directory without ``.txt`` files, or two files of one scene
            (the same stem: a scene counted twice).
    """
    files = discover_files(raw, "*.txt", "ETH/UCY")
    seen: dict[str, Source] = {}
    for p in files:
        if p.stem in seen:
            raise InputError(p, None, None, f"scene {shown(p.stem)} given twice (also {seen[p.stem]})")
        seen[p.stem] = p
    return files


def split_files(files: list[Source], fold: str) -> dict[str, list[Source]]:
    """Leave one scene out: ``fold``'s test files are ``test``; every other file gives ``train`` and ``val``.

    A file that is none of the protocol's eight scenes (``spec.FILES``) is training data, like ``crowds_zara03``.

    Raises:
        ValueError: an unknown fold.
    """
    if fold not in TEST_FILES:
        raise ValueError(f"unknown ETH/UCY fold {fold!r}; valid: {list(TEST_FILES)}")
    test = [p for p in files if p.stem in TEST_FILES[fold]]
    rest = [p for p in files if p.stem not in TEST_FILES[fold]]
    return {"train": rest, "val": rest, "test": test}
