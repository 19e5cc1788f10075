"""Collect the reference-budget comparison without running anything: per phase, the tidy CSV of the finished runs,
a per-seed table, a summary table and the figures, all counted in gradient updates.

    python results/reference_budget/collect.py                    (from the repository root)
    python results/reference_budget/collect.py --phases phase1 --docs   (and fill in the tables of DOCS_PAGES)

Measures, per run: the final reward as the mean of the last 3 evaluations (20 episodes each), the final evaluation
over 100 episodes, the mean over the evaluations after update 0 (learning speed), the updates and CPU seconds
until an evaluation first reaches the teacher's reward and R_target (1.05 x the teacher's, SymVD's default), and the
largest change between neighbouring evaluations (how far one 20-episode evaluation can be from the next). Per
configuration: mean ± standard error over seeds per task and, where a configuration has at least 4 runs, the IQM
over tasks and seeds with its 95% stratified-bootstrap interval. Figures: reward against updates (mean ± standard
error over seeds; the dashed line is the teacher's reward), and lambda against updates in small multiples, one
panel per configuration, one thin line per seed. Phase 1's summary also says what the decision rule can resolve:
the chance that it orders two configurations, simulated at the spread between seeds its runs show.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from sb3_symvd.experiments import collect, get_preset, plan_runs  # noqa: E402
from sb3_symvd.experiments.configs import CONFIGURATIONS  # noqa: E402
from sb3_symvd.experiments.plotting import config_colors, task_order  # noqa: E402
from sb3_symvd.experiments.stats import (  # noqa: E402
    MIN_RUNS_FOR_IQM,
    aggregate,
    mean_se_text,
    probability_of_improvement,
    standard_error,
)

ROOT = Path("results/reference_budget")
#: the pages with generated blocks (see fill_blocks), each with the names of its blocks: "<phase> <table>", a table
#: of :func:`generated_tables`
DOCS_PAGES = {
    Path("docs/results/reference_budget.md"): ("phase1 task tables", "phase1 IQM", "phase1 resolution"),
    Path("README.md"): ("phase1 IQM",),
}
#: phase (its output folder) -> (folder of its runs, experiments, tasks, preset overrides)
PHASES = {
    "phase0": ("phase0", ("reference_phase0",), ["block_pulling"], {"total_timesteps": 15_000}),
    "phase1": ("phase1", ("reference", "reference_variants"), ["block_pulling", "object_picking"], {}),
    # adaptive against constant lambda: its naive runs are phase 1's
    "phase2": ("phase1", ("adaptive",), ["block_pulling"], {}),
}
LAST_EVALS = 3  # the final reward: the mean of this many last evaluations
TARGET_ALPHA = 1.05  # R_target = TARGET_ALPHA * teacher reward (SymVDSAC's default)
#: (A, B, what "A above B" would say): the paper's claims, then the questions the controls and variants answer;
#: "teacher" is each seed's teacher reward (its demonstrations)
COMPARISONS = [
    ("symvd", "naive", "SymVD above naive distillation (the paper's claim)"),
    ("symvd", "teacher", "SymVD above its teacher (the paper's claim)"),
    ("symvd", "naive_equi", "the mask above plain distillation, same equivariant student"),
    ("symvd", "equi_sac", "distilling above not distilling, same student and demonstrations"),
    ("naive_equi", "naive", "the equivariant student above the CNN, both distilling naively"),
    ("orbit_planar", "symvd", "orbit distillation above the mask"),
    ("symvd_success_demos", "symvd", "successful demonstrations only, against all of them"),
    ("symvd_demo_bc", "symvd", "BC on the demonstration rows, against the mask there"),
]
MIN_RUNS_FOR_COMPARISON = 3  # P(A > B) from fewer runs a side is 0, 1/2 or 1 and says nothing
SIMULATIONS = 200  # simulated comparisons per cell of the resolution table
RESOLVED_DIFFERENCES = (0.0, 0.1, 0.2, 0.3, 0.4)  # true differences in mean final reward the resolution table shows
MORE_SEEDS_MARGIN = 0.35  # configurations ending closer than this after 3 seeds get 5 (the protocol, fixed in advance)
#: The decision of what a user should use (issue item 6), fixed when only seed 0 had finished: the five core
#: configurations of phase 1, the distilling ones among them with the ``distill`` mode each would make the default of
#: the equivariant student, and the labelled variants with the option each would recommend beside SymVD.
CORE_CONFIGS = ("naive", "naive_equi", "symvd", "orbit_planar", "equi_sac")
DEFAULT_CANDIDATES = {"naive_equi": "naive", "orbit_planar": "orbit_planar"}  # symvd is "symmetric", the default
VARIANT_OPTIONS = {"symvd_success_demos": 'demo_filter="success"', "symvd_demo_bc": "demo_bc=True"}


def first_reaching(run: pd.DataFrame, threshold: float, column: str) -> float:
    """``column`` (updates or CPU seconds) at the first evaluation after update 0 with reward >= ``threshold``."""
    reached = run[(run["updates"] > 0) & (run["eval_reward"] >= threshold)]
    return float(reached[column].iloc[0]) if not reached.empty else math.nan


def per_run(frame: pd.DataFrame, specs) -> pd.DataFrame:
    """One row per finished run with the measures of the module docstring."""
    finals = {spec.name.split("/", 1)[1]: spec for spec in specs if spec.is_done()}
    rows = []
    for (config, task, seed), run in frame.groupby(["config", "task", "seed"]):
        run = run.sort_values("updates")
        spec = finals[f"{config}/{task}/seed_{seed}"]
        done = json.loads((spec.path / "done.json").read_text())
        teacher = float(run["teacher_reward"].iloc[0])
        rows.append(
            {
                "config": config,
                "task": task,
                "seed": seed,
                "final": run["eval_reward"].tail(LAST_EVALS).mean(),
                "final_100": done.get("final_eval", {}).get("final", math.nan),
                "mean_over_evals": run[run["updates"] > 0]["eval_reward"].mean(),
                "teacher": teacher,
                "updates_to_teacher": first_reaching(run, teacher, "updates"),
                "updates_to_target": first_reaching(run, TARGET_ALPHA * teacher, "updates"),
                "cpu_s_to_teacher": first_reaching(run, teacher, "cpu_seconds"),
                "cpu_s_to_target": first_reaching(run, TARGET_ALPHA * teacher, "cpu_seconds"),
                "updates": int(done.get("updates", run["updates"].max())),
                "env_steps": int(done["final_step"]),
                "cpu_s": float(done["cpu_seconds"]),
                "lambda_final": run["lambda"].iloc[-1],
                "largest_eval_jump": run["eval_reward"].diff().abs().max(),  # between neighbouring evaluations
                "demo_episodes_stored": done.get("demo_episodes_stored", math.nan),
            }
        )
    return pd.DataFrame(rows)


def _ordered_configs(values) -> list[str]:
    return [c for c in CONFIGURATIONS if c in set(values)]


def _reach_text(values: pd.Series) -> str:
    reached = values.dropna()
    if reached.empty:
        return f"0/{len(values)}"
    return f"{len(reached)}/{len(values)}, median {reached.median():,.0f}"


def summary_table(runs: pd.DataFrame) -> str:
    """Per task and configuration: final (mean of last 3 evaluations) and 100-episode final, mean ± s.e. over seeds;
    mean over evaluations; runs reaching the teacher / R_target and the median updates to it; CPU minutes per run."""
    header = [
        "task",
        "configuration",
        "final (last 3 evals)",
        "final (100 episodes)",
        "mean over evals",
        "reached teacher: runs, updates",
        "reached R_target: runs, updates",
        "CPU min/run",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for task in task_order(runs["task"].unique()):
        part = runs[runs.task == task]
        for config in _ordered_configs(part["config"]):
            cell = part[part.config == config]
            lines.append(
                "| "
                + " | ".join(
                    [
                        task.replace("_", " "),
                        config,
                        mean_se_text(cell["final"].to_numpy()),
                        mean_se_text(cell["final_100"].dropna().to_numpy()),
                        mean_se_text(cell["mean_over_evals"].to_numpy()),
                        _reach_text(cell["updates_to_teacher"]),
                        _reach_text(cell["updates_to_target"]),
                        f"{cell['cpu_s'].mean() / 60:.1f}",
                    ]
                )
                + " |"
            )
        lines.append(
            f"| {task.replace('_', ' ')} | teacher (its demonstrations) | {mean_se_text(_teacher_per_seed(part))} |"
            + " |" * 5
        )
    return "\n".join(lines)


def iqm_table(runs: pd.DataFrame) -> str:
    """Per configuration with >= 4 runs: IQM [95% stratified-bootstrap CI] over tasks and seeds of the final reward
    (last 3 evaluations) and of the mean over evaluations."""
    lines = ["| configuration | final: IQM [95% CI] | mean over evals: IQM [95% CI] |", "|---|---|---|"]
    for config in _ordered_configs(runs["config"]):
        part = runs[runs.config == config]
        if len(part) < MIN_RUNS_FOR_IQM:
            continue
        cells = [
            aggregate([g[m].to_numpy() for _, g in part.groupby("task")]).text() for m in ("final", "mean_over_evals")
        ]
        lines.append(f"| {config} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) if len(lines) > 2 else ""


def _teacher_per_seed(part: pd.DataFrame):
    """One teacher reward per seed: the runs of a seed share its demonstrations, so one per run would overstate n."""
    return part.groupby("seed")["teacher"].mean().to_numpy()


def _final_scores(part: pd.DataFrame, name: str):
    """The final rewards of configuration ``name`` in ``part`` (one task), or each seed's teacher for "teacher"."""
    return _teacher_per_seed(part) if name == "teacher" else part[part.config == name]["final"].dropna().to_numpy()


