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

import copy
import csv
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

from sb3_symvd.common.atomic import atomic_write
from sb3_symvd.envs import TASK_TABLE, Task
from sb3_symvd.envs import env_id as env_id_of
from sb3_symvd.teachers.evaluation import EvaluationResult, evaluate_teacher, make_seeded_vec_env
from sb3_symvd.teachers.policy import PolicyTeacher, algorithm_class, teacher_metadata_path

LEARNED_TEACHERS = ("drqfd", "td3bc")


def _side(value: float, low: float, high: float) -> int:
    """0 when ``low <= value <= high`` (up to rounding: 0.4 - 0.15 is 0.25000000000000006), -1 below, 1 above."""
    return -1 if value < low - 1e-9 else int(value > high + 1e-9)


def _env_name(env_id: str | Callable[..., gym.Env]) -> str:
    return env_id if isinstance(env_id, str) else getattr(env_id, "__name__", str(env_id))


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
        env_id=_env_name(env_id),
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
        with atomic_write(teacher_metadata_path(result.model_path)) as file:
            file.write(json.dumps(record, indent=2))
    return model, result


@dataclass
class BandEvaluation:
    """One evaluation of an offline run: the screen after ``gradient_steps`` updates and, when the screen came near
    the target, its confirmation over ``n_final_episodes``."""

    gradient_steps: int
    screen_reward: float
    confirmed_reward: float | None = None


@dataclass
class OfflineTeacherResult:
    """What :func:`train_offline_teacher` measured (also written to ``<model>.teacher.json``).

    ``teacher_reward`` is the confirmed mean of the kept checkpoint over ``n_final_episodes`` seeded episodes;
    ``fresh_reward`` re-measures that checkpoint on as many other seeds (the confirmation selected it, so it is
    optimistic by the selection; the fresh mean is not).
    """

    algo: str
    env_id: str
    target: float
    tolerance: float
    in_band: bool
    gradient_steps: int
    teacher_reward: float
    teacher_reward_std_error: float
    fresh_reward: float
    fresh_reward_std_error: float
    n_final_episodes: int
    evaluations: list[BandEvaluation]
    demo_reward: float | None
    n_demo_episodes: int
    seed: int
    train_cpu_s: float
    wall_time_s: float
    model_path: str | None


