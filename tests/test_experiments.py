"""The experiment runner (parallel sweep, crash reporting, retries, resume), the statistics and the figures."""

from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest
from matplotlib import pyplot as plt
from toy_env import ToyReachGraspEnv

from sb3_symvd.envs import TASK_TABLE, UNCALIBRATED_TEACHER
from sb3_symvd.experiments import RESULT_COLUMNS, collect, get_preset, plan_runs, sweep
from sb3_symvd.experiments.cli import main, parse_overrides
from sb3_symvd.experiments.configs import TASKS
from sb3_symvd.experiments.plotting import (
    COLORS,
    aggregate_iqm,
    config_colors,
    curve_summary,
    load_results,
    per_seed_table,
    plot_aggregate,
    plot_curves,
    plot_generalisation,
    results_table,
    shared_budget,
    task_order,
)
from sb3_symvd.experiments.runs import build_model, make_env
from sb3_symvd.experiments.stats import (
    aggregate,
    iqm,
    mean_se_text,
    probability_of_improvement,
    standard_error,
    stratified_bootstrap_ci,
)
from sb3_symvd.symvd_sac.lambda_controller import DEFAULT_LAMBDA_MAX

TOY = "toy_env:ToyReachGraspEnv"


class DiesOnceEnv(ToyReachGraspEnv):
    """Kills its worker process (like a segfault) the first time it is built, then behaves."""

    def __init__(self, marker: str, **kwargs):
        super().__init__(**kwargs)
        if not os.path.exists(marker):
            Path(marker).touch()
            os._exit(3)


class AlwaysFailsEnv(ToyReachGraspEnv):
    def reset(self, *, seed=None, options=None):
        raise RuntimeError("simulated simulator failure")


def tiny_preset(**overrides):
    settings = {
        "total_timesteps": 40,
        "eval_freq": 20,
        "n_eval_episodes": 2,
        "env_kwargs": {"size": 32, "max_steps": 6},
        "teacher": {"kind": "imperfect_planner", "epsilon": 0.5},
        "algo_kwargs.n_demo_episodes": 2,
        "algo_kwargs.buffer_size": 500,
        "algo_kwargs.batch_size": 8,
        **overrides,
    }
    return get_preset("cpu").with_overrides(settings)


def test_the_lambda_evaluations_follow_the_presets_schedule_in_env_steps(tmp_path):
    """``Preset.eval_freq`` counts env steps; ``lambda_eval_freq`` counts callback calls (env steps per env)."""
    preset = tiny_preset(n_envs=2, eval_freq=20)
    (spec,) = plan_runs("distillation", [TOY], [0], preset, tmp_path, configs=["symvd"])
    env = make_env(spec, preset.n_envs, seed=0)
    try:
        model = build_model(spec, env)
    finally:
        env.close()
    assert model.lambda_eval_freq * preset.n_envs == preset.eval_freq


