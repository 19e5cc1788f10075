"""Collect the orbit experiment (issue 15) without running anything: import the seven-task sweep's finished symvd and
naive_equi runs (the symmetric and naive arms with the learned teachers, identical settings), then write each arm's
tidy CSV, figures and table from the finished runs, and the side-by-side figure of both teachers.

    python results/orbit/collect.py --tasks block_reaching          (from the repository root)

A run is imported only when its ``spec.json`` has this experiment's settings (``RunSpec.is_done`` compares them and
raises otherwise); the seven-task folder is only read.
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
from pathlib import Path

import pandas as pd

from sb3_symvd.experiments import collect, get_preset, plan_runs
from sb3_symvd.experiments.cli import write_figures
from sb3_symvd.experiments.plotting import plot_curves

ROOT = Path("results/orbit")
SEVEN_TASK = Path("results/seven_task")
#: arm folder -> (preset, the label of its teacher in the side-by-side figure)
ARMS = {
    "lightweight": ("cpu_lightweight", "learned teacher"),
    "world_bias": ("cpu_lightweight_world_bias", "world-bias"),
}
SHARED_WITH_SEVEN_TASK = ("symvd", "naive_equi")


def import_seven_task_runs(tasks: list[str], seeds: list[int]) -> list[str]:
    """Copy the finished seven-task runs of :data:`SHARED_WITH_SEVEN_TASK` into the lightweight arm; returns their
    names (runs already there, or not finished there, are left alone)."""
    preset = get_preset(ARMS["lightweight"][0])
    imported = []
    for spec in plan_runs("orbit", tasks, seeds, preset, ROOT / "lightweight", configs=list(SHARED_WITH_SEVEN_TASK)):
        source = dataclasses.replace(spec, run_dir=str(SEVEN_TASK / spec.path.relative_to(ROOT / "lightweight")))
        if spec.is_done() or not source.is_done():
            continue
        shutil.copytree(source.path, spec.path, ignore=shutil.ignore_patterns("owner.lock"), dirs_exist_ok=True)
        imported.append(spec.name)
    return imported


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["block_reaching"])
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    seeds = list(range(args.seeds))
    for name in import_seven_task_runs(args.tasks, seeds):
        print(f"imported {name} from {SEVEN_TASK}")
    frames = {}
    for arm, (preset, teacher) in ARMS.items():
        frame = collect(plan_runs("orbit", args.tasks, seeds, get_preset(preset), ROOT / arm))
        (ROOT / arm).mkdir(parents=True, exist_ok=True)
        frame.to_csv(ROOT / arm / "orbit.csv", index=False)
        print(f"{arm}: {frame.groupby('config').seed.nunique().to_dict()} finished seeds per configuration")
        if not frame.empty:
            write_figures(frame, ROOT / arm / "orbit", title=f"orbit experiment, {teacher}")
            frames[teacher] = frame.assign(task=frame["task"] + f" ({teacher})")
    if frames:
        plot_curves(
            pd.concat(frames.values(), ignore_index=True), ROOT / "orbit.png", title="orbit vs symmetric vs naive"
        )


if __name__ == "__main__":
    main()
