"""The ordered process pool behind ``prepare`` (``ust_bench.data.pool``): input order, real worker processes, errors
surfacing in order, and no process at all for one worker."""

from __future__ import annotations

import os

import pytest

from ust_bench.data.pool import can_fork, default_workers, ordered_map, resolve_workers

needs_fork = pytest.mark.skipif(not can_fork(), reason="no fork start method on this platform")


def _square_and_pid(offset: int, x: int) -> tuple[int, int]:
    return offset + x * x, os.getpid()


def _fail_on_seven(context: None, x: int) -> int:
    if x == 7:
        raise ValueError(f"bad item {x}")
    return x


def _interrupt_on_three(context: None, x: int) -> int:
    if x == 3:
        raise KeyboardInterrupt
    return x


def test_one_worker_runs_in_this_process() -> None:
    out = list(ordered_map(_square_and_pid, range(6), workers=1, context=10))
    assert [v for v, _ in out] == [10 + i * i for i in range(6)]
    assert {pid for _, pid in out} == {os.getpid()}  # no process was started


@needs_fork
@pytest.mark.parametrize(("chunk", "window"), [(1, None), (3, 2), (50, 1)])
def test_workers_keep_input_order(chunk: int, window: int | None) -> None:
    out = list(ordered_map(_square_and_pid, iter(range(40)), workers=2, context=1, chunk=chunk, window=window))
    assert [v for v, _ in out] == [1 + i * i for i in range(40)]
    pids = {pid for _, pid in out}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2  # the context reached forked workers


@needs_fork
@pytest.mark.parametrize("workers", [1, 2])
def test_the_first_failing_item_fails_the_run_in_order(workers: int) -> None:
    got: list[int] = []
    with pytest.raises(ValueError, match="bad item 7"):
        for v in ordered_map(_fail_on_seven, range(20), workers=workers, chunk=2):
            got.append(v)
    # everything before item 7 came through, in order (a worker's chunk of items 6-7 fails as a whole)
    assert got == list(range(len(got))) and len(got) == (7 if workers == 1 else 6)


@needs_fork
def test_a_base_exception_in_a_worker_reaches_the_parent() -> None:
    """A pool worker dies silently on a KeyboardInterrupt from the work; it must come back instead of a hang."""
    with pytest.raises(KeyboardInterrupt):
        list(ordered_map(_interrupt_on_three, range(10), workers=2))


def test_worker_counts() -> None:
    assert resolve_workers(None) == default_workers() == (os.cpu_count() or 1)
    assert resolve_workers(3) == 3
    with pytest.raises(ValueError, match="workers must be >= 1"):
        resolve_workers(0)
