"""The ``ActionLayout`` reaches the teachers and augmentations: nothing assumes ``[p, dx, dy, dz, dtheta]``.

Every check uses a permuted layout ``[dz, dtheta, p, dy, dx]`` (planar pair at (4, 3), yaw at 1) on a tiny env
that declares it, so a hard-coded BulletArm index would touch the wrong component.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_symvd.drqfd.augment import random_rotation
from sb3_symvd.symmetry import BULLETARM_LAYOUT, ActionLayout, action_layout_of
from sb3_symvd.teachers import ImperfectTeacher, Teacher, VLAActionMapping, make_teacher

PERMUTED = ActionLayout(names=("dz", "dtheta", "p", "dy", "dx"), planar=(4, 3), yaw=1)


class PermutedLayoutEnv(gym.Env):
    """A one-step env whose actions follow :data:`PERMUTED`."""

    action_layout = PERMUTED
    observation_space = spaces.Box(0.0, 1.0, (1, 4, 4), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (5,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros((1, 4, 4), np.float32), {}

    def step(self, action):
        return np.zeros((1, 4, 4), np.float32), 0.0, True, False, {}


class ConstantTeacher(Teacher):
    name = "constant"

    def act(self, env, observations):
        return np.tile(np.array([0.1, 0.2, 0.3, 0.0, 0.5], np.float32), (env.num_envs, 1))


def test_action_layout_of_reads_the_env_and_defaults_to_bulletarm():
    vec_env = DummyVecEnv([PermutedLayoutEnv])
    assert action_layout_of(vec_env) == PERMUTED
    assert action_layout_of(gym.wrappers.TimeLimit(PermutedLayoutEnv(), 3)) == PERMUTED
    assert action_layout_of(DummyVecEnv([lambda: gym.make("Pendulum-v1")])) == BULLETARM_LAYOUT
    assert ActionLayout.from_dict(PERMUTED.to_dict()) == PERMUTED


def test_imperfect_teacher_biases_the_env_layouts_planar_pair():
    vec_env = DummyVecEnv([PermutedLayoutEnv])
    vec_env.reset()
    teacher = ImperfectTeacher(base=ConstantTeacher(), bias=[0.25, -0.5])
    biased = teacher.act(vec_env, None)[0]
    # (dx, dy) sit at (4, 3): dx = 0.5 + 0.25, dy = 0.0 - 0.5; every other component untouched
    np.testing.assert_allclose(biased, [0.1, 0.2, 0.3, -0.5, 0.75], atol=1e-6)


def test_imperfect_teacher_spec_keeps_an_explicit_layout():
    teacher = ImperfectTeacher(bias=[0.1, 0.0], layout=PERMUTED)
    rebuilt = make_teacher(teacher.spec())
    assert rebuilt.layout == PERMUTED and rebuilt.spec() == teacher.spec()
    assert "layout" not in ImperfectTeacher().spec()  # default: the env's own layout


def test_vla_mapping_writes_each_component_where_the_layout_says():
    mapping = VLAActionMapping(layout=PERMUTED)
    # VLA [x, y, z, roll, pitch, yaw, gripper]: 1 cm x, -2 cm y, 3 cm z, yaw pi/16, gripper open
    env_action = mapping.to_env(np.array([0.01, -0.02, 0.03, 0.0, 0.0, np.pi / 16, 1.0]))
    # [dz, dtheta, p, dy, dx]; dtheta: pi/16 of the default pi/4 yaw step
    np.testing.assert_allclose(env_action, [0.6, 0.25, 1.0, -0.4, 0.2], atol=1e-6)
    np.testing.assert_allclose(mapping.to_env(mapping.to_vla(env_action)), env_action, atol=1e-6)
    assert VLAActionMapping(**mapping.to_dict()) == mapping


def test_random_rotation_turns_the_layouts_planar_pair():
    action = th.tensor([[0.1, 0.2, 0.3, 0.0, 0.5]])  # dx = 0.5, dy = 0
    images = (th.zeros(1, 1, 4, 4),)
    th.manual_seed(0)
    for _ in range(100):  # draw until the sample gets the +90 degree turn: (dx, dy) = (0.5, 0) -> (0, 0.5)
        _, (turned,) = random_rotation(images, (action,), n_angles=4, layout=PERMUTED)
        if th.allclose(turned[0, [4, 3]], th.tensor([0.0, 0.5]), atol=1e-6):
            break
    else:
        raise AssertionError("no draw turned the layout's planar pair by +90 degrees")
    np.testing.assert_allclose(turned[0, [0, 1, 2]], [0.1, 0.2, 0.3])
