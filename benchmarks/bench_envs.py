"""Speed and expert quality of the pybullet tasks: env steps/s and reset time with planner actions, planner success.

One process, ``obs_size`` 128 by default. For each task (those whose module exists) it runs ``--episodes`` planner
episodes (seeds 0..N-1) and reports:

* steps/s: ``planner_action()`` + ``step()`` calls per second of wall time (resets excluded), and per second of this
  process's CPU time (``cpu steps/s``: what an unloaded core gives; on a shared, loaded machine the wall-clock
  figure is lower by the load factor),
* reset ms: mean wall time of ``reset()`` (and its CPU time),
* planner success over the episodes and the mean episode length,

then checks a 2-worker ``SubprocVecEnv`` with the planner teacher (steps/s summed over workers).

    python benchmarks/bench_envs.py                      # all tasks, 100 episodes each
    python benchmarks/bench_envs.py --tasks BlockPulling --episodes 20 --json out.json
"""

from __future__ import annotations

import argparse
import importlib
import json
import time

import gymnasium as gym

import sb3_symvd  # noqa: F401  (registers the ids)
from sb3_symvd.envs import TASKS, env_id


def available_tasks() -> list[str]:
    names = []
    for name, entry_point in TASKS.items():
        try:
            importlib.import_module(entry_point.split(":")[0])
        except ModuleNotFoundError:
            continue
        names.append(name)
    return names


def bench_task(name: str, episodes: int, obs_size: int) -> dict:
    env = gym.make(env_id(name), obs_size=obs_size)
    unwrapped = env.unwrapped
    env.reset(seed=10_000)  # warm-up
    step_time = reset_time = step_cpu = reset_cpu = 0.0
    steps = successes = 0
    for seed in range(episodes):
        start, start_cpu = time.perf_counter(), time.process_time()
        env.reset(seed=seed)
        reset_time += time.perf_counter() - start
        reset_cpu += time.process_time() - start_cpu
        done = False
        start, start_cpu = time.perf_counter(), time.process_time()
        while not done:
            _, _, terminated, truncated, info = env.step(unwrapped.planner_action())
            steps += 1
            done = terminated or truncated
        step_time += time.perf_counter() - start
        step_cpu += time.process_time() - start_cpu
        successes += bool(info["is_success"])
    env.close()
    return {
        "task": name,
        "episodes": episodes,
        "planner_success": successes / episodes,
        "mean_episode_length": steps / episodes,
        "steps_per_s": steps / step_time,
        "cpu_steps_per_s": steps / step_cpu,
        "reset_ms": 1e3 * reset_time / episodes,
        "reset_cpu_ms": 1e3 * reset_cpu / episodes,
    }


def bench_subproc(name: str, obs_size: int, n_envs: int = 2, n_steps: int = 100) -> dict:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from sb3_symvd.teachers import PlannerTeacher

    vec_env = make_vec_env(
        f"sb3_symvd:{env_id(name)}", n_envs=n_envs, vec_env_cls=SubprocVecEnv, env_kwargs={"obs_size": obs_size}
    )
    teacher = PlannerTeacher()
    obs = vec_env.reset()
    successes = episodes = 0
    start = time.perf_counter()
    for _ in range(n_steps):
        obs, _, dones, infos = vec_env.step(teacher.act(vec_env, obs))
        for done, info in zip(dones, infos):
            if done:
                episodes += 1
                successes += bool(info["is_success"])
    elapsed = time.perf_counter() - start
    vec_env.close()
    return {
        "task": name,
        "n_envs": n_envs,
        "steps_per_s": n_envs * n_steps / elapsed,
        "episodes": episodes,
        "planner_success": successes / max(episodes, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="*", default=None, help="task names (default: every available task)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--obs-size", type=int, default=128)
    parser.add_argument("--no-subproc", action="store_true", help="skip the SubprocVecEnv check")
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = parser.parse_args()
    names = [env_id(n).split("/")[1][:-3] for n in args.tasks] if args.tasks else available_tasks()

    rows = []
    print(
        f"| task | planner success ({args.episodes} eps) | mean length | steps/s | cpu steps/s | reset ms | "
        "reset cpu ms |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in names:
        row = bench_task(name, args.episodes, args.obs_size)
        rows.append(row)
        print(
            f"| {name} | {row['planner_success']:.2f} | {row['mean_episode_length']:.1f} | "
            f"{row['steps_per_s']:.0f} | {row['cpu_steps_per_s']:.0f} | "
            f"{row['reset_ms']:.1f} | {row['reset_cpu_ms']:.1f} |",
            flush=True,
        )
    results = {"obs_size": args.obs_size, "tasks": rows}
    if not args.no_subproc:
        sub = bench_subproc(names[0], args.obs_size)
        results["subproc"] = sub
        print(
            f"SubprocVecEnv({sub['n_envs']}) {sub['task']}: {sub['steps_per_s']:.0f} steps/s in total, "
            f"planner success {sub['planner_success']:.2f} over {sub['episodes']} episodes"
        )
    if args.json:
        with open(args.json, "w") as file:
            json.dump(results, file, indent=2)


if __name__ == "__main__":
    main()
