"""Demonstration prefill for the learned lightweight teachers (DrQ-fD, TD3+BC): a mixin for off-policy algorithms.

Before the first ``learn``, ``n_demo_episodes`` episodes acted by ``demo_teacher`` (the planner by default) are
stored in the replay buffer, a ``sb3_symvd.common.buffers.TeacherReplayBuffer``, with ``is_demo = 1`` and the
teacher's action as label; later (online) transitions carry no label. The demonstration steps do not count in
``num_timesteps``. The algorithms' behaviour-cloning terms read the labels of the demonstration rows.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from tqdm.auto import tqdm

from sb3_symvd.common.buffers import TeacherReplayBuffer
from sb3_symvd.teachers.base import Teacher


def image_buffer_defaults(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Off-policy keyword arguments with this package's defaults for image teachers filled in: a 50k
    ``TeacherReplayBuffer`` storing each frame once in float16, learning from the first step (demos are stored)."""
    buffer_kwargs = {"obs_storage": "float16", **(kwargs.pop("replay_buffer_kwargs", None) or {})}
    defaults = {"buffer_size": 50_000, "learning_starts": 0, "optimize_memory_usage": True}
    return {**defaults, "replay_buffer_class": TeacherReplayBuffer, **kwargs, "replay_buffer_kwargs": buffer_kwargs}


def collect_teacher_episodes(
    model: Any,
    act: Callable[[], tuple[np.ndarray, np.ndarray]],
    store: Callable[[np.ndarray, Any, np.ndarray, np.ndarray, list[dict[str, Any]]], None],
    n_episodes: int,
    bar: Any = None,
    episode_info: bool = True,
) -> list[float]:
    """Step ``model.env`` with teacher actions until ``n_episodes`` episodes end; return their returns.

    :param model: an SB3 off-policy algorithm whose env is reset (``_last_obs`` current); with a
        ``TeacherReplayBuffer`` its segments are ended afterwards.
    :param act: ``() -> (env_actions, buffer_actions)``, both ``(n_envs, d)``, for the env's current state.
    :param store: ``(buffer_actions, new_obs, rewards, dones, infos) -> None``: stores the transition with its
        label (``is_demo=True``) and resets the teacher of the envs that are done.
    :param bar: a tqdm bar advanced once per counted episode, or ``None``.
    :param episode_info: measure a return by the Monitor's ``info["episode"]["r"]`` when present; otherwise (and
        always when ``False``) by the running sum of original (un-normalised) rewards.
    :return: the returns of every episode that ended (with several envs, possibly more than ``n_episodes``).
        Afterwards the buffer's segments are ended and the env is reset (``_last_obs``, ``_last_episode_starts``,
        ``_last_original_obs``); ``num_timesteps`` is untouched.
    """
    env, returns = model.env, []
    running = np.zeros(env.num_envs)
    while len(returns) < n_episodes:
        actions, buffer_actions = act()
        new_obs, rewards, dones, infos = env.step(actions)
        raw = rewards if model._vec_normalize_env is None else model._vec_normalize_env.get_original_reward()
        running += raw
        store(buffer_actions, new_obs, rewards, dones, infos)
        for idx in np.flatnonzero(dones):
            episode = infos[idx].get("episode") if episode_info else None
            returns.append(float(episode["r"]) if episode else float(running[idx]))
            running[idx] = 0.0
            if bar is not None:
                bar.update(1)
    if isinstance(model.replay_buffer, TeacherReplayBuffer):
        model.replay_buffer.end_segments()
    model._last_obs = env.reset()
    model._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
    if model._vec_normalize_env is not None:
        model._last_original_obs = model._vec_normalize_env.get_original_obs()
    return returns


class DemonstrationPrefillMixin:
    """Mixin (put it before the SB3 algorithm class): ``demo_teacher`` episodes stored before learning.

    The algorithm's ``__init__`` sets ``self.demo_teacher`` (a ``Teacher`` or a ``make_teacher`` spec) and
    ``self.n_demo_episodes`` before calling ``super().__init__``.
    """

    demo_teacher: Teacher | str | dict[str, Any] | None
    n_demo_episodes: int
    demos_collected: bool = False
    demo_reward: float | None = None

    def _resolved_demo_teacher(self) -> Teacher:
        from sb3_symvd.teachers.registry import make_teacher

        if not isinstance(self.demo_teacher, Teacher):
            self.demo_teacher = make_teacher(self.demo_teacher if self.demo_teacher is not None else "planner")
        return self.demo_teacher

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if not isinstance(self.replay_buffer, TeacherReplayBuffer) and self.n_demo_episodes > 0:
            raise TypeError(f"{type(self).__name__} needs replay_buffer_class=TeacherReplayBuffer (or a subclass)")
        total_timesteps, callback = super()._setup_learn(  # type: ignore[misc]
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        if not self.demos_collected and self.n_demo_episodes > 0:
            self.prefill_demonstrations(self.n_demo_episodes, progress_bar=progress_bar)
        return total_timesteps, callback

    def prefill_demonstrations(self, n_episodes: int, progress_bar: bool = False) -> float:
        """Store ``n_episodes`` teacher-acted episodes as demonstrations; return (and keep) their mean return."""
        teacher, env = self._resolved_demo_teacher(), self.env
        buffer: TeacherReplayBuffer = self.replay_buffer  # type: ignore[assignment]
        teacher.reset(np.arange(env.num_envs))
        self._last_obs = env.reset()
        if self._vec_normalize_env is not None:
            self._last_original_obs = self._vec_normalize_env.get_original_obs()

        def act() -> tuple[np.ndarray, np.ndarray]:
            actions = teacher.act(env, self._last_obs)
            return actions, self.policy.scale_action(actions)

        def store(buffer_actions, new_obs, rewards, dones, infos) -> None:  # noqa: ANN001
            buffer.stage_labels(buffer_actions, is_demo=True)
            self._store_transition(buffer, buffer_actions, new_obs, rewards, dones, infos)
            if np.any(dones):
                teacher.reset(np.flatnonzero(dones))

        with tqdm(total=n_episodes, desc="demonstrations", unit="ep", disable=not progress_bar) as bar:
            returns = collect_teacher_episodes(self, act, store, n_episodes, bar, episode_info=False)
        self.demos_collected, self.demo_reward = True, float(np.mean(returns))
        self.logger.record("rollout/demo_reward", self.demo_reward)
        if self.verbose >= 1:
            print(f"{len(returns)} demonstration episodes of {teacher!r}: mean reward {self.demo_reward:.3f}")
        return self.demo_reward

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "demo_teacher"]  # type: ignore[misc]