def test_sweep_in_worker_processes_reports_retries_and_resumes(tmp_path):
    preset = tiny_preset()
    good = plan_runs("distillation", [TOY], [0], preset, tmp_path, configs=["naive"])
    flaky = plan_runs(
        "distillation",
        ["test_experiments:DiesOnceEnv"],
        [0],
        preset,
        tmp_path,
        configs=["naive"],
        train_env_kwargs={"marker": str(tmp_path / "died_once")},
    )
    broken = plan_runs("distillation", ["test_experiments:AlwaysFailsEnv"], [0], preset, tmp_path, configs=["sac"])
    report = sweep(good + flaky + broken, backend="local", workers=2, retries=1, log=lambda _: None)

    assert sorted(report.completed) == sorted([good[0].name, flaky[0].name])
    assert list(report.failed) == [broken[0].name] and "simulated simulator failure" in report.failed[broken[0].name]
    assert not report.ok and broken[0].name in report.summary()
    # every failed attempt leaves its traceback (attempt 1 may have been cut short by the worker death instead)
    assert (broken[0].path / "attempt_1.error").is_file()
    assert "RuntimeError: simulated simulator failure" in (broken[0].path / "attempt_2.error").read_text()
    assert (flaky[0].path / "attempt_1.error").is_file()  # the worker death was recorded, then retried

    frame = collect(good + flaky + broken)
    assert list(frame.columns) == list(RESULT_COLUMNS)
    assert set(frame["task"]) == {TOY, "test_experiments:DiesOnceEnv"}  # the failed run contributes no rows
    steps = sorted(frame[frame.task == TOY]["step"])
    assert steps == [0, 20, 40] and frame["eval_reward"].between(0, 1).all()
    assert frame["lambda"].between(0, DEFAULT_LAMBDA_MAX).all() and frame["teacher_reward"].between(0, 1).all()
    assert (frame.groupby("task")["wall_clock"].diff().dropna() >= 0).all()
    assert any((good[0].path / "tb").rglob("events.out.tfevents.*"))

    resumed = sweep(good + flaky, workers=2, log=lambda _: None)
    assert sorted(resumed.skipped) == sorted([good[0].name, flaky[0].name]) and not resumed.completed
    other_settings = plan_runs("adaptive", [TOY], [0], tiny_preset(total_timesteps=20), tmp_path, configs=["naive"])
    with pytest.raises(ValueError, match="finished run with other settings"):
        sweep(other_settings, log=lambda _: None)
    assert plan_runs("adaptive", [TOY], [0], preset, tmp_path, configs=["naive"])[0].is_done()  # shared run


def test_cli_run_serial_writes_csv_figures_and_table(tmp_path, capsys):
    args = ["run", "--experiment", "adaptive", "--tasks", TOY, "--seeds", "1", "--backend", "serial"]
    args += ["--out", str(tmp_path), "--configs", "naive_constant", "--set"]
    args += ["total_timesteps=20", "eval_freq=20", "n_eval_episodes=1", 'env_kwargs={"size": 32, "max_steps": 4}']
    args += ['teacher={"kind": "imperfect_planner", "epsilon": 0.5}', "algo_kwargs.n_demo_episodes=1"]
    args += ["algo_kwargs.batch_size=4"]
    assert main(args) == 0
    frame = load_results(tmp_path / "adaptive.csv")
    assert set(frame["config"]) == {"naive_constant"} and (frame["lambda"] == 1.0).all()  # constant schedule
    for name in ("adaptive.png", "adaptive_aggregate.png", "adaptive.md"):
        assert (tmp_path / name).stat().st_size > 0
    assert "1 completed" in capsys.readouterr().out
    spec = json.loads(next(tmp_path.rglob("spec.json")).read_text())
    assert spec["preset"]["total_timesteps"] == 20


def test_generalisation_on_the_real_block_reaching_task(tmp_path, capsys):
    args = ["generalisation", "--tasks", "block_reaching", "--configs", "symvd", "--seeds", "1", "--rotations", "1"]
    args += ["--backend", "serial", "--out", str(tmp_path), "--set", "total_timesteps=8", "eval_freq=8"]
    args += ["n_eval_episodes=1", "n_final_eval_episodes=2", 'env_kwargs={"obs_size": 32, "max_episode_steps": 3}']
    args += ["algo_kwargs.n_demo_episodes=1", "algo_kwargs.batch_size=4"]
    assert main(args) == 0
    final = pd.read_csv(tmp_path / "generalisation_final.csv")
    assert list(final["split"]) == ["seen", "rotated_90deg"] and final["eval_reward"].between(0, 1).all()
    assert "rotated_90deg" in (tmp_path / "generalisation.md").read_text()
    assert (tmp_path / "generalisation.png").stat().st_size > 0
    spec = json.loads(next(tmp_path.rglob("spec.json")).read_text())
    assert spec["train_env_kwargs"]["init_sector"] == pytest.approx([0.0, np.pi / 2])
    assert spec["final_eval_env_kwargs"]["rotated_90deg"] == {"init_rotation": 1}


