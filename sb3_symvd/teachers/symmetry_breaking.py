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

The share says how much of the teacher is not equivariant, not how much of its reward that part earns: the turned
observations ``L_g s`` include states the teacher never saw (the envs start the gripper at yaw 0). Two teachers
built from a teacher answer that by rollouts: :class:`OrbitAveragedTeacher` acts with ``a_bar`` (what orbit
distillation targets) and :class:`MaskedTeacher` with the components a mask keeps and a fixed value on the others
(what the symmetric loss targets before RL has learned the dropped ones).
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_symvd.symmetry import C4, SymmetryGroup
from sb3_symvd.teachers.base import ActionTransformTeacher, Teacher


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


def orbit_actions(teacher: Teacher, observations: np.ndarray, group: SymmetryGroup = C4) -> np.ndarray:
    """``a_T(L_g s)`` for every element ``g`` (identity first) and observation ``s`` of ``observations`` ``(N, C, H,
    W)``, from one batched ``act_on_observations`` call; ``(|G|, N, d)``."""
    if not teacher.acts_on_observations:
        raise ValueError(
            f"{teacher!r} acts on the simulator state, not on observations, so it cannot be asked on turned "
            "observations; measure a teacher with acts_on_observations (a policy, a VLA, a world_bias wrapper of one)"
        )
    orbit = group.orbit_observations(th.as_tensor(observations)).numpy()  # (|G|, N, C, H, W), identity first
    flat = teacher.act_on_observations(orbit.reshape(-1, *orbit.shape[2:]))
    return np.asarray(flat).reshape(group.order, len(observations), -1)


def symmetry_breaking(teacher: Teacher, observations: np.ndarray, group: SymmetryGroup = C4) -> dict[str, float]:
    """``{component name: share, ..., "planar": share}`` of ``teacher`` on ``observations`` ``(N, C, H, W)`` (module
    docstring). The teacher must act on observations (it is asked on every ``L_g`` of each one)."""
    actions = orbit_actions(teacher, observations, group)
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


class OrbitAveragedTeacher(Teacher):
    """``teacher``'s orbit target ``a_bar(s) = mean_g R_g^-1 a_T(L_g s)`` as a teacher, clipped to ``[low, high]``
    (the package envs' box; C8 can turn a corner out of it): exactly equivariant, and ``teacher`` itself when that
    is equivariant. ``teacher`` must act on observations.

    :param keep_own: optional flags ``(d,)``: where 1, the teacher's own action instead of the orbit target (e.g.
        ``group.invariant_mask()``: average only the planar move; not equivariant on those components then).
    """

    acts_on_observations = True

    def __init__(
        self,
        teacher: Teacher,
        group: SymmetryGroup = C4,
        keep_own: np.ndarray | None = None,
        low: float = -1.0,
        high: float = 1.0,
    ):
        if not teacher.acts_on_observations:
            raise ValueError(
                f"OrbitAveragedTeacher needs a teacher that acts on observations; {teacher!r} reads {teacher.reads}"
            )
        self.keep_own = np.zeros(group.layout.dim, dtype=bool) if keep_own is None else np.asarray(keep_own, bool)
        if self.keep_own.shape != (group.layout.dim,):
            raise ValueError(f"keep_own must be one flag per action component {group.layout.names}, got {keep_own!r}")
        self.teacher, self.group, self.low, self.high = teacher, group, float(low), float(high)
        self.name = f"orbit_{group.name}_{teacher.name}"

    def act(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        return self.act_on_observations(observations)

    def act_on_observations(self, observations: np.ndarray) -> np.ndarray:
        actions = orbit_actions(self.teacher, observations, self.group)
        target = self.group.orbit_average(actions, keep_own=self.keep_own)
        return np.clip(target, self.low, self.high).astype(np.float32)

    def reset(self, env_indices: np.ndarray) -> None:
        self.teacher.reset(env_indices)


class MaskedTeacher(ActionTransformTeacher):
    """``teacher`` on the components where ``mask`` is 1 and ``fill`` on the others: what the symmetric loss
    distils (``mask = group.invariant_mask()``, C4: ``p, dz, dtheta``) with the dropped planar move held at
    ``fill`` (0: no planar move)."""

    def __init__(self, teacher: Teacher, mask: np.ndarray, fill: float = 0.0):
        self.mask = np.asarray(mask, dtype=bool)
        if self.mask.ndim != 1:
            raise ValueError(f"MaskedTeacher: mask must be one flag per action component, got shape {self.mask.shape}")
        super().__init__(teacher)
        self.fill = float(fill)
        self.name = f"masked_{teacher.name}"

    def transform(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` ``(n, d)`` with the components outside the mask set to ``fill``; float32."""
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 2 or actions.shape[1] != len(self.mask):
            raise ValueError(
                f"{self.name}: actions of shape {actions.shape}, expected (n, {len(self.mask)}) for its mask"
            )
        return np.where(self.mask, actions, np.float32(self.fill))
