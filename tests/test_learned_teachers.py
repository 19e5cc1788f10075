"""DrQ-fD and TD3+BC: augmentations, the demonstration prefill, BC terms, and smoke runs of the stop-at-threshold
trainer whose saved model loads back as a teacher."""

import csv
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from toy_env import ToyReachGraspEnv

from sb3_symvd.drqfd import DrQfD
from sb3_symvd.drqfd.augment import random_rotation, random_shift
from sb3_symvd.symmetry import C4, DX, DY, GroupElement
from sb3_symvd.td3bc import TD3BC
from sb3_symvd.teachers import PolicyTeacher, evaluate_teacher, make_seeded_vec_env, make_teacher
from sb3_symvd.teachers.train import (
    DEFAULT_TEACHER_TARGET,
    TEACHER_ENV_KWARGS,
    TEACHER_TARGETS,
    learned_teacher_path,
    learned_teacher_spec,
    train_learned_teacher,
    train_offline_teacher,
)

COMMITTED_TEACHERS = Path(__file__).resolve().parents[1] / "results" / "teachers"


def small() -> dict:
    """Small networks and batches (a fresh dict: SB3 writes into policy_kwargs)."""
    return {"batch_size": 32, "policy_kwargs": {"net_arch": [32, 32]}}


def test_random_shift_moves_each_sample_by_at_most_pad_pixels():
    th.manual_seed(0)
    images = th.zeros(64, 2, 16, 16)
    images[:, :, 8, 8] = 1.0
    shifted = random_shift(images, pad=4)
    assert shifted.shape == images.shape
    positions = th.nonzero(shifted[:, 0] == 1.0)
    assert len(positions) == 64  # the dot stays inside: exactly one per sample
    offsets = positions[:, 1:] - 8
    assert offsets.abs().max() <= 4 and len({tuple(o) for o in offsets.tolist()}) > 10
    assert th.equal(random_shift(images, pad=0), images)


def test_random_rotation_turns_images_and_actions_together():
    th.manual_seed(1)
    images = th.rand(32, 2, 16, 16)
    actions = th.rand(32, 5) * 0.5
    (rotated, _), (turned,) = random_rotation((images, images.clone()), (actions,), n_angles=4)
    for b in range(32):
        k = next(k for k in range(4) if th.allclose(rotated[b], C4.transform_image(images[b], GroupElement(k))))
        np.testing.assert_allclose(turned[b], C4.transform_action(actions[b : b + 1], GroupElement(k))[0], atol=1e-6)
    assert not th.equal(rotated, images)
    np.testing.assert_allclose(turned[:, [0, 3, 4]], actions[:, [0, 3, 4]])  # invariant parts untouched
    assert th.allclose(turned[:, [DX, DY]].norm(dim=1), actions[:, [DX, DY]].norm(dim=1), atol=1e-6)


@pytest.mark.parametrize("algo", [DrQfD, TD3BC])
def test_demonstrations_prefill_the_buffer_and_carry_labels(algo):
    env = make_vec_env(ToyReachGraspEnv, n_envs=2, seed=0)
    model = algo("DrQCnnPolicy", env, n_demo_episodes=6, seed=0, **small())
    model.learn(24)
    buffer = model.replay_buffer
    demo_episode_ends = int((buffer.dones * buffer.is_demo).sum())
    assert model.demos_collected and model.teacher_reward == 1.0 and demo_episode_ends >= 6
    demo_rows = buffer.is_demo[: buffer.pos] == 1
    np.testing.assert_allclose(buffer.teacher_actions[: buffer.pos][demo_rows], buffer.actions[: buffer.pos][demo_rows])
    assert np.isnan(buffer.teacher_actions[: buffer.pos][~demo_rows]).all()  # online rows are unlabelled
    assert model.num_timesteps == 24 and model.logger.name_to_value["train/bc_loss"] > 0


def test_bc_term_alone_clones_the_demonstrator():
    """With the RL terms switched off by a huge BC weight, DrQ-fD's actor must move towards the planner."""
    env = make_vec_env(ToyReachGraspEnv, n_envs=1, seed=0)
    model = DrQfD(
        "DrQCnnPolicy",
        env,
        n_demo_episodes=30,
        bc_coef=50.0,
        image_pad=0,
        seed=0,
        learning_rate=1e-3,
        train_freq=1,
        gradient_steps=4,
        **small(),
    )
    eval_env = make_seeded_vec_env(ToyReachGraspEnv, n_envs=1, seed=3)
    before = evaluate_teacher(PolicyTeacher(model), eval_env, 20).mean_reward
    obs = eval_env.reset()
    planner = make_teacher("planner")
    error_before = np.abs(model.predict(obs, deterministic=True)[0] - planner.act(eval_env, obs)).mean()
    model.learn(50)
    error_after = np.abs(model.predict(obs, deterministic=True)[0] - planner.act(eval_env, obs)).mean()
    assert error_after < 0.5 * error_before, (error_before, error_after, before)


