"""What each distillation loss keeps of each learned lightweight teacher, in reward: the teacher itself (what naive
distillation fits), its C4 orbit average (``OrbitAveragedTeacher``: what ``distill="orbit"`` fits), the teacher's own
``p, dz, dtheta`` with only the planar move orbit-averaged (which of the two the orbit average loses), and the teacher
through C4's symmetric mask with no planar move (``MaskedTeacher``, ``(dx, dy) = 0``: what SymVD's loss gives
before RL has learned the planar move), on the same ``N_EPISODES`` seeded episodes of the ``cpu_lightweight`` env.

The symmetry-breaking share (``symmetry_breaking.py``) asks the teacher on turned observations, many of which it never
saw; these rollouts stay on the task's own start distribution, where a student is trained and evaluated.

    OMP_NUM_THREADS=1 python results/teachers/what_the_losses_keep.py   # -> what_the_losses_keep.{json,md}
"""

from __future__ import annotations

import json
from pathlib import Path

from sb3_symvd.experiments.configs import TASKS, get_preset, learned_teacher
from sb3_symvd.symmetry import C4
from sb3_symvd.teachers import MaskedTeacher, OrbitAveragedTeacher, evaluate_teacher, make_seeded_vec_env, make_teacher

N_EPISODES = 50
FIRST_SEED = 41_000  # apart from the demonstration, evaluation, calibration and symmetry-breaking seeds
VARIANTS = {
    "teacher (naive's target)": lambda teacher: teacher,
    "orbit average (orbit's target)": OrbitAveragedTeacher,
    "own p, dz, dtheta + orbit-averaged planar move": lambda teacher: OrbitAveragedTeacher(
        teacher, keep_own=C4.invariant_mask()
    ),
    "symmetric mask, no planar move (SymVD's target)": lambda teacher: MaskedTeacher(teacher, C4.invariant_mask()),
}


def main() -> None:
    env_kwargs = get_preset("cpu_lightweight").env_kwargs
    table: dict[str, dict[str, dict[str, float]]] = {}
    for task in TASKS:
        teacher = make_teacher(learned_teacher(task))
        table[task] = {}
        for variant, build in VARIANTS.items():
            env = make_seeded_vec_env(TASKS[task], seed=FIRST_SEED, env_kwargs=env_kwargs)
            result = evaluate_teacher(build(teacher), env, n_episodes=N_EPISODES).summary()
            env.close()
            table[task][variant] = {k: round(result[k], 4) for k in ("mean_reward", "std_error", "success_rate")}
            print(task, variant, table[task][variant], flush=True)
    here = Path(__file__).resolve().parent
    record = {"n_episodes": N_EPISODES, "first_seed": FIRST_SEED, "env_kwargs": env_kwargs, "rewards": table}
    (here / "what_the_losses_keep.json").write_text(json.dumps(record, indent=2) + "\n")
    lines = ["| task | " + " | ".join(VARIANTS) + " |", "|---" * (len(VARIANTS) + 1) + "|"]
    for task, row in table.items():
        cells = [f"{r['mean_reward']:.2f} ± {r['std_error']:.2f}" for r in row.values()]
        lines.append(f"| {task.replace('_', ' ')} | " + " | ".join(cells) + " |")
    (here / "what_the_losses_keep.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
