"""Teachers: make_teacher specs, imperfect planners (determinism, coupling, calibration), PolicyTeacher, evaluation."""

import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC
from toy_env import ToyReachGraspEnv

from sb3_symvd.symmetry import DX, DY
from sb3_symvd.teachers import (
    ImperfectTeacher,
    PlannerTeacher,
    PolicyTeacher,
    VLATeacher,
    calibrate,
    evaluate_teacher,
    make_seeded_vec_env,
    make_teacher,
)
from sb3_symvd.teachers.policy import detect_algo, teacher_metadata_path


def toy_vec_env(n_envs: int = 2, seed: int = 0):
    return make_seeded_vec_env(ToyReachGraspEnv, n_envs=n_envs, seed=seed)


# ------------------------------------------------------------------------------------------------ make_teacher
def test_make_teacher_specs():
    assert isinstance(make_teacher("planner"), PlannerTeacher)
    assert isinstance(make_teacher({"kind": "planner"}), PlannerTeacher)
    spec = {"kind": "imperfect_planner", "epsilon": 0.3, "noise_std": 0.0, "bias": [0.5, 0.0], "seed": 0}
    teacher = make_teacher(spec)
    assert isinstance(teacher, ImperfectTeacher) and teacher.epsilon == 0.3
    np.testing.assert_allclose(teacher.bias, [0.5, 0.0])
    assert isinstance(make_teacher(json.dumps(spec)), ImperfectTeacher)
    vla = make_teacher({"kind": "vla_http", "url": "http://127.0.0.1:1", "unnorm_key": "k", "chunk_size": 4})
    assert isinstance(vla, VLATeacher) and vla.chunk_size == 4 and vla.unnorm_key == "k"
    assert make_teacher(teacher) is teacher


def test_make_teacher_errors_name_what_is_valid():
    with pytest.raises(ValueError, match=r"unknown teacher kind 'oracle'.*valid kinds: \['imperfect_planner'"):
        make_teacher({"kind": "oracle"})
    with pytest.raises(ValueError, match="unknown teacher kind None"):
        make_teacher({"epsilon": 0.1})
    with pytest.raises(ValueError, match=r"does not take \['eps'\].*epsilon"):
        make_teacher({"kind": "imperfect_planner", "eps": 0.1})
    with pytest.raises(ValueError, match=r"needs \['path'\]"):
        make_teacher({"kind": "policy"})
    with pytest.raises(ValueError, match="epsilon must be in"):
        make_teacher({"kind": "imperfect_planner", "epsilon": 1.5})
    with pytest.raises(TypeError, match="teacher spec must be"):
        make_teacher(3)


# ------------------------------------------------------------------------------------------- imperfect teachers
def test_imperfect_teacher_is_deterministic_and_coupled():
    env = toy_vec_env()
    env.reset()
    a = ImperfectTeacher(epsilon=0.5, noise_std=0.1, seed=3).act(env, None)
    b = ImperfectTeacher(epsilon=0.5, noise_std=0.1, seed=3).act(env, None)
    c = ImperfectTeacher(epsilon=0.5, noise_std=0.1, seed=4).act(env, None)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    planner = PlannerTeacher().act(env, None)
    np.testing.assert_array_equal(ImperfectTeacher(seed=3).act(env, None), planner)  # nothing degraded
    # common random numbers: the same noise draws whatever the noise level
    low, high = ImperfectTeacher(noise_std=0.01, seed=3), ImperfectTeacher(noise_std=0.02, seed=3)
    d_low, d_high = low.act(env, None) - planner, high.act(env, None) - planner
    inside = np.abs(planner) < 0.9  # away from the clipping bounds
    np.testing.assert_allclose(d_high[inside], 2 * d_low[inside], atol=1e-6)
    # reset re-seeds the ended episode's stream deterministically
    low.reset(np.array([0]))
    again = ImperfectTeacher(noise_std=0.01, seed=3)
    again.reset(np.array([0]))
    np.testing.assert_array_equal(low.act(env, None)[0], again.act(env, None)[0])


def test_world_bias_is_fixed_and_orientation_bias_depends_on_the_move():
    world = ImperfectTeacher(bias=(0.2, -0.1))
    moves = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5]])
    np.testing.assert_allclose(world.planar_bias(moves), np.tile([0.2, -0.1], (3, 1)))
    oriented = ImperfectTeacher(bias=(0.0, 0.4), bias_mode="orientation", bias_direction=0.0)
    bias = oriented.planar_bias(moves)
    np.testing.assert_allclose(bias[0], [0.0, 0.4], atol=1e-12)  # full error, to the left of a +x move
    np.testing.assert_allclose(bias[1], [0.0, 0.0], atol=1e-12)  # none for a -x move
    np.testing.assert_allclose(bias[2], [-0.2, 0.0], atol=1e-12)  # half for a +y move, to its left (-x)
    env = toy_vec_env()
    env.reset()
    planner = PlannerTeacher().act(env, None)
    out = world.act(env, None)
    np.testing.assert_allclose(out[:, [DX, DY]], np.clip(planner[:, [DX, DY]] + [0.2, -0.1], -1, 1), atol=1e-6)


