"""Run independent tasks serially, on a local process pool, or on a Dask cluster, with one progress bar.

The training set (:mod:`ecocruise.tuning`) and the evaluation grid (:mod:`ecocruise.evaluation`) are both
lists of independent, picklable tasks whose results are gathered by index. :func:`run_tasks` runs such a
list on the executor the user chose and calls back as each task finishes, so that the caller can cache,
count or report it. The order in which tasks finish depends on the executor; the results do not (each task
is a pure function of its arguments), which the tests check on a loopback Dask cluster.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["EXECUTORS", "DaskUnavailableError", "Progress", "resolve_executor", "run_tasks", "pool_context"]

#: Executors accepted by :func:`run_tasks` ("dask" needs a scheduler address).
EXECUTORS = ("local", "serial", "dask")


class DaskUnavailableError(RuntimeError):
    """A Dask scheduler was asked for but ``dask.distributed`` is not installed."""


def resolve_executor(executor: str, scheduler: str | None) -> str:
    """The executor to use: ``executor`` checked against :data:`EXECUTORS`; a scheduler address implies "dask".

    Raises ``ValueError`` for an unknown executor, "serial" with a scheduler, or "dask" without one.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if scheduler is not None:
        if executor == "serial":
            raise ValueError("executor='serial' conflicts with a Dask scheduler address")
        return "dask"
    if executor == "dask":
        raise ValueError("executor='dask' needs a scheduler address, e.g. scheduler='tcp://127.0.0.1:8786'")
    return executor


def pool_context():  # noqa: ANN201 - a multiprocessing context
    """Start method of the local pool: fork on Linux, spawn elsewhere.

    spawn and forkserver re-import the caller's main module in every child, which breaks any script without an
    ``if __name__ == "__main__":`` guard; fork does not, and starts in milliseconds. The children only run numpy
    code, and the pool forks before the progress bar starts its monitor thread. macOS gets spawn (fork is unsafe
    with its system libraries).
    """
    import multiprocessing

    if sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


class Progress:
    """A tqdm bar on stderr, created on :meth:`start` (after a forking pool has started its workers)."""

    def __init__(self, total: int, initial: int, desc: str, enabled: bool, unit: str = "unit") -> None:
        self.total, self.initial, self.desc, self.enabled, self.unit = total, initial, desc, enabled, unit
        self._bar = None

    def start(self) -> None:
        if self._bar is None and self.enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, initial=self.initial, desc=self.desc, unit=self.unit, file=sys.stderr,
                             leave=False)

    def update(self, what: str | None = None) -> None:
        self.start()
        if self._bar is not None:
            if what:
                self._bar.set_postfix_str(what, refresh=False)
            self._bar.update(1)

    def write(self, message: str, writer: Callable[[str], None]) -> None:
        """Pass ``message`` to ``writer`` with the bar cleared around it, so that the two do not interleave."""
        if self._bar is None:
            writer(message)
            return
        from tqdm import tqdm

        with tqdm.external_write_mode(file=sys.stderr):
            writer(message)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


OnDone = Callable[[int, Any], None]


def _run_serial(fn: Callable[[Any], Any], tasks: Sequence[Any], on_done: OnDone) -> None:
    for i, task in enumerate(tasks):
        try:
            res = fn(task)
        except Exception as exc:  # noqa: BLE001 - reported per task by on_done
            on_done(i, exc)
        else:
            on_done(i, res)


