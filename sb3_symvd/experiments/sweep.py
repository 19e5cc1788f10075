"""Run many :class:`RunSpec` s: in parallel worker processes (default), serially, or on a Ray cluster.

Resuming: a run whose ``done.json`` exists is skipped, so re-running an interrupted sweep picks up where it stopped
(an unfinished run restarts from scratch). A run that another live process is writing (its ``owner.lock``, see
:mod:`sb3_symvd.experiments.locks`) is skipped as busy, also when it took the lock after this sweep found the run free
(two sweeps sharing ``--out``); the lock of a dead process is taken over.

Failures: every failed attempt leaves ``attempt_<k>.error`` (the traceback) in the run's directory; a failed run is
retried up to ``retries`` times and, if it still fails, listed in the :class:`SweepReport` (and by the CLI, which
then exits non-zero) -- never silently dropped.

Local backend: one fresh spawned process per run, at most ``workers`` at a time. A worker that dies (segfault, out
of memory, SIGKILL) fails only the run it held. Workers die with the sweep: on Linux each asks the kernel for
SIGKILL when its parent dies (``PR_SET_PDEATHSIG``), elsewhere a watchdog thread exits when the parent is gone.
Ctrl-C (SIGINT to the sweep) stops the workers and reports one line per interrupted run; the workers ignore
SIGINT themselves, so a terminal's Ctrl-C reaches only the sweep.

Watching: before the first run the sweep prints its estimated CPU time and wall-clock (per-step costs measured on its
finished runs, :mod:`sb3_symvd.experiments.estimate`); while it runs, a display (:mod:`sb3_symvd.experiments.monitor`:
a live ``rich`` table in a terminal, log lines otherwise) shows runs done / running / failed, the latest evaluation
of each running run and the ETA.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any

from sb3_symvd.experiments.estimate import CostModel, estimate_text
from sb3_symvd.experiments.locks import RunLocked
from sb3_symvd.experiments.monitor import PlainDisplay, RichDisplay, SweepMonitor, make_display
from sb3_symvd.experiments.runs import RunSpec, run_one

BACKENDS = ("local", "serial", "ray")

#: Linux ``prctl`` option: the signal the kernel sends a process when its parent dies.
_PR_SET_PDEATHSIG = 1


class Interrupted(Exception):
    """The run was stopped by Ctrl-C (SIGINT) before it finished."""


class WorkerDied(RuntimeError):
    """The worker process holding the run exited without a result (killed, segfault, out of memory)."""


Outcome = dict[str, Any] | BaseException


@dataclass
class SweepReport:
    """What a sweep did: run names completed now, skipped (already done), busy (another live process writes them),
    failed (name -> last error) and interrupted (Ctrl-C)."""

    completed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    busy: dict[str, str] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    interrupted: list[str] = field(default_factory=list)
    attempts: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed and not self.interrupted

    @property
    def complete(self) -> bool:
        """Every run is finished: none failed, was interrupted, or was left to another live process (busy)."""
        return self.ok and not self.busy

    def summary(self) -> str:
        counts = [f"{len(self.completed)} completed", f"{len(self.skipped)} skipped (already done)"]
        if self.busy:
            counts.append(f"{len(self.busy)} busy (written by another process)")
        counts.append(f"{len(self.failed)} failed")
        if self.interrupted:
            counts.append(f"{len(self.interrupted)} interrupted")
        lines = [", ".join(counts)]
        lines += [f"  BUSY {name}: {owner}" for name, owner in self.busy.items()]
        if self.busy:
            lines.append(
                f"  results incomplete: {len(self.busy)} busy run(s) are not in this sweep's results; "
                "rerun the same command once their writer has finished"
            )
        lines += [f"  FAILED {name} after {self.attempts[name]} attempt(s): {err}" for name, err in self.failed.items()]
        lines += [f"  INTERRUPTED {name}: restarts from scratch on the next run" for name in self.interrupted]
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ local backend
def _die_with_parent(parent_pid: int) -> None:
    """Make this worker exit when the sweep's process dies, however it dies (SIGKILL included)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0:
                if os.getppid() != parent_pid:  # the parent died before prctl took effect
                    os._exit(1)
                return

    def watchdog() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watchdog, name="die-with-parent", daemon=True).start()


