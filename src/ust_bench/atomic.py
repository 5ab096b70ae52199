"""Atomic file output: every writer of the project goes through here, so no reader ever sees a half-written file.

The data goes to a temporary file in the destination's directory (same file system), which is renamed over the
destination only when it is complete; on any error the temporary file is removed and the destination is untouched.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


@contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", *, fsync: bool = False, **kw: Any) -> Iterator[IO[Any]]:
    """Open a temporary sibling of ``path`` for writing; on a clean exit it replaces ``path``.

    Args:
        path: the destination; parent directories are created.
        mode: ``"w"`` (text) or ``"wb"`` (binary).
        fsync: flush to disk before the rename (for files a user submits, such as leaderboard results).
        **kw: passed to ``open`` (``encoding``, ``newline``).

    Yields:
        The open file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **kw) as fh:
            yield fh
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; outputs are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str, *, fsync: bool = False) -> None:
    """Write UTF-8 text with ``\\n`` line ends atomically (see :func:`atomic_open`)."""
    with atomic_open(path, "w", fsync=fsync, encoding="utf-8", newline="\n") as fh:
        fh.write(text)
