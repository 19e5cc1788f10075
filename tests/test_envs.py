"""Generic tests of the seven pybullet tasks (each id is skipped, with the reason, until its module exists).

Symmetry is proven per task: the initial-state distribution is C4-invariant, rotating the physical scene by g rotates
the observation by L_g (``torch.rot90``), and stepping with R_g(a) from the rotated scene lands in the rotated state.
"""

from __future__ import annotations

import importlib
import math
import warnings

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
import torch as th
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_symvd  # noqa: F401  (registers the ids)
from sb3_symvd.envs import ENV_IDS, TASKS, WORKSPACE, WORKSPACE_CENTRE, env_id, make_env, rotate_points, rotate_state
from sb3_symvd.envs.base import STEP_SIZE
from sb3_symvd.symmetry import C4, DTHETA, DX, DZ, GRIPPER, GroupElement

PLANNER_EPISODES = 20


def _available(task_id: str):
    module = gym.spec(task_id).entry_point.split(":")[0]
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as error:
        if error.name == module:
            return pytest.param(task_id, marks=pytest.mark.skip(reason=f"{module} is not written yet"))
        raise
    return task_id


TASK_IDS = [_available(task_id) for task_id in ENV_IDS]


@pytest.fixture(params=TASK_IDS)
def task_id(request) -> str:
    return request.param


def _make(task_id: str, **kwargs) -> gym.Env:
    return gym.make(task_id, **kwargs)


def _rot(obs: np.ndarray, k: int) -> np.ndarray:
    return th.rot90(th.as_tensor(obs), k, dims=(-2, -1)).numpy()


# ------------------------------------------------------------------------------------------ registration / API
def test_all_seven_ids_registered():
    assert len(ENV_IDS) == 7
    for task_id in ENV_IDS:
        assert task_id in gym.registry
        assert gym.spec(task_id).max_episode_steps == 50


def test_env_id_forms_and_unknown_task():
    assert env_id("BlockPulling") == env_id("block_pulling") == env_id("symvd/BlockPulling-v0")
    with pytest.raises(ValueError, match="valid tasks: .*BlockPulling.*ObjectPicking"):
        make_env("BlockFlipping")
    assert set(TASKS) == {tid.split("/")[1][:-3] for tid in ENV_IDS}


def test_spaces_reset_and_metadata(task_id):
    env = _make(task_id)
    obs, info = env.reset(seed=0)
    unwrapped = env.unwrapped
    assert env.observation_space == gym.spaces.Box(0.0, 1.0, (2, 128, 128), np.float32)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
    assert obs.shape == (2, 128, 128) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info == {"is_success": False, "invalid_sim": False}
    assert isinstance(unwrapped.instruction, str) and unwrapped.instruction.endswith(".")
    assert unwrapped.task_name.replace("_", "") == task_id.split("/")[1][:-3].lower()
    state = unwrapped.scene_state()
    # The gripper starts at the workspace centre, z 0.2, yaw 0, open (unless init_rotation turns the scene).
    np.testing.assert_allclose(state["gripper_pos"], [*WORKSPACE_CENTRE, 0.2], atol=2e-3)
    assert abs(float(state["gripper_yaw"])) < 1e-2 and float(state["opening"]) > 0.075
    assert obs[0].max() > 0.02, "the task objects must show in the heightmap"
    np.testing.assert_array_equal(obs[1], np.full((128, 128), obs[1, 0, 0]))
    env.close()


def test_sb3_and_gymnasium_checkers(task_id):
    env = _make(task_id, obs_size=64, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_check_env(env, warn=False)
        gym_check_env(env.unwrapped)
    env.close()


def test_seeded_and_deterministic(task_id):
    env_a, env_b = _make(task_id, obs_size=64), _make(task_id, obs_size=64)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, size=(6, 5)).astype(np.float32)

    def rollout(env, seed):
        obs, _ = env.reset(seed=seed)
        frames = [obs]
        for action in actions:
            obs, _, terminated, truncated, _ = env.step(action)
            frames.append(obs)
            if terminated or truncated:
                break
        return np.stack(frames)

    first = rollout(env_a, 3)
    rollout(env_a, 11)  # a different history in between must not matter
    np.testing.assert_array_equal(rollout(env_b, 3), first)
    np.testing.assert_array_equal(rollout(env_a, 3), first)
    assert not np.array_equal(rollout(env_b, 4)[0], first[0]), "different seeds must give different scenes"


