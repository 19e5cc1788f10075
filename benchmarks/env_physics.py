"""Contact soundness and exact C4 dynamics of the pybullet tasks (issue 12), one markdown row per task:

* planner success and planner steps per episode over ``--episodes`` planner episodes (seeds 0..N-1, 50-step limit),
* the deepest interpenetration of any two bodies (fingers, objects, floor) over those planner episodes and over
  ``--random-episodes`` episodes of uniformly random actions,
* the rotated-replay agreement: each planner episode replayed with ``R_g(a)`` in the k-rotated initial scene
  (``init_rotation=k``), the fraction with the same outcome, for k = 1, 2, 3;

then the closed-gripper press-and-lift exploit on object picking (win rate).

    python benchmarks/env_physics.py                          # every task, 40 planner + 10 random episodes
    python benchmarks/env_physics.py --tasks BlockPushing --episodes 10 --json out.json
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym

import sb3_symvd  # noqa: F401  (registers the ids)
from sb3_symvd.envs import TASKS, env_id
from sb3_symvd.envs.diagnostics import PenetrationMeter, press_and_lift, rotated_replay_agreement


def random_penetration(task_id: str, episodes: int, obs_size: int) -> float:
    """The deepest interpenetration (metres) over random-action episodes (seeds 0..N-1)."""
    env = gym.make(task_id, obs_size=obs_size)
    with PenetrationMeter() as meter:
        for seed in range(episodes):
            env.reset(seed=seed)
            env.action_space.seed(seed)
            done = False
            while not done:
                _, _, terminated, truncated, _ = env.step(env.action_space.sample())
                done = terminated or truncated
    env.close()
    return meter.deepest


def press_and_lift_wins(episodes: int, obs_size: int) -> float:
    """Object picking won by a closed gripper pressed onto the object and lifted (fraction of episodes)."""
    env = gym.make(env_id("ObjectPicking"), obs_size=obs_size).unwrapped
    wins = sum(press_and_lift(env, seed) for seed in range(episodes))
    env.close()
    return wins / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="*", default=None, help="task names (default: every task)")
    parser.add_argument("--episodes", type=int, default=40, help="planner episodes per task")
    parser.add_argument("--random-episodes", type=int, default=10, help="random-action episodes per task")
    parser.add_argument("--press-episodes", type=int, default=60, help="press-and-lift episodes (object picking)")
    parser.add_argument("--obs-size", type=int, default=32)
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = parser.parse_args()
    names = [env_id(n).split("/")[1][:-3] for n in args.tasks] if args.tasks else list(TASKS)

    print(
        f"| task | planner success ({args.episodes} eps) | planner steps | max penetration, planner / random "
        "(mm) | rotated replay agreement k=1 / 2 / 3 |"
    )
    print("|---|---|---|---|---|")
    rows = []
    for name in names:
        with PenetrationMeter() as meter:
            replay = rotated_replay_agreement(env_id(name), range(args.episodes), obs_size=args.obs_size)
        row = {
            "task": name,
            **replay,
            "planner_and_replay_penetration_mm": 1e3 * meter.deepest,
            "random_penetration_mm": 1e3 * random_penetration(env_id(name), args.random_episodes, args.obs_size),
        }
        rows.append(row)
        agreement = " / ".join(f"{row['agreement'][k]:.3f}" for k in (1, 2, 3))
        print(
            f"| {name} | {row['planner_success']:.3f} | {row['mean_length']:.2f} | "
            f"{row['planner_and_replay_penetration_mm']:.1f} / {row['random_penetration_mm']:.1f} | {agreement} |",
            flush=True,
        )
    press = press_and_lift_wins(args.press_episodes, args.obs_size)
    print(f"closed-gripper press-and-lift on ObjectPicking: {press:.3f} of {args.press_episodes} episodes won")
    if args.json:
        with open(args.json, "w") as file:
            json.dump({"tasks": rows, "press_and_lift_win_rate": press}, file, indent=2)


if __name__ == "__main__":
    main()
