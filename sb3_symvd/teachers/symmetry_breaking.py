"""How symmetry-breaking a teacher is: the share of its action that is not equivariant under a group.

The orbit target ``a_bar(s) = mean_g R_g^-1 a_T(L_g s)`` (:meth:`~sb3_symvd.symmetry.SymmetryGroup.orbit_average`,
what ``distill="orbit"`` distils) is the teacher's equivariant part and ``a_T - a_bar`` its symmetry-breaking part.
On a set of states, per action component ``i``::

    share_i = E[(a_T,i - a_bar_i)^2] / E[a_T,i^2]        0: equivariant on component i, 1: nothing equivariant

and ``"planar"``, the same ratio of squared norms for the planar pair. The symmetric loss drops the planar pair
entirely (its equivariant part too), naive distillation fits all of it (its symmetry-breaking part too), orbit
distillation fits exactly ``a_bar``: a small planar share says the symmetric mask throws away mostly useful,
equivariant knowledge. For an invariant component the share says how much the teacher's output changes when the
scene turns (an invariant student fits its orbit average under either loss).
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_symvd.symmetry import C4, SymmetryGroup
from sb3_symvd.teachers.base import Teacher


def teacher_states(teacher: Teacher, env: VecEnv, n_episodes: int) -> np.ndarray:
    """The observations ``(N, *obs_shape)`` that ``teacher`` visits in ``env`` until ``n_episodes`` episodes (over all
    sub-envs) have ended."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    observations, obs, finished = [], env.reset(), 0
    teacher.reset(np.arange(env.num_envs))
    while finished < n_episodes:
        observations.append(obs)
        obs, _, dones, _ = env.step(teacher.act(env, obs))
        if dones.any():
            teacher.reset(np.flatnonzero(dones))
        finished += int(dones.sum())
    return np.concatenate(observations)


def symmetry_breaking(teacher: Teacher, observations: np.ndarray, group: SymmetryGroup = C4) -> dict[str, float]:
    """``{component name: share, ..., "planar": share}`` of ``teacher`` on ``observations`` ``(N, C, H, W)`` (module
    docstring). The teacher must act on observations (it is asked on every ``L_g`` of each one)."""
    if not teacher.acts_on_observations:
        raise ValueError(
            f"{teacher!r} acts on the simulator state, not on observations, so it cannot be asked on turned "
            "observations; measure a teacher with acts_on_observations (a policy, a VLA, a world_bias wrapper of one)"
        )
    orbit = group.orbit_observations(th.as_tensor(observations)).numpy()  # (|G|, N, C, H, W), identity first
    flat = teacher.act_on_observations(orbit.reshape(-1, *orbit.shape[2:]))
    actions = flat.reshape(group.order, len(observations), -1)
    own, equivariant = actions[0].astype(np.float64), group.orbit_average(actions).astype(np.float64)
    breaking = (own - equivariant) ** 2
    scale = own**2
    shares = {name: _ratio(breaking[:, i], scale[:, i]) for i, name in enumerate(group.layout.names)}
    planar = list(group.layout.planar)
    shares["planar"] = _ratio(breaking[:, planar].sum(axis=1), scale[:, planar].sum(axis=1))
    return shares


def _ratio(numerator: np.ndarray, denominator: np.ndarray) -> float:
    """``mean(numerator) / mean(denominator)``; 0 when the teacher's component is identically 0."""
    scale = float(np.mean(denominator))
    return float(np.mean(numerator)) / scale if scale > 0 else 0.0
