"""python -m sb3_symvd.experiments run|plot|generalisation: the paper's sweeps, figures and tables.

Examples (one command per figure)::

    python -m sb3_symvd.experiments run --experiment distillation --tasks block_reaching block_pulling --seeds 3
    python -m sb3_symvd.experiments run --experiment adaptive --tasks block_reaching block_pulling --seeds 3
    python -m sb3_symvd.experiments generalisation --tasks block_reaching --seeds 3
    python -m sb3_symvd.experiments plot --results results/cpu/distillation.csv
    python -m sb3_symvd.experiments evaluate results/reference_budget/runs/standard/symvd/block_pulling/seed_0
    # the seven tasks with the learned lightweight teachers (results/teachers), per-task budgets
    python -m sb3_symvd.experiments run --experiment distillation --preset cpu_lightweight --tasks all \
        --seeds 3 --workers 1 --out results/seven_task

A sweep prints its estimated CPU time first, then shows runs done / running / failed, the latest evaluation of each
running run and the ETA: a live table in a terminal, log lines (a status block every --heartbeat seconds) otherwise.

Exit status: 0 when every run finished, 1 when a run failed after its retries, 2 for bad input (before any run),
3 when runs were skipped as busy (another live process writes them: its results are not in this CSV yet),
130 when Ctrl-C stopped the sweep (the interrupted runs restart from scratch on the next call).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_symvd.common.cli import HelpFormatter, plain, task_key
from sb3_symvd.common.hyperparams import check_hyperparams
from sb3_symvd.experiments.configs import EXPERIMENTS, PRESETS, TASKS, Preset, get_preset
from sb3_symvd.experiments.monitor import DISPLAYS
from sb3_symvd.experiments.plan import collect, collect_final_evals, plan_runs
from sb3_symvd.experiments.plotting import (
    generalisation_table,
    load_results,
    per_seed_table,
    plot_aggregate,
    plot_curves,
    plot_generalisation,
    results_table,
)
from sb3_symvd.experiments.runs import evaluate_run
from sb3_symvd.experiments.sweep import BACKENDS, sweep
from sb3_symvd.extras import import_optional

#: Default initial-configuration restriction of ``generalisation``: scenes whose first object lies in one quadrant
#: about the workspace centre (radians, ``sb3_symvd.envs.base``); evaluation adds ``init_rotation=k`` quarter turns.
DEFAULT_SEEN_KWARGS: dict[str, Any] = {"init_sector": [0.0, math.pi / 2]}


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["total_timesteps=2000", "algo_kwargs.batch_size=32"]`` -> dict, values read as JSON when they parse."""
    overrides: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects KEY=VALUE, got {pair!r}")
        try:
            overrides[key] = json.loads(raw)
        except json.JSONDecodeError:
            overrides[key] = raw
    return overrides


def checked_preset(preset: Preset) -> Preset:
    """``preset`` with its fields type-checked against :class:`Preset` and its ``algo_kwargs`` against
    ``SymVDSAC`` (numeric strings converted); raises ``ValueError`` naming the key before any run is planned."""
    from sb3_symvd import SymVDSAC

    fields = {f.name: getattr(preset, f.name) for f in dataclasses.fields(preset)}
    checked = check_hyperparams(Preset, fields, what="preset")
    checked["algo_kwargs"] = check_hyperparams(SymVDSAC, preset.algo_kwargs, what="preset algo_kwargs (SymVDSAC)")
    return dataclasses.replace(preset, **checked)


def _json_dict(text: str) -> dict[str, Any]:
    value = json.loads(text)
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def _task_or_all(name: str) -> str:
    """``all``, a package task in any form (-> its key), or another env the runner takes (a registered Gymnasium id,
    ``module:EnvClass``, checked by ``runs.env_id_for`` before any run)."""
    if name == "all":
        return name
    try:
        return task_key(name)
    except argparse.ArgumentTypeError:
        import gymnasium as gym

        if ":" in name or name in gym.registry:
            return name
        raise


