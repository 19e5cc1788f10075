"""A tiny, fast, exactly C4-symmetric image task for tests: move the gripper onto the block, lower it, close it.

World: a square workspace ``[-1, 1]^2`` (a C4-invariant set), a block at ``b`` (uniform direction, distance in
``block_distance`` from the centre) and a gripper at ``(g, z)``, starting at the centre, ``z = Z_START``.
Observation ``Box(0, 1, (2, S, S), float32)``, gripper-centred like BulletArm's eye-in-hand view:
channel 0 draws the block as a Gaussian blob at its offset ``b - g`` (rows follow world +x, columns world +y, pixel
centres symmetric about the image centre, so rotating the scene by 90 degrees is exactly ``torch.rot90(obs, 1)``);
channel 1 is the gripper height ``z`` everywhere. Action ``[p, dx, dy, dz, dtheta]`` in [-1, 1]: the gripper moves by
``STEP * (dx, dy, dz)``; ``p < 0`` closes it; ``dtheta`` does nothing. Sparse reward 1 (and the episode ends) when
the gripper is closed within ``REACH`` of the block at ``z <= Z_GRASP``; at most ``max_steps`` steps.

``planner_action()`` is the exact expert; :class:`BiasedTeacher` adds a fixed world-direction bias to its planar
part (a symmetry-breaking teacher, mean reward ~0.4) and keeps the invariant part exact.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_symvd.symmetry import DX, DY, DZ, GRIPPER
from sb3_symvd.teachers.base import Teacher

STEP = 0.25
REACH = 0.2
Z_GRASP = 0.3
Z_START = 0.75  # two steps down to Z_GRASP
VIEW = 2.0  # half-width of the gripper-centred view, world units


class ToyReachGraspEnv(gym.Env):
    """See the module docstring. ``size`` is the image side (16 or 32 keep the equivariant encoder exact)."""

    metadata = {"render_modes": []}

    def __init__(self, size: int = 16, max_steps: int = 8, block_distance: tuple[float, float] = (0.25, 0.5)):
        self.size, self.max_steps, self.block_distance = size, max_steps, block_distance
        self.observation_space = spaces.Box(0.0, 1.0, (2, size, size), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
        self.reward_range = (0.0, 1.0)  # per step; the episode return is at most 1 (it ends on success)
        centres = (np.arange(size) - (size - 1) / 2) * (2 * VIEW / size)
        self._px, self._py = np.meshgrid(centres, centres, indexing="ij")  # rows +x, columns +y
        self.block = np.zeros(2)
        self.gripper = np.zeros(2)
        self.z = Z_START
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.gripper, self.z, self.steps = np.zeros(2), Z_START, 0
        angle = self.np_random.uniform(0, 2 * np.pi)
        self.block = self.np_random.uniform(*self.block_distance) * np.array([np.cos(angle), np.sin(angle)])
        return self._obs(), {}

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.gripper = np.clip(self.gripper + STEP * action[[DX, DY]], -1.0, 1.0)
        self.z = float(np.clip(self.z + STEP * action[DZ], 0.0, 1.0))
        self.steps += 1
        success = action[GRIPPER] < 0 and np.linalg.norm(self.block - self.gripper) < REACH and self.z <= Z_GRASP + 1e-9
        truncated = self.steps >= self.max_steps and not success
        return self._obs(), float(success), bool(success), bool(truncated), {"is_success": bool(success)}

    def _obs(self) -> np.ndarray:
        rel = self.block - self.gripper
        blob = np.exp(-((self._px - rel[0]) ** 2 + (self._py - rel[1]) ** 2) / (2 * (2 * VIEW / self.size) ** 2))
        height = np.full_like(blob, self.z)
        return np.stack([blob, height]).astype(np.float32)

    def planner_action(self) -> np.ndarray:
        """The exact expert: move onto the block, lower while close, close the gripper once there and low."""
        rel = self.block - self.gripper
        planar = np.clip(rel / STEP, -1.0, 1.0)
        near = np.linalg.norm(rel) < REACH
        after_move = np.linalg.norm(rel - STEP * planar) < REACH
        dz = -1.0 if after_move or near else 0.0
        grasp = near and self.z <= Z_GRASP + 1e-9
        return np.array([-1.0 if grasp else 1.0, planar[0], planar[1], dz, 0.0], dtype=np.float32)


class BiasedTeacher(Teacher):
    """The expert with ``bias`` (world frame) added to its planar action, clipped to [-1, 1]."""

    name = "biased-planner"

    def __init__(self, bias: tuple[float, float] = (0.8, 0.0)):
        self.bias = np.asarray(bias, dtype=np.float32)

    def act(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        actions = np.stack(env.env_method("planner_action")).astype(np.float32)
        actions[:, [DX, DY]] = np.clip(actions[:, [DX, DY]] + self.bias, -1.0, 1.0)
        return actions