# ------------------------------------------------------------------------------------------------ symmetry
def test_image_mapping_rows_x_columns_y():
    """A block placed +x of the gripper shows below the centre row, one placed +y right of the centre column."""
    env = _make("symvd/BlockReaching-v0", obs_size=128)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    centre = unwrapped.gripper_position
    pixel = unwrapped.camera.pixel
    for offset, axis in (((0.1, 0.0), 0), ((0.0, 0.1), 1), ((-0.1, 0.0), 0)):
        unwrapped.place_body(unwrapped.cube, [centre[0] + offset[0], centre[1] + offset[1], 0.025])
        heights = unwrapped._observation()[0]
        rows, cols = np.nonzero(np.abs(heights - 0.05) < 2e-3)
        expected = 63.5 + np.array(offset) / pixel
        assert abs(rows.mean() - expected[0]) < 1.0 and abs(cols.mean() - expected[1]) < 1.0, (axis, rows, cols)
    # metric heights: the 5 cm cube reads 0.05 m, the floor 0
    assert abs(float(heights.max()) - 0.05) < 1e-3 or heights.max() > 0.05  # the fingers may be higher
    assert float(np.median(heights)) == 0.0
    env.close()


@pytest.mark.parametrize("k", [1, 2, 3])
def test_rotating_the_scene_rotates_the_observation(task_id, k):
    env, rotated = _make(task_id).unwrapped, _make(task_id).unwrapped
    obs, _ = env.reset(seed=7)
    rotated.reset(seed=7)
    rotated.rotate_scene(k)
    expected = rotate_state(env.scene_state(), k)
    actual = rotated.scene_state()
    for key in expected:
        atol = 2e-3 if key != "object_joints" else 1e-4
        np.testing.assert_allclose(actual[key], expected[key], atol=atol, err_msg=key)
    diff = np.abs(_rot(obs, k) - rotated._observation())
    assert (diff[0] > 0.005).mean() < 0.002, f"{(diff[0] > 0.005).sum()} pixels differ by more than 5 mm"
    np.testing.assert_array_equal(diff[1], 0.0)
    env.close()
    rotated.close()


@pytest.mark.parametrize("k", [1, 3])
def test_stepping_with_rotated_actions_lands_in_the_rotated_state(task_id, k):
    """At every state of an expert episode (contacts included): turning the scene by g and stepping with R_g(a) lands
    in the turned next state. The turned copy is rebuilt each step by replaying the (deterministic) episode so far."""
    env, rotated = _make(task_id).unwrapped, _make(task_id).unwrapped
    env.reset(seed=2)
    g, history = GroupElement(k), []
    for _ in range(12):
        action = env.planner_action()
        rotated.reset(seed=2)
        for past in history:
            rotated.step(past)
        rotated.rotate_scene(k)
        obs, _, done, _, info = env.step(action)
        obs_r, _, done_r, _, info_r = rotated.step(C4.transform_action(action, g))
        history.append(action)
        expected, actual = rotate_state(env.scene_state(), k), rotated.scene_state()
        np.testing.assert_allclose(actual["gripper_pos"], expected["gripper_pos"], atol=8e-3)
        assert abs(math.remainder(float(actual["gripper_yaw"] - expected["gripper_yaw"]), math.pi)) < 0.03
        np.testing.assert_allclose(actual["object_pos"], expected["object_pos"], atol=0.01)
        np.testing.assert_allclose(actual["object_joints"], expected["object_joints"], atol=0.01)
        for key in expected:
            if key.startswith("task_"):
                np.testing.assert_allclose(actual[key], expected[key], atol=1e-6)
        diff = np.abs(_rot(obs, k) - obs_r)[0]
        assert (diff > 0.01).mean() < 0.03, f"{(diff > 0.01).sum()} pixels differ by more than 1 cm"
        assert (done, info["is_success"]) == (done_r, info_r["is_success"])
        if done:
            break
    env.close()
    rotated.close()