def _paired_scores(runs: pd.DataFrame, a: str, b: str) -> dict[str, tuple]:
    """Task -> (A's final rewards, B's), in task order, for the tasks with runs of both."""
    scores = {}
    for task in task_order(runs["task"].unique()):
        part = runs[runs.task == task]
        x, y = _final_scores(part, a), _final_scores(part, b)
        if x.size and y.size:
            scores[task] = (x, y)
    return scores


def comparisons_table(runs: pd.DataFrame) -> str:
    """Per comparison of :data:`COMPARISONS` with runs on both sides, per task and pooled over tasks: the
    probability that a run of A ends above a run of B (final reward, mean of the last 3 evaluations) with its 95%
    bootstrap interval, and the difference of the mean final rewards."""
    lines = [
        "| A above B | what it would say | task | runs A / B | P(A > B) [95% CI] | mean final A - B |",
        "|---|---|---|---|---|---|",
    ]
    for a, b, meaning in COMPARISONS:
        scores = _paired_scores(runs, a, b)
        tasks = list(scores)
        groups = [[t] for t in tasks] + ([tasks] if len(tasks) > 1 else [])
        for group in groups:
            xs = [scores[t][0] for t in group]
            ys = [scores[t][1] for t in group]
            if min(side.size for side in xs + ys) >= MIN_RUNS_FOR_COMPARISON:
                point, low, high = probability_of_improvement(xs, ys)
                probability = f"{point:.2f} [{low:.2f}, {high:.2f}]"
            else:
                probability = f"– (fewer than {MIN_RUNS_FOR_COMPARISON} runs a side)"
            difference = sum(x.mean() - y.mean() for x, y in zip(xs, ys)) / len(group)
            where = group[0].replace("_", " ") if len(group) == 1 else "both (tasks averaged)"
            counts = f"{sum(x.size for x in xs)} / {sum(y.size for y in ys)}"
            lines.append(f"| {a} > {b} | {meaning} | {where} | {counts} | {probability} | {difference:+.2f} |")
    return "\n".join(lines) if len(lines) > 2 else ""


