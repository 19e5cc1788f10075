"""Figures and tables like the paper's, from the tidy CSV of a sweep (:data:`RESULT_COLUMNS`).

* :func:`plot_curves`: evaluation reward vs env steps, mean ± standard error over seeds, the teacher's average reward
  as a dashed line, one panel per task (rows of :data:`PANELS_PER_ROW`, the paper's task order); under each, the
  distillation weight lambda of the distilling configurations, each with its own dash pattern and marker so that
  curves on top of one another stay apart. A note under the figure says what the bands are and over how many seeds.
* :func:`plot_aggregate`: IQM over all tasks and seeds vs steps, with a 95% stratified bootstrap band (the plain mean,
  and labelled so, below ``stats.MIN_RUNS_FOR_IQM`` runs), up to the last step every task's budget reaches, so that
  every point averages the same runs.
* :func:`results_table`: final reward per configuration and task (mean ± s.e.), the teacher, and the IQM.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from sb3_symvd.experiments.configs import CONFIGURATIONS, TASKS  # noqa: E402
from sb3_symvd.experiments.stats import aggregate, mean_se_text, standard_error  # noqa: E402

REQUIRED = ("config", "task", "seed", "step", "eval_reward")
COLORS = {"sac": "tab:gray", "naive": "tab:blue", "symvd": "tab:red", "naive_equi": "tab:green"}
COLORS["naive_constant"] = "tab:purple"
COLORS["orbit"] = "tab:orange"
COLORS["orbit_planar"] = "tab:brown"
#: Colours of configurations :data:`COLORS` does not name (merged sweeps label their own), in order of appearance.
EXTRA_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
#: (dash pattern, marker) per configuration in a lambda panel, where curves often coincide (e.g. all at lambda_max).
LAMBDA_STYLES = (("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"), ((0, (5, 1, 1, 1)), "v"), ((0, (1, 3)), "x"))
#: Vertical offset between the lambda curves of successive configurations, a fraction of the axis (the curves often
#: coincide, e.g. all at lambda_max, and would hide one another).
LAMBDA_OFFSET = 0.04
#: Split names of the generalisation test as a reader says them.
SPLIT_LABELS = {"seen": "seen", **{f"rotated_{d}deg": f"{d}°" for d in (90, 180, 270)}}
#: Task panels per row of :func:`plot_curves`: seven tasks make two rows of four, the legend in the eighth cell.
PANELS_PER_ROW = 4


def load_results(path: str | Path) -> pd.DataFrame:
    """Read a sweep's tidy CSV and check it has the columns the figures need."""
    frame = pd.read_csv(path)
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        raise ValueError(f"{path} lacks columns {missing}; expected at least {list(REQUIRED)}")
    if frame.empty:
        raise ValueError(f"{path} has no rows: no run of the sweep has finished")
    return frame


def label(config: str) -> str:
    return CONFIGURATIONS[config].label if config in CONFIGURATIONS else config


def _ordered(values) -> list[str]:
    known = [c for c in CONFIGURATIONS if c in set(values)]
    return known + sorted(set(values) - set(known))


def task_order(tasks) -> list[str]:
    """The package's tasks in the paper's order (``sb3_symvd.envs.TASK_TABLE``), then any others sorted."""
    present = set(tasks)
    known = [t for t in TASKS if t in present]
    return known + sorted(present - set(known))


def curve_summary(frame: pd.DataFrame, column: str = "eval_reward") -> pd.DataFrame:
    """Per config, task, step: mean and standard error of ``column`` over seeds, and the number of seeds (rows with
    a NaN ``column``, e.g. the lambda of a student without distillation, are left out)."""
    grouped = frame.dropna(subset=[column]).groupby(["config", "task", "step"])[column]
    return grouped.agg(mean="mean", se=standard_error, n="count").reset_index()


def config_colors(configs) -> dict[str, str]:
    """A colour per configuration: :data:`COLORS`, else the next of :data:`EXTRA_COLORS` not taken yet."""
    configs = _ordered(configs)
    taken = {COLORS[c] for c in configs if c in COLORS}
    spare = iter([c for c in EXTRA_COLORS if c not in taken] + list(EXTRA_COLORS))
    return {config: COLORS.get(config) or next(spare) for config in configs}


