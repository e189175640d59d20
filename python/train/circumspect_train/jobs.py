"""Independent jobs side by side: the demo's setups and the experiment's seeds, each trained
and evaluated in a process of its own.

A small model on a few CPU cores does not keep them busy: on the 2-core VM two training
processes of one torch thread each run about 1.5× as many episodes per second together as
one process of two threads (docs/benchmarks.md, "Training"). Each job's numbers depend on its
own arguments only (``threads`` among them), not on how many jobs run at once or in which
order, so ``--jobs 1`` gives the same results, one job after the other. Jobs share nothing
while they run (each builds its own envs and model, and writes its own run and output
directories); a job's exception is raised in the caller once every job has ended, and a
worker whose parent was killed ends too (it would hold its run's lock). This does
not split one training run over processes: that is ``torch.distributed`` (``train.py``).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar

from tqdm import tqdm

from circumspect_train.envs import EnvArgs

T = TypeVar("T")
R = TypeVar("R")


@dataclass
class JobArgs(EnvArgs):
    """:class:`EnvArgs` of the commands whose jobs run side by side (the demo's setups, the
    experiment's seeds)."""

    threads: int = 1  # one per job (the help text is EnvArgs' own)
    jobs: int = 2
    """Jobs trained and evaluated at once (the demo's setups, the experiment's seeds), each in
    a process of its own. The numbers do not depend on it; ``--jobs 1`` runs them one after
    the other in this process."""


_slot: int | None = None
"""This worker's line for its progress bars (None outside a worker of :func:`run_jobs`)."""


PARENT_POLL_S = 0.5
"""How often a worker checks that the process that started it is still there."""


def _start_worker(lock: Any, slots: Any) -> None:
    global _slot
    tqdm.set_lock(lock)
    _slot = slots.get()
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), name="parent-watch", daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    """End this worker once its parent has gone (a ``kill -9`` or the OOM killer ends the
    parent alone, and the pool's own shutdown never runs): else the worker would train on,
    holding its run directory's lock, and a ``--resume`` would be refused until it ended. It
    exits as a SIGKILL would end it, which every writer here survives (docs/reliability.md)."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def run_jobs(job: Callable[[T], R], items: Sequence[T], jobs: int) -> list[R]:
    """``[job(item) for item in items]``, with up to ``jobs`` of them at once in worker
    processes (started fresh, not forked: the env's renderer and torch's thread pools do not
    survive a fork). ``jobs`` ≤ 1, or a single item, runs them here one after the other.
    ``job`` must be a module-level function and its items and results picklable; a script
    that calls this at its top level needs the ``if __name__ == "__main__":`` guard, since
    each worker imports the script's module again."""
    if jobs <= 1 or len(items) <= 1:
        return [job(item) for item in items]
    workers = min(jobs, len(items))
    context = multiprocessing.get_context("spawn")
    slots = context.Queue()
    for slot in range(workers):
        slots.put(slot)
    with ProcessPoolExecutor(workers, context, initializer=_start_worker, initargs=(context.RLock(), slots)) as pool:
        futures = [pool.submit(job, item) for item in items]
        errors = [f.exception() for f in futures]  # waits for every job, failed or not
    for error in errors:
        if error is not None:
            raise error
    return [f.result() for f in futures]


def progress_bar(iterable: Iterable[T], **kwargs: Any) -> tqdm:
    """``tqdm(iterable, **kwargs)``; in a worker of :func:`run_jobs`, on that worker's own line
    and cleared when done, so that the bars of jobs running side by side do not overwrite
    each other."""
    if _slot is not None:
        kwargs |= {"position": _slot, "leave": False}
    return tqdm(iterable, **kwargs)
