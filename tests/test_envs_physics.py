"""BulletArm parity and sound physics of the seven tasks: the default settings, contacts that do not interpenetrate,
a holding bit that means a grasp, yaw without a clip, and episodes that replay exactly in quarter-turned scenes.

The default suite runs a few episodes per task; the ``slow`` versions run enough for the 95 % bars of issue 12.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest

import sb3_symvd  # noqa: F401  (registers the ids)
from sb3_symvd.envs import DEFAULT_MAX_EPISODE_STEPS, ENV_IDS, make_env
from sb3_symvd.envs.base import WORKSPACE, rotate_points, wrap_angle
from sb3_symvd.envs.diagnostics import PenetrationMeter, press_and_lift, rotated_replay_agreement
from sb3_symvd.symmetry import C4, DTHETA, GroupElement

#: The interpenetration that "a few millimetres" allows (metres; the deepest measured by benchmarks/env_physics.py
#: over 40 planner and 10 random episodes per task is 5.7 mm).
MAX_PENETRATION = 0.006


@pytest.fixture(params=ENV_IDS)
def task_id(request) -> str:
    return request.param


# -------------------------------------------------------------------------------------------------- settings
def test_defaults_are_bulletarms():
    np.testing.assert_allclose(WORKSPACE, [[0.3, 0.6], [-0.15, 0.15], [0.01, 0.25]])
    assert DEFAULT_MAX_EPISODE_STEPS == 50
    env = gym.make("symvd/BlockPulling-v0", obs_size=16)
    assert env.spec.max_episode_steps == 50
    unwrapped = env.unwrapped
    assert unwrapped.dtheta_scale == pytest.approx(math.pi / 4)
    assert unwrapped.camera.side == pytest.approx(0.45)
    env.reset(seed=0)
    for block in unwrapped.blocks:  # 8 x 8 x 5 cm
        lo, hi = pb.getAABB(block, physicsClientId=unwrapped.client)
        assert sorted(np.round(np.asarray(hi) - lo, 3))[-1] <= 0.08 * math.sqrt(2) + 1e-3
        assert hi[2] - lo[2] == pytest.approx(0.05, abs=1e-3)
    assert type(unwrapped)(obs_size=16)._max_steps == 50
    env.close()


def test_an_object_that_leaves_the_workspace_square_ends_the_episode():
    """BulletArm's bounds (no margin): a cube just outside the square ends the episode, one just inside does not."""
    env = make_env("BlockReaching", obs_size=16).unwrapped
    for x, ends in ((WORKSPACE[0, 1] - 0.005, False), (WORKSPACE[0, 1] + 0.005, True)):
        env.reset(seed=0)
        env.place_body(env.cube, [x, 0.0, 0.025])
        info = env.step(env.move_action(env.gripper_position))[4]
        assert info["invalid_sim"] is ends
    env.close()


# -------------------------------------------------------------------------------------------------- contacts
@pytest.fixture
def penetration():
    """The deepest interpenetration of any two bodies (metres) over the physics steps of the test."""
    with PenetrationMeter() as meter:
        yield meter


def test_contacts_interpenetrate_by_at_most_a_few_mm(task_id, penetration):
    """Fingers, objects and floor stay within MAX_PENETRATION of each other over planner and random episodes."""
    env = gym.make(task_id, obs_size=16)
    for seed, planner in ((0, True), (1, True), (2, False)):
        env.reset(seed=seed)
        env.action_space.seed(seed)
        done = False
        while not done:
            action = env.unwrapped.planner_action() if planner else env.action_space.sample()
            _, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    assert penetration.deepest < MAX_PENETRATION, f"{1000 * penetration.deepest:.1f} mm"
    env.close()


def test_closed_gripper_press_and_lift_does_not_pick(penetration):
    """The holding bit means a grasp: a closed gripper pressed onto the object and lifted does not pick it (the slow
    test checks <= 5 % of 60 episodes)."""
    env = make_env("ObjectPicking", obs_size=16).unwrapped
    wins = sum(press_and_lift(env, seed) for seed in range(10))
    assert wins == 0, f"press-and-lift won {wins}/10 episodes"
    assert penetration.deepest < MAX_PENETRATION, f"pressing sank {1000 * penetration.deepest:.1f} mm in"
    env.close()


def test_holding_bit_needs_the_object_between_the_pads():
    """Closed fingers resting on top of a cube touch it (normals vertical) but do not hold it."""
    env = make_env("BlockReaching", obs_size=16, max_episode_steps=-1).unwrapped
    env.reset(seed=0)
    cube = env.body_position(env.cube)
    env.robot.teleport(cube + [0.0, 0.0, 0.045], env.body_yaw(env.cube), 0.0)
    env._yaw = env.body_yaw(env.cube)
    for _ in range(2):
        env.step(env.move_action(cube + [0.0, 0.0, 0.02], opening=0.0))
    assert env.bodies_touch(env.robot.body, env.cube) and not env.is_holding(env.cube)
    env.close()


