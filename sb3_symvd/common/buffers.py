"""A replay buffer whose transitions carry the teacher's action for their own observation, stored compactly.

Every row ``(s_t, a_t, r_t, s_{t+1}, done_t)`` also holds ``a_T(s_t)``, the teacher's action for ``s_t`` scaled to
[-1, 1] exactly like SB3 scales the agent's actions (``policy.scale_action``), and an ``is_demo`` flag (the
transition was acted by the teacher during the demonstration prefill). Rows without a teacher label hold NaN.

Images can be stored as ``uint8`` (linear quantisation of ``[low, high]`` to 0..255, so the error is at most half a
step, ``(high - low) / 510``) or ``float16``, and ``optimize_memory_usage=True`` keeps one copy of each observation
(the next observation of row ``t`` is the observation of row ``t + 1``); unlike SB3's variant it keeps the true last
observation of every episode aside, so it also works with ``handle_timeout_termination=True``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

OBS_STORAGE = ("auto", "float32", "float16", "uint8")


class TeacherReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` fields (same order, ``discounts`` included) plus the teacher labels.

    ``teacher_actions``: ``(batch, action_dim)`` in [-1, 1], NaN where the row has no label;
    ``is_demo``: ``(batch, 1)``, 1.0 for rows collected by the teacher during the demonstration prefill.
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None
    teacher_actions: th.Tensor
    is_demo: th.Tensor


class TeacherLabelled:
    """Marker base of every replay buffer that stores teacher labels (``stage_labels`` / ``end_segments``); the
    algorithms test ``isinstance(buffer, TeacherLabelled)``, so Box, Dict, n-step and HER variants all qualify."""


class TeacherReplayBuffer(TeacherLabelled, ReplayBuffer):
    """``ReplayBuffer`` with a teacher action and a demonstration flag per transition, and compact image storage.

    :param obs_storage: ``"auto"`` (the observation space's dtype), ``"float32"``, ``"float16"`` or ``"uint8"``.
    :param obs_bounds: ``(low, high)`` quantisation range for ``"uint8"``; defaults to the observation space's
        bounds, which must then be finite.
    :param optimize_memory_usage: store each observation once (see the module docstring).
    Other parameters as SB3's ``ReplayBuffer``.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        obs_storage: str = "auto",
        obs_bounds: tuple[float, float] | None = None,
    ):
        if not isinstance(observation_space, spaces.Box) or not isinstance(action_space, spaces.Box):
            raise TypeError(
                f"TeacherReplayBuffer needs Box observation and action spaces, got {observation_space}, {action_space}"
            )
        if obs_storage not in OBS_STORAGE:
            raise ValueError(f"obs_storage must be one of {OBS_STORAGE}, got {obs_storage!r}")
        self.obs_storage = obs_storage
        self.obs_space = observation_space
        self._quant_low, self._quant_step = _quantisation(observation_space, obs_storage, obs_bounds)
        if obs_storage == "auto":
            storage_space = observation_space
        elif obs_storage == "uint8":
            storage_space = spaces.Box(0, 255, observation_space.shape, dtype=np.uint8)
        else:
            storage_space = spaces.Box(-np.inf, np.inf, observation_space.shape, dtype=np.dtype(obs_storage))
        # SB3 refuses optimize_memory_usage with timeouts because it loses the last observation of an episode;
        # this buffer keeps those aside (``_episode_end_obs``), so the combination is fine here.
        super().__init__(
            buffer_size,
            storage_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination and not optimize_memory_usage,
        )
        self.handle_timeout_termination = handle_timeout_termination
        self.teacher_actions = np.full((self.buffer_size, self.n_envs, self.action_dim), np.nan, dtype=np.float32)
        self.is_demo = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        #: ``(row, env) -> stored next observation`` for rows whose next observation is not row + 1's observation.
        self._episode_end_obs: dict[tuple[int, int], np.ndarray] = {}
        self._staged: tuple[np.ndarray | None, bool] | None = None

    # ------------------------------------------------------------------------------------------------ memory
    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's arrays (the preallocated capacity, not only the filled part)."""
        arrays = [self.observations, self.actions, self.rewards, self.dones, self.timeouts]
        arrays += [self.teacher_actions, self.is_demo]
        if not self.optimize_memory_usage:
            arrays.append(self.next_observations)
        return sum(a.nbytes for a in arrays) + sum(v.nbytes for v in self._episode_end_obs.values())

    # ---------------------------------------------------------------------------------------------- encoding
    def encode_obs(self, obs: np.ndarray) -> np.ndarray:
        """Observations (``obs_space`` units) -> stored representation."""
        if self.obs_storage != "uint8":
            return np.asarray(obs, dtype=self.observations.dtype)
        quantised = np.rint((np.asarray(obs, dtype=np.float32) - self._quant_low) / self._quant_step)
        return np.clip(quantised, 0, 255).astype(np.uint8)

    def decode_obs(self, stored: np.ndarray) -> np.ndarray:
        """Stored representation -> observations in ``obs_space`` units (float32 unless stored as-is)."""
        if self.obs_storage == "uint8":
            return (stored.astype(np.float32) * self._quant_step + self._quant_low).astype(np.float32)
        if self.obs_storage == "float16":
            return stored.astype(np.float32)
        return stored

    # ---------------------------------------------------------------------------------------------- writing
    def stage_labels(self, teacher_actions: np.ndarray | None, is_demo: bool = False) -> None:
        """Labels for the next ``add`` call (lets SB3's ``_store_transition`` call ``add`` unchanged).

        :param teacher_actions: ``(n_envs, action_dim)`` scaled to [-1, 1], or ``None`` for "no teacher".
        """
        self._staged = (teacher_actions, is_demo)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        teacher_action: np.ndarray | None = None,
        is_demo: bool | None = None,
    ) -> None:
        """SB3's ``add`` plus the teacher label of ``obs``; without explicit labels the staged ones are used."""
        if teacher_action is None and is_demo is None and self._staged is not None:
            teacher_action, is_demo = self._staged
        self._staged = None
        if teacher_action is None:
            self.teacher_actions[self.pos] = np.nan
        else:
            self.teacher_actions[self.pos] = np.asarray(teacher_action, dtype=np.float32).reshape(
                self.n_envs, self.action_dim
            )
        self.is_demo[self.pos] = float(bool(is_demo))
        if self.optimize_memory_usage:
            for env_idx in range(self.n_envs):
                self._episode_end_obs.pop((self.pos, env_idx), None)
            for env_idx in np.flatnonzero(done):
                self._episode_end_obs[(self.pos, int(env_idx))] = self.encode_obs(next_obs[env_idx])
        super().add(self.encode_obs(obs), self.encode_obs(next_obs), action, reward, done, infos)

    def end_segments(self) -> None:
        """Call before the env is reset mid-episode: keeps the last transitions' next observations aside.

        Only needed with ``optimize_memory_usage`` (the next ``add`` would overwrite them); a no-op otherwise.
        """
        if not self.optimize_memory_usage or (self.pos == 0 and not self.full):
            return
        last = (self.pos - 1) % self.buffer_size
        for env_idx in range(self.n_envs):
            self._episode_end_obs.setdefault((last, env_idx), self.observations[self.pos, env_idx].copy())

    # ---------------------------------------------------------------------------------------------- reading
    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> TeacherReplayBufferSamples:
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        if self.optimize_memory_usage:
            next_stored = self.observations[(batch_inds + 1) % self.buffer_size, env_indices].copy()
            for k, key in enumerate(zip(batch_inds.tolist(), env_indices.tolist())):
                if key in self._episode_end_obs:
                    next_stored[k] = self._episode_end_obs[key]
        else:
            next_stored = self.next_observations[batch_inds, env_indices]
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        data = (
            self._normalize_obs(self.decode_obs(self.observations[batch_inds, env_indices]), env),
            self.actions[batch_inds, env_indices],
            self._normalize_obs(self.decode_obs(next_stored), env),
            dones.reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
        )
        labels = (self.teacher_actions[batch_inds, env_indices], self.is_demo[batch_inds, env_indices].reshape(-1, 1))
        return TeacherReplayBufferSamples(
            *map(self.to_torch, data),
            None,
            *map(self.to_torch, labels),  # type: ignore[arg-type]
        )


def _quantisation(space: spaces.Box, obs_storage: str, bounds: tuple[float, float] | None) -> tuple[float, float]:
    """``(low, step)`` of the uint8 quantisation; ``(0, 1)`` when not quantising."""
    if obs_storage != "uint8":
        return 0.0, 1.0
    if bounds is None:
        low, high = float(np.min(space.low)), float(np.max(space.high))
        if not (np.isfinite(low) and np.isfinite(high)):
            raise ValueError(
                f"obs_storage='uint8' needs finite observation bounds, the space has [{low}, {high}]: "
                "pass obs_bounds=(low, high)"
            )
    else:
        low, high = float(bounds[0]), float(bounds[1])
    if not high > low:
        raise ValueError(f"obs_bounds must satisfy low < high, got ({low}, {high})")
    return low, (high - low) / 255.0


def teacher_buffer_class(observation_space: spaces.Space, n_steps: int = 1) -> type[ReplayBuffer]:
    """The teacher-labelled buffer class for an observation space and an n-step return length."""
    if n_steps != 1 or isinstance(observation_space, spaces.Dict):
        raise NotImplementedError(
            f"no teacher-labelled buffer for {type(observation_space).__name__} observations with n_steps={n_steps} yet"
        )
    return TeacherReplayBuffer