def test_final_evaluation_splits_are_paired_on_one_seed_schedule(tmp_path, monkeypatch):
    """Every split is evaluated on the same episode seeds: episode j of a turned split is episode j of "seen"
    turned (test_envs.py: init_rotation is exactly the turned scene), so seen-vs-rotated is a paired comparison."""
    from sb3_symvd.experiments import runs

    seeds = {}

    def record_seed(model, spec, env_kwargs, seed):
        seeds[json.dumps(env_kwargs)] = seed
        return 0.0

    monkeypatch.setattr(runs, "_mean_reward", record_seed)
    splits = {"seen": {}, "other": {"max_steps": 5}}
    (spec,) = plan_runs(
        "generalisation", [TOY], [3], tiny_preset(), tmp_path, configs=["sac"], final_eval_env_kwargs=splits
    )
    assert runs.run_one(spec)["final_eval"] == {"seen": 0.0, "other": 0.0}
    assert len(seeds) == 2 and set(seeds.values()) == {3 + runs.FINAL_EVAL_SEED_OFFSET}


def small_results() -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for config, rate in [("sac", 0.1), ("naive", 0.3), ("symvd", 0.7)]:
        for task, teacher in [("block_reaching", 0.45), ("block_pulling", 0.3)]:
            for seed in range(3):
                for step in (0, 500, 1000):
                    reward = float(np.clip(rate * step / 1000 + rng.normal(0, 0.05), 0, 1))
                    rows.append(
                        dict(
                            experiment="distillation",
                            config=config,
                            task=task,
                            seed=seed,
                            step=step,
                            eval_reward=reward,
                            wall_clock=step / 10.0,
                            teacher_reward=teacher,
                        )
                    )
    frame = pd.DataFrame(rows)
    frame["lambda"] = 1.0
    return frame


def test_plot_command_from_a_small_csv(tmp_path):
    csv = tmp_path / "distillation.csv"
    small_results().to_csv(csv, index=False)
    assert main(["plot", "--results", str(csv)]) == 0
    assert (tmp_path / "distillation.png").stat().st_size > 10_000
    assert (tmp_path / "distillation_aggregate.png").stat().st_size > 10_000
    table = (tmp_path / "distillation.md").read_text()
    assert "| SymVD |" in table and "teacher (measured)" in table and "0.45" in table


def test_merged_sweeps_get_one_colour_per_student_for_line_and_band_and_one_legend_entry(monkeypatch, tmp_path):
    """A merged CSV names its own students (results/groups/d4_vs_c4.py): each gets its own colour, its band that
    colour too, and one legend entry however many seeds each task has (the legend used to repeat 'name (n=5)' and
    'name (n=3)', and every band was the default blue)."""
    frame = small_results().replace({"config": {"sac": "C4 student", "naive": "D4 student"}})
    frame = frame[~((frame.task == "block_pulling") & (frame.seed == 2))]  # 3 seeds on one task, 2 on the other
    colors = config_colors(frame["config"])
    assert len(set(colors.values())) == 3 and colors["symvd"] == COLORS["symvd"]
    drawn = {}
    save = plt.Figure.savefig

    def keep(fig, *args, **kwargs):
        drawn["figure"] = fig
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(plt.Figure, "savefig", keep)
    plot_curves(frame, tmp_path / "curves.png")
    reward_ax = drawn["figure"].axes[0]
    for line, band in zip(reward_ax.get_lines(), reward_ax.collections):
        assert np.allclose(band.get_facecolor()[0][:3], matplotlib.colors.to_rgb(line.get_color()))
    legends = [ax.get_legend() for ax in drawn["figure"].axes if ax.get_legend()] + drawn["figure"].legends
    legend_texts = [text.get_text() for legend in legends for text in legend.texts]
    assert sorted(legend_texts) == sorted(["C4 student", "D4 student", "SymVD", "teacher"])


def test_the_aggregate_stops_at_the_budget_every_task_reaches(tmp_path):
    frame = small_results()
    longer = frame[(frame.task == "block_pulling") & (frame.step == 1000)].assign(step=1500)
    frame = pd.concat([frame, longer], ignore_index=True)  # block pulling runs to 1500, block reaching to 1000
    assert shared_budget(frame) == 1000
    plot_aggregate(frame, tmp_path / "aggregate.png")
    assert set(aggregate_iqm(frame[frame.step <= shared_budget(frame)])["runs"]) == {6}