@pytest.mark.slow
def test_closed_gripper_press_and_lift_wins_at_most_5_percent():
    env = make_env("ObjectPicking", obs_size=16).unwrapped
    wins = sum(press_and_lift(env, seed) for seed in range(100, 160))
    assert wins <= 3, f"press-and-lift won {wins}/60 episodes"
    env.close()


# ------------------------------------------------------------------------------------------------------- yaw
def test_yaw_turns_are_never_clipped():
    """Ten turns of +pi/4 in a row: the gripper's yaw (modulo pi) follows every one of them."""
    env = make_env("BlockReaching", obs_size=16).unwrapped
    env.reset(seed=0)
    env.park(env.cube)
    action = env.move_action(env.gripper_position)
    action[DTHETA] = 1.0
    expected = 0.0
    for _ in range(10):
        env.step(action)
        expected += math.pi / 4
        yaw = env.scene_state()["gripper_yaw"]
        assert abs(wrap_angle(float(yaw) - expected, math.pi)) < 0.02
    env.close()


# ------------------------------------------------------------------------------------------ the gripper's path
#: A few moves and turns ``[p, dx, dy, dz, dtheta]`` from the start pose, staying inside the workspace.
_MOVES = np.array(
    [[1.0, 1.0, 0.0, -1.0, 1.0], [0.0, -1.0, 1.0, -0.5, -1.0], [-1.0, 0.5, -1.0, 0.5, 0.5], [0.0, -1.0, -1.0, 1.0, 1.0]]
)


def test_arm_path_is_the_straight_tcp_line():
    """Every point of an action's arm path puts the TCP on the straight line to the target, its yaw turned in
    proportion (to 1e-6 m and 1e-5 rad), from whatever posture the arm is in."""
    env = make_env("BlockReaching", obs_size=16).unwrapped
    env.reset(seed=0)
    robot, rng = env.robot, np.random.default_rng(0)
    for _ in range(5):
        start, start_yaw = robot.target_tcp_pose()
        target = np.clip(start + rng.uniform(-0.05, 0.05, 3), WORKSPACE[:, 0], WORKSPACE[:, 1])
        turn = rng.uniform(-math.pi / 4, math.pi / 4)
        _, path = robot.plan_arm(target, start_yaw + turn)
        for s in np.linspace(0.05, 1.0, 20):
            robot.drive_arm(path(s))
            position, yaw = robot.target_tcp_pose()
            np.testing.assert_allclose(position, start + (target - start) * s, atol=1e-6)
            assert abs(math.remainder(yaw - start_yaw - turn * s, 2 * math.pi)) < 1e-5
    env.close()


def _tcp_path(monkeypatch, quarter_turns: int) -> np.ndarray:
    """The TCP ``(n, 3)`` at every physics step of ``_MOVES`` turned by ``R_g`` in the turned scene, turned back."""
    env = make_env("BlockReaching", obs_size=16, init_rotation=quarter_turns).unwrapped
    env.reset(seed=0)
    env.park(env.cube)
    tcps, step = [], pb.stepSimulation

    def recorded(*args, **kwargs):
        step(*args, **kwargs)
        tcps.append(env.gripper_position)

    monkeypatch.setattr(pb, "stepSimulation", recorded)
    for action in _MOVES:
        env.step(C4.transform_action(action, GroupElement(quarter_turns)))
    monkeypatch.undo()
    env.close()
    return rotate_points(np.array(tcps), -quarter_turns)


def test_the_gripper_sweeps_the_turned_path_in_a_turned_scene(monkeypatch):
    """The TCP measured at every physics step of a few moves and turns follows, in the k-turned scene driven by
    R_g(a) (another arm posture), the turned path to 0.2 mm (measured: 0.08-0.11 mm; the joint-space ramp between the
    end points used before: 2.7-3.5 mm here, up to 9 mm mid-move in planner episodes, where it made pushed blocks land
    millimetres apart)."""
    path = _tcp_path(monkeypatch, 0)
    for k in (1, 2, 3):
        deviation = np.abs(_tcp_path(monkeypatch, k) - path).max()
        assert deviation < 2e-4, f"k={k}: the turned path is {1000 * deviation:.2f} mm off"


# ------------------------------------------------------------------------------------------- rotated replay
def test_rotated_replay_gives_the_same_outcome(task_id):
    """Planner episodes replayed with R_g(a) in the k-rotated initial scene end the same way, for k = 1, 2, 3: at
    least 8 of the 9 replays of 3 episodes here (a replay whose success comes a step later than the original's, a
    block a millimetre short, counts as a disagreement: block pulling's seed 0 at k = 2); the slow test checks
    >= 95 % per k over 40 episodes."""
    result = rotated_replay_agreement(task_id, range(3), obs_size=16)
    assert sum(result["agreement"].values()) * 3 >= 8, result


@pytest.mark.slow
def test_rotated_replay_gives_the_same_outcome_in_95_percent(task_id):
    result = rotated_replay_agreement(task_id, range(100, 140), obs_size=16)
    assert min(result["agreement"].values()) >= 0.95, result
