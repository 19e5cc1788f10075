"""Pair the two studies of the PD-lambda defaults trial by trial and rank the parameter sets by their mean objective.

Each study ran workers with ``--sampler random`` and fixed seeds (0, 1) over the same search space, so every worker
draws the same parameter sequence on both tasks: a parameter set is paired when it completed on both tasks. The
defaults are the set with the highest mean final evaluation reward over the two tasks (ties: the higher
block-reaching reward, then the earlier trial). Run from the repository root::

    python results/optuna/pair_studies.py   # summary.md; per study <study>_{best.yml,history.png,importances.png}
"""

from __future__ import annotations

import math
from pathlib import Path

import optuna
from optuna.trial import TrialState

from sb3_symvd.zoo.report import write_study_report
from sb3_symvd.zoo.sampler import convert_pd_params

HERE = Path(__file__).resolve().parent
STUDIES = {"block_reaching": "symvd_sac_block_reaching", "block_pulling": "symvd_sac_block_pulling"}
ENV_IDS = {"block_reaching": "symvd/BlockReaching-v0", "block_pulling": "symvd/BlockPulling-v0"}


def load(task: str) -> optuna.Study:
    return optuna.load_study(study_name=STUDIES[task], storage=f"sqlite:///{HERE / (STUDIES[task] + '.db')}")


def completed(task: str) -> dict[tuple, optuna.trial.FrozenTrial]:
    """The completed trials of ``task``'s study, keyed by their parameters."""
    return {tuple(sorted(t.params.items())): t for t in load(task).get_trials(states=[TrialState.COMPLETE])}


def main() -> None:
    for task, name in STUDIES.items():
        print(write_study_report(load(task), ENV_IDS[task], {}, convert_pd_params, HERE / name).summary())
    trials = {task: completed(task) for task in STUDIES}
    rows = []
    for key in set.intersection(*(set(t) for t in trials.values())):
        values = {task: trials[task][key].value for task in STUDIES}
        number = trials["block_reaching"][key].number
        rows.append((number, dict(key), values, sum(values.values()) / len(values)))
    rows.sort(key=lambda r: (-r[3], -r[2]["block_reaching"], r[0]))
    names = ("kp_abs", "kd", "lambda_max", "ema_factor")
    lines = [
        "| rank | trial (reaching) | " + " | ".join(names) + " | " + " | ".join(STUDIES) + " | mean |",
        "|" + "---|" * (len(names) + len(STUDIES) + 3),
    ]
    for rank, (number, params, values, mean) in enumerate(rows, 1):
        cells = [f"{params[n]:.3g}" for n in names] + [f"{values[t]:.2f}" for t in STUDIES] + [f"{mean:.3f}"]
        lines.append(f"| {rank} | {number} | " + " | ".join(cells) + " |")
    if not rows or math.isnan(rows[0][3]):
        raise SystemExit("no trial completed in both studies")
    text = "\n".join(lines) + f"\n\nPaired trials: {len(rows)} (of {[len(t) for t in trials.values()]} completed).\n"
    (HERE / "summary.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