def test_generalisation_bars_name_the_turns_in_degrees(monkeypatch, tmp_path):
    final = pd.DataFrame(
        [
            dict(config=c, task="block_reaching", seed=s, split=split, eval_reward=0.5)
            for c in ("naive", "symvd")
            for s in range(2)
            for split in ("seen", "rotated_90deg", "rotated_180deg")
        ]
    )
    drawn = {}
    save = plt.Figure.savefig
    monkeypatch.setattr(
        plt.Figure, "savefig", lambda fig, *a, **k: (drawn.setdefault("figure", fig), save(fig, *a, **k))
    )
    plot_generalisation(final, tmp_path / "generalisation.png")
    legend = drawn["figure"].axes[-1].get_legend()
    assert [t.get_text() for t in legend.texts] == ["seen", "90°", "180°"]


def test_results_table_reports_final_mean_and_standard_error():
    frame = small_results()
    last = frame[(frame.step == 1000) & (frame.config == "symvd") & (frame.task == "block_reaching")]["eval_reward"]
    row = next(line for line in results_table(frame).splitlines() if line.startswith("| SymVD"))
    assert f"{last.mean():.2f} ± {standard_error(last.to_numpy()):.2f} (n=3)" in row
    assert row.split(" | ")[-2] == "1000"  # the final step
    shorter = frame[~((frame.task == "block_pulling") & (frame.step == 1000))]  # pulling's budget: 500 steps
    row = next(line for line in results_table(shorter).splitlines() if line.startswith("| SymVD"))
    assert row.split(" | ")[-2] == "500-1000"  # a range, not the median of mixed budgets


def test_per_seed_table_gives_each_seeds_final_and_mean_over_evaluations(tmp_path):
    frame = small_results().sample(frac=1.0, random_state=0)  # rows in no particular order, as a CSV may hold them
    run = frame[(frame.config == "symvd") & (frame.task == "block_pulling")]
    row = next(line for line in per_seed_table(frame).splitlines() if line.startswith("| block pulling | SymVD"))
    finals = run[run.step == 1000].sort_values("seed")["eval_reward"]
    speeds = run[run.step > 0].groupby("seed")["eval_reward"].mean()  # step 0 (before training) excluded
    assert ", ".join(f"{v:.2f}" for v in finals) in row and f"{finals.mean():.2f}" in row
    assert ", ".join(f"{v:.2f}" for v in speeds) in row and f"| {speeds.mean():.2f} |" in row
    csv = tmp_path / "distillation.csv"
    frame.to_csv(csv, index=False)
    assert main(["plot", "--results", str(csv)]) == 0
    assert (tmp_path / "distillation_per_seed.md").read_text().strip() == per_seed_table(load_results(csv))


def test_a_single_seed_is_printed_without_a_spread():
    assert mean_se_text(np.array([0.4])) == "0.40 (n=1, no spread)"
    assert mean_se_text(np.array([0.2, 0.4])) == "0.30 ± 0.10 (n=2)" and mean_se_text(np.array([])) == "–"
    assert mean_se_text(np.array([0.2, np.nan, 0.4]), show_n=False) == "0.30 ± 0.10"
    assert mean_se_text(np.array([0.4]), show_n=False) == "0.40"
    one_seed = small_results()
    one_seed = one_seed[one_seed.seed == one_seed.seed.min()]
    table = results_table(one_seed)
    assert "(n=1, no spread)" in table and "± 0.00" not in table


def test_bad_set_values_exit_2_before_any_run_and_help_shows_defaults(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "--tasks", TOY, "--out", str(tmp_path), "--set", "algo_kwargs.n_demo_episodes=twenty"])
    assert exit_info.value.code == 2
    assert "n_demo_episodes='twenty' (str): expected int" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "--tasks", TOY, "--out", str(tmp_path), "--set", "algo_kwargs.lamda_max=2"])
    assert "did you mean 'lambda_max'" in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "a run folder was created"
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = capsys.readouterr().out
    assert "(default: 3)" in text and "``" not in text


def test_load_results_names_missing_columns(tmp_path):
    path = tmp_path / "bad.csv"
    pd.DataFrame({"config": ["sac"], "step": [0]}).to_csv(path, index=False)
    with pytest.raises(ValueError, match="lacks columns.*task"):
        load_results(path)