def _enough_runs(runs: pd.DataFrame, config: str) -> bool:
    """Whether ``config`` has at least :data:`MIN_RUNS_FOR_COMPARISON` runs on every task of ``runs``."""
    counts = runs[runs.config == config].groupby("task").size()
    return all(counts.get(task, 0) >= MIN_RUNS_FOR_COMPARISON for task in runs["task"].unique())


def ahead(runs: pd.DataFrame, a: str, b: str) -> bool | None:
    """Whether configuration ``a`` is ahead of ``b``: the 95% interval of P(A > B), tasks averaged, lies above 0.5
    and P(A > B) is at least 0.5 on every task. ``None`` (undecided) unless both have at least
    :data:`MIN_RUNS_FOR_COMPARISON` runs on every task of ``runs``."""
    scores = _paired_scores(runs, a, b)
    sizes = [side.size for pair in scores.values() for side in pair]
    if len(scores) < runs["task"].nunique() or min(sizes) < MIN_RUNS_FOR_COMPARISON:
        return None
    return ahead_on_scores([x for x, _ in scores.values()], [y for _, y in scores.values()])


def ahead_on_scores(xs: list[np.ndarray], ys: list[np.ndarray], seed: int = 0) -> bool:
    """The rule of :func:`ahead` on per-task final rewards (``xs[i]``: A's runs on task ``i``, ``ys[i]``: B's)."""
    _, low, _ = probability_of_improvement(xs, ys, seed=seed)
    return bool(low > 0.5) and all(probability_of_improvement([x], [y])[0] >= 0.5 for x, y in zip(xs, ys))


