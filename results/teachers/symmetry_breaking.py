"""How symmetry-breaking each learned lightweight teacher is (``sb3_symvd.teachers.symmetry_breaking``): per action
component, the share of the teacher's action that is not C4-equivariant, on the teacher's own states (``N_EPISODES``
seeded episodes in the ``cpu_lightweight`` env). One task is the CLI's
``python -m sb3_symvd.teachers symmetry-breaking --env <id> --env-kwargs obs_size:64 max_episode_steps:50
--teacher '{"kind": "policy", "path": "results/teachers/<task>/td3bc.zip"}' --seed 40000``.

    OMP_NUM_THREADS=1 python results/teachers/symmetry_breaking.py   # -> symmetry_breaking.json (~20 CPU s)
"""

from __future__ import annotations

import json
from pathlib import Path

from sb3_symvd.experiments.configs import TASKS, get_preset, learned_teacher
from sb3_symvd.teachers import make_seeded_vec_env, make_teacher, symmetry_breaking, teacher_states

N_EPISODES = 10
FIRST_SEED = 40_000  # apart from the demonstration, evaluation and calibration seeds


def main() -> None:
    env_kwargs = get_preset("cpu_lightweight").env_kwargs
    table = {}
    for task in TASKS:
        teacher = make_teacher(learned_teacher(task))
        env = make_seeded_vec_env(TASKS[task], seed=FIRST_SEED, env_kwargs=env_kwargs)
        observations = teacher_states(teacher, env, N_EPISODES)
        env.close()
        shares = symmetry_breaking(teacher, observations)
        table[task] = {"n_states": len(observations), **{k: round(v, 4) for k, v in shares.items()}}
        print(task, table[task], flush=True)
    out = Path(__file__).with_name("symmetry_breaking.json")
    out.write_text(json.dumps({"n_episodes": N_EPISODES, "first_seed": FIRST_SEED, "shares": table}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