def test_iqm_and_stratified_bootstrap():
    assert iqm(np.arange(8.0)) == pytest.approx(3.5)  # mean of 2, 3, 4, 5
    assert iqm(np.array([0.0, 1.0, 1.0, 1.0, 100.0])) == pytest.approx(1.0)  # outliers trimmed
    assert iqm(np.array([0.0, 0.0, 1.0, 10.0])) == pytest.approx(0.5)  # n = 4: one cut at each end
    assert iqm(np.array([0.0, 1.0, 5.0])) == pytest.approx(2.0)  # n = 3: nothing to cut, the mean
    point, low, high = stratified_bootstrap_ci([np.full(5, 0.2), np.full(5, 0.8)])
    assert point == low == high == pytest.approx(0.5)  # within-task resampling of constant tasks cannot move it
    rng = np.random.default_rng(1)
    point, low, high = stratified_bootstrap_ci([rng.uniform(size=10), rng.uniform(size=10)])
    assert low < point < high
    with pytest.raises(ValueError, match="every task"):
        stratified_bootstrap_ci([np.array([])])
    assert standard_error(np.array([1.0])) == 0.0
    assert standard_error(np.array([1.0, 2.0, 3.0])) == pytest.approx(1.0 / np.sqrt(3.0))  # sd 1, n 3


def test_stratified_bootstrap_by_hand():
    """Task A = (0, 1), task B = (2, 2): a resample of A is (0, 0) with probability 1/4, else it holds a 1. Pooled and
    sorted, [min_A, max_A, 2, 2] trims one score at each end, so the IQM is (max_A + 2) / 2: 1.0 with probability 1/4,
    1.5 with 3/4. The point estimate is IQM(0, 1, 2, 2) = 1.5 and the 95% percentile interval [1.0, 1.5]."""
    point, low, high = stratified_bootstrap_ci([np.array([0.0, 1.0]), np.array([2.0, 2.0])], n_resamples=4000)
    assert (point, low, high) == (1.5, 1.0, 1.5)
    resampled_means = aggregate([np.array([0.0, 1.0])], n_resamples=4000)  # n = 2: the mean, 0, 0.5 or 1
    assert (resampled_means.point, resampled_means.low, resampled_means.high) == (0.5, 0.0, 1.0)


def test_probability_of_improvement_by_hand():
    """Mann-Whitney per task, ties one half, averaged over tasks; X = (0.5, 0.6, 0.2) against Y = (0.4, 0.3, 0.55):
    0.5 beats two, 0.6 three, 0.2 none, so 5 of 9 pairs."""
    point, low, high = probability_of_improvement([np.array([0.5, 0.6, 0.2])], [np.array([0.4, 0.3, 0.55])])
    assert point == pytest.approx(5 / 9) and low <= point <= high
    assert probability_of_improvement([np.array([0.0, 1.0])], [np.array([0.0, 1.0])])[0] == 0.5  # ties and swaps
    # two tasks: X always above Y on one, always below on the other -> 0.5, and no resample can move either task
    assert probability_of_improvement([np.ones(3), np.zeros(3)], [np.zeros(3), np.ones(3)]) == (0.5, 0.5, 0.5)
    # X = (0, 1) against Y = (0.5): a resample of X is (0, 0), (1, 1) or mixed, P = 0, 1, 0.5 -> interval [0, 1]
    assert probability_of_improvement([np.array([0.0, 1.0])], [np.array([0.5])], n_resamples=4000) == (0.5, 0.0, 1.0)
    with pytest.raises(ValueError, match="same tasks"):
        probability_of_improvement([np.ones(3)], [np.ones(3), np.ones(3)])
    with pytest.raises(ValueError, match="at least one score"):
        probability_of_improvement([np.ones(3)], [np.array([])])


