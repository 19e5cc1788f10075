"""``distill="orbit"``: the orbit target ``a_bar(s) = mean_g R_g^-1 a_T(L_g s)`` (its math in ``symmetry.py``), the
labels SymVDSAC stores with it, and the clear error for teachers that cannot be queried on ``L_g s``."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_symvd import SymVDSAC
from sb3_symvd.symmetry import DX, DY, SymmetryGroup
from sb3_symvd.teachers import PlannerTeacher, PolicyTeacher, VLATeacher
from tests.toy_env import ToyReachGraspEnv

SIDE = 16
GROUPS = [SymmetryGroup(4), SymmetryGroup(4, reflections=True)]
TINY = dict(n_hidden=8, encoder="reference")  # exact at 16x16


def equivariant_teacher(obs: np.ndarray) -> np.ndarray:
    """An exactly C4/D4-equivariant teacher of ``(B, 2, S, S)`` images: move towards the centroid of channel 0 (rows
    world +x, columns world +y), gripper and ``dz`` from the mean of channel 1, no yaw."""
    obs = np.asarray(obs, dtype=np.float64)
    centres = np.arange(obs.shape[-1]) - (obs.shape[-1] - 1) / 2
    weights = obs[:, 0] / obs[:, 0].sum(axis=(1, 2), keepdims=True)
    x = (weights * centres[None, :, None]).sum(axis=(1, 2))
    y = (weights * centres[None, None, :]).sum(axis=(1, 2))
    height = obs[:, 1].mean(axis=(1, 2))
    return np.stack([np.tanh(height), np.tanh(x), np.tanh(y), -height, np.zeros_like(height)], axis=1)


def generic_teacher(obs: np.ndarray) -> np.ndarray:
    """A fixed random linear map of the image, squashed: no symmetry at all."""
    obs = np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)
    weights = np.random.default_rng(0).normal(size=(obs.shape[1], 5)) / np.sqrt(obs.shape[1])
    return np.tanh(obs @ weights)


def orbit_target(group: SymmetryGroup, teacher, obs: np.ndarray) -> np.ndarray:
    """``a_bar(obs)`` for ``(B, 2, S, S)`` observations with one batched teacher call, as the algorithm labels."""
    orbit = group.orbit_observations(th.as_tensor(obs)).numpy()
    actions = teacher(orbit.reshape(-1, *obs.shape[1:])).reshape(group.order, len(obs), -1)
    return group.orbit_average(actions)


def random_images(batch: int = 3) -> np.ndarray:
    return np.random.default_rng(1).uniform(0.05, 1.0, size=(batch, 2, SIDE, SIDE))


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
@pytest.mark.parametrize("teacher", [generic_teacher, equivariant_teacher])
def test_orbit_target_is_equivariant(group, teacher):
    obs = random_images()
    target = orbit_target(group, teacher, obs)
    for g in group.elements:
        moved = group.transform_image(th.as_tensor(obs), g).numpy()
        np.testing.assert_allclose(orbit_target(group, teacher, moved), group.transform_action(target, g), atol=1e-6)


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
def test_orbit_target_of_an_equivariant_teacher_is_its_action(group):
    obs = random_images()
    np.testing.assert_allclose(orbit_target(group, equivariant_teacher, obs), equivariant_teacher(obs), atol=1e-6)
    assert not np.allclose(orbit_target(group, generic_teacher, obs), generic_teacher(obs), atol=1e-3)


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
def test_orbit_target_removes_a_world_frame_planar_bias(group):
    bias = np.zeros(5)
    bias[[DX, DY]] = (0.4, -0.3)

    def biased_teacher(obs: np.ndarray) -> np.ndarray:
        return equivariant_teacher(obs) + bias

    obs = random_images()
    np.testing.assert_allclose(orbit_target(group, biased_teacher, obs), equivariant_teacher(obs), atol=1e-6)


def test_orbit_average_checks_its_shape():
    with pytest.raises(ValueError, match=r"\(4, batch, 5\)"):
        SymmetryGroup(4).orbit_average(np.zeros((3, 2, 5)))


class CountingPolicy:
    """A callable teacher policy that records every batch it is asked about."""

    def __init__(self, fn):
        self.fn, self.batches = fn, []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.batches.append(np.array(obs))
        return self.fn(obs)


def biased_teacher(obs: np.ndarray) -> np.ndarray:
    """The equivariant teacher with a constant world-frame planar bias, clipped to the action box."""
    actions = equivariant_teacher(obs)
    actions[:, [DX, DY]] += (0.5, 0.2)
    return np.clip(actions, -1.0, 1.0)


def toy_vec_env(n_envs: int = 2) -> DummyVecEnv:
    env = DummyVecEnv([lambda: ToyReachGraspEnv(size=SIDE, max_steps=4) for _ in range(n_envs)])
    env.seed(0)
    return env


def orbit_model(teacher, distill: str = "orbit", **kwargs) -> SymVDSAC:
    return SymVDSAC(
        "EquiCnnPolicy",
        toy_vec_env(),
        teacher=teacher,
        distill=distill,
        n_demo_episodes=1,
        batch_size=8,
        buffer_size=200,
        policy_kwargs=dict(TINY),
        seed=0,
        **kwargs,
    )


def test_learn_stores_the_orbit_average_from_one_batched_call_per_step():
    policy = CountingPolicy(biased_teacher)
    model = orbit_model(PolicyTeacher(policy))
    model.learn(6)
    group, n_envs, buffer = model.policy.symmetry_group, model.n_envs, model.replay_buffer
    assert model._mask.tolist() == [1.0] * 5
    assert len(policy.batches) == buffer.pos  # one call per stored step (demonstrations and student steps)
    assert buffer.is_demo[: buffer.pos].any() and not buffer.is_demo[: buffer.pos].all()
    for row, batch in enumerate(policy.batches):
        assert batch.shape == (group.order * n_envs, 2, SIDE, SIDE)
        states = batch[:n_envs]  # the identity element's rows: the states the envs are in
        expected = np.mean(  # R_g^-1 a_T(L_g s), one element at a time
            [
                biased_teacher(group.transform_image(th.as_tensor(states), g).numpy())
                @ np.linalg.inv(group.action_matrix(g)).T
                for g in group.elements
            ],
            axis=0,
        )
        np.testing.assert_allclose(buffer.teacher_actions[row], np.clip(expected, -1, 1), atol=1e-6)
        raw = biased_teacher(states)
        assert not np.allclose(buffer.teacher_actions[row], raw, atol=1e-3)  # the bias is gone from the label
        if buffer.is_demo[row].all():  # demonstrations execute the teacher's own action
            np.testing.assert_allclose(buffer.actions[row], raw, atol=1e-6)


def test_orbit_planar_averages_the_planar_move_and_keeps_the_teachers_own_invariant_components():
    policy = CountingPolicy(generic_teacher)  # no symmetry: its own p, dz, dtheta differ from their orbit average
    model = orbit_model(PolicyTeacher(policy), distill="orbit_planar")
    model.learn(3)
    group, n_envs, buffer = model.policy.symmetry_group, model.n_envs, model.replay_buffer
    assert model._mask.tolist() == [1.0] * 5
    planar, invariant = [DX, DY], np.flatnonzero(group.invariant_mask())
    for row, batch in enumerate(policy.batches):
        states = batch[:n_envs]
        own, target = generic_teacher(states), np.clip(orbit_target(group, generic_teacher, states), -1, 1)
        assert not np.allclose(own[:, invariant], target[:, invariant], atol=1e-3)
        np.testing.assert_allclose(buffer.teacher_actions[row][:, invariant], own[:, invariant], atol=1e-6)
        np.testing.assert_allclose(buffer.teacher_actions[row][:, planar], target[:, planar], atol=1e-6)


def test_an_sb3_model_teaches_with_orbit_labels():
    sb3_teacher = SAC("MlpPolicy", toy_vec_env(), policy_kwargs=dict(net_arch=[8]), buffer_size=1, seed=0)
    teacher = PolicyTeacher(sb3_teacher)
    states = np.random.default_rng(2).uniform(size=(3, 2, SIDE, SIDE)).astype(np.float32)
    np.testing.assert_array_equal(
        teacher.act_on_observations(states), sb3_teacher.predict(states, deterministic=True)[0]
    )
    model = orbit_model(teacher)
    model.learn(2)
    assert np.isfinite(model.replay_buffer.teacher_actions[: model.replay_buffer.pos]).all()


@pytest.mark.parametrize(
    ("teacher", "reason"),
    [(PlannerTeacher(), "privileged state"), (VLATeacher(backend=None), "front-view image")],
    ids=["planner", "vla"],
)
def test_teachers_that_read_the_env_are_refused(teacher, reason):
    for distill in ("orbit", "orbit_planar"):
        with pytest.raises(ValueError, match=f"distill='{distill}' queries the teacher .*{reason}"):
            orbit_model(teacher, distill=distill)
    with pytest.raises(NotImplementedError, match=reason):
        teacher.act_on_observations(np.zeros((1, 2, SIDE, SIDE), dtype=np.float32))


def test_orbit_needs_a_symmetry_group():
    with pytest.raises(ValueError, match="symmetry_group"):
        SymVDSAC("MlpPolicy", toy_vec_env(), teacher=PolicyTeacher(equivariant_teacher), distill="orbit")