def _add_sweep_arguments(parser: argparse.ArgumentParser, default_tasks: list[str]) -> None:
    parser.add_argument(
        "--tasks",
        nargs="+",
        type=_task_or_all,
        default=default_tasks,
        help="task keys or env ids (see configs.TASKS), or 'all' for the seven",
    )
    parser.add_argument("--configs", nargs="+", default=None, help="configurations (default: the experiment's)")
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first run")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="cpu", help="compute preset (configs.PRESETS)")
    parser.add_argument(
        "--set",
        dest="overrides",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="preset overrides, e.g. total_timesteps=2000 algo_kwargs.batch_size=32",
    )
    parser.add_argument("--out", default=None, help="output folder (default: results/<preset>)")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="where the runs execute")
    parser.add_argument("--workers", type=int, default=2, help="parallel worker processes (local backend)")
    parser.add_argument("--retries", type=int, default=1, help="retries of a failed run")
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (ray backend; default: local)")
    parser.add_argument(
        "--display",
        choices=DISPLAYS,
        default="auto",
        help="live table (rich), log lines (plain), or rich on a terminal",
    )
    parser.add_argument(
        "--heartbeat", type=float, default=300.0, help="plain display: seconds between status blocks (0: none)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_symvd.experiments", description=plain(__doc__), formatter_class=HelpFormatter
    )
    commands = parser.add_subparsers(dest="command", required=True)

    run = commands.add_parser(
        "run", formatter_class=HelpFormatter, help="run an experiment's configurations x tasks x seeds, then plot"
    )
    run.add_argument("--experiment", choices=sorted(EXPERIMENTS), default="distillation", help="figure to reproduce")
    _add_sweep_arguments(run, ["block_reaching", "block_pulling"])

    plot = commands.add_parser("plot", formatter_class=HelpFormatter, help="figures and table from a sweep's CSV")
    plot.add_argument(
        "--results",
        required=True,
        nargs="+",
        help="the tidy CSV(s) written by `run`, or the generalisation_final.csv written by `generalisation`",
    )
    plot.add_argument(
        "--labels",
        nargs="+",
        default=None,
        help="one per CSV: side by side, each task panel named '<task> (<label>)' (e.g. two teachers' sweeps)",
    )
    plot.add_argument("--out", default=None, help="output prefix (default: the first CSV path without .csv)")

    general = commands.add_parser(
        "generalisation",
        formatter_class=HelpFormatter,
        help="train on restricted initial configurations; evaluate on seen vs rotated ones",
    )
    _add_sweep_arguments(general, ["block_reaching"])
    general.add_argument(
        "--seen-kwargs",
        type=_json_dict,
        default=DEFAULT_SEEN_KWARGS,
        help="env kwargs restricting the initial configurations (training and 'seen' evaluation)",
    )
    general.add_argument(
        "--rotations",
        type=int,
        nargs="+",
        default=[1, 2, 3],
        help="quarter turns g of the unseen evaluation splits (env kwarg init_rotation)",
    )
    evaluate = commands.add_parser(
        "evaluate", formatter_class=HelpFormatter, help="evaluate a finished run folder's model.zip again"
    )
    evaluate.add_argument("run_dir", help="a run folder (holds spec.json and model.zip)")
    evaluate.add_argument("--episodes", type=int, default=100, help="evaluation episodes")
    evaluate.add_argument("--seed", type=int, default=None, help="first episode seed (default: the run's final one)")
    return parser


def write_figures(frame, prefix: Path, title: str) -> list[Path]:
    """``<prefix>.png`` (curves), ``<prefix>_aggregate.png`` (IQM), ``<prefix>.md`` (table) and
    ``<prefix>_per_seed.md`` (each seed's final reward and mean over evaluations)."""
    prefix.parent.mkdir(parents=True, exist_ok=True)
    written = [plot_curves(frame, prefix.with_suffix(".png"), title=title)]
    written.append(plot_aggregate(frame, prefix.parent / f"{prefix.name}_aggregate.png"))
    table = prefix.with_suffix(".md")
    table.write_text(results_table(frame) + "\n")
    per_seed = prefix.parent / f"{prefix.name}_per_seed.md"
    per_seed.write_text(per_seed_table(frame) + "\n")
    return [*written, table, per_seed]


