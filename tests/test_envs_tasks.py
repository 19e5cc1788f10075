"""Task-specific tests of block stacking, block in bowl, drawer opening and object picking: the procedural assets,
the success conditions on constructed states, and the experts' recovery from disturbed states.

The generic checks (checkers, determinism, symmetry, 20 planner episodes per task) are in ``test_envs.py``; the
100-episode planner check is marked slow.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest

import sb3_symvd  # noqa: F401  (registers the ids)
from sb3_symvd.envs import assets
from sb3_symvd.envs.base import WORKSPACE_CENTRE


@pytest.fixture
def client():
    cid = pb.connect(pb.DIRECT)
    pb.setGravity(0, 0, -9.81, physicsClientId=cid)
    pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid), physicsClientId=cid)
    yield cid
    pb.disconnect(cid)


def _settle(cid: int, seconds: float = 0.5) -> None:
    for _ in range(int(240 * seconds)):
        pb.stepSimulation(physicsClientId=cid)


def _extent(cid: int, body: int, link: int = -1) -> np.ndarray:
    lo, hi = pb.getAABB(body, link, physicsClientId=cid)
    return np.asarray(hi) - np.asarray(lo)


def _cube(cid: int, position) -> int:
    shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.025] * 3, physicsClientId=cid)
    return pb.createMultiBody(0.1, shape, -1, list(position), physicsClientId=cid)


def _hold_still(env) -> np.ndarray:
    """An action that keeps the gripper where it is, open."""
    return env.move_action(env.gripper_position, opening=1.0)


# ---------------------------------------------------------------------------------------------------- assets
def test_drawer_asset(client):
    drawer = assets.load_drawer(client)
    yaw = 0.7
    pb.resetBasePositionAndOrientation(
        drawer, [0.5, 0.1, 0.0], pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=client
    )
    assert pb.getNumJoints(drawer, physicsClientId=client) == 1
    info = pb.getJointInfo(drawer, assets.DRAWER_JOINT, physicsClientId=client)
    assert info[2] == pb.JOINT_PRISMATIC and (info[8], info[9]) == (0.0, assets.DRAWER_TRAVEL)
    pb.resetBasePositionAndOrientation(drawer, [0.5, 0.1, 0.0], [0, 0, 0, 1], physicsClientId=client)
    np.testing.assert_allclose(_extent(client, drawer), assets.CABINET_SIZE, atol=2e-3)  # AABB margin
    # the handle pose follows the body's yaw and the tray's travel
    pb.resetBasePositionAndOrientation(
        drawer, [0.5, 0.1, 0.0], pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=client
    )
    pb.resetJointState(drawer, assets.DRAWER_JOINT, 0.08, physicsClientId=client)
    handle, axis = assets.handle_pose(client, drawer)
    np.testing.assert_allclose(axis, [math.cos(yaw), math.sin(yaw), 0.0], atol=1e-9)
    expected = np.array([0.5, 0.1, 0.0]) + (assets.HANDLE_X + 0.08) * axis + [0, 0, assets.HANDLE_HEIGHT]
    np.testing.assert_allclose(handle, expected, atol=1e-9)
    assert assets.drawer_opening(client, drawer) == pytest.approx(0.08)
    # the tray slides freely under a pull on the bar and stops at its travel
    assets.close_drawer(client, drawer)
    for _ in range(480):
        pb.applyExternalForce(drawer, 0, list(5.0 * axis), list(handle), pb.WORLD_FRAME, physicsClientId=client)
        pb.stepSimulation(physicsClientId=client)
    assert assets.drawer_opening(client, drawer) == pytest.approx(assets.DRAWER_TRAVEL, abs=0.01)


def test_bowl_asset_holds_a_cube_and_can_tip(client):
    bowl = assets.load_bowl(client)
    mass = pb.getDynamicsInfo(bowl, -1, physicsClientId=client)[0]
    assert mass == pytest.approx(assets.BOWL_MASS)
    pb.resetBasePositionAndOrientation(bowl, [0.4, 0.0, assets.BOWL_COM_HEIGHT], [0, 0, 0, 1], physicsClientId=client)
    size = _extent(client, bowl)
    assert 0.215 < size[0] < 0.24 and 0.215 < size[1] < 0.24 and 0.065 < size[2] < 0.085  # AABBs carry margins
    cube = _cube(client, [0.41, 0.01, 0.15])  # dropped 8 cm above the rim, a bit off-centre
    _settle(client, 1.0)
    cube_pos = np.asarray(pb.getBasePositionAndOrientation(cube, physicsClientId=client)[0])
    bowl_pos, bowl_orn = pb.getBasePositionAndOrientation(bowl, physicsClientId=client)
    assert np.linalg.norm(cube_pos[:2] - bowl_pos[:2]) < 0.03 and cube_pos[2] < 0.05
    assert pb.getMatrixFromQuaternion(bowl_orn)[8] > math.cos(math.radians(5)), "the bowl stays upright"
    # a push on the rim tips the (dynamic, light) bowl
    pb.resetBasePositionAndOrientation(cube, [2.0, 0.0, 0.025], [0, 0, 0, 1], physicsClientId=client)
    rim = [bowl_pos[0] + assets.BOWL_RIM_RADIUS, bowl_pos[1], assets.BOWL_HEIGHT]
    for _ in range(30):
        pb.applyExternalForce(bowl, -1, [0, 0, 4.0], rim, pb.WORLD_FRAME, physicsClientId=client)
        pb.stepSimulation(physicsClientId=client)
    tilt = math.acos(pb.getMatrixFromQuaternion(pb.getBasePositionAndOrientation(bowl, physicsClientId=client)[1])[8])
    assert tilt > math.radians(20)


@pytest.mark.parametrize("index", range(len(assets.PICKING_OBJECTS)))
def test_picking_object_rests_and_fits_the_gripper(client, index):
    spec = assets.PICKING_OBJECTS[index]
    body = assets.load_picking_object(client, index)
    start = [0.4, 0.0, spec.rest_height]
    pb.resetBasePositionAndOrientation(body, start, pb.getQuaternionFromEuler([0, 0, 0.3]), physicsClientId=client)
    _settle(client, 0.5)
    position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=client)
    np.testing.assert_allclose(position, start, atol=3e-3, err_msg=f"{spec.name} does not rest where placed")
    assert pb.getMatrixFromQuaternion(orientation)[8] > 0.999, f"{spec.name} tipped over"
    assert 0.02 <= spec.grip_width <= 0.06, "must fit the 8 cm stroke with room to spare"
    lo, hi = (np.asarray(v) for v in pb.getAABB(body, physicsClientId=client))
    rotation = np.asarray(pb.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    grasp = np.asarray(position) + rotation @ np.asarray(spec.grasp_offset)
    assert np.all(grasp > lo) and np.all(grasp < hi), f"{spec.name}'s grasp point lies outside it"
    with pytest.raises(ValueError, match="picking object index"):
        assets.load_picking_object(client, len(assets.PICKING_OBJECTS))


# ---------------------------------------------------------------------------------------- success conditions
def test_stacking_success_needs_release_alignment_and_contact():
    env = gym.make("symvd/BlockStacking-v0", obs_size=16).unwrapped
    env.reset(seed=0)
    top, bottom = env.cubes
    base = env.body_position(bottom)
    env.place_body(top, base + [0.0, 0.0, 0.05], 0.3)
    assert env.step(_hold_still(env))[4]["is_success"]
    env.reset(seed=0)
    base = env.body_position(bottom)
    env.place_body(top, base + [0.02, 0.0, 0.05])
    assert env.step(_hold_still(env))[4]["is_success"], "2 cm off-centre is within 2.5 cm"
    # stacked but still held: not yet a success; it is once the gripper has let go
    env.reset(seed=0)
    stack = env.body_position(bottom) + [0.0, 0.0, 0.05]
    env.place_body(top, stack)
    env.robot.teleport(stack + [0.0, 0.0, 0.012], 0.0, 0.05)
    env._yaw = 0.0
    closed = env.move_action(env.gripper_position, opening=0.0)
    info = env.step(closed)[4]
    assert env.is_holding(top) and not info["is_success"]
    for _ in range(4):
        info = env.step(_hold_still(env))[4]
        if info["is_success"]:
            break
    assert info["is_success"]
    env.reset(seed=0)
    env.place_body(top, env.body_position(bottom) + [0.12, 0.0, 0.0])  # side by side
    assert not env.step(_hold_still(env))[4]["is_success"]
    env.close()


def test_bowl_success_needs_upright_bowl_and_cube_inside():
    env = gym.make("symvd/BlockInBowl-v0", obs_size=16).unwrapped
    env.reset(seed=0)
    bowl = env.body_position(env.bowl)
    env.place_body(env.cube, [bowl[0], bowl[1], 0.034])
    for _ in range(3):
        info = env.step(_hold_still(env))[4]
        if info["is_success"]:
            break
    assert info["is_success"]
    env.reset(seed=0)
    assert not env.step(_hold_still(env))[4]["is_success"]  # cube on the floor
    env.reset(seed=0)
    bowl = env.body_position(env.bowl)
    tilted = pb.getQuaternionFromEuler([math.radians(35), 0, 0])
    pb.resetBasePositionAndOrientation(env.bowl, list(bowl + [0, 0, 0.02]), tilted, physicsClientId=env.client)
    assert env.bowl_tilt() == pytest.approx(math.radians(35), abs=1e-6)
    assert not env._is_success()
    env.close()


def test_drawer_success_threshold():
    env = gym.make("symvd/DrawerOpening-v0", obs_size=16).unwrapped
    env.reset(seed=0)
    assert env.opening() == 0.0
    pb.resetJointState(env.drawer, 0, 0.12, physicsClientId=env.client)
    assert not env.step(_hold_still(env))[4]["is_success"]
    pb.resetJointState(env.drawer, 0, 0.17, physicsClientId=env.client)
    assert env.step(_hold_still(env))[4]["is_success"]
    env.close()


def test_drawer_placement_is_bulletarms():
    """The drawer's centre lies 0.15-0.2 m out along its axis plus up to 0.1 m sideways; its handle faces back toward
    the centre and starts up to 11 cm from the gripper (BulletArm: 2.5-10.9 cm, mean 6.3)."""
    env = gym.make("symvd/DrawerOpening-v0", obs_size=16).unwrapped
    distances = []
    for seed in range(20):
        env.reset(seed=seed)
        position = env.body_position(env.drawer)
        handle, axis = assets.handle_pose(env.client, env.drawer)
        out = position[:2] - WORKSPACE_CENTRE
        along, across = -float(out @ axis[:2]), float(out[0] * axis[1] - out[1] * axis[0])
        assert 0.15 - 1e-9 <= along <= 0.2 + 1e-9 and abs(across) <= 0.1 + 1e-9
        distances.append(np.linalg.norm(handle[:2] - env.gripper_position[:2]))
    assert 0.005 < min(distances) and max(distances) < 0.115 and 0.04 < np.mean(distances) < 0.08
    env.close()


def test_picking_draws_every_object_and_parks_the_rest():
    env = gym.make("symvd/ObjectPicking-v0", obs_size=16).unwrapped
    seen = set()
    for seed in range(40):
        env.reset(seed=seed)
        seen.add(env.item_index)
        assert env.active_objects == [env.item]
        assert not env._is_success()  # resting on the floor is not picked
    assert seen == set(range(len(assets.PICKING_OBJECTS)))
    env.close()


# -------------------------------------------------------------------------------------- reactive experts
def _run_planner(env, max_steps: int = 50) -> bool:
    for _ in range(max_steps):
        _, _, terminated, truncated, info = env.step(env.planner_action())
        if terminated or truncated:
            return bool(info["is_success"])
    return False


def test_stacking_expert_recovers_from_a_dropped_cube():
    env = gym.make("symvd/BlockStacking-v0", obs_size=16).unwrapped
    env.reset(seed=5)
    cube = env.cubes[0]
    for _ in range(30):
        env.step(env.planner_action())
        if env.is_holding(cube) and env.body_position(cube)[2] > 0.06:
            break
    assert env.is_holding(cube)
    # knock the cube out of the hand, back onto the floor elsewhere
    spot = env.sample_positions(np.random.default_rng(0), 1)[0]
    away = spot if np.linalg.norm(spot - env.body_position(env.cubes[1])[:2]) > 0.12 else 2 * WORKSPACE_CENTRE - spot
    env.place_body(cube, [*away, 0.025], 0.5)
    assert _run_planner(env)
    env.close()


def test_drawer_expert_from_a_half_open_drawer_and_a_low_gripper():
    env = gym.make("symvd/DrawerOpening-v0", obs_size=16).unwrapped
    env.reset(seed=3)
    pb.resetJointState(env.drawer, 0, 0.07, physicsClientId=env.client)
    for _ in range(3):  # go low, away from the handle
        env.step(env.move_action([*env.gripper_position[:2], 0.03], opening=1.0))
    assert _run_planner(env)
    env.close()


@pytest.mark.parametrize("task", ["BlockStacking", "BlockInBowl", "DrawerOpening", "ObjectPicking"])
def test_expert_takes_over_after_random_actions(task):
    """The experts are reactive (no phase memory): after 5 random actions they still finish the task."""
    env = gym.make(f"symvd/{task}-v0", obs_size=16).unwrapped
    successes = 0
    for seed in range(10):
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(5):
            env.step(rng.uniform(-1.0, 1.0, 5).astype(np.float32))
        successes += not env._needs_reset and _run_planner(env)
    assert successes >= 8, f"{task}: {successes}/10"
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["BlockStacking", "BlockInBowl", "DrawerOpening", "ObjectPicking"])
def test_planner_100_episodes(task):
    """The acceptance bar of the issue: >= 95% success over 100 episodes."""
    env = gym.make(f"symvd/{task}-v0", obs_size=32)
    successes = 0
    for seed in range(100):
        env.reset(seed=seed)
        successes += _run_planner(env.unwrapped)
    assert successes >= 95, f"{task}: {successes}/100"
    env.close()
