"""Train a learned lightweight teacher (DrQ-fD or TD3+BC) until its evaluation reward reaches a threshold.

The paper stops its teachers at an average reward of 0.4. Training uses SB3's ``EvalCallback`` and the
``StopTrainingOnRewardThreshold`` pattern: every ``eval_freq`` steps the deterministic policy is evaluated over
``n_eval_episodes``; when that mean reaches ``threshold`` it is confirmed over ``n_final_episodes`` (100) seeded
episodes (a 10- or 20-episode mean is too noisy to stop on), and training stops if the confirmation also reaches
the threshold (or at ``total_timesteps``). The last 100-episode measurement (the confirmation, or one made after
the last step) is the result's ``teacher_reward`` and, with the run's settings, goes into the sidecar
``<model>.teacher.json`` that ``PolicyTeacher`` reads (``demo_reward`` there is the demonstrator's reward, the
model's ``teacher_reward``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_symvd.teachers.evaluation import EvaluationResult, evaluate_teacher, make_seeded_vec_env
from sb3_symvd.teachers.policy import PolicyTeacher, algorithm_class, teacher_metadata_path

LEARNED_TEACHERS = ("drqfd", "td3bc")


class StopOnConfirmedRewardThreshold(BaseCallback):
    """``callback_after_eval`` of an ``EvalCallback``: when its last mean reaches ``threshold``, measure the policy
    over ``n_episodes`` episodes of a fresh ``make_env()`` (the same episodes every time) and stop training if that
    mean reaches it too.

    ``confirmations`` keeps ``(num_timesteps, EvaluationResult)`` of every confirmation run.
    """

    def __init__(self, threshold: float, make_env: Callable[[], VecEnv], n_episodes: int = 100, verbose: int = 0):
        super().__init__(verbose)
        self.threshold, self.make_env, self.n_episodes = threshold, make_env, n_episodes
        self.confirmations: list[tuple[int, EvaluationResult]] = []

    def _on_step(self) -> bool:
        if self.parent.last_mean_reward < self.threshold:
            return True
        result = evaluate_teacher(PolicyTeacher(self.model), self.make_env(), self.n_episodes)
        self.confirmations.append((self.num_timesteps, result))
        if self.verbose >= 1:
            print(f"Confirmation at {self.num_timesteps} steps: {result.mean_reward:.3f} over {self.n_episodes}")
        return result.mean_reward < self.threshold


@dataclass
class TeacherTrainingResult:
    """What a teacher-training run measured (also written to ``<model>.teacher.json``)."""

    algo: str
    env_id: str
    threshold: float
    reached_threshold: bool
    timesteps: int
    last_eval_reward: float
    confirmations: list[tuple[int, float]]
    teacher_reward: float
    teacher_reward_std_error: float
    n_final_episodes: int
    demo_reward: float | None
    n_demo_episodes: int
    wall_time_s: float
    model_path: str | None


def train_learned_teacher(
    algo: str,
    env_id: str | Callable[..., gym.Env],
    threshold: float = 0.4,
    total_timesteps: int = 50_000,
    eval_freq: int = 1_000,
    n_eval_episodes: int = 20,
    n_final_episodes: int = 100,
    n_envs: int = 1,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    algo_kwargs: dict[str, Any] | None = None,
    save_path: str | Path | None = None,
    progress_bar: bool = False,
    verbose: int = 0,
) -> tuple[BaseAlgorithm, TeacherTrainingResult]:
    """Train ``algo`` (``"drqfd"`` or ``"td3bc"``) on ``env_id`` until the evaluation reward reaches ``threshold``.

    :param algo_kwargs: keyword arguments of the algorithm (e.g. ``n_demo_episodes``, ``batch_size``,
        ``policy_kwargs``); the policy is ``"DrQCnnPolicy"`` unless ``algo_kwargs["policy"]`` says otherwise.
    :return: the model and the measured result; with ``save_path`` the model and its sidecar are saved.
    """
    if algo not in LEARNED_TEACHERS:
        raise ValueError(f"unknown learned teacher {algo!r}; valid: {LEARNED_TEACHERS}")
    start = time.perf_counter()
    kwargs = dict(algo_kwargs or {})
    policy = kwargs.pop("policy", "DrQCnnPolicy")
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    eval_env = make_seeded_vec_env(env_id, n_envs=1, seed=seed + 10_000, env_kwargs=env_kwargs)
    model = algorithm_class(algo)(policy, env, seed=seed, verbose=verbose, **kwargs)

    def final_env() -> VecEnv:
        return make_seeded_vec_env(env_id, n_envs=1, seed=seed + 20_000, env_kwargs=env_kwargs)

    stop = StopOnConfirmedRewardThreshold(threshold, final_env, n_final_episodes, verbose=verbose)
    evaluation = EvalCallback(
        eval_env,
        callback_after_eval=stop,
        eval_freq=max(eval_freq // n_envs, 1),
        n_eval_episodes=n_eval_episodes,
        deterministic=True,
        verbose=verbose,
    )
    model.learn(total_timesteps, callback=evaluation, progress_bar=progress_bar)
    confirmed = bool(stop.confirmations) and stop.confirmations[-1][1].mean_reward >= threshold
    if confirmed:
        final = stop.confirmations[-1][1]
    else:
        final = evaluate_teacher(PolicyTeacher(model), final_env(), n_final_episodes, progress_bar=progress_bar)
    result = TeacherTrainingResult(
        algo=algo,
        env_id=env_id if isinstance(env_id, str) else getattr(env_id, "__name__", str(env_id)),
        threshold=threshold,
        reached_threshold=final.mean_reward >= threshold,
        timesteps=model.num_timesteps,
        last_eval_reward=float(evaluation.last_mean_reward),
        confirmations=[(steps, r.mean_reward) for steps, r in stop.confirmations],
        teacher_reward=final.mean_reward,
        teacher_reward_std_error=final.std_error,
        n_final_episodes=n_final_episodes,
        demo_reward=getattr(model, "teacher_reward", None),
        n_demo_episodes=getattr(model, "n_demo_episodes", 0),
        wall_time_s=time.perf_counter() - start,
        model_path=None if save_path is None else str(Path(save_path).with_suffix(".zip")),
    )
    if save_path is not None:
        model.save(save_path)
        record = {**asdict(result), "env_kwargs": env_kwargs or {}}
        teacher_metadata_path(result.model_path).write_text(json.dumps(record, indent=2))
    return model, result
