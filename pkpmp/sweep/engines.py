"""Where a study's cells run: in this process, in local processes, or as Ray tasks.

pkpmp schedules nothing itself. Each engine is handed batches of cells (a batch is one engine task: one
call of :func:`run_batch`) and yields each batch's outcomes as it finishes, so the driver stores every
finished cell at once (a later failure or Ctrl-C keeps it).

- ``serial``: :func:`run_batch` in this process, in order.
- ``process``: :class:`concurrent.futures.ProcessPoolExecutor` with the ``forkserver`` start method (a fresh
  server process imports pkpmp and torch once, then forks each worker from it: no fork of a process whose
  torch thread pools are running, and no re-import per worker).
- ``ray``: ``ray.remote(num_cpus=1)`` tasks, collected with ``ray.wait``; a local Ray started for the run
  (``ray.init(num_cpus=workers)``, shut down at the end) or an existing cluster (``address``, e.g.
  ``ray://head:10001`` or ``auto``). A task costs Ray a fixed overhead (``benchmarks/sweep.py`` measures it
  per cell): give cheap cells a ``batch``.

Every cell runs torch on one thread (:func:`run_batch`), so one worker is one core and the same cell gives
the same numbers under every engine.
"""

from __future__ import annotations

import datetime as _dt
import logging
import multiprocessing
import os
import platform
import time
from collections.abc import Callable, Iterator
from typing import Any

from pkpmp.errors import ConfigError, PkpmpError

__all__ = ["ENGINES", "run_batch", "run_batches", "machine"]

ENGINES = ("serial", "process", "ray")

Cell = tuple[str, dict[str, Any]]  # (task name, complete parameters)
Outcome = dict[str, Any]


def machine() -> str:
    """The host a cell ran on, for the results table: node name, CPU count, Python."""
    return f"{platform.node()} ({os.cpu_count()} CPUs, {platform.machine()}, Python {platform.python_version()})"


def _one_line(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return text if isinstance(e, PkpmpError) else f"{type(e).__name__}: {text}"[:300]


def run_batch(batch: list[Cell]) -> list[Outcome]:
    """Run cells one after another (torch on one thread, restored after); a failing cell becomes an outcome
    with its one-line error and the next one runs. Ctrl-C is not caught."""
    import torch

    from pkpmp.sweep.tasks import TASKS

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    outcomes = []
    try:
        for task, params in batch:
            t0 = time.perf_counter()
            try:
                metrics, files = TASKS[task].run(params)
                error = None
            except Exception as e:  # a cell's failure is its result; the study goes on
                metrics, files, error = {}, {}, _one_line(e)
            outcomes.append({"metrics": metrics, "files": files, "error": error, "seconds": time.perf_counter() - t0,
                             "machine": machine(), "finished": _dt.datetime.now(_dt.timezone.utc).isoformat(
                                 timespec="seconds")})  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    return outcomes


def _serial(batches: list[list[Cell]]) -> Iterator[tuple[int, list[Outcome]]]:
    for i, b in enumerate(batches):
        yield i, run_batch(b)


def _process(batches: list[list[Cell]], workers: int) -> Iterator[tuple[int, list[Outcome]]]:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("forkserver")
    # the server imports what every cell needs once; each worker forks from it with them loaded
    context.set_forkserver_preload(["torch", "pkpmp.sweep.engines", "pkpmp.sweep.tasks", "pkpmp.robot.loader",
                                    "pkpmp.pmp", "pkpmp.kinematics.safety", "pkpmp.learn"])  # fmt: skip
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)
    try:
        pending = {pool.submit(run_batch, b): i for i, b in enumerate(batches)}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield pending.pop(f), f.result()
    finally:  # Ctrl-C or a broken worker: drop what has not started, do not wait for it
        pool.shutdown(wait=False, cancel_futures=True)


def _ray(batches: list[list[Cell]], workers: int, address: str | None) -> Iterator[tuple[int, list[Outcome]]]:
    try:
        import ray
    except ImportError:
        raise ConfigError('--engine ray needs Ray: pip install "pkpmp[cluster]" (or pip install ray)') from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, logging_level=logging.ERROR, log_to_driver=False)
        else:  # a local Ray for this run only, no dashboard, its logs kept out of the study's output
            ray.init(num_cpus=workers, include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False)
    pending: dict = {}
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(run_batch)
        pending = {task.remote(b): i for i, b in enumerate(batches)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)
    finally:  # Ctrl-C or a failure: what has not finished is cancelled
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def run_batches(
    batches: list[list[Cell]], engine: str = "serial", workers: int | None = None, address: str | None = None
) -> Iterator[tuple[int, list[Outcome]]]:
    """Yield ``(batch index, outcomes)`` as batches finish, on the chosen engine.

    Args:
        workers: processes (``process``) or CPUs of a local Ray (``ray``); default: this machine's CPUs.
        address: an existing Ray cluster (``ray`` only).

    Raises:
        ConfigError: unknown engine, workers out of range, ``address`` without Ray, Ray not installed.
    """
    if engine not in ENGINES:
        raise ConfigError(f"unknown engine {engine!r}; valid: {', '.join(ENGINES)}")
    if address and engine != "ray":
        raise ConfigError("--address names a Ray cluster: use it with --engine ray")
    n = workers if workers is not None else (os.cpu_count() or 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 4096:
        raise ConfigError(f"--workers must be an integer in [1, 4096]; got {workers!r}")
    runners: dict[str, Callable[[], Iterator[tuple[int, list[Outcome]]]]] = {
        "serial": lambda: _serial(batches),
        "process": lambda: _process(batches, n),
        "ray": lambda: _ray(batches, n, address),
    }
    return runners[engine]()