@pytest.mark.parametrize("algo", ["drqfd", "td3bc"])
def test_training_stops_at_the_threshold_and_saves_a_loadable_teacher(tmp_path, algo):
    model, result = train_learned_teacher(
        algo,
        ToyReachGraspEnv,
        threshold=0.0,  # any evaluation reaches it: training stops at the first evaluation
        total_timesteps=2_000,
        eval_freq=40,
        n_eval_episodes=3,
        n_final_episodes=10,
        algo_kwargs={"n_demo_episodes": 5, **small()},
        save_path=tmp_path / algo,
    )
    assert result.reached_threshold and result.timesteps == 40
    assert result.demo_reward == model.teacher_reward == 1.0 and result.n_final_episodes == 10
    record = json.loads((tmp_path / f"{algo}.teacher.json").read_text())
    assert record["algo"] == algo and record["teacher_reward"] == result.teacher_reward
    teacher = make_teacher({"kind": "policy", "path": str(tmp_path / f"{algo}.zip")})
    assert teacher.metadata["teacher_reward"] == result.teacher_reward
    env = make_seeded_vec_env(ToyReachGraspEnv, n_envs=1, seed=20_000)
    assert evaluate_teacher(teacher, env, 10).mean_reward == pytest.approx(result.teacher_reward)


def test_training_continues_while_below_the_threshold():
    _, result = train_learned_teacher(
        "td3bc",
        ToyReachGraspEnv,
        threshold=1.01,
        total_timesteps=80,
        eval_freq=40,
        n_eval_episodes=2,
        n_final_episodes=5,
        algo_kwargs={"n_demo_episodes": 3, **small()},
    )
    assert not result.reached_threshold and result.timesteps == 80


def test_unknown_learned_teacher():
    with pytest.raises(ValueError, match=r"valid: \('drqfd', 'td3bc'\)"):
        train_learned_teacher("bc", ToyReachGraspEnv)


@pytest.mark.parametrize("kwargs", [{}, {"channels": 16, "strides": (2, 2, 1, 1)}])
def test_drq_encoder_presets(kwargs):
    import gymnasium as gym

    from sb3_symvd.drqfd import DrQEncoder

    encoder = DrQEncoder(gym.spaces.Box(0, 1, (2, 64, 64), np.float32), features_dim=20, **kwargs)
    features = encoder(th.rand(3, 2, 64, 64))
    assert features.shape == (3, 20) and features.abs().max() <= 1.0  # LayerNorm + tanh


def test_a_noisy_evaluation_above_the_threshold_does_not_stop_training():
    from types import SimpleNamespace

    from sb3_symvd.teachers.train import StopOnConfirmedRewardThreshold

    env = make_vec_env(ToyReachGraspEnv, n_envs=1, seed=0)
    model = TD3BC("DrQCnnPolicy", env, n_demo_episodes=0, seed=0, **small())  # untrained: never grasps
    stop = StopOnConfirmedRewardThreshold(0.9, lambda: make_seeded_vec_env(ToyReachGraspEnv, seed=7), n_episodes=10)
    stop.init_callback(model)
    stop.parent = SimpleNamespace(last_mean_reward=1.0)  # an EvalCallback that got lucky
    assert stop.on_step() is True  # keep training
    assert len(stop.confirmations) == 1 and stop.confirmations[0][1].mean_reward < 0.9
    stop.parent.last_mean_reward = 0.5
    assert stop.on_step() is True and len(stop.confirmations) == 1  # below threshold: no confirmation run


# ------------------------------------------------------------------------------ offline teachers, checkpoint rule
def offline(tmp_path=None, **kwargs) -> dict:
    """A tiny offline TD3+BC run on the toy task (its planner is exact: the demonstrations' reward is 1)."""
    settings = {
        "eval_every": 5,
        "max_gradient_steps": 20,
        "n_screen_episodes": 3,
        "n_final_episodes": 6,
        "algo_kwargs": {"n_demo_episodes": 4, **small()},
        "save_path": None if tmp_path is None else tmp_path / "toy" / "td3bc",
    }
    return {**settings, **kwargs}