def train_offline_teacher(
    algo: str,
    env_id: str | Callable[..., gym.Env],
    target: float = 0.4,
    tolerance: float = 0.05,
    max_gradient_steps: int = 20_000,
    eval_every: int = 250,
    n_screen_episodes: int = 20,
    screen_window: tuple[float, float] = (-0.1, 0.25),
    n_final_episodes: int = 100,
    patience: int = 1,
    max_refinements: int = 3,
    refine_factor: int = 5,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    algo_kwargs: dict[str, Any] | None = None,
    save_path: str | Path | None = None,
    verbose: int = 0,
) -> tuple[BaseAlgorithm, OfflineTeacherResult]:
    """Train ``algo`` offline on its demonstrations only, and keep the first checkpoint whose confirmed reward is
    within ``tolerance`` of ``target`` (the paper's teachers, "terminated once the averaged reward reaches 0.4").

    The model collects its ``n_demo_episodes`` planner demonstrations (``learn(0)``), then only updates on them
    (``model.train``): no env step is taken except in evaluations. Checkpoint rule: every ``eval_every`` updates
    the deterministic policy is screened over ``n_screen_episodes`` (the same seeded episodes each time, from
    ``seed + 10_000``); a screen within ``target + screen_window`` is confirmed over ``n_final_episodes``
    (seeds from ``seed + 20_000``); the first confirmation within ``tolerance`` stops training and is the teacher.
    The window reaches further up than down: a 20-episode screen of a 0.4 policy reads 0.25-0.55 (one SE 0.11), and
    a confirmation of a failing policy costs 100 full-length episodes. Confirmations draw no training randomness, so
    the window changes the cost and which checkpoints are candidates, not the training path.
    A policy can pass the band between two evaluations (reaching jumps from 0.2 to 1.0 in 250 updates): once
    ``patience`` evaluations in a row lie above it (a screen above the window, or a confirmation above the band),
    training goes back to the last checkpoint below the band (weights and optimizer states) and goes on evaluating
    ``refine_factor`` times as often, at most ``max_refinements`` times. Training also stops after
    ``max_gradient_steps`` updates (counted along the kept path); then the confirmed checkpoint closest to the
    target is kept (``in_band`` False when it is outside the band; the last weights when nothing was confirmed).

    :return: the model (with the kept weights) and the result; with ``save_path`` the model and its sidecar.
    """
    if algo not in LEARNED_TEACHERS:
        raise ValueError(f"unknown learned teacher {algo!r}; valid: {LEARNED_TEACHERS}")
    if eval_every < 1 or max_gradient_steps < eval_every:
        raise ValueError(f"need 1 <= eval_every <= max_gradient_steps, got {eval_every} and {max_gradient_steps}")
    cpu_start, wall_start = time.process_time(), time.perf_counter()
    kwargs = dict(algo_kwargs or {})
    policy = kwargs.pop("policy", "DrQCnnPolicy")
    env = make_vec_env(env_id, n_envs=1, seed=seed, env_kwargs=env_kwargs)
    model = algorithm_class(algo)(policy, env, seed=seed, verbose=verbose, **kwargs)
    model.learn(0)  # SB3's setup and the demonstrations; no online step

    def measure(first_seed: int, n_episodes: int) -> EvaluationResult:
        episodes = make_seeded_vec_env(env_id, n_envs=1, seed=first_seed, env_kwargs=env_kwargs)
        return evaluate_teacher(PolicyTeacher(model), episodes, n_episodes)

    evaluations: list[BandEvaluation] = []
    kept: tuple[float, EvaluationResult, int, dict[str, Any]] | None = None  # (|distance|, result, steps, params)
    below = (0, copy.deepcopy(model.get_parameters()))  # the last checkpoint measured below the band
    interval, above, refinements = eval_every, 0, 0
    while model._n_updates < max_gradient_steps:
        model.train(gradient_steps=interval, batch_size=model.batch_size)
        steps = model._n_updates
        screen = measure(seed + 10_000, n_screen_episodes).mean_reward
        evaluation = BandEvaluation(steps, screen)
        evaluations.append(evaluation)
        position = _side(screen, target + screen_window[0], target + screen_window[1])
        if position == 0:
            confirmation = measure(seed + 20_000, n_final_episodes)
            evaluation.confirmed_reward = confirmation.mean_reward
            distance = abs(confirmation.mean_reward - target)
            if kept is None or distance < kept[0]:
                kept = (distance, confirmation, steps, copy.deepcopy(model.get_parameters()))
            position = _side(confirmation.mean_reward, target - tolerance, target + tolerance)
        if verbose >= 1:
            print(f"{steps} updates: screen {screen:.3f}, confirmed {evaluation.confirmed_reward}", flush=True)
        if position == 0:
            break
        if position < 0:
            below, above = (steps, copy.deepcopy(model.get_parameters())), 0
            continue
        above += 1
        if above >= patience:  # past the band between two evaluations: back to the last one below it, look closer
            if refinements == max_refinements or interval == 1:
                break
            model._n_updates = below[0]
            model.set_parameters(copy.deepcopy(below[1]))
            interval, above, refinements = max(interval // refine_factor, 1), 0, refinements + 1
            if verbose >= 1:
                print(f"passed the band: back to {below[0]} updates, evaluating every {interval}", flush=True)
    if kept is None:  # never near the target: the last weights, measured
        kept = (float("nan"), measure(seed + 20_000, n_final_episodes), model._n_updates, model.get_parameters())
    _, confirmation, steps, parameters = kept
    model.set_parameters(parameters)
    fresh = measure(seed + 30_000, n_final_episodes)
    result = OfflineTeacherResult(
        algo=algo,
        env_id=_env_name(env_id),
        target=target,
        tolerance=tolerance,
        in_band=_side(confirmation.mean_reward, target - tolerance, target + tolerance) == 0,
        gradient_steps=steps,
        teacher_reward=confirmation.mean_reward,
        teacher_reward_std_error=confirmation.std_error,
        fresh_reward=fresh.mean_reward,
        fresh_reward_std_error=fresh.std_error,
        n_final_episodes=n_final_episodes,
        evaluations=evaluations,
        demo_reward=getattr(model, "teacher_reward", None),
        n_demo_episodes=getattr(model, "n_demo_episodes", 0),
        seed=seed,
        train_cpu_s=time.process_time() - cpu_start,
        wall_time_s=time.perf_counter() - wall_start,
        model_path=None if save_path is None else str(Path(save_path).with_suffix(".zip")),
    )
    if save_path is not None:
        model.save(save_path)
        rule = {
            "eval_every": eval_every,
            "n_screen_episodes": n_screen_episodes,
            "screen_window": screen_window,
            "patience": patience,
            "max_refinements": max_refinements,
            "refine_factor": refine_factor,
            "max_gradient_steps": max_gradient_steps,
        }
        record = {**asdict(result), "env_kwargs": env_kwargs or {}, "algo_kwargs": kwargs, "checkpoint_rule": rule}
        with atomic_write(teacher_metadata_path(result.model_path)) as file:
            file.write(json.dumps(record, indent=2, default=repr) + "\n")
    return model, result


#: Where :func:`train_all` puts the learned teachers: ``<root>/<task_key>/<method>.zip`` and its sidecar, and
#: ``<root>/summary.csv`` (the layout is documented in ``results/teachers/README.md``; sweeps read it).
TEACHERS_DIR = Path("results/teachers")
#: The envs the teachers are trained and measured on: the CPU preset's (its students act on these observations).
TEACHER_ENV_KWARGS: dict[str, Any] = {"obs_size": 64, "max_episode_steps": 50}
#: The target reward of each task's teacher: the paper's 0.4, and for stacking its stronger ~0.62 teacher.
TEACHER_TARGETS: dict[str, float] = {"block_stacking": 0.62}
DEFAULT_TEACHER_TARGET = 0.4
#: TD3+BC on 500 planner demonstrations: DrQ's encoder at a CPU size (16 channels, strides 2-2-2-1: ~0.04 s of
#: one core an update of batch 64 at 64x64) and small heads, so a checkpoint stays ~2 MB; TD3's learning rate.
TD3BC_TEACHER_KWARGS: dict[str, Any] = {
    "n_demo_episodes": 500,
    "batch_size": 64,
    "learning_rate": 1e-3,
    "policy_kwargs": {"net_arch": [128, 128], "features_extractor_kwargs": {"channels": 16, "strides": [2, 2, 2, 1]}},
}
SUMMARY_COLUMNS = (
    "task",
    "env_id",
    "method",
    "steps",
    "confirmed_reward",
    "std_error",
    "n_episodes",
    "fresh_reward",
    "in_band",
    "seed",
    "train_cpu_s",
    "path",
)


def _task(name: str) -> Task:
    """The task table's entry of a task given by any name ``sb3_symvd.envs.env_id`` accepts."""
    return TASK_TABLE[env_id_of(name).removeprefix("symvd/").removesuffix("-v0")]


def learned_teacher_path(task: str, method: str = "td3bc", root: str | Path = TEACHERS_DIR) -> Path:
    """``<root>/<task_key>/<method>.zip`` of a task given by any name ``sb3_symvd.envs.env_id`` accepts."""
    return Path(root) / _task(task).key / f"{method}.zip"


def learned_teacher_spec(task: str, method: str = "td3bc", root: str | Path = TEACHERS_DIR) -> dict[str, Any]:
    """The ``make_teacher`` spec of a committed learned teacher; ``FileNotFoundError`` naming the command that makes
    it when it is missing."""
    path = learned_teacher_path(task, method, root)
    if not path.exists():
        raise FileNotFoundError(
            f"no learned {method} teacher for {task} at {path}: "
            f"run `python -m sb3_symvd.teachers train-all --out {root} --tasks {task}`"
        )
    return {"kind": "policy", "path": str(path), "algo": method}


def write_summary(root: str | Path = TEACHERS_DIR) -> Path:
    """Rewrite ``<root>/summary.csv`` from the sidecars under ``root`` (one row per teacher, task-table order)."""
    root = Path(root)
    rows = []
    for task in TASK_TABLE.values():
        for sidecar in sorted((root / task.key).glob("*.teacher.json")):
            record = json.loads(sidecar.read_text())
            if "gradient_steps" not in record:  # an online run's sidecar: not one of train_all's
                continue
            rows.append(
                {
                    "task": task.key,
                    "env_id": record["env_id"],
                    "method": record["algo"],
                    "steps": record["gradient_steps"],
                    "confirmed_reward": record["teacher_reward"],
                    "std_error": round(record["teacher_reward_std_error"], 4),
                    "n_episodes": record["n_final_episodes"],
                    "fresh_reward": record["fresh_reward"],
                    "in_band": record["in_band"],
                    "seed": record["seed"],
                    "train_cpu_s": round(record["train_cpu_s"], 1),
                    "path": str(sidecar.with_name(sidecar.name.replace(".teacher.json", ".zip"))),
                }
            )
    path = root / "summary.csv"
    with atomic_write(path, newline="") as file:
        writer = csv.DictWriter(file, fieldnames=SUMMARY_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return path


def train_all(
    tasks: list[str] | None = None,
    root: str | Path = TEACHERS_DIR,
    method: str = "td3bc",
    seed: int = 0,
    force: bool = False,
    verbose: int = 1,
    **train_kwargs: Any,
) -> list[OfflineTeacherResult]:
    """Train each task's teacher in turn (:func:`train_offline_teacher`, :data:`TEACHER_TARGETS`, the CPU preset's
    env), skipping tasks whose sidecar exists unless ``force``; ``summary.csv`` is rewritten after each task.

    :param tasks: task names (any form ``env_id`` accepts); default all, in the task table's order.
    :param train_kwargs: passed to :func:`train_offline_teacher` (e.g. ``eval_every``, ``max_gradient_steps``).
    """
    if method != "td3bc":
        raise ValueError(f"train_all trains td3bc teachers (offline on demonstrations), got {method!r}")
    results = []
    for task in [_task(name) for name in tasks] if tasks else list(TASK_TABLE.values()):
        path = learned_teacher_path(task.key, method, root)
        if teacher_metadata_path(path).exists() and not force:
            if verbose >= 1:
                print(f"{task.key}: {path} exists, skipped (force to retrain)", flush=True)
            continue
        if verbose >= 1:
            print(f"{task.key}: training {method} towards {TEACHER_TARGETS.get(task.key, DEFAULT_TEACHER_TARGET)}")
        _, result = train_offline_teacher(
            method,
            task.id,
            target=TEACHER_TARGETS.get(task.key, DEFAULT_TEACHER_TARGET),
            seed=seed,
            env_kwargs=dict(TEACHER_ENV_KWARGS),
            algo_kwargs=copy.deepcopy(TD3BC_TEACHER_KWARGS),
            save_path=path.with_suffix(""),
            verbose=verbose,
            **train_kwargs,
        )
        results.append(result)
        write_summary(root)
        if verbose >= 1:
            print(
                f"{task.key}: {result.teacher_reward:.3f} confirmed (fresh {result.fresh_reward:.3f}) after "
                f"{result.gradient_steps} updates, in band: {result.in_band}, {result.train_cpu_s:.0f} cpu s",
                flush=True,
            )
    return results
