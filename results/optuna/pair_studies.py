"""Pair the two studies of the PD-lambda defaults trial by trial and rank the parameter sets by their mean score.

Each study ran one worker with ``--sampler random --seed 0`` over the same search space, so both draw the same
parameter sequence: a parameter set is paired when it completed on both tasks.

Score of a trial (the study's own objective is the final evaluation reward; the score adds what that reward cannot
see): ``final eval reward - LAMBDA_PENALTY * lambda_final / lambda_max``, where ``lambda_final`` is the weight at the
end of training (the trial user attribute ``lambda_final_rel`` written by ``LambdaCallback``). A schedule that keeps
lambda at its maximum, i.e. never lets the student off the teacher, must earn one more success in the 10 evaluation
episodes (0.1) than one that released the teacher completely. The defaults are the set with the highest mean score
over the two tasks (ties: the higher mean final reward, then the earlier trial). Run from the repository root::

    python results/optuna/pair_studies.py   # summary.md; per study <study>_{best.yml,history.png,importances.png}
"""

from __future__ import annotations

from pathlib import Path

import optuna
from optuna.trial import TrialState

from sb3_symvd.zoo.report import write_study_report
from sb3_symvd.zoo.sampler import convert_pd_params

HERE = Path(__file__).resolve().parent
STUDIES = {"block_reaching": "symvd_sac_block_reaching", "block_pulling": "symvd_sac_block_pulling"}
ENV_IDS = {"block_reaching": "symvd/BlockReaching-v0", "block_pulling": "symvd/BlockPulling-v0"}
#: Score cost of ending at lambda = lambda_max: one evaluation episode in 10.
LAMBDA_PENALTY = 0.1
PARAMS = ("kp_abs", "kd", "lambda_max", "ema_factor")


def load(task: str) -> optuna.Study:
    return optuna.load_study(study_name=STUDIES[task], storage=f"sqlite:///{HERE / (STUDIES[task] + '.db')}")


def completed(task: str) -> dict[tuple, optuna.trial.FrozenTrial]:
    """The completed trials of ``task``'s study, keyed by their parameters."""
    return {tuple(sorted(t.params.items())): t for t in load(task).get_trials(states=[TrialState.COMPLETE])}


def score(trial: optuna.trial.FrozenTrial) -> float:
    return trial.value - LAMBDA_PENALTY * trial.user_attrs["lambda_final_rel"]


def main() -> None:
    for task, name in STUDIES.items():
        print(write_study_report(load(task), ENV_IDS[task], {}, convert_pd_params, HERE / name).summary())
    trials = {task: completed(task) for task in STUDIES}
    rows = []
    for key in set.intersection(*(set(t) for t in trials.values())):
        paired = {task: trials[task][key] for task in STUDIES}
        mean_score = sum(score(t) for t in paired.values()) / len(paired)
        mean_reward = sum(t.value for t in paired.values()) / len(paired)
        rows.append((paired["block_reaching"].number, dict(key), paired, mean_score, mean_reward))
    if not rows:
        raise SystemExit("no trial completed in both studies")
    rows.sort(key=lambda r: (-r[3], -r[4], r[0]))
    task_cols = [f"{task}: reward / lambda_end / above" for task in STUDIES]
    lines = [
        "| rank | trial | " + " | ".join(PARAMS) + " | " + " | ".join(task_cols) + " | mean reward | mean score |",
        "|" + "---|" * (len(PARAMS) + len(STUDIES) + 4),
    ]
    for rank, (number, params, paired, mean_score, mean_reward) in enumerate(rows, 1):
        cells = [f"{params[n]:.3g}" for n in PARAMS]
        for trial in paired.values():
            attrs = trial.user_attrs
            cells.append(f"{trial.value:.2f} / {attrs['lambda_final_rel']:.2f} / {attrs['lambda_above_target']:.2f}")
        cells += [f"{mean_reward:.3f}", f"{mean_score:.3f}"]
        lines.append(f"| {rank} | {number} | " + " | ".join(cells) + " |")
    counts = [len(t) for t in trials.values()]
    text = (
        "\n".join(lines)
        + f"\n\nPaired trials: {len(rows)} (of {counts} completed). reward: final evaluation (10 episodes); lambda_end:"
        " lambda / lambda_max at the end of training; above: fraction of the lambda measurements above R_target;"
        f" score = reward - {LAMBDA_PENALTY} * lambda_end.\n"
    )
    (HERE / "summary.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