def _plot_mean_se(
    ax, summary: pd.DataFrame, task: str, colors: dict[str, str], styled: bool = False, offset: float = 0.0
) -> None:
    """One line (mean) with a band (± s.e.) in the line's colour per configuration of ``summary`` on ``task``;
    ``styled``: each configuration also gets its own dash pattern and marker (:data:`LAMBDA_STYLES`) and is drawn
    ``offset`` higher than the one before (centred on the true values), so that equal curves stay apart."""
    configs = _ordered(summary["config"])
    for i, config in enumerate(configs):
        part = summary[(summary.task == task) & (summary.config == config)].sort_values("step")
        if part.empty:
            continue
        color = colors[config]
        linestyle, marker = LAMBDA_STYLES[i % len(LAMBDA_STYLES)] if styled else ("-", None)
        shift = (i - (len(configs) - 1) / 2) * offset
        mean, se = part["mean"] + shift, part["se"]
        ax.plot(part["step"], mean, color=color, linestyle=linestyle, marker=marker, markersize=4, label=label(config))
        ax.fill_between(part["step"], mean - se, mean + se, color=color, alpha=0.2)


def _panel_title(task: str, title: str | None) -> str:
    """A task panel's title; a one-panel figure's only title also names the figure (unless it names the task)."""
    if title is None or task in title or task.replace("_", " ") in title:
        return title or task.replace("_", " ")
    return f"{title}, {task.replace('_', ' ')}"


def _seeds_text(summary: pd.DataFrame) -> str:
    """How many seeds the curves of ``summary`` average: ``"3 seeds"`` or ``"3-5 seeds"``."""
    per_curve = summary.groupby(["config", "task"])["n"].max()
    low, high = int(per_curve.min()), int(per_curve.max())
    return f"{low} seed{'s' * (high > 1)}" if low == high else f"{low}-{high} seeds"


def teacher_rewards(frame: pd.DataFrame) -> dict[str, float]:
    """Per task, the teacher's average reward as measured by the runs (mean over runs; NaN-free tasks only)."""
    if "teacher_reward" not in frame.columns:
        return {}
    per_run = frame.groupby(["task", "config", "seed"])["teacher_reward"].first().dropna()
    return per_run.groupby("task").mean().to_dict()


