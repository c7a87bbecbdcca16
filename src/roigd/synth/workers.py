"""One task per scene, in this process or in a pool of spawned worker processes.

Used by :mod:`roigd.synth.generate` and :mod:`roigd.synth.relabel`: each keeps
its per-process state (a pybullet client, settings) in a module-level dict
that ``initializer`` fills, so that the same ``task`` runs in either place.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from typing import Any


def run_tasks(count: int, workers: int, initializer: Callable[..., None], initargs: tuple,
              task: Callable[[int], Any], close: Callable[[], None],
              progress: Callable[[int], object] | None = None) -> list:
    """``task(i)`` for i in 0..count-1; the results in completion order.

    workers == 1: here, after ``initializer(*initargs)``; ``close()`` runs at
    the end, also on an error. Otherwise a pool of ``workers`` spawned
    processes, each started with ``initializer(*initargs)`` (they end with the
    pool). progress: called with 1 after each task (a tqdm bar's ``update``).
    """
    results: list = []

    def done(result: Any) -> None:
        results.append(result)
        if progress is not None:
            progress(1)

    if workers == 1:
        initializer(*initargs)
        try:
            for i in range(count):
                done(task(i))
        finally:
            close()
        return results
    with mp.get_context("spawn").Pool(workers, initializer=initializer, initargs=initargs) as pool:
        for result in pool.imap_unordered(task, range(count)):
            done(result)
    return results
