"""``python -m sb3_symvd.demo``: the README's main job, a short real SymVD run that fits a 2-core CPU.

Trains the SymVD student (``EquiCnnPolicy``, symmetric distillation, PD lambda) on block reaching with the CPU preset
of :mod:`sb3_symvd.experiments.configs`, distilling an imperfect, symmetry-breaking planner teacher (its calibrated
bias: average reward ~0.45 on block reaching); prints every evaluation (reward, lambda) and writes the learning curve,
with the teacher's measured reward as a dashed line and lambda in a panel underneath, to ``<out>/learning_curve.png``.
lambda follows the PD controller's defaults: from ``lambda_0 = 1`` it rises towards ``lambda_max`` while the
student's training episodes are below ``R_target = 1.05 * teacher`` and decays towards 0 once they beat it. The same
run is one cell of ``python -m sb3_symvd.experiments run --configs symvd``."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
from pathlib import Path

from sb3_symvd import SymVDSAC
from sb3_symvd.common.cli import task_key
from sb3_symvd.experiments.configs import TASKS, get_preset
from sb3_symvd.experiments.plan import collect, plan_runs
from sb3_symvd.experiments.plotting import plot_curves
from sb3_symvd.experiments.runs import run_one


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sb3_symvd.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="block_reaching", type=task_key, choices=sorted(TASKS), help="key or env id")
    parser.add_argument("--config", default="symvd", help="a configuration of sb3_symvd.experiments.configs")
    parser.add_argument("--steps", type=int, default=1000, help="student env steps")
    parser.add_argument("--demo-episodes", type=int, default=100, help="teacher episodes pre-filled (paper: 100)")
    parser.add_argument("--eval-freq", type=int, default=100, help="env steps between evaluations")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/demo", help="output folder")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    overrides = {"total_timesteps": args.steps, "eval_freq": args.eval_freq}
    try:  # bad input (an unknown --config, --steps 0): one line and exit 2, before anything is built
        preset = get_preset("cpu").with_overrides({**overrides, "algo_kwargs.n_demo_episodes": args.demo_episodes})
        (spec,) = plan_runs("demo", [args.task], [args.seed], preset, args.out, configs=[args.config])
    except ValueError as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    spec = dataclasses.replace(spec, run_dir=str(Path(args.out) / "run"))  # one run: no sweep folder tree
    print(f"Training {args.config} on {args.task} for {args.steps} steps (CPU preset, {spec.run_dir}) ...", flush=True)
    summary = run_one(spec)
    frame = collect([spec])
    teacher = summary["teacher_reward"]
    alpha = inspect.signature(SymVDSAC).parameters["target_alpha"].default  # the runs leave it at its default
    print(f"teacher average reward over {args.demo_episodes} demonstration episodes: {teacher:.3f}")
    print(f"R_target = {alpha} * teacher = {alpha * teacher:.3f}")
    print(f"{'step':>6}  {'eval reward':>11}  {'lambda':>7}  {'train s':>8}")
    for row in frame.to_dict("records"):
        print(f"{row['step']:>6}  {row['eval_reward']:>11.3f}  {row['lambda']:>7.3f}  {row['wall_clock']:>8.1f}")
    png = plot_curves(frame, Path(args.out) / "learning_curve.png", title=f"{args.config} on {args.task}")
    print(f"learning curve: {png}  (total wall-clock {summary['total_wall_clock']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
