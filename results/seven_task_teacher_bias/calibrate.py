"""Calibrate the two teachers of the controlled teacher-bias comparison on one task, to a mean reward of ~0.4.

Both are the planner with the same Gaussian action noise (``noise_std``, which makes a world-frame bias's reward
graded: without it every episode settles at the same offset and the reward is a cliff) and a planar bias of the
searched ``bias_scale``, in the world frame (orbit average zero) or in the frame of the planner's move (orbit average
b/2, a constant veer). Usage (from the repository root)::

    OMP_NUM_THREADS=1 python results/seven_task_teacher_bias/calibrate.py block_reaching

writes ``results/seven_task_teacher_bias/<task>_teachers.json``: per mode, the spec, the 100-episode calibration
reward and a re-measurement on 100 fresh seeds.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from sb3_symvd.envs import env_id
from sb3_symvd.teachers import ImperfectTeacher
from sb3_symvd.teachers.evaluation import evaluate_teacher, make_seeded_vec_env
from sb3_symvd.teachers.imperfect import calibrate

ENV_KWARGS = {"obs_size": 64, "max_episode_steps": 50}  # the CPU preset's
NOISE_STD = 0.3
MODES = {  # bias direction and search range per mode
    "world": {"bias": (1.0, 0.0), "low": 0.2, "high": 1.0},
    "orientation": {"bias": (0.0, 1.0), "low": 2.0, "high": 6.0},
}


def main(task: str) -> None:
    out = Path(__file__).parent / f"{task}_teachers.json"
    record = {
        "task": task,
        "env_kwargs": ENV_KWARGS,
        "noise_std": NOISE_STD,
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip(),
    }
    for mode, search in MODES.items():
        started = time.process_time()
        result = calibrate(
            lambda: make_seeded_vec_env(env_id(task), 1, 0, ENV_KWARGS),
            target=0.4,
            parameter="bias_scale",
            low=search["low"],
            high=search["high"],
            n_episodes=100,
            max_iterations=8,
            bias=search["bias"],
            bias_mode=mode,
            noise_std=NOISE_STD,
        )
        fresh = evaluate_teacher(
            ImperfectTeacher(**result.teacher_kwargs), make_seeded_vec_env(env_id(task), 1, 10_000, ENV_KWARGS), 100
        )
        record[mode] = {
            "spec": result.spec(),
            "calibration_reward": result.mean_reward,
            "fresh_reward": fresh.mean_reward,
            "history": result.history,
            "cpu_s": round(time.process_time() - started, 1),
        }
        print(mode, json.dumps(record[mode]), flush=True)
        out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main(sys.argv[1])
