"""ust_bench.atomic: a failed write leaves the destination as it was and no temporary file behind."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from ust_bench.atomic import atomic_open, atomic_write_text


def test_write_replaces_and_is_shared(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "out.txt"
    atomic_write_text(path, "one\n")
    atomic_write_text(path, "two\n", fsync=True)
    assert path.read_text() == "two\n"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in path.parent.iterdir()] == ["out.txt"]


def test_error_mid_write_keeps_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"), atomic_open(path, "wb") as fh:
        fh.write(b"half of the new")
        raise RuntimeError("boom")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]
