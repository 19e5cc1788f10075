"""How symmetry-breaking each learned lightweight teacher is: the share of its action that is not C4-equivariant.

On the teacher's own states (``N_EPISODES`` seeded episodes of the teacher in the ``cpu_lightweight`` env), the orbit
target ``a_bar(s) = mean_g R_g^-1 a_T(L_g s)`` (``SymmetryGroup.orbit_average``, what ``distill="orbit"`` distils) is
the teacher's equivariant part and ``a_T - a_bar`` its symmetry-breaking part. Per action component ``i`` this writes

    breaking_i = E[(a_T,i - a_bar_i)^2] / E[a_T,i^2]        (0: equivariant on component i; 1: nothing equivariant)

and for the planar pair ``(dx, dy)`` the same ratio of squared norms. The symmetric loss drops the whole planar pair
(its equivariant part too); naive distillation fits the whole action (its symmetry-breaking part too); orbit
distillation fits exactly ``a_bar``. A teacher with a small planar ``breaking`` loses most by the symmetric mask.

    OMP_NUM_THREADS=1 python results/teachers/symmetry_breaking.py   # -> symmetry_breaking.json (~2 CPU-min)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch as th

from sb3_symvd.experiments.configs import TASKS, get_preset, learned_teacher
from sb3_symvd.symmetry import C4
from sb3_symvd.teachers import make_seeded_vec_env, make_teacher

N_EPISODES = 10
FIRST_SEED = 40_000  # apart from the demonstration, evaluation and calibration seeds


def teacher_states(teacher, env, n_episodes: int) -> np.ndarray:
    """The observations ``(N, C, H, W)`` the teacher visits in ``n_episodes`` of ``env`` (one env)."""
    observations, obs, finished = [], env.reset(), 0
    while finished < n_episodes:
        observations.append(obs[0])
        obs, _, dones, _ = env.step(teacher.act(env, obs))
        finished += int(dones[0])
    return np.stack(observations)


def breaking_shares(teacher, observations: np.ndarray) -> dict[str, float]:
    """Per-component and planar symmetry-breaking shares of the teacher on ``observations``."""
    orbit = C4.orbit_observations(th.as_tensor(observations)).numpy()  # (|G|, N, C, H, W), identity first
    actions = teacher.act_on_observations(orbit.reshape(-1, *orbit.shape[2:])).reshape(C4.order, len(observations), -1)
    own, equivariant = actions[0].astype(np.float64), C4.orbit_average(actions).astype(np.float64)
    names = C4.layout.names
    shares = {
        name: float(np.mean((own[:, i] - equivariant[:, i]) ** 2) / max(np.mean(own[:, i] ** 2), 1e-12))
        for i, name in enumerate(names)
    }
    planar = list(C4.layout.planar)
    shares["planar"] = float(
        np.mean(np.sum((own[:, planar] - equivariant[:, planar]) ** 2, axis=1))
        / max(np.mean(np.sum(own[:, planar] ** 2, axis=1)), 1e-12)
    )
    return shares


def main() -> None:
    env_kwargs = get_preset("cpu_lightweight").env_kwargs
    table = {}
    for task in TASKS:
        teacher = make_teacher(learned_teacher(task))
        env = make_seeded_vec_env(TASKS[task], seed=FIRST_SEED, env_kwargs=env_kwargs)
        observations = teacher_states(teacher, env, N_EPISODES)
        env.close()
        table[task] = {
            "n_states": len(observations),
            **{k: round(v, 4) for k, v in breaking_shares(teacher, observations).items()},
        }
        print(task, table[task], flush=True)
    out = Path(__file__).with_name("symmetry_breaking.json")
    out.write_text(json.dumps({"n_episodes": N_EPISODES, "first_seed": FIRST_SEED, "shares": table}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