def detection_rate(
    difference: float, sd: float, seeds: int, tasks: int, level: float, sims: int = SIMULATIONS
) -> float:
    """The chance that :func:`ahead_on_scores` reads A ahead of B when, on each of ``tasks`` tasks, ``seeds`` runs a
    side score ``N(level + difference / 2, sd)`` and ``N(level - difference / 2, sd)``, clipped to [0, 1]: the power
    of the decision rule at ``difference > 0``, its false-positive rate at 0. Seeded: the same call, the same rate."""
    rng = np.random.default_rng(0)
    hits = 0
    for sim in range(sims):
        xs = [np.clip(rng.normal(level + difference / 2, sd, seeds), 0, 1) for _ in range(tasks)]
        ys = [np.clip(rng.normal(level - difference / 2, sd, seeds), 0, 1) for _ in range(tasks)]
        hits += ahead_on_scores(xs, ys, seed=sim)
    return hits / sims


def resolution_table(runs: pd.DataFrame, seed_counts=(3, 5), differences=RESOLVED_DIFFERENCES) -> str:
    """What the decision rule can resolve among the core configurations: per number of seeds a task, the chance of
    reading A ahead of B at each true difference in mean final reward, with the spread between seeds measured on
    these runs (the pooled within-cell standard deviation of the core configurations' final rewards) and their mean
    final reward as the level. Normal scores understate a run that either works or does not (a spread of two
    modes), so these rates are optimistic for such a configuration."""
    core = runs[runs.config.isin(CORE_CONFIGS)]
    cells = core.groupby(["task", "config"])["final"]
    dof = cells.count() - 1
    sd = float(np.sqrt((dof * cells.var(ddof=1)).sum() / dof.sum()))
    level, tasks = float(core["final"].mean()), core["task"].nunique()
    header = ["seeds a task", *[f"difference {d:.1f}" + (" (false positive)" if d == 0 else "") for d in differences]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for seeds in seed_counts:
        rates = [detection_rate(d, sd, seeds, tasks, level) for d in differences]
        lines.append("| " + " | ".join([str(seeds), *[f"{rate:.2f}" for rate in rates]]) + " |")
    n_tasks = f"{tasks} task" + ("s" if tasks > 1 else "")
    return (
        f"Spread between seeds (pooled standard deviation of the final reward, {len(core)} runs of "
        f"{cells.ngroups} task-configuration cells): {sd:.2f}; mean final reward {level:.2f}; {n_tasks}; {SIMULATIONS} "
        "simulated comparisons a cell.\n\n" + "\n".join(lines)
    )


def decision(runs: pd.DataFrame) -> list[str]:
    """The reading of the rule fixed in advance (:data:`CORE_CONFIGS`, :func:`ahead`), one sentence per line:
    the configurations no other is ahead of; whether ``distill``'s default (``"symmetric"``) changes, which it does
    only to the mode of an equivariant distilling configuration ahead of ``symvd`` and of every other distilling one;
    whether the control is ahead of every distilling configuration (then the docs advise against distilling such
    teachers at this budget, and no default changes: a ``SymVDSAC`` that does not distil is SAC); and each variant
    ahead of ``symvd`` (then the docs recommend its option beside SymVD; the paper's protocol stays the default).
    Empty until every core configuration has enough runs on every task."""
    if not all(_enough_runs(runs, config) for config in CORE_CONFIGS):
        return []
    is_ahead = {(a, b): ahead(runs, a, b) for a in CORE_CONFIGS for b in CORE_CONFIGS if a != b}  # each pair once
    leaders = [c for c in CORE_CONFIGS if not any(is_ahead[other, c] for other in CORE_CONFIGS if other != c)]
    lines = [f"No other configuration is ahead of: {', '.join(leaders)}."]
    distilling = [c for c in CORE_CONFIGS if CONFIGURATIONS[c].distill != "none"]
    new_default = [c for c in DEFAULT_CANDIDATES if all(is_ahead[c, other] for other in distilling if other != c)]
    if new_default:
        mode = DEFAULT_CANDIDATES[new_default[0]]
        lines.append(
            f'The default changes: distill="{mode}" ({new_default[0]} is ahead of every other distilling one).'
        )
    else:
        lines.append(
            'The default stays distill="symmetric": no equivariant distilling configuration is ahead of '
            "symvd and of every other distilling one."
        )
    if all(is_ahead["equi_sac", c] for c in distilling):
        lines.append(
            "The control (equi_sac) is ahead of every distilling configuration: the docs advise using such "
            'teachers\' demonstrations without distillation (distill="none") at this budget.'
        )
    else:
        lines.append("The control (equi_sac) is not ahead of every distilling configuration.")
    for variant, option in VARIANT_OPTIONS.items():
        if _enough_runs(runs, variant):
            verdict = ahead(runs, variant, "symvd")
            lines.append(
                f"{variant} is {'' if verdict else 'not '}ahead of symvd"
                + (f": the docs recommend {option} beside SymVD." if verdict else ".")
            )
    return lines


def per_seed_table(runs: pd.DataFrame) -> str:
    columns = [
        "task",
        "config",
        "seed",
        "final",
        "final_100",
        "mean_over_evals",
        "teacher",
        "updates_to_teacher",
        "updates_to_target",
        "cpu_s_to_teacher",
        "cpu_s_to_target",
        "cpu_s",
        "lambda_final",
        "largest_eval_jump",
        "demo_episodes_stored",
    ]
    table = runs[columns].sort_values(["task", "config", "seed"])
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for _, row in table.iterrows():
        cells = []
        for column in columns:
            value = row[column]
            if isinstance(value, float):
                cells.append("–" if math.isnan(value) else f"{value:.2f}" if abs(value) < 10 else f"{value:,.0f}")
            else:
                cells.append(str(value).replace("_", " ") if column == "task" else str(value))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _seed_values(values: pd.Series, fmt: str, sep: str) -> str:
    """Each seed's value (in seed order), ``"–"`` where it is missing."""
    return sep.join("–" if math.isnan(v) else fmt.format(v) for v in values)


def _with_seeds(values: pd.Series) -> str:
    """``"0.38 ± 0.03 (0.42, 0.35)"``: mean ± standard error, then each seed's value (``"0.40"`` for one seed)."""
    values = values.dropna()
    return mean_se_text(values.to_numpy(), show_n=False) + (
        f" ({_seed_values(values, '{:.2f}', ', ')})" if len(values) > 1 else ""
    )


def task_table(runs: pd.DataFrame, task: str) -> str:
    """The docs page's table of one task: per configuration, the final rewards with each seed's value, the mean over
    evaluations, each seed's first evaluation at or above its teacher, each seed's lambda at the end and the CPU
    minutes per run; then the teacher, one value per seed."""
    header = [
        "configuration",
        "final (last 3 evaluations)",
        "final (100 episodes)",
        "mean over evaluations",
        "first evaluation at or above the teacher",
        "lambda at the end",
        "CPU min per run",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    part = runs[runs.task == task]
    for config in _ordered_configs(part["config"]):
        cell = part[part.config == config].sort_values("seed")
        control = " (control)" if CONFIGURATIONS[config].distill == "none" else ""
        lambdas = "–" if cell["lambda_final"].isna().all() else _seed_values(cell["lambda_final"], "{:.2f}", ", ")
        cells = [
            f"`{config}`{control}",
            _with_seeds(cell["final"]),
            _with_seeds(cell["final_100"]),
            mean_se_text(cell["mean_over_evals"].to_numpy(), show_n=False),
            _seed_values(cell["updates_to_teacher"], "{:,.0f}", " / ") + " updates",
            lambdas,
            f"{cell['cpu_s'].mean() / 60:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    teacher = pd.Series(_teacher_per_seed(part))
    lines.append(f"| teacher (its demonstrations) | {_with_seeds(teacher)} |" + " |" * (len(header) - 2))
    return "\n".join(lines)


def task_tables(runs: pd.DataFrame) -> str:
    """Every task's :func:`task_table` under a heading that says which seeds it holds."""
    text = []
    for task in task_order(runs["task"].unique()):
        part = runs[runs.task == task]
        seeds = {config: tuple(sorted(part[part.config == config]["seed"])) for config in _ordered_configs(part.config)}
        held = []  # "seeds 0 and 1 of every configuration", or per group of configurations with the same seeds
        for group in dict.fromkeys(seeds.values()):
            names = [config for config, held_seeds in seeds.items() if held_seeds == group]
            which = "every configuration" if len(names) == len(seeds) else ", ".join(f"`{n}`" for n in names)
            numbers = ", ".join(map(str, group[:-1])) + (" and " if len(group) > 1 else "") + str(group[-1])
            held.append(f"seed{'s' if len(group) > 1 else ''} {numbers} of {which}")
        text += [f"{task.replace('_', ' ').capitalize()}, {'; '.join(held)}:", "", task_table(runs, task), ""]
    return "\n".join(text)


def plot_curves(frame: pd.DataFrame, runs: pd.DataFrame, path: Path, title: str) -> None:
    """Reward against updates per task (mean ± s.e. over seeds, teacher dashed)."""
    tasks = task_order(frame["task"].unique())
    colors = config_colors(frame["config"].unique())
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 4.2), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        part = frame[frame.task == task]
        for config in _ordered_configs(part["config"]):
            curve = part[part.config == config].groupby("updates")["eval_reward"]
            mean, se = curve.mean(), curve.agg(standard_error)
            ax.plot(mean.index, mean, color=colors[config], label=config)
            ax.fill_between(mean.index, mean - se, mean + se, color=colors[config], alpha=0.2, linewidth=0)
        teacher = runs[runs.task == task]["teacher"].mean()
        ax.axhline(teacher, color="black", linestyle="--", linewidth=1, label="teacher")
        # seeds per configuration on this task: the legend is shared, so the count goes in the panel's title
        seeds = runs[runs.task == task].groupby("config")["seed"].nunique()
        count = f"{seeds.min()}" if seeds.min() == seeds.max() else f"{seeds.min()}-{seeds.max()}"
        noun = "seed" if seeds.max() == 1 else "seeds"
        panel = f"{task.replace('_', ' ')} ({count} {noun} a configuration)"
        ax.set(title=panel, xlabel="gradient updates", ylim=(-0.05, 1.05))
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("evaluation reward (20 episodes)")
    axes[0][-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    fig.suptitle(f"{title}: mean ± standard error over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def plot_lambdas(frame: pd.DataFrame, path: Path, title: str) -> None:
    """Lambda against updates: one row per task, one panel per distilling configuration, one line per seed."""
    distilling = frame.dropna(subset=["lambda"])
    if distilling.empty:
        return
    colors = config_colors(frame["config"].unique())  # the colours of the reward figure
    tasks = task_order(distilling["task"].unique())
    configs = _ordered_configs(distilling["config"])
    fig, axes = plt.subplots(
        len(tasks), len(configs), figsize=(3.2 * len(configs), 2.4 * len(tasks)), squeeze=False, sharey=True
    )
    top = float(distilling["lambda"].max()) * 1.05
    for row, task in enumerate(tasks):
        for col, config in enumerate(configs):
            ax = axes[row][col]
            part = distilling[(distilling.task == task) & (distilling.config == config)]
            for _, run in part.groupby("seed"):
                ax.plot(run["updates"], run["lambda"], color=colors[config], linewidth=1)
            ax.set_ylim(-0.05 * top, top)
            ax.grid(alpha=0.3)
            ax.set_title(f"{config}, {task.replace('_', ' ')}", fontsize=8)
            if row == len(tasks) - 1:
                ax.set_xlabel("gradient updates")
        axes[row][0].set_ylabel("lambda")
    fig.suptitle(f"{title}: lambda at each evaluation, one line per seed")
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def load_phase(phase: str, seeds: int) -> tuple[dict[str, pd.DataFrame], list]:
    """Experiment -> the tidy frame of its finished runs (experiments with none left out), and their run specs, read
    from the committed run folders of ``phase`` (seeds 0 to ``seeds - 1``)."""
    runs_folder, experiments, tasks, overrides = PHASES[phase]
    preset = get_preset("reference").with_overrides(overrides)
    specs, frames = [], {}
    for experiment in experiments:
        experiment_specs = plan_runs(experiment, tasks, list(range(seeds)), preset, ROOT / runs_folder)
        frame = collect(experiment_specs)
        if not frame.empty:
            frames[experiment] = frame
            specs += experiment_specs
    return frames, specs


def collect_phase(phase: str, seeds: int, docs: bool = False) -> pd.DataFrame | None:
    """Write ``phase``'s CSVs, tables and figures from its committed runs; with ``docs``, also fill its generated
    blocks in :data:`DOCS_PAGES`. Returns the per-run table (None before any run has finished)."""
    experiments = PHASES[phase][1]
    frames, specs = load_phase(phase, seeds)
    if not frames:
        print(f"{phase}: no finished run yet")
        return None
    out = ROOT / phase
    out.mkdir(exist_ok=True)
    for experiment, experiment_frame in frames.items():  # one tidy CSV per experiment, as the sweep writes it
        experiment_frame.to_csv(out / f"{experiment}.csv", index=False)
    frame = pd.concat(frames.values(), ignore_index=True)
    runs = per_run(frame, specs)
    runs.to_csv(out / "per_run.csv", index=False)
    tables = generated_tables(runs)
    text = [f"# {phase}: {', '.join(experiments)} ({len(runs)} finished runs)", "", summary_table(runs), ""]
    if tables["IQM"]:
        text += ["IQM over tasks and seeds (configurations with at least 4 runs):", "", tables["IQM"], ""]
    comparisons = comparisons_table(runs)
    if comparisons:
        text += [
            "Comparisons: P(A > B) is the chance that a run of A ends above a run of B (final reward; ties count one "
            "half; 0.5 is no difference), with its 95% bootstrap interval over runs. With 3 runs a side that interval "
            "is wide, and an interval of one point (every resample agrees) is not certainty.",
            "",
            comparisons,
            "",
        ]
    if "resolution" in tables:
        text += [
            "Resolution: the chance that the decision rule's test (`ahead`) reads A ahead of B for a true difference "
            "in mean final reward (collect.py `resolution_table`; normal scores with the spread between seeds "
            "measured here):",
            "",
            tables["resolution"],
            "",
        ]
    reading = decision(runs)
    if reading:
        pending = "; ".join(f"{task.replace('_', ' ')}: {', '.join(c)}" for task, c in seeds_to_come(runs).items())
        state = f", provisional: the seed rule's seeds 3 and 4 are still to come ({pending})" if pending else ""
        text += [
            f"Decision{state} (the rule fixed before the seeds it decides, collect.py `decision`): A is ahead of B "
            "when the 95% interval of P(A > B), tasks averaged, lies above 0.5 and P(A > B) >= 0.5 on each task.",
            "",
            *[f"- {line}" for line in reading],
            "",
        ]
    (out / "summary.md").write_text("\n".join(text))
    (out / "per_seed.md").write_text(per_seed_table(runs) + "\n")
    (out / "per_task.md").write_text(tables["task tables"] + "\n")
    plot_curves(frame, runs, out / "curves.png", phase)
    plot_lambdas(frame, out / "lambda.png", phase)
    print(f"{phase}: {len(runs)} finished runs -> {out}/summary.md, per_seed.md, per_task.md, curves.png, lambda.png")
    pages = filled_pages(phase, tables) if docs else {}
    for page, page_text in pages.items():
        page.write_text(page_text)
    if pages:
        print(f"{phase}: its tables -> {', '.join(map(str, pages))} (the prose and run counts are yours)")
    return runs


def generated_tables(runs: pd.DataFrame) -> dict[str, str]:
    """A phase's tables that ``per_task.md``, ``summary.md`` and the docs share, by name: "task tables" (every task's
    :func:`task_table`), "IQM" (empty below 4 runs a configuration) and, once every core configuration has runs,
    "resolution"."""
    tables = {"task tables": task_tables(runs).strip(), "IQM": iqm_table(runs)}
    if set(CORE_CONFIGS) <= set(runs["config"]):
        tables["resolution"] = resolution_table(runs)
    return tables


def filled_pages(phase: str, tables: dict[str, str]) -> dict[Path, str]:
    """The pages of :data:`DOCS_PAGES` with blocks of ``phase`` (``"<phase> <table>"``), each with those blocks filled
    in from ``tables`` (a page's block of a table the phase lacks is a KeyError: the page promises it)."""
    prefix = f"{phase} "
    pages = {}
    for page, names in DOCS_PAGES.items():
        blocks = {name: tables[name.removeprefix(prefix)] for name in names if name.startswith(prefix)}
        if blocks:
            pages[page] = fill_blocks(page.read_text(), blocks)
    return pages


def fill_blocks(page: str, blocks: dict[str, str]) -> str:
    """``page`` with the text between ``<!-- collect.py: NAME -->`` and ``<!-- /collect.py: NAME -->`` replaced by
    ``blocks[NAME]`` (HTML comments: neither Sphinx nor GitHub shows them); the rest of the page is kept as it is."""
    for name, content in blocks.items():
        begin, end = f"<!-- collect.py: {name} -->", f"<!-- /collect.py: {name} -->"
        if page.count(begin) != 1 or page.count(end) != 1 or page.index(begin) > page.index(end):
            raise ValueError(f"the page needs exactly one '{begin}' followed by one '{end}' to fill in")
        head, rest = page.split(begin)
        page = head + begin + "\n\n" + content + "\n\n" + end + rest.split(end)[1]
    return page


def configs_needing_seeds(runs: pd.DataFrame, configs, margin: float, seeds: int) -> dict[str, list[str]]:
    """Per task whose ``configs`` all have ``seeds`` finished seeds: the configurations whose final reward (mean over
    seeds of the last 3 evaluations) lies within ``margin`` of another's, which the protocol gives more seeds."""
    needing = {}
    for task in task_order(runs["task"].unique()):
        part = runs[(runs.task == task) & runs.config.isin(configs)]
        counts = part.groupby("config")["seed"].nunique()
        if set(counts.index) != set(configs) or counts.min() < seeds:
            continue  # decided only once every configuration has its seeds
        means = part.groupby("config")["final"].mean()
        close = {a for a in means.index for b in means.index if a != b and abs(means[a] - means[b]) < margin}
        if close:
            needing[task] = [c for c in configs if c in close]
    return needing


def seeds_to_come(runs: pd.DataFrame) -> dict[str, list[str]]:
    """Per task, the core configurations that the seed rule (:func:`configs_needing_seeds` on seeds 0-2) gives seeds
    3 and 4 and that do not have both finished yet."""
    needing = configs_needing_seeds(runs[runs.seed < 3], CORE_CONFIGS, MORE_SEEDS_MARGIN, 3)
    seeds = runs.groupby(["task", "config"])["seed"].nunique()
    pending = {task: [c for c in configs if seeds.get((task, c), 0) < 5] for task, configs in needing.items()}
    return {task: configs for task, configs in pending.items() if configs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--phases", nargs="+", default=list(PHASES), choices=list(PHASES))
    parser.add_argument("--seeds", type=int, default=5, help="seeds to look for (missing ones are skipped)")
    parser.add_argument(
        "--more-seeds",
        action="store_true",
        help="print, per task, phase 1's configurations (experiment reference) that end within 0.35 of another "
        "after 3 seeds ('<task> <config>...' lines), which the protocol runs to 5 seeds; writes nothing",
    )
    parser.add_argument(
        "--docs",
        action="store_true",
        help="also write each phase's tables into its generated blocks of "
        f"{', '.join(map(str, DOCS_PAGES))} (the rest of each page is kept)",
    )
    args = parser.parse_args()
    if args.more_seeds:
        _, experiments, tasks, _ = PHASES["phase1"]
        specs = plan_runs(experiments[0], tasks, list(range(3)), get_preset("reference"), ROOT / "phase1")
        frame = collect(specs)
        configs = sorted({spec.config for spec in specs}, key=list(CONFIGURATIONS).index)
        needing = configs_needing_seeds(per_run(frame, specs), configs, MORE_SEEDS_MARGIN, 3) if len(frame) else {}
        for task, names in needing.items():
            print(task, *names)
        return
    for phase in args.phases:
        collect_phase(phase, args.seeds, docs=args.docs)


if __name__ == "__main__":
    main()