def _sweep_and_collect(args, experiment: str, **plan_kwargs):
    # every run writes TensorBoard logs: fail here, not in each worker after its model is built
    import_optional("tensorboard", extra="experiments", feature="the experiment runner's TensorBoard logs")
    preset = checked_preset(get_preset(args.preset).with_overrides(parse_overrides(args.overrides)))
    out = Path(args.out or f"results/{args.preset}")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    tasks = list(TASKS) if args.tasks == ["all"] else args.tasks
    specs = plan_runs(experiment, tasks, seeds, preset, out, configs=args.configs, **plan_kwargs)
    report = sweep(
        specs,
        backend=args.backend,
        workers=args.workers,
        retries=args.retries,
        ray_address=args.ray_address,
        display=args.display,
        heartbeat_s=args.heartbeat,
    )
    print(report.summary())
    frame = collect(specs)
    csv_path = out / f"{experiment}.csv"
    frame.to_csv(csv_path, index=False)
    print(f"wrote {csv_path} ({len(frame)} rows)")
    return specs, frame, report, out


def combined_results(paths: list[str], labels: list[str] | None = None):
    """One CSV as it is, or several side by side: with ``labels``, each CSV's tasks become ``"<task> (<label>)"``."""
    if labels is None:
        if len(paths) > 1:
            raise ValueError(f"{len(paths)} CSVs need --labels (one each) to tell their tasks apart")
        return load_results(paths[0])
    if len(labels) != len(paths):
        raise ValueError(f"--labels needs one label per CSV: {len(paths)} CSV(s), {len(labels)} label(s)")
    frames = [
        load_results(path).assign(task=lambda f, label=label: f["task"] + f" ({label})")
        for path, label in zip(paths, labels)
    ]
    return pd.concat(frames, ignore_index=True)


def exit_status(report) -> int:
    """0: every run finished; 130: Ctrl-C stopped the sweep; 1: a run failed after its retries; 3: runs were left
    to another live process (busy), so the results are incomplete."""
    if report.interrupted:
        return 130
    if not report.ok:
        return 1
    return 3 if report.busy else 0


def _write_generalisation(final: pd.DataFrame, out: Path) -> int:
    """``generalisation.md`` and ``generalisation.png`` in ``out`` from the final evaluations of every split."""
    (out / "generalisation.md").write_text(generalisation_table(final) + "\n")
    plot_generalisation(final, out / "generalisation.png")
    print(generalisation_table(final))
    print(f"wrote {out / 'generalisation.md'}, {out / 'generalisation.png'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return _main(args)
    except ValueError as error:
        parser.exit(2, f"{parser.prog} {args.command}: error: {error}\n")


def _main(args: argparse.Namespace) -> int:
    if args.command == "evaluate":
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        result = evaluate_run(args.run_dir, args.episodes, args.seed)
        print(
            f"{result['name']}: mean reward {result['mean_reward']:.3f} +/- {result['std_reward']:.3f} over "
            f"{result['n_episodes']} episodes (wrote {Path(args.run_dir) / 'evaluation.json'})"
        )
        return 0
    if args.command == "plot":
        if len(args.results) == 1 and "split" in pd.read_csv(args.results[0], nrows=1).columns:
            return _write_generalisation(pd.read_csv(args.results[0]), Path(args.results[0]).parent)
        frame = combined_results(args.results, args.labels)
        prefix = Path(args.out) if args.out else Path(args.results[0]).with_suffix("")
        for path in write_figures(frame, prefix, title=prefix.name.replace("_", " ")):
            print(f"wrote {path}")
        return 0
    if args.command == "run":
        specs, frame, report, out = _sweep_and_collect(args, args.experiment)
        if not frame.empty:
            for path in write_figures(frame, out / args.experiment, title=args.experiment):
                print(f"wrote {path}")
        return exit_status(report)
    # generalisation
    specs, frame, report, out = _sweep_and_collect(
        args,
        "generalisation",
        train_env_kwargs=args.seen_kwargs,
        run_group="generalisation",
        final_eval_env_kwargs={"seen": {}, **{f"rotated_{90 * k}deg": {"init_rotation": k} for k in args.rotations}},
    )
    final = collect_final_evals(specs)
    if not final.empty:
        final.to_csv(out / "generalisation_final.csv", index=False)
        _write_generalisation(final, out)
    return exit_status(report)


if __name__ == "__main__":
    sys.exit(main())