def test_offline_teacher_keeps_the_first_confirmation_in_band_and_takes_no_env_step(tmp_path):
    # every reward in [0, 1] lies within 1 of 0.5: the first screen is confirmed and stops training
    model, result = train_offline_teacher(
        "td3bc", ToyReachGraspEnv, target=0.5, tolerance=0.5, screen_window=(-0.5, 0.5), **offline(tmp_path)
    )
    assert result.in_band and result.gradient_steps == 5 and model.num_timesteps == 0
    assert len(result.evaluations) == 1 and result.evaluations[0].confirmed_reward == result.teacher_reward
    assert result.demo_reward == 1.0 and result.n_demo_episodes == 4 and result.train_cpu_s > 0
    record = json.loads((tmp_path / "toy" / "td3bc.teacher.json").read_text())
    assert record["teacher_reward"] == result.teacher_reward and record["algo_kwargs"]["n_demo_episodes"] == 4
    assert record["checkpoint_rule"]["eval_every"] == 5
    teacher = make_teacher({"kind": "policy", "path": str(tmp_path / "toy" / "td3bc.zip")})
    env = make_seeded_vec_env(ToyReachGraspEnv, n_envs=1, seed=20_000)
    assert evaluate_teacher(teacher, env, 6).mean_reward == pytest.approx(result.teacher_reward)


def test_offline_teacher_stops_once_past_the_band_and_reports_a_miss():
    # a target below every reward: each screen lies above the window, so training stops after `patience` of them
    _, result = train_offline_teacher(
        "td3bc", ToyReachGraspEnv, target=-0.5, screen_window=(-0.1, 0.1), patience=2, max_refinements=0, **offline()
    )
    assert not result.in_band and result.gradient_steps == 10 and len(result.evaluations) == 2
    assert all(evaluation.confirmed_reward is None for evaluation in result.evaluations)


def test_offline_teacher_past_the_band_goes_back_and_evaluates_more_often():
    _, result = train_offline_teacher(
        "td3bc", ToyReachGraspEnv, target=-0.5, screen_window=(-0.1, 0.1), patience=2, max_refinements=1, **offline()
    )
    # 5, 10 above -> back to the last checkpoint below (0 updates), every 5 // 5 = 1 update: 1, 2 above -> stop
    assert [evaluation.gradient_steps for evaluation in result.evaluations] == [5, 10, 1, 2]
    assert result.gradient_steps == 2 and not result.in_band


def test_offline_teacher_without_a_confirmation_runs_to_the_budget():
    _, result = train_offline_teacher("td3bc", ToyReachGraspEnv, target=2.0, screen_window=(-0.1, 0.1), **offline())
    assert not result.in_band and result.gradient_steps == 20 and len(result.evaluations) == 4
    with pytest.raises(ValueError, match="eval_every"):
        train_offline_teacher("td3bc", ToyReachGraspEnv, eval_every=50, max_gradient_steps=20)


def test_a_missing_learned_teacher_names_the_command(tmp_path):
    assert learned_teacher_path("BlockInBowl", root=tmp_path) == tmp_path / "block_in_bowl" / "td3bc.zip"
    with pytest.raises(FileNotFoundError, match="train-all --out .* --tasks block_pulling"):
        learned_teacher_spec("block_pulling", root=tmp_path)


def test_teachers_train_on_the_cpu_preset_env():
    from sb3_symvd.experiments.configs import get_preset

    assert TEACHER_ENV_KWARGS == get_preset("cpu").env_kwargs


# ------------------------------------------------------------------------------ the committed teachers (results/)
def committed_teachers() -> list[dict]:
    """The rows of ``results/teachers/summary.csv`` (one per committed teacher)."""
    summary = COMMITTED_TEACHERS / "summary.csv"
    return list(csv.DictReader(summary.open())) if summary.exists() else []


@pytest.mark.parametrize("row", committed_teachers(), ids=lambda row: row["task"])
def test_committed_teacher_is_confirmed_in_band_and_acts_on_the_cpu_preset_env(row):
    spec = learned_teacher_spec(row["task"], row["method"], root=COMMITTED_TEACHERS)
    assert Path(spec["path"]).stat().st_size < 5_000_000
    teacher = make_teacher(spec)
    record = teacher.metadata
    target = TEACHER_TARGETS.get(row["task"], DEFAULT_TEACHER_TARGET)
    assert record["target"] == target and record["n_final_episodes"] == 100
    assert record["tolerance"] <= 0.05 and record["in_band"]
    assert abs(record["teacher_reward"] - target) <= record["tolerance"] + 1e-9  # 0.4 - 0.35 is 0.05000000000000004
    assert record["env_kwargs"] == TEACHER_ENV_KWARGS and float(row["confirmed_reward"]) == record["teacher_reward"]
    env = make_vec_env(gym.make, n_envs=2, seed=0, env_kwargs={"id": record["env_id"], **TEACHER_ENV_KWARGS})
    actions = teacher.act(env, env.reset())
    assert actions.shape == (2, 5) and np.all(np.abs(actions) <= 1.0)
