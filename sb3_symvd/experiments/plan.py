"""Turn (experiment, tasks, seeds, preset) into the list of runs, and their results into one tidy table."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_symvd.experiments.configs import (
    LEARNED_TEACHER_COMMAND,
    LEARNED_TEACHERS_DIR,
    Preset,
    get_configuration,
    get_experiment,
)
from sb3_symvd.experiments.runs import PROGRESS_COLUMNS, RunSpec, env_id_for

#: Columns of the tidy CSV of a sweep: the progress columns plus the experiment and the run's teacher reward.
RESULT_COLUMNS = ("experiment", *PROGRESS_COLUMNS, "teacher_reward")


def check_teachers(preset: Preset, tasks: list[str]) -> None:
    """Fail before any run when a task has no teacher, or its checkpoint file is missing (naming the command that
    trains a missing learned teacher)."""
    for task in tasks:
        spec = preset.teacher_for(task)
        while isinstance(spec.get("teacher"), dict):  # a wrapper's spec (world_bias): its base's checkpoint
            spec = spec["teacher"]
        path = spec.get("path") if spec.get("kind") == "policy" else None
        if path is not None and not Path(path).is_file():
            hint = (
                f"train it with `{LEARNED_TEACHER_COMMAND.format(task=task)}` (results/teachers/README.md)"
                if Path(path).parts[:2] == Path(LEARNED_TEACHERS_DIR).parts
                else "check the teacher spec's path"
            )
            raise ValueError(f"no teacher checkpoint for {task} at {path} (from {Path.cwd()}): {hint}")


#: Teacher kinds that read the env's front view and instruction, not the student's observation.
VLA_TEACHER_KINDS = ("vla_http", "vla_local")


def check_orbit_teachers(preset: Preset, tasks: list[str], configs: list[str]) -> None:
    """Fail before any run when an orbit configuration meets a VLA teacher: the orbit target queries the teacher on
    the turned student observations ``L_g s``, and a VLA sees a fixed front-view image, not that observation."""
    from sb3_symvd.symvd_sac.symvd_sac import ORBIT_MODES

    orbit = [name for name in configs if get_configuration(name).distill in ORBIT_MODES]
    for task in tasks if orbit else []:
        spec = preset.teacher_for(task)
        while isinstance(spec.get("teacher"), dict):  # a wrapper's spec: its base reads what the base reads
            spec = spec["teacher"]
        if spec.get("kind") in VLA_TEACHER_KINDS and not spec.get("send_observation", False):
            raise ValueError(
                f"configurations {orbit} do not apply to {task}'s {spec['kind']} teacher: orbit distillation queries "
                "the teacher on turned copies of the student's observation, but a VLA sees the front-view image and "
                "the instruction, not the student's view; leave them out (e.g. --configs sac naive symvd)"
            )


def plan_runs(
    experiment: str,
    tasks: list[str],
    seeds: list[int],
    preset: Preset,
    out_dir: str | Path,
    configs: list[str] | None = None,
    train_env_kwargs: dict[str, Any] | None = None,
    final_eval_env_kwargs: dict[str, dict[str, Any]] | None = None,
    run_group: str = "standard",
) -> list[RunSpec]:
    """One :class:`RunSpec` per configuration x task x seed.

    Run folders: ``<out_dir>/runs/<run_group>/<config>/<task>/seed_<k>``. Experiments that share a configuration
    (``naive`` is in ``distillation`` and ``adaptive``) share its runs; a different training setup (the restricted
    initial configurations of the generalisation test) needs its own ``run_group``. ``configs`` defaults to the
    experiment's configurations (:data:`EXPERIMENTS`). Each run gets the preset's settings for its task
    (:meth:`Preset.for_task`: its own budget); every task's env id and teacher are checked first
    (:func:`check_teachers`).
    """
    names = list(configs) if configs else list(get_experiment(experiment))
    for name in names:
        get_configuration(name)  # fail early on a typo
    if not tasks or not seeds:
        raise ValueError(f"need at least one task and one seed, got tasks={tasks} seeds={seeds}")
    for task in tasks:  # here, not in a worker after the sweep has started
        try:
            env_id_for(task)
        except ImportError as error:
            raise ValueError(f"task {task!r}: cannot import its module ({error})") from None
    check_teachers(preset, tasks)
    check_orbit_teachers(preset, tasks, names)
    root = Path(out_dir) / "runs" / run_group
    return [
        RunSpec(
            experiment=experiment,
            config=config,
            task=task,
            seed=seed,
            run_dir=str(root / config / task.replace("/", "_").replace(":", "_") / f"seed_{seed}"),
            preset=preset.for_task(task),
            train_env_kwargs=dict(train_env_kwargs or {}),
            final_eval_env_kwargs=dict(final_eval_env_kwargs or {}),
        )
        for seed in seeds  # seed-major: an interrupted sweep has every configuration for its first seeds
        for task in tasks
        for config in names
    ]


def collect(specs: list[RunSpec]) -> pd.DataFrame:
    """The tidy table (:data:`RESULT_COLUMNS`) of every *finished* run of ``specs``."""
    frames = []
    for spec in specs:
        if not spec.is_done():
            continue
        frame = pd.read_csv(spec.path / "progress.csv")
        frame.insert(0, "experiment", spec.experiment)
        frame["teacher_reward"] = json.loads((spec.path / "done.json").read_text()).get("teacher_reward", math.nan)
        frames.append(frame)
    if not frames:
        return pd.DataFrame(columns=list(RESULT_COLUMNS))
    # runs recorded before a column existed (updates, cpu_seconds) read it as NaN
    return pd.concat(frames, ignore_index=True).reindex(columns=list(RESULT_COLUMNS))


def collect_final_evals(specs: list[RunSpec]) -> pd.DataFrame:
    """One row per finished run and final-evaluation split: config, task, seed, split, eval_reward."""
    rows = []
    for spec in specs:
        if spec.is_done():
            final = json.loads((spec.path / "done.json").read_text()).get("final_eval", {})
            rows += [
                {"config": spec.config, "task": spec.task, "seed": spec.seed, "split": split, "eval_reward": value}
                for split, value in final.items()
            ]
    return pd.DataFrame(rows, columns=["config", "task", "seed", "split", "eval_reward"])
