"""The learned teachers' reward on each split of the generalisation test: the training quadrant of initial scenes
(``init_sector=[0, pi/2]``, "seen") and its 90/180/270 degree turns (``init_rotation=k``), 30 seeded episodes each
(the CPU preset's env: 64x64, 50-step episodes). A non-equivariant teacher need not be equally good on every quadrant.

    OMP_NUM_THREADS=1 python results/generalisation_lightweight/teacher_by_split.py   # -> teacher_by_split.json
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from sb3_symvd.experiments.cli import DEFAULT_SEEN_KWARGS
from sb3_symvd.experiments.configs import TASKS, get_preset, learned_teacher
from sb3_symvd.teachers import evaluate_teacher, make_seeded_vec_env, make_teacher

TASK_NAMES = ("block_reaching", "block_pulling")
N_EPISODES = 30
SPLITS = {"seen": 0, "rotated_90deg": 1, "rotated_180deg": 2, "rotated_270deg": 3}


def main() -> None:
    env_kwargs = {**get_preset("cpu_lightweight").env_kwargs, **DEFAULT_SEEN_KWARGS}
    table: dict[str, dict[str, dict[str, float]]] = {}
    for task in TASK_NAMES:
        teacher = make_teacher(learned_teacher(task))
        table[task] = {}
        for split, quarter_turns in SPLITS.items():
            env = make_seeded_vec_env(
                TASKS[task], seed=30_000, env_kwargs={**env_kwargs, "init_rotation": quarter_turns}
            )
            result = evaluate_teacher(teacher, env, n_episodes=N_EPISODES)
            env.close()
            table[task][split] = {k: round(v, 4) for k, v in result.summary().items() if k != "wall_time_s"}
            print(task, split, table[task][split], flush=True)
    out = Path(__file__).with_name("teacher_by_split.json")
    out.write_text(
        json.dumps(
            {
                "init_sector_deg": [math.degrees(v) for v in DEFAULT_SEEN_KWARGS["init_sector"]],
                "n_episodes": N_EPISODES,
                "rewards": table,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
