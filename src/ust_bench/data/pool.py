"""An ordered, bounded process pool for conversions: results in input order, a fixed number of tasks in flight.

``prepare`` reads raw sources one by one and writes shards in their order. :func:`ordered_map` runs the per-source
work (parse + window, or parse one text block) on every core while the parent consumes results strictly in input
order, so the output is the same, byte for byte, for any number of workers, and memory stays bounded: at most
``window`` chunks are submitted and not yet consumed, so a slow first file holds back the rest instead of letting
finished results pile up. One worker runs everything in the calling process, spawning nothing.

Start method: ``fork`` (where the platform has it). The workers then inherit the parent's already imported reader
and its arguments, so the read function and a dataset's lane hook (closures over a map directory) need not pickle,
and a worker starts in milliseconds, where ``spawn`` would re-import the readers for each worker (about 4 s on
this machine when the Argoverse map code pulls in torch, against ~5 ms of work per sequence). It is safe here
because the workers run numpy and pyarrow code only, never torch, CUDA or a Python thread pool inherited from the
parent (a module that keeps one must reset it after a fork, ``os.register_at_fork``). Where ``fork`` is missing
(Windows), the work runs in the calling process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from itertools import islice
from typing import Any, Final, TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: Chunks in flight per worker: enough to keep every worker busy while the parent writes, few enough to bound memory.
WINDOW_PER_WORKER: Final[int] = 4

#: (function, context) of this worker process, set by :func:`_init`.
_STATE: tuple[Callable[[Any, Any], Any], Any] | None = None


def default_workers() -> int:
    """Every core: ``os.cpu_count()`` (1 when unknown)."""
    return os.cpu_count() or 1


def resolve_workers(workers: int | None) -> int:
    """``workers``, or every core for None.

    Raises:
        ValueError: ``workers`` below 1.
    """
    if workers is None:
        return default_workers()
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    return int(workers)


def can_fork() -> bool:
    """Whether worker processes can be forked here (see the module docstring)."""
    return "fork" in mp.get_all_start_methods()


def _init(fn: Callable[[Any, Any], Any], context: Any) -> None:
    global _STATE
    _STATE = (fn, context)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the pool


@dataclass(frozen=True)
class _Raised:
    """What a chunk raised, sent back as a result: a pool worker only reports ``Exception`` s itself, and dies
    silently on anything else (a ``KeyboardInterrupt`` from the work), which would leave the parent waiting."""

    exc: BaseException


def _run_chunk(items: list[Any]) -> list[Any] | _Raised:
    assert _STATE is not None, "worker not initialised"
    fn, context = _STATE
    try:
        return [fn(context, item) for item in items]
    except BaseException as exc:  # re-raised in the parent
        return _Raised(exc)


def chunks(items: Iterable[T], size: int) -> Iterator[list[T]]:
    """``items`` in consecutive lists of ``size`` (the last one shorter), lazily."""
    it = iter(items)
    while chunk := list(islice(it, size)):
        yield chunk


def ordered_map(
    fn: Callable[[Any, T], R],
    items: Iterable[T],
    *,
    workers: int,
    context: Any = None,
    chunk: int = 1,
    window: int | None = None,
) -> Iterator[R]:
    """``fn(context, item)`` for every item, in item order, on ``workers`` processes.

    Args:
        fn: a module-level function (it is named in each task); ``context`` is its first argument, given to each
            worker once when it starts (inherited through ``fork``, never pickled).
        items: the inputs; consumed lazily, at most ``window`` chunks ahead of the results consumed. Each item and
            each result is pickled to and from a worker.
        workers: processes; 1 (or a platform without ``fork``) runs everything here, starting no process.
        context: ``fn``'s first argument.
        chunk: items per task (amortises the per-task overhead for small items; does not change the results).
        window: chunks submitted ahead; default ``WINDOW_PER_WORKER * workers``.

    Yields:
        The results in item order. An exception raised by ``fn`` is re-raised here when its item's turn comes, so
        the first failing item in order fails the run, as it would serially. Then, and whenever the caller stops
        early or the items raise, the chunks in flight are let finish and the pool is closed (:func:`_wind_down`);
        only a ``KeyboardInterrupt`` terminates the workers at once.
    """
    if workers <= 1 or not can_fork() or mp.current_process().daemon:  # a daemonic process may not have children
        for item in items:
            yield fn(context, item)
        return
    window = window or WINDOW_PER_WORKER * workers
    ctx = mp.get_context("fork")
    with ctx.Pool(workers, initializer=_init, initargs=(fn, context)) as pool:
        pending: deque[Any] = deque()
        try:
            tasks = chunks(items, max(1, chunk))
            for task in islice(tasks, window):
                pending.append(pool.apply_async(_run_chunk, (task,)))
            while pending:
                results = pending.popleft().get()
                if isinstance(results, _Raised):
                    raise results.exc
                for task in islice(tasks, 1):
                    pending.append(pool.apply_async(_run_chunk, (task,)))
                yield from results
        except KeyboardInterrupt:
            raise  # leaving the with-block terminates the workers
        except BaseException:  # a failing item, the items' own error, or the caller closing this generator
            _wind_down(pool, pending)
            raise


def _wind_down(pool: Any, pending: deque[Any]) -> None:
    """Let the chunks in flight finish (their results are dropped), then close the pool and wait for its workers.

    ``Pool.terminate`` is not safe while a worker is busy: a worker killed while it writes its result to the result
    queue never releases that queue's lock, and the pool's task thread, which puts its own sentinel on the same
    queue, then waits for it forever, and so does ``terminate`` (seen on bad input: a prepare that hangs instead of
    failing). Finished workers hold no lock, so the ``terminate`` that leaving the pool's with-block calls is safe.
    At most ``window`` chunks are in flight, so this costs at most their work.
    """
    for result in pending:
        result.wait()
    pool.close()
    pool.join()