def _ks_statistic(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: the largest gap between the empirical CDFs."""
    grid = np.concatenate([a, b])
    cdf_a = np.searchsorted(np.sort(a), grid, side="right") / len(a)
    cdf_b = np.searchsorted(np.sort(b), grid, side="right") / len(b)
    return float(np.abs(cdf_a - cdf_b).max())


def test_initial_distribution_is_c4_invariant(task_id):
    """The eval variant init_rotation=k is exactly the turned scene, and the scene angles fill the four quadrants
    evenly (chi-square), so the initial distribution is invariant under quarter turns about the centre."""
    env = _make(task_id, obs_size=16).unwrapped
    turned = _make(task_id, obs_size=16, init_rotation=1).unwrapped
    quadrants, positions = np.zeros(4), []
    for seed in range(120):
        env.reset(seed=seed)
        quadrants[int((env.scene_angle() % (2 * math.pi)) // (math.pi / 2)) % 4] += 1
        positions.append(env.scene_state()["object_pos"])
        if seed < 5:
            turned.reset(seed=seed)
            expected, actual = rotate_state(env.scene_state(), 1), turned.scene_state()
            for key in ("object_pos", "object_orn"):
                np.testing.assert_allclose(actual[key], expected[key], atol=1e-6)
            np.testing.assert_allclose(actual["gripper_pos"], expected["gripper_pos"], atol=2e-3)
    chi2 = float(((quadrants - 30) ** 2 / 30).sum())
    assert chi2 < 16.3, f"scene angles per quadrant {quadrants} (chi2={chi2:.1f}, p < 0.001)"
    # every object's x coordinate is distributed like its turned x (two-sample Kolmogorov-Smirnov, p > 0.001)
    positions = np.stack(positions)  # (seeds, n_objects, 3)
    for obj in range(positions.shape[1]):
        x, x_turned = positions[:, obj, 0], rotate_points(positions[:, obj], 1)[:, 0]
        statistic = _ks_statistic(x, x_turned)
        assert statistic < 1.95 * math.sqrt(2 / len(x)), f"object {obj}: KS statistic {statistic:.3f}"
    env.close()
    turned.close()


def test_init_sector_and_rotation(task_id):
    env = _make(task_id, obs_size=16, init_sector=(0.0, math.pi / 2)).unwrapped
    turned = _make(task_id, obs_size=16, init_sector=(0.0, math.pi / 2), init_rotation=2).unwrapped
    for seed in range(8):
        env.reset(seed=seed)
        turned.reset(seed=seed)
        assert 0.0 <= env.scene_angle() < math.pi / 2 + 1e-9
        assert -math.pi <= turned.scene_angle() < -math.pi / 2 + 1e-9
    env.close()
    turned.close()
    with pytest.raises(ValueError, match="init_sector"):
        _make(task_id, init_sector=(1.0, 0.5))


# ------------------------------------------------------------------------------------------------- planners
def _planner_successes(task_id: str, episodes: int) -> int:
    env = _make(task_id, obs_size=32)
    successes = 0
    for seed in range(episodes):
        env.reset(seed=1000 + seed)
        terminated = truncated = False
        while not (terminated or truncated):  # the registered TimeLimit ends every episode
            _, reward, terminated, truncated, info = env.step(env.unwrapped.planner_action())
        assert reward == float(info["is_success"])
        successes += info["is_success"]
    env.close()
    return successes


def test_planner_succeeds(task_id):
    successes = _planner_successes(task_id, PLANNER_EPISODES)
    assert successes >= PLANNER_EPISODES - 1, f"planner succeeded in {successes}/{PLANNER_EPISODES} episodes"


@pytest.mark.slow
def test_planner_succeeds_95_of_100(task_id):
    successes = _planner_successes(task_id, 100)
    assert successes >= 95, f"planner succeeded in {successes}/100 episodes"


def test_planner_is_reactive(task_id):
    """The expert reads the current state only: it still succeeds when 30% of the executed actions are random
    (teachers are queried on states the student's own actions led to). Within 100 steps: the random actions use up a
    third of the steps and undo progress (at 50 steps block stacking succeeds in ~0.6 of such episodes, at 100 in
    ~0.8; what is tested is recovery, not speed)."""
    env = _make(task_id, obs_size=16, max_episode_steps=100)
    rng = np.random.default_rng(0)
    successes = 0
    for seed in range(10):
        env.reset(seed=seed)
        terminated = truncated = False
        while not (terminated or truncated):
            action = env.unwrapped.planner_action()
            if rng.random() < 0.3:
                action = rng.uniform(-1, 1, 5).astype(np.float32)
            _, _, terminated, truncated, info = env.step(action)
        successes += info["is_success"]
    assert successes >= 6, f"{successes}/10 successes with 30% random actions"
    env.close()


def test_planner_action_is_in_the_action_space(task_id):
    env = _make(task_id, obs_size=16)
    env.reset(seed=0)
    action = env.unwrapped.planner_action()
    assert action.shape == (5,) and action.dtype == np.float32 and env.action_space.contains(action)
    env.close()


# -------------------------------------------------------------------------------------------- bad input
def test_bad_actions_raise(task_id):
    env = _make(task_id, obs_size=16)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0, np.nan, 0, 0, 0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4, np.float32))
    env.close()


def test_object_out_of_workspace_ends_the_episode(task_id):
    env = _make(task_id, obs_size=16)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    movable = [body for body in unwrapped.active_objects if pb.getDynamicsInfo(body, -1, unwrapped.client)[0] > 0]
    if not movable:
        pytest.skip("the drawer's cabinet is fixed to the floor (its tray cannot leave the workspace)")
    unwrapped.place_body(movable[0], [WORKSPACE[0, 1] + 0.5, 0.0, 0.05])
    obs, reward, terminated, truncated, info = env.step(np.zeros(5, np.float32))
    assert terminated and not truncated and reward == 0.0
    assert info == {"is_success": False, "invalid_sim": True}
    assert env.observation_space.contains(obs)
    with pytest.raises(RuntimeError, match="reset"):
        unwrapped.step(np.zeros(5, np.float32))
    env.close()


def test_bad_kwargs():
    from sb3_symvd.envs.block_reaching import BlockReachingEnv

    with pytest.raises(ValueError, match="obs_size"):
        _make("symvd/BlockReaching-v0", obs_size=63)
    with pytest.raises(ValueError, match="render_mode"):
        BlockReachingEnv(render_mode="human")
    with pytest.raises(ValueError, match="init_rotation"):
        BlockReachingEnv(init_rotation=0.5)


# -------------------------------------------------------------------------------------- action semantics
def test_action_scaling_and_rotated_action():
    """dx moves the TCP 5 cm along +x, dtheta turns it by dtheta_scale, p=-1 closes; R_90(dx) moves along +y."""
    env = _make("symvd/BlockReaching-v0", obs_size=16, dtheta_scale=math.pi / 4)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    unwrapped.park(unwrapped.cube)
    start = unwrapped.gripper_position
    action = np.zeros(5, np.float32)
    action[[GRIPPER, DX, DTHETA]] = (-1.0, 1.0, 1.0)
    env.step(action)
    np.testing.assert_allclose(unwrapped.gripper_position - start, [STEP_SIZE, 0, 0], atol=3e-3)
    assert abs(unwrapped.robot.tcp_pose()[1] - math.pi / 4) < 0.02
    assert unwrapped.robot.opening() < 0.015  # the fingers close most of their 8 cm within one action
    start = unwrapped.gripper_position
    env.step(C4.transform_action(np.array([1.0, 0.6, 0.0, -0.4, 0.0], np.float32), GroupElement(1)))
    np.testing.assert_allclose(unwrapped.gripper_position - start, [0, 0.6 * STEP_SIZE, -0.4 * STEP_SIZE], atol=3e-3)
    action[:] = 0
    action[DZ] = 1.0
    for _ in range(5):  # the TCP stays in the workspace
        env.step(action)
    assert unwrapped.gripper_position[2] <= WORKSPACE[2, 1] + 3e-3
    env.close()


def test_holding_bit_when_grasping_a_cube():
    env = _make("symvd/BlockReaching-v0", obs_size=32, max_episode_steps=-1)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    cube = unwrapped.body_position(unwrapped.cube)
    unwrapped.robot.teleport(cube, unwrapped.body_yaw(unwrapped.cube), 0.08)
    unwrapped._yaw = unwrapped.body_yaw(unwrapped.cube)
    assert unwrapped._observation()[1].max() == 0.0
    close = np.array([-1.0, 0, 0, 0, 0], np.float32)
    obs = unwrapped.step(close)[0]
    lift = np.array([-1.0, 0, 0, 1.0, 0], np.float32)
    unwrapped._needs_reset = False  # reaching succeeds at once; keep stepping the physics
    obs = unwrapped.step(lift)[0]
    assert unwrapped.is_holding(unwrapped.cube)
    np.testing.assert_array_equal(obs[1], 1.0)
    assert unwrapped.body_position(unwrapped.cube)[2] > 0.05, "the grasp lifts the cube by friction"
    env.close()


# ------------------------------------------------------------------------------------------- episode limit
def test_episode_limit_kwarg_and_time_limit():
    env = _make("symvd/BlockReaching-v0", obs_size=16, max_episode_steps=3)
    env.reset(seed=0)
    env.unwrapped.park(env.unwrapped.cube)
    flags = [env.step(np.zeros(5, np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]
    env = gym.make("symvd/BlockReaching-v0", obs_size=16, max_steps=2, max_episode_steps=-1)
    env.reset(seed=0)
    env.unwrapped.park(env.unwrapped.cube)
    assert [env.step(np.zeros(5, np.float32))[3] for _ in range(2)] == [False, True]
    direct = type(env.unwrapped)(obs_size=16)
    assert direct._max_steps == 50
    env.close()
    direct.close()


# ---------------------------------------------------------------------------------------------- cameras
def test_front_view_only_when_asked(task_id, monkeypatch):
    env = _make(task_id, obs_size=16, render_mode="rgb_array")
    env.reset(seed=0)
    unwrapped = env.unwrapped
    image = unwrapped.render_front_view()
    assert image.shape == (224, 224, 3) and image.dtype == np.uint8 and image.std() > 10
    np.testing.assert_array_equal(env.render(), image)
    calls = []
    original = pb.getCameraImage

    def counting(*args, **kwargs):
        calls.append(kwargs.get("physicsClientId"))
        return original(*args, **kwargs)

    monkeypatch.setattr(pb, "getCameraImage", counting)
    env.step(unwrapped.planner_action())
    assert calls == [unwrapped.camera.client], "a step renders the heightmap only, never the front view"
    env.close()


def test_obs_size_64(task_id):
    env = _make(task_id, obs_size=64)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2, 64, 64)
    env.close()


def test_subproc_vec_env_planner_teacher():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from sb3_symvd.teachers import PlannerTeacher

    # "module:id" makes gymnasium import sb3_symvd (and so register the ids) inside each worker process
    vec_env = make_vec_env(
        "sb3_symvd:symvd/BlockReaching-v0", n_envs=2, vec_env_cls=SubprocVecEnv, env_kwargs={"obs_size": 32}
    )
    obs = vec_env.reset()
    assert obs.shape == (2, 2, 32, 32)
    actions = PlannerTeacher().act(vec_env, obs)
    assert actions.shape == (2, 5)
    obs, rewards, dones, infos = vec_env.step(actions)
    assert all("is_success" in info for info in infos)
    assert len(vec_env.env_method("render_front_view", indices=[0])[0]) == 224
    assert vec_env.get_attr("instruction")[0] == "Move the gripper to the block."
    vec_env.close()
