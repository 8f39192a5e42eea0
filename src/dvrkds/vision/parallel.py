"""Process pools for the per-frame stages (rectify, segment, features), and for the evaluate
stage's gradient descent (one trajectory per task, `dvrkds.evaluation.report.gradient_descent`).

A stage with fewer stale trajectories than `-j` runs its trajectories one after another, each
spread over `jobs` worker processes by frame chunks (`map_chunks`); with more, each trajectory
runs in one worker of the engine's item pool (`inner_jobs` gives 1 frame worker then).

The frame pool is forked ONCE, at the start of the stage script (`start_pool`), before the
process has run any threaded code: forking after pyarrow, OpenCV or torch have started their
thread pools can leave a child waiting forever on a lock held by a thread that was not copied
(seen as a hang in futex_wait). Tasks therefore carry everything they need (paths, parameters);
workers cache what is costly to rebuild (rectification maps, segmenters) by those parameters.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator, Optional

_POOL: Optional[Any] = None


def inner_jobs(n_items: int, jobs: int) -> tuple[int, int]:
    """(item-pool size, per-item frame-pool size) for n_items stale items and -j jobs."""
    jobs = max(1, int(jobs))
    if n_items >= jobs:
        return jobs, 1
    return 1, jobs


def start_pool(jobs: int) -> None:
    """Fork the frame pool of `jobs` workers now (call first thing in a stage script)."""
    global _POOL
    if jobs > 1 and _POOL is None:
        import multiprocessing as mp

        _POOL = mp.get_context("fork").Pool(jobs)


def pool_started() -> bool:
    return _POOL is not None


def stop_pool() -> None:
    global _POOL
    if _POOL is not None:
        _POOL.close()
        _POOL.join()
        _POOL = None


def map_chunks(fn: Callable[[Any], Any], chunks: Iterable[Any], ordered: bool = True) -> Iterator[Any]:
    """fn over chunks, results in order (as they finish when not `ordered`): in the frame pool when
    one was started, else here."""
    if _POOL is None:
        for c in chunks:
            yield fn(c)
        return
    yield from (_POOL.imap if ordered else _POOL.imap_unordered)(fn, list(chunks))
