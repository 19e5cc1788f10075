"""Evaluate any teacher over N episodes, with the same episode seeds for every teacher (common random numbers).

``evaluate_teacher`` drives a ``VecEnv`` with ``teacher.act`` the way SB3's ``evaluate_policy`` drives a model:
sub-env ``i`` runs its share of the ``n_episodes`` and extra episodes are ignored. Environments built by
``make_seeded_vec_env`` reseed themselves at every reset: episode ``k`` of sub-env ``i`` of ``n`` gets the seed
``seed + i + k * n``, so two teachers (or two parameters of one imperfect teacher) evaluated with the same ``seed``
see exactly the same initial states — what makes calibration by bisection well-behaved.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from tqdm.auto import tqdm

from sb3_symvd.teachers.base import Teacher


class ReseedEachEpisode(gym.Wrapper):
    """Reset episode ``k`` with the seed ``first_seed + k * stride`` (any seed passed to ``reset`` is ignored)."""

    def __init__(self, env: gym.Env, first_seed: int, stride: int = 1):
        super().__init__(env)
        self.first_seed, self.stride, self.episode = first_seed, stride, 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        episode_seed = self.first_seed + self.episode * self.stride
        self.episode += 1
        self.action_space.seed(episode_seed)
        return self.env.reset(seed=episode_seed, options=options)


def make_seeded_vec_env(
    env_id: str | Callable[..., gym.Env], n_envs: int = 1, seed: int = 0, env_kwargs: dict[str, Any] | None = None
) -> DummyVecEnv:
    """A ``DummyVecEnv`` of ``n_envs`` copies of ``env_id`` (a registered id or an env constructor) whose episodes
    follow the fixed seed schedule above."""
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    kwargs = dict(env_kwargs or {})
    make = (lambda: gym.make(env_id, **kwargs)) if isinstance(env_id, str) else (lambda: env_id(**kwargs))

    def factory(rank: int):
        return lambda: Monitor(ReseedEachEpisode(make(), first_seed=seed + rank, stride=n_envs))

    return DummyVecEnv([factory(rank) for rank in range(n_envs)])


@dataclass
class EvaluationResult:
    """Per-episode returns, lengths and successes (in the order the episodes finished)."""

    episode_rewards: list[float] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)
    wall_time_s: float = 0.0

    @property
    def mean_reward(self) -> float:
        return float(np.mean(self.episode_rewards)) if self.episode_rewards else float("nan")

    @property
    def std_error(self) -> float:
        n = len(self.episode_rewards)
        return float(np.std(self.episode_rewards, ddof=1) / np.sqrt(n)) if n > 1 else float("nan")

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes)) if self.successes else float("nan")

    def summary(self) -> dict[str, float]:
        return {
            "mean_reward": self.mean_reward,
            "std_error": self.std_error,
            "success_rate": self.success_rate,
            "mean_length": float(np.mean(self.episode_lengths)) if self.episode_lengths else float("nan"),
            "n_episodes": len(self.episode_rewards),
            "wall_time_s": self.wall_time_s,
        }


def evaluate_teacher(
    teacher: Teacher,
    env: VecEnv,
    n_episodes: int = 100,
    seed: int | None = None,
    progress_bar: bool = False,
) -> EvaluationResult:
    """Run ``teacher`` for ``n_episodes`` episodes on ``env``; return the per-episode results.

    :param seed: passed to ``env.seed`` before the first reset (environments from ``make_seeded_vec_env`` ignore
        it: they already follow their own episode schedule).
    """
    import time

    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    n_envs = env.num_envs
    targets = np.array([(n_episodes - i + n_envs - 1) // n_envs for i in range(n_envs)])
    counts = np.zeros(n_envs, dtype=int)
    returns = np.zeros(n_envs)
    lengths = np.zeros(n_envs, dtype=int)
    result = EvaluationResult()
    start = time.perf_counter()
    if seed is not None:
        env.seed(seed)
    observations = env.reset()
    teacher.reset(np.arange(n_envs))
    with tqdm(total=n_episodes, desc=f"evaluate {teacher.name}", disable=not progress_bar, unit="ep") as bar:
        while (counts < targets).any():
            actions = teacher.act(env, observations)
            observations, rewards, dones, infos = env.step(actions)
            returns += rewards
            lengths += 1
            done_indices = np.flatnonzero(dones)
            for i in done_indices:
                if counts[i] < targets[i]:
                    result.episode_rewards.append(float(returns[i]))
                    result.episode_lengths.append(int(lengths[i]))
                    result.successes.append(bool(infos[i].get("is_success", returns[i] > 0)))
                    counts[i] += 1
                    bar.update(1)
                returns[i], lengths[i] = 0.0, 0
            if len(done_indices):
                teacher.reset(done_indices)
    result.wall_time_s = time.perf_counter() - start
    return result
