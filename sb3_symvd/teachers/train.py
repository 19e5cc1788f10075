"""Train a learned lightweight teacher (DrQ-fD or TD3+BC) until its evaluation reward reaches a threshold.

The paper stops its teachers at an average reward of 0.4. Training uses SB3's ``EvalCallback`` with
``StopTrainingOnRewardThreshold``: every ``eval_freq`` steps the deterministic policy is evaluated over
``n_eval_episodes`` and training stops at the first evaluation whose mean reaches ``threshold`` (or at
``total_timesteps``). The stopped model is then measured over ``n_final_episodes`` (100) fresh seeded episodes;
that measurement is stored on the model (``teacher_reward``) and, with the run's settings, in the sidecar
``<model>.teacher.json`` that ``PolicyTeacher`` reads.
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
from stable_baselines3.common.callbacks import EvalCallback, StopTrainingOnRewardThreshold
from stable_baselines3.common.env_util import make_vec_env

from sb3_symvd.teachers.evaluation import evaluate_teacher, make_seeded_vec_env
from sb3_symvd.teachers.policy import PolicyTeacher, algorithm_class, teacher_metadata_path

LEARNED_TEACHERS = ("drqfd", "td3bc")


@dataclass
class TeacherTrainingResult:
    """What a teacher-training run measured (also written to ``<model>.teacher.json``)."""

    algo: str
    env_id: str
    threshold: float
    reached_threshold: bool
    timesteps: int
    last_eval_reward: float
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
    stop = StopTrainingOnRewardThreshold(reward_threshold=threshold, verbose=verbose)
    evaluation = EvalCallback(
        eval_env,
        callback_on_new_best=stop,
        eval_freq=max(eval_freq // n_envs, 1),
        n_eval_episodes=n_eval_episodes,
        deterministic=True,
        verbose=verbose,
    )
    model.learn(total_timesteps, callback=evaluation, progress_bar=progress_bar)
    final_env = make_seeded_vec_env(env_id, n_envs=1, seed=seed + 20_000, env_kwargs=env_kwargs)
    final = evaluate_teacher(PolicyTeacher(model), final_env, n_final_episodes, progress_bar=progress_bar)
    model.teacher_reward = final.mean_reward
    result = TeacherTrainingResult(
        algo=algo,
        env_id=env_id if isinstance(env_id, str) else getattr(env_id, "__name__", str(env_id)),
        threshold=threshold,
        reached_threshold=evaluation.best_mean_reward >= threshold,
        timesteps=model.num_timesteps,
        last_eval_reward=float(evaluation.last_mean_reward),
        teacher_reward=final.mean_reward,
        teacher_reward_std_error=final.std_error,
        n_final_episodes=n_final_episodes,
        demo_reward=getattr(model, "demo_reward", None),
        n_demo_episodes=getattr(model, "n_demo_episodes", 0),
        wall_time_s=time.perf_counter() - start,
        model_path=None if save_path is None else str(Path(save_path).with_suffix(".zip")),
    )
    if save_path is not None:
        model.save(save_path)
        record = {**asdict(result), "env_kwargs": env_kwargs or {}}
        teacher_metadata_path(result.model_path).write_text(json.dumps(record, indent=2))
    return model, result
