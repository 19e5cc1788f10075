"""Watching a sweep: runs done / running / failed, the latest evaluation of each running run, and the ETA.

:class:`SweepMonitor` holds the state (the sweep tells it when a run starts and finishes; a running run's latest
evaluation is the last row of its ``progress.csv``, which the run appends as it goes). Two displays show it:

* :class:`RichDisplay` (a terminal): a ``rich`` live table, redrawn every two seconds, with the sweep's log lines
  printed above it.
* :class:`PlainDisplay` (a log file, CI, ``nohup``): the sweep's log lines, each run's end followed by the counts and
  the ETA, and every ``heartbeat_s`` seconds a status block with each running run's latest evaluation.
"""

from __future__ import annotations

import csv
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sb3_symvd.experiments.estimate import CostModel, duration_text, measurement_of
from sb3_symvd.experiments.runs import RunSpec

DISPLAYS = ("auto", "rich", "plain")


@dataclass(frozen=True)
class Evaluation:
    step: int
    eval_reward: float


def latest_evaluation(spec: RunSpec) -> Evaluation | None:
    """The last row of the run's ``progress.csv`` (``None`` before its first evaluation)."""
    try:
        with (spec.path / "progress.csv").open(newline="") as handle:
            rows = list(csv.DictReader(handle))
    except OSError:
        return None
    for row in reversed(rows):  # a row being written may be cut short
        try:
            return Evaluation(int(row["step"]), float(row["eval_reward"]))
        except (KeyError, TypeError, ValueError):
            continue
    return None


class SweepMonitor:
    """The live state of a sweep. ``counts`` returns (done, failed, busy) as the sweep's report has them.

    :param clock: seconds, monotonic (injectable for tests).
    """

    def __init__(
        self,
        workers: int,
        costs: CostModel,
        counts: Callable[[], tuple[int, int, int]],
        clock: Callable[[], float] = time.monotonic,
    ):
        self.workers, self.costs, self.counts, self.clock = workers, costs, counts, clock
        self.total = 0
        self.queued: dict[str, RunSpec] = {}
        self.running: dict[str, tuple[RunSpec, float]] = {}
        self.recent: list[str] = []
        self._lock = threading.Lock()

    def set_total(self, total: int) -> None:
        self.total = total

    def queue(self, specs: list[RunSpec]) -> None:
        with self._lock:
            self.queued = {spec.name: spec for spec in specs}

    def started(self, spec: RunSpec) -> None:
        with self._lock:
            self.queued.pop(spec.name, None)
            self.running[spec.name] = (spec, self.clock())

    def finished(self, spec: RunSpec, line: str) -> None:
        """``spec`` ended (``line`` says how); a finished run's cost is measured for the ETA."""
        with self._lock:
            self.queued.pop(spec.name, None)
            self.running.pop(spec.name, None)
            self.costs.add(measurement_of(spec))
            self.recent = [*self.recent[-4:], line.strip()]

    def eta_seconds(self) -> float:
        with self._lock:
            running = [
                (spec, (latest_evaluation(spec) or Evaluation(0, 0.0)).step) for spec, _ in self.running.values()
            ]
            queued = list(self.queued.values())
        return self.costs.eta_seconds(queued, running, self.workers)

    def status_line(self) -> str:
        """``"3/84 done, 2 running, 0 failed, 79 queued; ETA 5 h 10 min"``."""
        done, failed, busy = self.counts()
        parts = [f"{done}/{self.total} done", f"{len(self.running)} running", f"{failed} failed"]
        parts.append(f"{len(self.queued)} queued")
        if busy:
            parts.append(f"{busy} busy (another process)")
        return ", ".join(parts) + f"; ETA {duration_text(self.eta_seconds())}"

    def running_rows(self) -> list[tuple[str, str, str, str]]:
        """Per running run: name, steps done / total, latest evaluation reward, time since it started."""
        now = self.clock()
        with self._lock:
            running = list(self.running.values())
        rows = []
        for spec, started in running:
            latest = latest_evaluation(spec)
            steps = f"{latest.step if latest else 0}/{spec.preset.total_timesteps}"
            reward = f"{latest.eval_reward:.2f}" if latest else "–"
            rows.append((spec.name, steps, reward, duration_text(now - started)))
        return rows

    def status_block(self) -> str:
        lines = [f"[sweep] {self.status_line()}"]
        lines += [
            f"  running {name}: step {steps}, eval {reward}, {age}" for name, steps, reward, age in self.running_rows()
        ]
        return "\n".join(lines)


class PlainDisplay:
    """Log lines for a non-terminal: each event line with the counts and ETA appended, and a status block every
    ``heartbeat_s`` seconds (0: none)."""

    def __init__(self, monitor: SweepMonitor, log: Callable[[str], Any] = print, heartbeat_s: float = 300.0):
        self.monitor, self._log, self.heartbeat_s = monitor, log, heartbeat_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def log(self, line: str) -> None:
        self._log(line)

    def event(self, line: str) -> None:
        """A run ended: ``line`` and, after it, where the sweep stands."""
        self._log(f"{line}  [{self.monitor.status_line()}]")

    def __enter__(self) -> PlainDisplay:
        if self.heartbeat_s > 0:
            self._thread = threading.Thread(target=self._heartbeat, name="sweep-heartbeat", daemon=True)
            self._thread.start()
        return self

    def _heartbeat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            self._log(self.monitor.status_block())

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


class RichDisplay:
    """A ``rich`` live table of the sweep in a terminal; log lines print above it."""

    def __init__(self, monitor: SweepMonitor, console: Any = None):
        from rich.console import Console
        from rich.live import Live

        self.monitor = monitor
        self.console = console or Console()
        self._live = Live(console=self.console, get_renderable=self.renderable, refresh_per_second=0.5, transient=False)

    def renderable(self) -> Any:
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        table = Table(title=self.monitor.status_line(), title_justify="left", expand=False)
        table.add_column("running run", overflow="fold")  # long names wrap rather than lose the seed
        for column in ("steps", "latest eval", "time"):
            table.add_column(column, justify="right")
        for row in self.monitor.running_rows():
            table.add_row(*row)
        recent = [Text(line, style="dim") for line in self.monitor.recent]
        return Group(table, *recent)

    def log(self, line: str) -> None:
        self.console.print(line, highlight=False, markup=False)

    def event(self, line: str) -> None:
        self.log(line)

    def __enter__(self) -> RichDisplay:
        self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._live.stop()


def make_display(
    kind: str, monitor: SweepMonitor, log: Callable[[str], Any] = print, heartbeat_s: float = 300.0
) -> PlainDisplay | RichDisplay:
    """``"rich"``, ``"plain"``, or ``"auto"``: rich when standard output is a terminal, plain otherwise."""
    if kind not in DISPLAYS:
        raise ValueError(f"Unknown display {kind!r}; expected one of {DISPLAYS}")
    if kind == "rich" or (kind == "auto" and sys.stdout.isatty()):
        return RichDisplay(monitor)
    return PlainDisplay(monitor, log, heartbeat_s)
