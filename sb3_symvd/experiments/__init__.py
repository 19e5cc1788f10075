"""The paper's experiments: configurations x tasks x seeds, learning curves, figures, the generalisation test.

``python -m sb3_symvd.experiments --help`` for the command line; from Python::

    from sb3_symvd.experiments import get_preset, plan_runs, sweep, collect
    specs = plan_runs("distillation", ["block_reaching"], [0, 1, 2], get_preset("cpu"), "results/cpu")
    report = sweep(specs, workers=2)
    frame = collect(specs)   # tidy: experiment, config, task, seed, step, eval_reward, lambda, wall_clock, ...
"""

from sb3_symvd.experiments.configs import (
    CONFIGURATIONS,
    EXPERIMENTS,
    TASKS,
    Configuration,
    Preset,
    get_configuration,
    get_experiment,
    get_preset,
)
from sb3_symvd.experiments.plan import RESULT_COLUMNS, collect, collect_final_evals, plan_runs
from sb3_symvd.experiments.runs import PROGRESS_COLUMNS, RunSpec, run_one
from sb3_symvd.experiments.sweep import SweepReport, sweep

__all__ = [
    "CONFIGURATIONS",
    "EXPERIMENTS",
    "PROGRESS_COLUMNS",
    "RESULT_COLUMNS",
    "TASKS",
    "Configuration",
    "Preset",
    "RunSpec",
    "SweepReport",
    "collect",
    "collect_final_evals",
    "get_configuration",
    "get_experiment",
    "get_preset",
    "plan_runs",
    "run_one",
    "sweep",
]
