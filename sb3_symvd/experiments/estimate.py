"""What a sweep costs: seconds per env step measured on its finished runs, and the CPU-time and ETA built from them.

A finished run's ``done.json`` holds its ``cpu_seconds`` (``time.process_time`` of the run: one process, one torch
thread) and ``total_wall_clock``; per env step (``final_step``) they price the runs still to do. The cost of a run
is taken from finished runs of the same configuration and task, else of the same configuration, else of any
configuration; before any run has finished, from :data:`PRIOR`, which says so.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterable
from dataclasses import dataclass

from sb3_symvd.experiments.runs import RunSpec


@dataclass(frozen=True)
class StepCost:
    """Seconds per env step of a whole run (demonstrations, training and evaluations), and where they come from."""

    cpu_s: float
    wall_s: float
    source: str


#: The cost before any run of a sweep has finished, from the README's block-reaching run of the CPU preset
#: (``results/cpu_reaching_1500``: 12 runs of 1,500 env steps with 100 planner demonstrations in 22.5 min on 2
#: workers, idle machine): 0.15 s per env step, demonstrations and evaluations included. A learned teacher costs
#: more (its network labels every step), so the first finished runs replace this number.
PRIOR = StepCost(cpu_s=0.15, wall_s=0.15, source="prior from results/cpu_reaching_1500 (no finished run here yet)")


@dataclass(frozen=True)
class Measurement:
    """One finished run: what it ran and what it cost per env step."""

    config: str
    task: str
    cpu_s_per_step: float
    wall_s_per_step: float


def measurement_of(spec: RunSpec) -> Measurement | None:
    """The per-step cost of ``spec``'s finished run, or ``None`` (not finished, or finished before runs recorded
    ``cpu_seconds``: then its wall-clock stands for both)."""
    done = spec.path / "done.json"
    if not done.is_file():
        return None
    summary = json.loads(done.read_text())
    steps = summary.get("final_step") or 0
    if steps <= 0:
        return None
    wall = float(summary["total_wall_clock"])
    cpu = float(summary.get("cpu_seconds", wall))
    return Measurement(spec.config, spec.task, cpu / steps, wall / steps)


class CostModel:
    """Prices runs from the measurements of finished ones (see the module docstring)."""

    def __init__(self, measurements: Iterable[Measurement] = ()):
        self.measurements: list[Measurement] = list(measurements)

    @classmethod
    def from_specs(cls, specs: Iterable[RunSpec]) -> CostModel:
        return cls(m for m in map(measurement_of, specs) if m is not None)

    def add(self, measurement: Measurement | None) -> None:
        if measurement is not None:
            self.measurements.append(measurement)

    def step_cost(self, config: str, task: str) -> StepCost:
        """The median per-step cost of the closest finished runs: same configuration and task, same configuration,
        any run; :data:`PRIOR` when none has finished."""
        for matches, what in (
            (lambda m: m.config == config and m.task == task, f"{config} on {task}"),
            (lambda m: m.config == config, config),
            (lambda m: True, "all configurations"),
        ):
            chosen = [m for m in self.measurements if matches(m)]
            if chosen:
                return StepCost(
                    cpu_s=statistics.median(m.cpu_s_per_step for m in chosen),
                    wall_s=statistics.median(m.wall_s_per_step for m in chosen),
                    source=f"measured on {len(chosen)} finished run(s) of {what}",
                )
        return PRIOR

    def run_seconds(self, spec: RunSpec, kind: str = "wall_s") -> float:
        """Estimated seconds (``"cpu_s"`` or ``"wall_s"``) of the whole of ``spec``."""
        return getattr(self.step_cost(spec.config, spec.task), kind) * spec.preset.total_timesteps

    def cpu_seconds(self, specs: Iterable[RunSpec]) -> float:
        return sum(self.run_seconds(spec, "cpu_s") for spec in specs)

    def eta_seconds(self, queued: Iterable[RunSpec], running: Iterable[tuple[RunSpec, int]], workers: int) -> float:
        """Wall-clock seconds until the sweep ends: the queued runs' estimates plus the rest of each running run
        (``running``: pairs of a run and the env steps it has done), shared by ``workers`` processes."""
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        remaining = sum(self.run_seconds(spec) for spec in queued)
        for spec, steps_done in running:
            left = max(spec.preset.total_timesteps - steps_done, 0)
            remaining += self.step_cost(spec.config, spec.task).wall_s * left
        return remaining / workers


def duration_text(seconds: float) -> str:
    """``"2 h 05 min"``, ``"12 min"`` or ``"40 s"``."""
    seconds = max(float(seconds), 0.0)
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes = round(seconds / 60)
    if minutes < 60:
        return f"{minutes} min"
    return f"{minutes // 60} h {minutes % 60:02d} min"


def estimate_text(model: CostModel, specs: list[RunSpec], workers: int) -> str:
    """The line a sweep prints before it starts: runs, CPU time and wall-clock at ``workers`` processes, the
    per-step costs used and where they come from."""
    if not specs:
        return "estimate: nothing to run"
    costs = {(s.config, s.task): model.step_cost(s.config, s.task) for s in specs}
    sources = sorted({cost.source for cost in costs.values()})
    per_step = sorted({f"{cost.cpu_s:.3f}" for cost in costs.values()})
    cpu, wall = model.cpu_seconds(specs), model.eta_seconds(specs, (), workers)
    return (
        f"estimate: {len(specs)} run(s), {sum(s.preset.total_timesteps for s in specs)} env steps, "
        f"~{duration_text(cpu)} of CPU time, ~{duration_text(wall)} "
        f"wall-clock with {workers} worker(s) (CPU s/step {', '.join(per_step)}; {'; '.join(sources)})"
    )