def _worker_main(spec: RunSpec, results: Connection, parent_pid: int) -> None:
    """Entry point of a worker process: run ``spec``, send ``("ok", summary)`` or ``("error", message, text)``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the sweep's to handle
    _die_with_parent(parent_pid)
    import torch as th

    th.set_num_threads(1)
    try:
        results.send(("ok", run_one(spec)))
    except RunLocked as error:
        results.send(("busy", str(error)))
    except BaseException as error:  # noqa: BLE001 - every failure goes back to the sweep
        results.send(("error", *_describe(error)))
    finally:
        results.close()


@dataclass
class _Worker:
    spec: RunSpec
    process: Any
    results: Connection
    message: tuple | None = None


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _exit_reason(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-exitcode).name}"
    return f"exit code {exitcode}"


def _ignore(spec: RunSpec) -> None:
    pass


def run_local(
    specs: list[RunSpec], workers: int, on_start: Callable[[RunSpec], None] = _ignore
) -> Iterator[tuple[RunSpec, Outcome]]:
    """Runs ``specs`` in at most ``workers`` spawned processes at a time (one fresh process per run, one torch
    thread each). Yields each run's summary or error as it finishes; a worker's death fails only its own run;
    ``on_start(spec)`` is called as each worker starts."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    context = mp.get_context("spawn")
    queue, running = list(specs), {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                spec = queue.pop(0)
                receive, send = context.Pipe(duplex=False)
                process = context.Process(
                    target=_worker_main, args=(spec, send, os.getpid()), name=f"sweep:{spec.name}", daemon=True
                )
                with _sigint_ignored():  # inherited through exec: the child never sees a terminal's Ctrl-C
                    process.start()
                send.close()  # the worker holds the only writing end: EOF on the pipe means it is gone
                running[process.sentinel] = _Worker(spec, process, receive)
                on_start(spec)
            ready = wait([*running, *(w.results for w in running.values() if w.message is None)])
            for worker in running.values():
                if worker.message is None and worker.results in ready:
                    with contextlib.suppress(EOFError, OSError):
                        worker.message = worker.results.recv()
            for sentinel in [s for s in ready if s in running]:
                worker = running.pop(sentinel)
                worker.process.join()
                if worker.message is None:
                    with contextlib.suppress(EOFError, OSError):
                        if worker.results.poll():
                            worker.message = worker.results.recv()
                worker.results.close()
                yield worker.spec, _outcome(worker)
    except KeyboardInterrupt:
        for worker in running.values():
            worker.process.terminate()
        for worker in running.values():
            worker.process.join(5)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()
            worker.spec.lock_path.unlink(missing_ok=True)  # its owner is gone
            yield worker.spec, Interrupted(f"pid {worker.process.pid} stopped by Ctrl-C")
        running.clear()
        raise
    finally:
        for worker in running.values():  # the consumer stopped early: leave no orphan
            worker.process.kill()
            worker.process.join()


def _outcome(worker: _Worker) -> Outcome:
    if worker.message is None:
        return WorkerDied(
            f"worker process (pid {worker.process.pid}) died without a result: {_exit_reason(worker.process.exitcode)}"
        )
    if worker.message[0] == "ok":
        return worker.message[1]
    if worker.message[0] == "busy":
        return Busy(worker.message[1])
    _, message, text = worker.message
    return _RemoteError(message, text)


class Busy(Exception):
    """Another live process took the run's lock after this sweep found it free (two sweeps sharing ``--out``): the
    run is booked as busy, not failed, and not retried."""


class _RemoteError(Exception):
    """A run's failure in a worker process, carried back as its one-line message and full traceback."""

    def __init__(self, message: str, text: str):
        super().__init__(message)
        self.message, self.text = message, text


# ------------------------------------------------------------------------------------------- serial and Ray
def run_serial(
    specs: list[RunSpec], on_start: Callable[[RunSpec], None] = _ignore
) -> Iterator[tuple[RunSpec, Outcome]]:
    """Runs ``specs`` one after the other in this process (debugging, notebooks)."""
    for spec in specs:
        on_start(spec)
        try:
            yield spec, run_one(spec)
        except RunLocked as error:
            yield spec, Busy(str(error))
        except KeyboardInterrupt:
            spec.lock_path.unlink(missing_ok=True)
            yield spec, Interrupted("stopped by Ctrl-C")
            raise
        except Exception as error:  # noqa: BLE001
            yield spec, error


def run_ray(
    specs: list[RunSpec], address: str | None = None, on_start: Callable[[RunSpec], None] = _ignore
) -> Iterator[tuple[RunSpec, Outcome]]:
    """Runs ``specs`` as Ray tasks (one CPU each) on the cluster at ``address`` (``None``: start a local one).

    Run directories must be on storage that every Ray node sees (e.g. a shared file system). ``on_start`` is
    called as each task is submitted (Ray decides when it actually starts).
    """
    try:
        import ray
    except ImportError as error:
        raise ImportError("the 'ray' backend needs Ray: pip install 'sb3-symvd[experiments]'") from error
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote_run = ray.remote(num_cpus=1, max_retries=0)(run_one)
    pending = {remote_run.remote(spec): spec for spec in specs}
    for spec in specs:
        on_start(spec)
    while pending:
        (ready,), _ = ray.wait(list(pending), num_returns=1)
        spec = pending.pop(ready)
        try:
            yield spec, ray.get(ready)
        except Exception as error:  # noqa: BLE001
            yield spec, error


def _describe(error: BaseException) -> tuple[str, str]:
    """(one-line message, full traceback text)."""
    if isinstance(error, _RemoteError):
        return error.message, error.text
    text = "".join(traceback.format_exception(error))
    return f"{type(error).__name__}: {error}".splitlines()[0], text


def sweep(
    specs: Iterable[RunSpec],
    backend: str = "local",
    workers: int = 2,
    retries: int = 1,
    ray_address: str | None = None,
    log: Callable[[str], Any] = print,
    display: str = "plain",
    heartbeat_s: float = 300.0,
) -> SweepReport:
    """Runs every spec not yet done; retries failures ``retries`` times; returns what happened.

    Prints the estimated cost first, then shows the sweep on ``display`` (``"plain"``: lines through ``log``, with a
    status block every ``heartbeat_s`` seconds; ``"rich"``: a live table; ``"auto"``: rich on a terminal).
    Ctrl-C stops the sweep: the runs in flight are listed in ``report.interrupted`` (one log line each) and the
    report is returned; nothing is retried.
    """
    if backend not in BACKENDS:
        raise ValueError(f"Unknown backend {backend!r}; expected one of {BACKENDS}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    specs = list(specs)
    report = SweepReport()
    todo: list[RunSpec] = []
    for spec in specs:
        if spec.is_done():
            report.skipped.append(spec.name)
        elif (owner := spec.owner()) is not None:
            report.busy[spec.name] = f"written by pid {owner['pid']} on {owner['host']}"
            log(f"  busy   {spec.name}: {report.busy[spec.name]} (skipped; rerun once it has finished)")
        else:
            todo.append(spec)
    parallel = 1 if backend == "serial" else min(workers, max(len(todo), 1))
    costs = CostModel.from_specs(specs)
    log(estimate_text(costs, todo, parallel))
    monitor = SweepMonitor(
        parallel, costs, lambda: (len(report.completed) + len(report.skipped), len(report.failed), len(report.busy))
    )
    monitor.set_total(len(specs))
    with make_display(display, monitor, log, heartbeat_s) as view:
        for attempt in range(1, retries + 2):
            if not todo:
                break
            monitor.queue(todo)
            view.log(f"attempt {attempt}: {len(todo)} run(s) on backend {backend!r}")
            if backend == "local":
                outcomes = run_local(todo, min(workers, len(todo)), monitor.started)
            elif backend == "serial":
                outcomes = run_serial(todo, monitor.started)
            else:
                outcomes = run_ray(todo, ray_address, monitor.started)
            failed_now: list[RunSpec] = []
            try:
                for spec, outcome in outcomes:
                    _record(report, spec, outcome, attempt, failed_now, monitor, view)
            except KeyboardInterrupt:
                for spec, outcome in _after_interrupt(outcomes):
                    _record(report, spec, outcome, attempt, failed_now, monitor, view)
                return report
            todo = failed_now
    return report


def _after_interrupt(outcomes: Iterator[tuple[RunSpec, Outcome]]) -> Iterator[tuple[RunSpec, Outcome]]:
    """The outcomes a backend still reports once Ctrl-C reached the sweep: its in-flight runs as
    :class:`Interrupted`. Ctrl-C may have hit the backend itself (it reported them already and finished) or the
    sweep while the backend waited at a ``yield`` (the interrupt is handed to it there)."""
    try:
        item = outcomes.throw(KeyboardInterrupt)
        while True:
            yield item
            item = next(outcomes)
    except (KeyboardInterrupt, StopIteration):
        return


def _record(
    report: SweepReport,
    spec: RunSpec,
    outcome: Outcome,
    attempt: int,
    failed_now: list[RunSpec],
    monitor: SweepMonitor,
    view: PlainDisplay | RichDisplay,
) -> None:
    """Book one run's outcome into ``report`` (and its traceback into ``attempt_<k>.error``) and show it."""
    report.attempts[spec.name] = attempt
    if isinstance(outcome, Interrupted):
        report.interrupted.append(spec.name)
        line = f"  interrupted {spec.name} ({outcome}); it restarts from scratch on the next run"
    elif isinstance(outcome, Busy):
        report.busy[spec.name] = str(outcome)
        line = f"  busy   {spec.name}: {outcome} (skipped; rerun once it has finished)"
    elif isinstance(outcome, BaseException):
        message, text = _describe(outcome)
        spec.path.mkdir(parents=True, exist_ok=True)
        (spec.path / f"attempt_{attempt}.error").write_text(text)
        report.failed[spec.name] = message
        failed_now.append(spec)
        line = f"  failed {spec.name}: {message}"
    else:
        report.failed.pop(spec.name, None)
        report.completed.append(spec.name)
        line = f"  done   {spec.name}: final eval reward {outcome['final_eval_reward']:.3f}"
    monitor.finished(spec, line)
    view.event(line)