def test_aggregate_says_mean_below_four_runs():
    three = aggregate([np.array([0.0, 1.0, 0.5])])
    assert three.statistic == "mean" and three.point == pytest.approx(0.5)
    assert three.text() == "0.50 [0.00, 1.00] (mean: 3 runs < 4, nothing to trim)"
    pooled = aggregate([np.array([0.0, 1.0, 0.5]), np.array([0.2, 0.2, 0.2])])  # 6 runs: one cut at each end
    assert pooled.statistic == "IQM" and pooled.n_runs == 6
    assert pooled.point == pytest.approx(np.mean([0.2, 0.2, 0.2, 0.5]))
    assert pooled.text().endswith("(IQM, 6 runs)")
    table = results_table(small_results()[lambda f: f.task == "block_reaching"])  # 3 runs per configuration
    assert "(mean: 3 runs < 4, nothing to trim)" in table and "(IQM" not in table
    assert "(IQM, 6 runs)" in results_table(small_results())


def test_curve_summary_is_mean_and_standard_error_over_seeds():
    frame = pd.DataFrame({"config": "sac", "task": "t", "seed": [0, 1, 2], "step": 100, "eval_reward": [0.0, 0.5, 1.0]})
    row = curve_summary(frame).iloc[0]
    assert (row["mean"], row["n"]) == (0.5, 3) and row["se"] == pytest.approx(0.5 / np.sqrt(3.0))


def test_seven_task_figure_is_a_grid_in_the_papers_task_order(tmp_path):
    frame = pd.concat([small_results().assign(task=task) for task in TASKS], ignore_index=True)
    assert task_order(reversed(list(TASKS))) == list(TASKS) and task_order(["zz", "block_reaching"])[-1] == "zz"
    path = plot_curves(frame, tmp_path / "seven.png")
    width, height = plt.imread(path).shape[1::-1]
    assert width > height  # two rows of four panels (with the lambda rows), not seven columns
    header = results_table(frame).splitlines()[0]
    assert header.index("block pulling") < header.index("drawer opening") < header.index("object picking")


def test_preset_overrides_and_bad_input():
    preset = get_preset("cpu").with_overrides(parse_overrides(["algo_kwargs.batch_size=32", "total_timesteps=7"]))
    assert preset.algo_kwargs["batch_size"] == 32 and preset.total_timesteps == 7
    assert preset.algo_kwargs["learning_rate"] == get_preset("cpu").algo_kwargs["learning_rate"]
    with pytest.raises(ValueError, match="Unknown preset setting 'n_stepz'"):
        get_preset("cpu").with_overrides({"n_stepz": 1})
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_overrides(["batch_size"])
    with pytest.raises(ValueError, match="Unknown configuration 'symvdd'"):
        plan_runs("distillation", [TOY], [0], preset, "/tmp/unused", configs=["symvdd"])
    with pytest.raises(ValueError, match="Unknown preset 'gpu'"):
        get_preset("gpu")


@pytest.mark.slow
def test_ray_backend_runs_and_reports_failures(tmp_path):
    """The same sweep as Ray tasks on a local Ray instance (``pip install sb3-symvd[experiments]``)."""
    ray = pytest.importorskip("ray")
    preset = tiny_preset()
    good = plan_runs("distillation", [TOY], [0], preset, tmp_path, configs=["naive"])
    broken = plan_runs("distillation", ["test_experiments:AlwaysFailsEnv"], [0], preset, tmp_path, configs=["sac"])
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).parent)}})
    try:
        report = sweep(good + broken, backend="ray", retries=0, log=lambda _: None)
    finally:
        ray.shutdown()
    assert report.completed == [good[0].name] and list(report.failed) == [broken[0].name]
    assert "simulated simulator failure" in (broken[0].path / "attempt_1.error").read_text()
    assert len(collect(good)) == 3


