"""Run many :class:`RunSpec` s: in parallel worker processes (default), serially, or on a Ray cluster.

Resuming: a run whose ``done.json`` exists is skipped, so re-running an interrupted sweep picks up where it stopped
(an unfinished run restarts from scratch). Failures: every failed attempt leaves ``attempt_<k>.error`` (the
traceback) in the run's directory; a failed run is retried up to ``retries`` times and, if it still fails, listed in
the :class:`SweepReport` (and by the CLI, which then exits non-zero) -- never silently dropped.

A worker process that dies (segfault, out of memory) breaks the whole ``ProcessPoolExecutor``: every run still in
flight in that pool is then recorded as failed with the same error and retried in a fresh pool.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

from sb3_symvd.experiments.runs import RunSpec, run_one

BACKENDS = ("local", "serial", "ray")

Outcome = dict[str, Any] | BaseException


@dataclass
class SweepReport:
    """What a sweep did: run names completed now, skipped (already done) and failed (name -> last error)."""

    completed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    attempts: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed

    def summary(self) -> str:
        lines = [
            f"{len(self.completed)} completed, {len(self.skipped)} skipped (already done), {len(self.failed)} failed"
        ]
        lines += [f"  FAILED {name} after {self.attempts[name]} attempt(s): {err}" for name, err in self.failed.items()]
        return "\n".join(lines)


def _init_worker() -> None:
    import torch as th

    th.set_num_threads(1)


def run_local(specs: list[RunSpec], workers: int) -> Iterator[tuple[RunSpec, Outcome]]:
    """Runs ``specs`` in ``workers`` spawned processes (one fresh process per run, one torch thread each)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    context = mp.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker, max_tasks_per_child=1) as pool:
        futures = {pool.submit(run_one, spec): spec for spec in specs}
        for future in as_completed(futures):
            try:
                yield futures[future], future.result()
            except BaseException as error:  # noqa: BLE001 - every failure is recorded and reported
                yield futures[future], error


def run_serial(specs: list[RunSpec]) -> Iterator[tuple[RunSpec, Outcome]]:
    """Runs ``specs`` one after the other in this process (debugging, notebooks)."""
    for spec in specs:
        try:
            yield spec, run_one(spec)
        except Exception as error:  # noqa: BLE001
            yield spec, error


def run_ray(specs: list[RunSpec], address: str | None = None) -> Iterator[tuple[RunSpec, Outcome]]:
    """Runs ``specs`` as Ray tasks (one CPU each) on the cluster at ``address`` (``None``: start a local one).

    Run directories must be on storage that every Ray node sees (e.g. a shared file system).
    """
    try:
        import ray
    except ImportError as error:
        raise ImportError("the 'ray' backend needs Ray: pip install 'sb3-symvd[experiments]'") from error
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote_run = ray.remote(num_cpus=1, max_retries=0)(run_one)
    pending = {remote_run.remote(spec): spec for spec in specs}
    while pending:
        (ready,), _ = ray.wait(list(pending), num_returns=1)
        spec = pending.pop(ready)
        try:
            yield spec, ray.get(ready)
        except Exception as error:  # noqa: BLE001
            yield spec, error


def _describe(error: BaseException) -> tuple[str, str]:
    """(one-line message, full traceback text incl. the worker's remote traceback)."""
    text = "".join(traceback.format_exception(error))
    cause = error.__cause__
    if cause is not None and type(cause).__name__ == "_RemoteTraceback":
        text = f"{cause}\n{text}"
    return f"{type(error).__name__}: {error}".splitlines()[0], text


def sweep(
    specs: Iterable[RunSpec],
    backend: str = "local",
    workers: int = 2,
    retries: int = 1,
    ray_address: str | None = None,
    log: Any = print,
) -> SweepReport:
    """Runs every spec not yet done; retries failures ``retries`` times; returns what happened."""
    if backend not in BACKENDS:
        raise ValueError(f"Unknown backend {backend!r}; expected one of {BACKENDS}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    report = SweepReport()
    todo: list[RunSpec] = []
    for spec in specs:
        if spec.is_done():
            report.skipped.append(spec.name)
        else:
            todo.append(spec)
    for attempt in range(1, retries + 2):
        if not todo:
            break
        log(f"attempt {attempt}: {len(todo)} run(s) on backend {backend!r}")
        if backend == "local":
            outcomes = run_local(todo, min(workers, len(todo)))
        elif backend == "serial":
            outcomes = run_serial(todo)
        else:
            outcomes = run_ray(todo, ray_address)
        failed_now: list[RunSpec] = []
        for spec, outcome in outcomes:
            report.attempts[spec.name] = attempt
            if isinstance(outcome, BaseException):
                message, text = _describe(outcome)
                spec.path.mkdir(parents=True, exist_ok=True)
                (spec.path / f"attempt_{attempt}.error").write_text(text)
                report.failed[spec.name] = message
                failed_now.append(spec)
                log(f"  failed {spec.name}: {message}")
            else:
                report.failed.pop(spec.name, None)
                report.completed.append(spec.name)
                log(f"  done   {spec.name}: final eval reward {outcome['final_eval_reward']:.3f}")
        todo = failed_now
    return report
