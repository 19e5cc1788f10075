"""Command line: ``python -m sb3_symvd.teachers {calibrate,train,train-all,train-vla,evaluate,symmetry-breaking,export,
serve} ...`` (``--help`` on each)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import sb3_symvd  # noqa: F401  (registers the environments)
from sb3_symvd.common.cli import EnvKwargs, HelpFormatter, package_env_id, plain
from sb3_symvd.teachers.evaluation import evaluate_teacher, make_seeded_vec_env
from sb3_symvd.teachers.imperfect import BIAS_MODES, CALIBRATABLE, ImperfectTeacher, calibrate
from sb3_symvd.teachers.registry import check_teacher_spec, make_teacher
from sb3_symvd.teachers.vla import VLAServerError


def _port(text: str) -> int:
    port = int(text) if text.isdigit() else -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0-65535, got {text!r}")
    return port


def _json(text: str | None) -> dict[str, Any]:
    try:
        return json.loads(text) if text else {}
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"not JSON ({error}): {text!r}") from None


def _add_env_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--env", required=True, type=package_env_id, help="task key or environment id, e.g. symvd/BlockReaching-v0"
    )
    parser.add_argument("--env-kwargs", action=EnvKwargs, help="env kwargs, e.g. obs_size:64 max_episode_steps:20")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode's env")
    parser.add_argument("--n-envs", type=int, default=1, help="parallel sub-envs")


def _write(path: str | None, record: dict[str, Any]) -> None:
    text = json.dumps(record, indent=2)
    print(text)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")


def cmd_calibrate(args: argparse.Namespace) -> int:
    kwargs: dict[str, Any] = {"seed": args.teacher_seed, "bias_mode": args.bias_mode}
    if args.bias is not None:
        kwargs["bias"] = tuple(args.bias)
    start = time.perf_counter()
    result = calibrate(
        lambda: make_seeded_vec_env(args.env, args.n_envs, args.seed, args.env_kwargs),
        target=args.target,
        parameter=args.parameter,
        low=args.low,
        high=args.high,
        n_episodes=args.episodes,
        tolerance=args.tolerance,
        max_iterations=args.max_iterations,
        progress_bar=True,
        **kwargs,
    )
    record: dict[str, Any] = {
        "env": args.env,
        "env_kwargs": args.env_kwargs,
        "spec": result.spec(),
        "parameter": result.parameter,
        "value": result.value,
        "target": result.target,
        "mean_reward": result.mean_reward,
        "std_error": result.evaluation.std_error,
        "n_episodes": args.episodes,
        "episode_seeds": [args.seed, args.seed + args.episodes - 1],
        "within_tolerance": result.within_tolerance,
        "history": [{"value": v, "mean_reward": r} for v, r in result.history],
        "calibration_wall_time_s": time.perf_counter() - start,
    }
    if args.verify_episodes > 0:
        verify_seed = args.seed + 100_000
        env = make_seeded_vec_env(args.env, args.n_envs, verify_seed, args.env_kwargs)
        check = evaluate_teacher(
            ImperfectTeacher(**result.teacher_kwargs), env, args.verify_episodes, progress_bar=True
        )
        record["verification"] = {**check.summary(), "episode_seeds_from": verify_seed}
    _write(args.output, record)
    if not result.within_tolerance:
        print(
            f"calibrate: the best {args.parameter} gives {result.mean_reward:.3f}, not within {args.tolerance} of the "
            f"target {args.target} (widen --low/--high or raise --max-iterations)",
            file=sys.stderr,
        )
        return 1
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from sb3_symvd.common.hyperparams import check_hyperparams
    from sb3_symvd.teachers.policy import algorithm_class
    from sb3_symvd.teachers.train import train_learned_teacher

    algo_kwargs = check_hyperparams(
        algorithm_class(args.algo), {"n_demo_episodes": args.demo_episodes, **args.algo_kwargs}, what=args.algo
    )
    _, result = train_learned_teacher(
        args.algo,
        args.env,
        threshold=args.threshold,
        total_timesteps=args.timesteps,
        eval_freq=args.eval_freq,
        n_eval_episodes=args.eval_episodes,
        n_final_episodes=args.final_episodes,
        n_envs=args.n_envs,
        seed=args.seed,
        env_kwargs=args.env_kwargs,
        algo_kwargs=algo_kwargs,
        save_path=args.save,
        progress_bar=True,
        verbose=args.verbose,
    )
    from dataclasses import asdict

    _write(None, asdict(result))
    if not result.reached_threshold:
        print(f"train: the teacher did not reach the threshold {args.threshold}", file=sys.stderr)
        return 1
    return 0


def cmd_train_all(args: argparse.Namespace) -> int:
    from sb3_symvd.teachers.train import train_all

    results = train_all(
        args.tasks,
        root=args.out,
        seed=args.seed,
        force=args.force,
        eval_every=args.eval_every,
        max_gradient_steps=args.max_gradient_steps,
        verbose=args.verbose,
    )
    missed = [result.env_id for result in results if not result.in_band]
    if missed:
        print(f"train-all: no checkpoint confirmed within the band on {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


def cmd_train_vla(args: argparse.Namespace) -> int:
    from sb3_symvd.teachers.vla_training import train_tiny_vla

    records = train_tiny_vla(
        args.datasets,
        args.out,
        tasks=args.tasks,
        threshold=args.threshold,
        max_updates=args.max_updates,
        eval_every=args.eval_every,
        n_screen_episodes=args.screen_episodes,
        n_final_episodes=args.final_episodes,
        batch_size=args.batch_size,
        learning_rate=args.learning_rate,
        seed=args.seed,
        env_kwargs=args.env_kwargs,
        model_kwargs=args.model_kwargs,
        progress_bar=True,
        verbose=args.verbose,
    )
    keys = ("updates", "teacher_reward", "teacher_reward_std_error", "reached_threshold", "model_path")
    _write(None, {task: {k: record[k] for k in keys} for task, record in records.items()})
    missed = [task for task, record in records.items() if not record["reached_threshold"]]
    if missed:
        print(f"train-vla: {', '.join(missed)} did not reach the threshold {args.threshold}", file=sys.stderr)
        return 1
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    teacher = make_teacher(args.teacher)
    env = make_seeded_vec_env(args.env, args.n_envs, args.seed, args.env_kwargs)
    result = evaluate_teacher(teacher, env, args.episodes, progress_bar=True)
    _write(args.output, {"env": args.env, "teacher": repr(teacher), "spec": args.teacher, **result.summary()})
    return 0


def cmd_symmetry_breaking(args: argparse.Namespace) -> int:
    from sb3_symvd.common.torch_layers import network_group
    from sb3_symvd.teachers.symmetry_breaking import symmetry_breaking, teacher_states

    teacher = make_teacher(args.teacher)
    env = make_seeded_vec_env(args.env, args.n_envs, args.seed, args.env_kwargs)
    observations = teacher_states(teacher, env, args.episodes)
    env.close()
    shares = symmetry_breaking(teacher, observations, network_group(args.group))
    record = {"env": args.env, "teacher": repr(teacher), "spec": args.teacher, "group": args.group}
    _write(args.output, {**record, "n_episodes": args.episodes, "n_states": len(observations), "shares": shares})
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from sb3_symvd.teachers.export import export_lerobot

    teacher = make_teacher(args.teacher)
    env = make_seeded_vec_env(args.env, 1, args.seed, args.env_kwargs)
    info = export_lerobot(
        teacher,
        env,
        args.output,
        n_episodes=args.episodes,
        fps=args.fps,
        only_successes=args.only_successes,
        progress_bar=True,
    )
    _write(
        None, {"output": args.output, "total_episodes": info["total_episodes"], "total_frames": info["total_frames"]}
    )
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from sb3_symvd.teachers.vla import ActServer, env_planner_handler, observation_policy_handler, vla_handler

    if args.openvla:
        from sb3_symvd.teachers.vla import OpenVLAInProcess

        handler = vla_handler(OpenVLAInProcess(args.openvla, device=args.device))
        what = f"OpenVLA {args.openvla}"
    elif args.tiny_vla:
        from sb3_symvd.teachers.tiny_vla import TinyVLA

        handler = vla_handler(TinyVLA.load(args.tiny_vla))
        what = f"TinyVLA {args.tiny_vla}"
    elif args.policy:
        from sb3_symvd.teachers.policy import PolicyTeacher

        model = PolicyTeacher(args.policy).model
        handler = observation_policy_handler(
            lambda obs: model.predict(obs, deterministic=True)[0], observation_shape=model.observation_space.shape
        )
        what = f"policy {args.policy} (clients must send the observation)"
    else:
        import gymnasium as gym

        env = gym.make(args.planner_env, **args.env_kwargs)
        env.reset(seed=0)
        handler = env_planner_handler(env, chunk_size=args.chunk_size)
        what = f"planner stand-in on its own {args.planner_env} (a protocol demo: its state is not the client's)"
    server = ActServer(handler, host=args.host, port=args.port)
    print(f"serving {what} at {server.url}/act  (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("stopped")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_symvd.teachers", description=plain(__doc__), formatter_class=HelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "calibrate",
        formatter_class=HelpFormatter,
        help="find the imperfect-planner parameter giving a target mean reward",
    )
    _add_env_arguments(p)
    p.add_argument("--target", type=float, default=0.4, help="mean reward to reach")
    p.add_argument("--parameter", choices=CALIBRATABLE, default="epsilon", help="degradation searched")
    p.add_argument("--low", type=float, default=0.0, help="lower end of the search")
    p.add_argument("--high", type=float, default=None, help="upper end (default: the parameter's own)")
    p.add_argument("--tolerance", type=float, default=0.05, help="accepted |reward - target|")
    p.add_argument("--episodes", type=int, default=100, help="episodes per evaluation")
    p.add_argument("--max-iterations", type=int, default=12, help="bisection steps")
    p.add_argument("--bias", type=float, nargs=2, default=None, metavar=("BX", "BY"), help="planar bias vector")
    p.add_argument("--bias-mode", choices=BIAS_MODES, default="world", help="frame of the bias")
    p.add_argument("--teacher-seed", type=int, default=0, help="seed of the teacher's random draws")
    p.add_argument("--verify-episodes", type=int, default=100, help="fresh episodes to re-measure the result on")
    p.add_argument("--output", help="write the result (with the make_teacher spec) to this JSON file")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser(
        "train",
        formatter_class=HelpFormatter,
        help="train a DrQ-fD or TD3+BC teacher until its reward reaches the threshold",
    )
    _add_env_arguments(p)
    p.add_argument("--algo", choices=("drqfd", "td3bc"), required=True)
    p.add_argument("--threshold", type=float, default=0.4, help="evaluation reward that stops training")
    p.add_argument("--timesteps", type=int, default=50_000, help="most env steps")
    p.add_argument("--eval-freq", type=int, default=1_000, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=20, help="episodes per evaluation")
    p.add_argument("--final-episodes", type=int, default=100, help="episodes of the confirming measurement")
    p.add_argument("--demo-episodes", type=int, default=500, help="planner demonstration episodes")
    p.add_argument("--algo-kwargs", type=_json, default={}, help="JSON keyword arguments of the algorithm")
    p.add_argument("--save", required=True, help="model path (.zip); the measurement goes to <model>.teacher.json")
    p.add_argument("--verbose", type=int, default=1, help="SB3 verbosity")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "train-all",
        formatter_class=HelpFormatter,
        help="train every task's TD3+BC teacher offline on planner demos, keep the checkpoint confirmed at 0.4",
    )
    p.add_argument("--out", default="results/teachers", help="root of <task_key>/td3bc.zip, sidecars, summary.csv")
    p.add_argument("--tasks", nargs="+", default=None, help="task names or ids (default: all seven)")
    p.add_argument("--seed", type=int, default=0, help="seed of the model, demonstrations and evaluation episodes")
    p.add_argument("--eval-every", type=int, default=250, help="gradient steps between screening evaluations")
    p.add_argument("--max-gradient-steps", type=int, default=20_000, help="most gradient steps per task")
    p.add_argument("--force", action="store_true", help="retrain tasks that already have a teacher")
    p.add_argument("--verbose", type=int, default=1, help="print every evaluation")
    p.set_defaults(func=cmd_train_all)

    p = sub.add_parser(
        "train-vla",
        formatter_class=HelpFormatter,
        help="fine-tune a TinyVLA by behaviour cloning on LeRobot exports, one teacher per task at the threshold",
    )
    p.add_argument("--datasets", nargs="+", required=True, help="LeRobot dataset roots (from `export`)")
    p.add_argument("--out", required=True, help="root of <task>/tiny_vla.pt, their sidecars and train_state.pt")
    p.add_argument("--tasks", nargs="+", default=None, help="tasks evaluated (default: those of the datasets)")
    p.add_argument("--env-kwargs", type=_json, default={"obs_size": 64, "max_episode_steps": 50}, help="JSON")
    p.add_argument("--model-kwargs", type=_json, default={}, help="JSON, e.g. '{\"image_size\": 64}'")
    p.add_argument("--threshold", type=float, default=0.4, help="confirmed reward that settles a task")
    p.add_argument("--max-updates", type=int, default=20_000, help="most gradient updates")
    p.add_argument("--eval-every", type=int, default=1_000, help="updates between screening evaluations")
    p.add_argument("--screen-episodes", type=int, default=10, help="episodes per screen")
    p.add_argument("--final-episodes", type=int, default=100, help="episodes of a confirmation")
    p.add_argument("--batch-size", type=int, default=64, help="frames per update")
    p.add_argument("--learning-rate", type=float, default=3e-4, help="Adam learning rate")
    p.add_argument("--seed", type=int, default=0, help="seed of the model, batches and evaluation episodes")
    p.add_argument("--verbose", type=int, default=1, help="print every evaluation")
    p.set_defaults(func=cmd_train_vla)

    p = sub.add_parser(
        "evaluate", formatter_class=HelpFormatter, help="mean reward of any teacher (make_teacher spec) over N episodes"
    )
    _add_env_arguments(p)
    p.add_argument("--teacher", required=True, help='spec: "planner" or JSON, e.g. \'{"kind": "policy", ...}\'')
    p.add_argument("--episodes", type=int, default=100, help="episodes evaluated")
    p.add_argument("--output", help="also write the result to this JSON file")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "symmetry-breaking",
        formatter_class=HelpFormatter,
        help="share of a teacher's action that is not equivariant, per component, on its own states",
    )
    _add_env_arguments(p)
    p.add_argument("--teacher", required=True, help="spec (JSON) of a teacher that acts on observations")
    p.add_argument("--episodes", type=int, default=10, help="teacher episodes whose states are measured")
    p.add_argument("--group", default="C4", help="symmetry group: C4, D4 or C8")
    p.add_argument("--output", help="also write the result to this JSON file")
    p.set_defaults(func=cmd_symmetry_breaking)

    p = sub.add_parser(
        "export",
        formatter_class=HelpFormatter,
        help="write teacher episodes as a LeRobot v3 dataset (front view, instruction)",
    )
    _add_env_arguments(p)
    p.add_argument("--teacher", default="planner", help="make_teacher spec (name or JSON)")
    p.add_argument("--episodes", type=int, default=100, help="episodes exported")
    p.add_argument("--fps", type=int, default=10, help="frame rate recorded in the dataset")
    p.add_argument("--only-successes", action="store_true", help="keep successful episodes only")
    p.add_argument("--output", required=True, help="dataset root folder")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "serve", formatter_class=HelpFormatter, help="serve a policy or a VLA over the OpenVLA /act protocol"
    )
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument("--openvla", help="OpenVLA checkpoint directory (in-process, needs transformers + GPU)")
    group.add_argument("--tiny-vla", help="TinyVLA checkpoint (.pt from train-vla)")
    group.add_argument("--policy", help="saved SB3 model; clients send their observation")
    group.add_argument(
        "--planner-env", type=package_env_id, help="task key or environment id of a planner stand-in (protocol demo)"
    )
    p.add_argument("--env-kwargs", action=EnvKwargs, help="kwargs of the planner stand-in's env, e.g. obs_size:64")
    p.add_argument("--chunk-size", type=int, default=1, help="actions per answer (planner stand-in)")
    p.add_argument("--device", default="cuda:0", help="torch device of --openvla")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=_port, default=8000, help="port to listen on (0: a free one)")
    p.set_defaults(func=cmd_serve)
    return parser


class BadInput(ValueError):
    """A bad command line or teacher spec, found before any work (exit status 2)."""


def main(argv: list[str] | None = None) -> int:
    """Run one sub-command; returns 0 (done) or 1 (the job ran and failed). Raises :class:`BadInput` for a bad
    teacher spec before any work, and the job's own errors."""
    args = build_parser().parse_args(argv)
    if getattr(args, "teacher", None) is not None:
        try:
            check_teacher_spec(args.teacher)
        except (ValueError, TypeError, FileNotFoundError) as error:
            raise BadInput(str(error)) from None
    return args.func(args)


def run(argv: list[str] | None = None) -> int:
    """The command line (``python -m sb3_symvd.teachers``, ``symvd-teachers``): :func:`main` with its errors as
    one line on stderr and exit status 2 (bad input) or 1 (the job failed)."""
    argv = sys.argv[1:] if argv is None else argv
    command = f"python -m sb3_symvd.teachers {argv[0] if argv else ''}".rstrip()
    try:
        return main(argv)
    except BadInput as error:
        print(f"{command}: error: {error}", file=sys.stderr)
        return 2
    except (ValueError, OSError, VLAServerError) as error:  # found by the job itself (a closed port): it failed
        print(f"{command}: failed: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(run())