def _ignore_sigint() -> None:
    """Pool worker initializer: Ctrl-C is the parent's to handle (it stops the workers itself, at once)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stop_workers(pool) -> None:  # noqa: ANN001 - a ProcessPoolExecutor
    """Terminate a pool's worker processes now, instead of letting them finish their current task.

    ``shutdown(cancel_futures=True)`` only drops the queued tasks, and the interpreter's exit then waits for
    the running ones (a DP unit takes tens of seconds), so an interrupted run would hang that long. The
    executor has no public way to do this before Python 3.14 (``terminate_workers``).
    """
    terminate = getattr(pool, "terminate_workers", None)
    if terminate is not None:
        terminate()
        return
    for proc in list(getattr(pool, "_processes", {}).values()):
        if proc.is_alive():
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def _run_local(fn: Callable[[Any], Any], tasks: Sequence[Any], max_workers: int | None, on_done: OnDone,
               started: Callable[[], None]) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    workers = min(max_workers or os.cpu_count() or 1, len(tasks))
    if workers <= 1:
        started()
        _run_serial(fn, tasks, on_done)
        return
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=pool_context(), initializer=_ignore_sigint)
    try:
        # With fork the pool starts all its workers at the first submit: before any thread of ours exists.
        futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
        started()
        for fut in as_completed(futures):
            exc = fut.exception()
            on_done(futures[fut], exc if exc is not None else fut.result())
    except BaseException:
        _stop_workers(pool)
        raise
    pool.shutdown(wait=True)


def _run_dask(fn: Callable[[Any], Any], tasks: Sequence[Any], scheduler: str, connect_timeout_s: float,
              on_done: OnDone, key_prefix: str) -> None:
    try:
        from dask.distributed import Client, as_completed
    except ImportError as exc:
        raise DaskUnavailableError("a Dask scheduler was given but dask.distributed is not installed; install the "
                                   "'cluster' extra: pip install 'ecocruise[cluster]'") from exc
    client = Client(scheduler, timeout=connect_timeout_s)
    try:
        import uuid

        run = uuid.uuid4().hex[:12]
        futures = {client.submit(fn, t, key=f"{key_prefix}-{run}-{i}", pure=False): i for i, t in enumerate(tasks)}
        for fut in as_completed(list(futures)):
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - a failed task is reported per task
                on_done(futures[fut], exc)
            else:
                on_done(futures[fut], res)
    finally:
        client.close()


def run_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], executor: str = "local", scheduler: str | None = None,
              on_done: OnDone | None = None, started: Callable[[], None] | None = None,
              max_workers: int | None = None, connect_timeout_s: float = 30.0,
              key_prefix: str = "ecocruise-task") -> list[Any]:
    """Apply ``fn`` to every task and return the outcomes in task order.

    Parameters
    ----------
    fn : a module-level (picklable) function of one task
    tasks : the tasks (picklable)
    executor : "local" (a process pool of ``max_workers``, default the CPU count), "serial" (this process) or
        "dask" (needs ``scheduler``)
    scheduler : address of a Dask distributed scheduler (implies "dask"); the workers need the same ecocruise
    on_done : called in this process as ``on_done(index, outcome)`` when a task finishes, in completion order;
        ``outcome`` is the result or the exception the task raised
    started : called once the workers run (the place to start a progress bar after a fork)
    max_workers : size of the local pool
    connect_timeout_s : how long to wait for the Dask scheduler [s]
    key_prefix : Dask task keys start with it (one run's keys never collide with another's)

    Returns
    -------
    list
        One outcome per task, in the order of ``tasks``: its result, or the exception it raised (a failed
        task never stops the others).
    """
    ex = resolve_executor(executor, scheduler)
    if max_workers is not None and (isinstance(max_workers, bool) or not isinstance(max_workers, int)
                                    or max_workers < 1):
        raise ValueError(f"max_workers must be a positive integer or None, got {max_workers!r}")
    outcomes: list[Any] = [None] * len(tasks)
    user_done = on_done
    user_started = started if started is not None else (lambda: None)

    def done(i: int, outcome: Any) -> None:
        outcomes[i] = outcome
        if user_done is not None:
            user_done(i, outcome)

    if not tasks:
        return outcomes
    if ex == "serial":
        user_started()
        _run_serial(fn, tasks, done)
    elif ex == "local":
        _run_local(fn, tasks, max_workers, done, user_started)
    else:
        user_started()
        _run_dask(fn, tasks, scheduler, connect_timeout_s, done, key_prefix)  # type: ignore[arg-type]
    return outcomes