def test_evaluation_uses_the_same_episodes_for_every_teacher():
    first = evaluate_teacher(PlannerTeacher(), toy_vec_env(n_envs=3), n_episodes=30)
    second = evaluate_teacher(PlannerTeacher(), toy_vec_env(n_envs=3), n_episodes=30)
    assert first.episode_lengths == second.episode_lengths and len(first.episode_rewards) == 30
    assert first.mean_reward == 1.0 and first.success_rate == 1.0
    bad = evaluate_teacher(ImperfectTeacher(epsilon=1.0), toy_vec_env(n_envs=3), n_episodes=30)
    assert bad.mean_reward < 0.2


@pytest.mark.parametrize(("parameter", "kwargs"), [("epsilon", {}), ("noise_std", {"bias": (0.3, 0.0)})])
def test_calibration_lands_within_tolerance_over_100_episodes(parameter, kwargs):
    result = calibrate(lambda: toy_vec_env(n_envs=2), target=0.4, parameter=parameter, n_episodes=100, seed=5, **kwargs)
    assert result.within_tolerance and abs(result.mean_reward - 0.4) <= 0.05
    assert len(result.evaluation.episode_rewards) == 100
    # the result is reproducible from its spec alone
    teacher = make_teacher(result.spec())
    assert getattr(teacher, parameter) == result.value
    again = evaluate_teacher(teacher, toy_vec_env(n_envs=2), n_episodes=100)
    assert again.mean_reward == result.mean_reward


def test_calibration_reports_an_unreachable_target():
    with pytest.raises(ValueError, match="even the most degraded teacher"):
        calibrate(lambda: toy_vec_env(), target=0.4, parameter="noise_std", high=0.01, n_episodes=20)
    with pytest.raises(ValueError, match="needs a bias direction"):
        calibrate(lambda: toy_vec_env(), parameter="bias_scale")


# ------------------------------------------------------------------------------------------------ PolicyTeacher
def test_policy_teacher_from_a_saved_model_and_a_callable(tmp_path):
    env = toy_vec_env(n_envs=2)
    model = SAC("MlpPolicy", env, learning_starts=0, buffer_size=100, policy_kwargs={"net_arch": [16]}, seed=0)
    path = tmp_path / "teacher.zip"
    model.save(path)
    assert detect_algo(path) == "sac"
    obs = env.reset()
    teacher = make_teacher({"kind": "policy", "path": str(path)})
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(teacher.act(env, obs), expected, atol=1e-6)
    teacher_metadata_path(path).write_text(json.dumps({"algo": "sac", "mean_reward": 0.41}))
    assert PolicyTeacher(tmp_path / "teacher").metadata["mean_reward"] == 0.41
    callable_teacher = PolicyTeacher(lambda o: np.zeros((len(o), 5)))
    assert callable_teacher.act(env, obs).shape == (2, 5)
    with pytest.raises(ValueError, match=r"expected \(2, 5\)"):
        PolicyTeacher(lambda o: np.zeros((len(o), 3))).act(env, obs)
    with pytest.raises(FileNotFoundError, match="no saved model"):
        PolicyTeacher(tmp_path / "missing.zip")
    with pytest.raises(ValueError, match="unknown algo"):
        PolicyTeacher(path, algo="dqn2")


# ---------------------------------------------------------------------------------------------------------- CLI
def test_cli_evaluate_export_and_bad_spec(tmp_path, capsys):
    from sb3_symvd.teachers.__main__ import main
    from sb3_symvd.teachers.export import read_lerobot

    env_args = ["--env", "symvd/BlockReaching-v0", "--env-kwargs", "obs_size:32"]
    main(["evaluate", *env_args, "--teacher", "planner", "--episodes", "3", "--output", str(tmp_path / "e.json")])
    record = json.loads((tmp_path / "e.json").read_text())
    assert record["n_episodes"] == 3 and record["mean_reward"] == 1.0
    main(["export", *env_args, "--episodes", "2", "--output", str(tmp_path / "ds")])
    data = read_lerobot(tmp_path / "ds")
    assert data["info"]["total_episodes"] == 2 and data["frames"]["observation.images.front"][0].shape == (224, 224, 3)
    assert list(data["tasks"]) == [gym.make("symvd/BlockReaching-v0").unwrapped.instruction]
    with pytest.raises(ValueError, match="valid kinds"):
        main(["evaluate", *env_args, "--teacher", '{"kind": "oracle"}'])