def test_lightweight_preset_gives_each_task_its_teacher_and_budget(tmp_path, monkeypatch):
    preset = get_preset("cpu_lightweight")
    assert preset.algo_kwargs["n_demo_episodes"] == 100 and preset.teacher is None
    assert set(preset.teachers) == set(TASKS) and set(preset.task_timesteps) == set(TASKS)
    assert preset.teacher_for("block_pushing") == {
        "kind": "policy",
        "path": "results/teachers/block_pushing/td3bc.zip",
        "algo": "td3bc",
    }
    with pytest.raises(ValueError, match="no teacher for task 'toy'"):
        preset.teacher_for("toy")
    reaching = preset.for_task("block_reaching")
    assert reaching.total_timesteps == 1500 and reaching.task_timesteps == {}
    assert get_preset("cpu").for_task("block_reaching") == get_preset("cpu")  # no table: unchanged

    monkeypatch.chdir(tmp_path)  # no results/teachers here: the plan fails before any run, naming the command
    with pytest.raises(ValueError, match=r"no teacher checkpoint for block_pushing.*train-all .*--tasks block_pushing"):
        plan_runs("distillation", ["block_pushing"], [0], preset, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    checkpoint = tmp_path / "results/teachers/block_pushing/td3bc.zip"
    checkpoint.parent.mkdir(parents=True)
    checkpoint.touch()
    (spec, *_) = plan_runs("distillation", ["block_pushing"], [0], preset, tmp_path / "out")
    assert spec.preset.total_timesteps == 3000 and spec.preset.teacher_for("block_pushing")["path"].endswith(
        "td3bc.zip"
    )


def test_a_run_finished_before_a_new_preset_field_still_counts_as_done(tmp_path):
    (spec,) = plan_runs("distillation", [TOY], [0], tiny_preset(), tmp_path, configs=["sac"])
    spec.path.mkdir(parents=True)
    stored = json.loads(json.dumps(spec.to_json(), default=str))
    del stored["preset"]["task_timesteps"]  # as written before the field existed
    (spec.path / "spec.json").write_text(json.dumps(stored))
    (spec.path / "done.json").write_text("{}")
    assert spec.is_done()
    stored["preset"]["eval_freq"] = 999  # a setting that does differ is still caught
    (spec.path / "spec.json").write_text(json.dumps(stored))
    with pytest.raises(ValueError, match="finished run with other settings"):
        spec.is_done()


def test_only_the_runs_own_teacher_is_part_of_its_identity(tmp_path):
    """A run stays done when the preset changes another task's teacher; its own teacher changing is a new run."""
    (spec,) = plan_runs("distillation", ["block_reaching"], [0], get_preset("cpu"), tmp_path, configs=["sac"])
    spec.path.mkdir(parents=True)
    (spec.path / "spec.json").write_text(json.dumps(spec.to_json(), default=str))
    (spec.path / "done.json").write_text("{}")
    other = get_preset("cpu").with_overrides({"teachers.block_stacking": {"kind": "planner"}, "teacher": None})
    (same,) = plan_runs("distillation", ["block_reaching"], [0], other, tmp_path, configs=["sac"])
    assert same.is_done()
    own = get_preset("cpu").with_overrides({"teachers.block_reaching": {"kind": "planner"}})
    (changed,) = plan_runs("distillation", ["block_reaching"], [0], own, tmp_path, configs=["sac"])
    with pytest.raises(ValueError, match="finished run with other settings"):
        changed.is_done()


def test_cpu_and_paper_presets_give_every_task_its_default_teacher():
    """The presets distil from what SymVDSAC uses without a teacher argument, never the fallback perfect planner."""
    for name in ("cpu", "paper"):
        preset = get_preset(name)
        for key, task in TASK_TABLE.items():
            assert preset.teacher_for(task.key) == task.default_teacher, (name, key)
    assert get_preset("cpu").teacher_for("block_stacking") == UNCALIBRATED_TEACHER != {"kind": "planner"}


def test_plot_two_sweeps_side_by_side(tmp_path, capsys):
    for name in ("world", "orientation"):
        small_results()[lambda f: f.task == "block_reaching"].to_csv(tmp_path / f"{name}.csv", index=False)
    paths = [str(tmp_path / "world.csv"), str(tmp_path / "orientation.csv")]
    assert (
        main(
            ["plot", "--results", *paths, "--labels", "world bias", "orientation bias", "--out", str(tmp_path / "both")]
        )
        == 0
    )
    header = (tmp_path / "both.md").read_text().splitlines()[0]
    assert "block reaching (orientation bias)" in header and "block reaching (world bias)" in header
    with pytest.raises(SystemExit) as exit_info:
        main(["plot", "--results", *paths])
    assert exit_info.value.code == 2 and "need --labels" in capsys.readouterr().err