def plot_curves(
    frame: pd.DataFrame, path: str | Path, title: str | None = None, panels_per_row: int = PANELS_PER_ROW
) -> Path:
    """One panel per task, ``panels_per_row`` to a row: evaluation reward (mean ± s.e. over seeds per configuration,
    teacher reward dashed) and, under it when the frame has a ``lambda`` column with values, the distillation weight
    at each evaluation (mean ± s.e.; a dash pattern and marker per configuration). The legend takes the first empty
    cell, or goes beside a single panel, or below the grid; a note under the figure says what the bands are. With one
    task the figure has one title (``title``, else the task). Writes a PNG."""
    summary = curve_summary(frame)
    lambdas = curve_summary(frame, "lambda") if "lambda" in frame.columns else pd.DataFrame()
    teachers = teacher_rewards(frame)
    colors = config_colors(summary["config"])
    tasks = task_order(summary["task"].unique())
    n_cols = min(len(tasks), panels_per_row)
    n_grid_rows = math.ceil(len(tasks) / n_cols)
    per_task = 1 if lambdas.empty else 2  # axes rows per task: reward (and lambda)
    fig, axes = plt.subplots(
        n_grid_rows * per_task,
        n_cols,
        figsize=(4.2 * n_cols, (3.4 + 1.8 * (per_task - 1)) * n_grid_rows),
        squeeze=False,
        gridspec_kw={"height_ratios": [2, 1][:per_task] * n_grid_rows},
    )
    reward_axes = [axes[(i // n_cols) * per_task][i % n_cols] for i in range(len(tasks))]
    for ax, task in zip(reward_axes, tasks):
        _plot_mean_se(ax, summary, task, colors)
        if task in teachers and not math.isnan(teachers[task]):
            ax.axhline(teachers[task], color="black", linestyle="--", linewidth=1, label="teacher")
        ax.set_title(_panel_title(task, title if len(tasks) == 1 else None))
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    for row in range(n_grid_rows):
        axes[row * per_task][0].set_ylabel("evaluation reward")
    bottom_axes = reward_axes
    if not lambdas.empty:
        top = max(1.0, float(lambdas["mean"].max()))
        bottom_axes = [axes[(i // n_cols) * per_task + 1][i % n_cols] for i in range(len(tasks))]
        for ax, reward_ax, task in zip(bottom_axes, reward_axes, tasks):
            ax.sharex(reward_ax)
            _plot_mean_se(ax, lambdas, task, colors, styled=True, offset=LAMBDA_OFFSET * top)
            ax.set_ylim(-0.15 * top, 1.15 * top)
            ax.grid(alpha=0.3)
        for row in range(n_grid_rows):
            axes[row * per_task + 1][0].set_ylabel("lambda")
    for ax in bottom_axes:
        ax.set_xlabel("env steps")
    handles, labels = [], []
    for ax in reward_axes:
        for handle, text in zip(*ax.get_legend_handles_labels()):
            if text not in labels:
                handles.append(handle)
                labels.append(text)
    empty_cells = [
        axes[(i // n_cols) * per_task + r][i % n_cols]
        for i in range(len(tasks), n_cols * n_grid_rows)
        for r in range(per_task)
    ]
    for ax in empty_cells:
        ax.axis("off")
    seeds = _seeds_text(summary)
    note = "line: one seed" if seeds == "1 seed" else f"line: mean over {seeds}; band: ±1 standard error over the seeds"
    if teachers:
        note += "; dashed: the teacher on its demonstrations"
    if not lambdas.empty and lambdas["config"].nunique() > 1:
        note += f"; lambda curves offset by {LAMBDA_OFFSET:.0%} of the axis each, to stay apart"
    if empty_cells:
        empty_cells[0].legend(handles, labels, loc="upper left", fontsize=8, frameon=False)
        empty_cells[0].text(
            0.0, 0.0, note.replace("; ", "\n"), fontsize=7, va="bottom", transform=empty_cells[0].transAxes
        )
        bottom = 0.0
    elif len(tasks) == 1:
        reward_axes[0].legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
        fig.text(0.01, 0.0, note, fontsize=7, va="bottom")
        bottom = 0.05
    else:
        fig.legend(
            handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=8, bbox_to_anchor=(0.5, 0.03)
        )
        fig.text(0.5, 0.0, note, fontsize=7, ha="center", va="bottom")
        bottom = 0.1
    if title and len(tasks) > 1:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    return _save(fig, path)


def aggregate_iqm(frame: pd.DataFrame, n_resamples: int = 2000) -> pd.DataFrame:
    """Per config and step: IQM over all (task, seed) runs and its 95% stratified-bootstrap CI (strata = tasks);
    ``statistic`` is ``"IQM"``, or ``"mean"`` where fewer than ``stats.MIN_RUNS_FOR_IQM`` runs leave nothing to trim."""
    rows = []
    for (config, step), part in frame.groupby(["config", "step"]):
        result = aggregate([group["eval_reward"].to_numpy() for _, group in part.groupby("task")], n_resamples)
        rows.append(
            {
                "config": config,
                "step": step,
                "iqm": result.point,
                "ci_low": result.low,
                "ci_high": result.high,
                "runs": result.n_runs,
                "statistic": result.statistic,
            }
        )
    return pd.DataFrame(rows)


def shared_budget(frame: pd.DataFrame) -> int:
    """The last evaluation step that every task of ``frame`` reaches (its shortest per-task budget)."""
    return int(frame.groupby("task")["step"].max().min())


def plot_aggregate(frame: pd.DataFrame, path: str | Path, title: str | None = None) -> Path:
    """IQM across tasks and seeds vs steps with 95% stratified bootstrap CIs, up to :func:`shared_budget` (beyond
    it, a shrinking subset of the tasks would be averaged). Writes a PNG."""
    budget = shared_budget(frame)
    aggregate = aggregate_iqm(frame[frame["step"] <= budget])
    colors = config_colors(aggregate["config"])
    fig, ax = plt.subplots(figsize=(5.6, 3.9))
    for config in _ordered(aggregate["config"]):
        part = aggregate[aggregate.config == config].sort_values("step")
        ax.plot(part["step"], part["iqm"], color=colors[config], label=label(config))
        ax.fill_between(part["step"], part["ci_low"], part["ci_high"], color=colors[config], alpha=0.2)
    ax.set_xlabel("env steps")
    statistics = " / ".join(sorted(set(aggregate["statistic"])))
    ax.set_ylabel(f"{statistics} of the evaluation reward")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    low, high = int(aggregate["runs"].min()), int(aggregate["runs"].max())
    runs = f"{low} runs" if low == high else f"{low}-{high} runs"
    n_tasks = frame["task"].nunique()
    ax.set_title(title or f"{statistics} over {n_tasks} task{'s' * (n_tasks > 1)}, {runs} per configuration")
    note = "band: 95% stratified bootstrap interval"
    if frame["step"].max() > budget:
        note += f"; cut at step {budget}, the budget every task reaches"
    fig.text(0.01, 0.0, note, fontsize=7, va="bottom")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _save(fig, path)


def final_rows(frame: pd.DataFrame) -> pd.DataFrame:
    """The last evaluation of every run."""
    last = frame.sort_values("step").groupby(["config", "task", "seed"]).tail(1)
    return last.reset_index(drop=True)


def results_table(frame: pd.DataFrame) -> str:
    """A Markdown table: per configuration, final reward per task (mean ± s.e. over seeds), IQM [95% CI] over all
    tasks (the cell names the statistic: the mean below ``stats.MIN_RUNS_FOR_IQM`` runs), the final step (a range
    when the tasks' budgets differ), the median training wall-clock per run; a teacher row from the measured teacher
    rewards."""
    last = final_rows(frame)
    tasks = task_order(last["task"].unique())
    header = ["configuration", *[t.replace("_", " ") for t in tasks], "IQM [95% CI]", "steps", "wall-clock/run"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for config in _ordered(last["config"]):
        part = last[last.config == config]
        cells = [label(config)]
        for task in tasks:
            values = part[part.task == task]["eval_reward"].to_numpy()
            cells.append(mean_se_text(values))
        cells.append(aggregate([g["eval_reward"].to_numpy() for _, g in part.groupby("task")]).text())
        budgets = sorted({int(step) for step in part["step"]})  # per-task budgets differ (SEVEN_TASK_TIMESTEPS)
        cells.append(f"{budgets[0]}" if len(budgets) == 1 else f"{budgets[0]}-{budgets[-1]}")
        cells.append(f"{part['wall_clock'].median() / 60:.1f} min" if "wall_clock" in part else "–")
        lines.append("| " + " | ".join(cells) + " |")
    teachers = teacher_rewards(frame)
    if teachers:
        cells = ["teacher (measured)"]
        cells += [f"{teachers[t]:.2f}" if t in teachers else "–" for t in tasks]
        lines.append("| " + " | ".join(cells + ["", "", ""]) + " |")
    return "\n".join(lines)


def per_seed_table(frame: pd.DataFrame) -> str:
    """A Markdown table per task and configuration: each seed's final reward and its mean over the evaluations
    after step 0 (a learning-speed measure: two students that end level can differ in it), then their means over
    seeds. Rows: ``task | configuration | final (per seed) | final (mean) | mean over evals (per seed) | (mean)``."""
    trained = frame[frame["step"] > 0]
    final = final_rows(frame).set_index(["task", "config", "seed"])["eval_reward"].sort_index()
    speed = trained.groupby(["task", "config", "seed"])["eval_reward"].mean()
    header = ["task", "configuration", "final, per seed", "final, mean", "mean over evals, per seed", "mean"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for task in task_order(frame["task"].unique()):
        for config in _ordered(frame[frame.task == task]["config"]):
            finals, speeds = final.loc[(task, config)], speed.loc[(task, config)]
            cells = [
                task.replace("_", " "),
                label(config),
                ", ".join(f"{v:.2f}" for v in finals),
                f"{finals.mean():.2f}",
                ", ".join(f"{v:.2f}" for v in speeds),
                f"{speeds.mean():.2f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def generalisation_table(final: pd.DataFrame) -> str:
    """A Markdown table of final rewards on seen vs rotated initial configurations (mean ± s.e. over seeds)."""
    if final.empty:
        raise ValueError("no finished run has a final evaluation")
    splits = list(dict.fromkeys(final["split"]))
    header = ["configuration", "task", *splits]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for config in _ordered(final["config"]):
        for task in sorted(final[final.config == config]["task"].unique()):
            part = final[(final.config == config) & (final.task == task)]
            cells = [label(config), task.replace("_", " ")]
            for split in splits:
                values = part[part.split == split]["eval_reward"].to_numpy()
                cells.append(mean_se_text(values))
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_generalisation(final: pd.DataFrame, path: str | Path) -> Path:
    """Grouped bars: final reward per configuration on each split (mean ± s.e.), one panel per task."""
    tasks = task_order(final["task"].unique())
    splits = list(dict.fromkeys(final["split"]))
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        part = final[final.task == task]
        configs = _ordered(part["config"])
        width = 0.8 / len(splits)
        for i, split in enumerate(splits):
            means, errors = [], []
            for config in configs:
                values = part[(part.config == config) & (part.split == split)]["eval_reward"].to_numpy()
                means.append(values.mean() if values.size else np.nan)
                errors.append(standard_error(values) if values.size else 0.0)
            ax.bar(
                np.arange(len(configs)) + i * width,
                means,
                width,
                yerr=errors,
                label=SPLIT_LABELS.get(split, split),
                capsize=3,
            )
        ax.set_xticks(np.arange(len(configs)) + width * (len(splits) - 1) / 2)
        ax.set_xticklabels([label(c) for c in configs], fontsize=8)
        ax.set_title(task.replace("_", " "))
        ax.set_ylim(0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("final evaluation reward")
    axes[0][-1].legend(title="initial scenes", fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    seeds = final.groupby(["config", "task", "split"])["seed"].nunique()
    n_seeds = f"{seeds.min()}" if seeds.min() == seeds.max() else f"{seeds.min()}-{seeds.max()}"
    fig.text(0.01, 0.0, f"bar: mean over {n_seeds} seeds; error bar: ±1 standard error over the seeds", fontsize=7)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
