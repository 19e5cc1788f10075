"""Write one planner episode per task as a GIF: the front view (what a VLA sees) next to the student's heightmap.

python scripts/record_planner_videos.py --out videos/           # every available task
python scripts/record_planner_videos.py --tasks BlockPulling --seed 3
python scripts/record_planner_videos.py --strip --out docs/_static/envs   # the docs' pictures: one PNG per task

``--strip`` writes ``<task>.png`` instead: the start frame and three later frames of the planner episode, front views
on top, the student's heightmaps under them.
"""

from __future__ import annotations

import argparse
import importlib.util
import os

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np

import sb3_symvd  # noqa: F401  (registers the ids)
from sb3_symvd.envs import TASKS, env_id

#: Heights at or above this many metres are drawn white.
_HEIGHT_RANGE = 0.2


def heightmap_frame(obs: np.ndarray, size: int = 224) -> np.ndarray:
    """The heightmap channel as a grey RGB image (rows world +x downwards, columns world +y to the right), with a
    green border while the gripper holds something."""
    grey = (np.clip(obs[0] / _HEIGHT_RANGE, 0.0, 1.0) * 255).astype(np.uint8)
    rows = np.arange(size) * grey.shape[0] // size  # nearest-neighbour resize to the full panel
    cols = np.arange(size) * grey.shape[1] // size
    frame = np.repeat(grey[np.ix_(rows, cols)][:, :, None], 3, axis=2)
    if obs[1, 0, 0] > 0.5:
        frame[:4], frame[-4:], frame[:, :4], frame[:, -4:] = (0, 200, 0), (0, 200, 0), (0, 200, 0), (0, 200, 0)
    return frame


def planner_episode(name: str, seed: int) -> tuple[str, list[np.ndarray], list[np.ndarray], bool]:
    """``(task name, front views, heightmap frames, success)`` of one planner episode, its start frame first."""
    env = gym.make(env_id(name), render_mode="rgb_array")
    obs, _ = env.reset(seed=seed)
    fronts, heights = [env.render()], [heightmap_frame(obs)]
    done, info = False, {}
    while not done:
        obs, _, terminated, truncated, info = env.step(env.unwrapped.planner_action())
        fronts.append(env.render())
        heights.append(heightmap_frame(obs))
        done = terminated or truncated
    task = env.unwrapped.task_name
    env.close()
    return task, fronts, heights, bool(info.get("is_success", False))


def record(name: str, out_dir: str, seed: int, fps: int) -> str:
    task, fronts, heights, success = planner_episode(name, seed)
    frames = [np.concatenate(pair, axis=1) for pair in zip(fronts, heights)]
    frames += [frames[-1]] * fps  # hold the last frame for a second
    path = os.path.join(out_dir, f"{task}.gif")
    imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    print(f"{path}: {len(frames) - fps} frames, success={success}")
    return path


def record_strip(name: str, out_dir: str, seed: int, n_frames: int = 4) -> str:
    """The start frame and ``n_frames - 1`` evenly spaced later ones (the last frame included), as one PNG."""
    task, fronts, heights, success = planner_episode(name, seed)
    picks = np.linspace(0, len(fronts) - 1, n_frames).round().astype(int)
    strip = np.concatenate(
        [np.concatenate([fronts[i] for i in picks], axis=1), np.concatenate([heights[i] for i in picks], axis=1)]
    )
    path = os.path.join(out_dir, f"{task}.png")
    imageio.imwrite(path, strip)
    print(f"{path}: frames {picks.tolist()} of {len(fronts) - 1} steps, success={success}")
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="*", default=None, help="task names (default: every available task)")
    parser.add_argument("--out", default="videos")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fps", type=int, default=4)
    parser.add_argument("--strip", action="store_true", help="one PNG of four frames per task instead of a GIF")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    names = args.tasks or [n for n, ep in TASKS.items() if importlib.util.find_spec(ep.split(":")[0]) is not None]
    for name in names:
        if args.strip:
            record_strip(name, args.out, args.seed)
        else:
            record(name, args.out, args.seed, args.fps)


if __name__ == "__main__":
    main()
