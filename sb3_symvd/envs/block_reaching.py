"""Block reaching: move the gripper onto a single cube."""

from __future__ import annotations

import math

import numpy as np

from sb3_symvd.envs.base import STEP_SIZE, ManipulationEnv

_CUBE_HALF = 0.025


class BlockReachingEnv(ManipulationEnv):
    """One 5 cm cube in the central 0.18 m square, yaw uniform in [-pi/2, pi/2). Success: the TCP is within 0.03 m
    of the cube's centre.

    Expert: open, align the jaw with the cube's faces and move the TCP 2 cm above the cube's centre (the open
    fingers straddle the cube), staying above the cube's top until it is over it.
    """

    task_name = "block_reaching"
    instruction = "Move the gripper to the block."
    success_distance = 0.03

    def _build_scene(self) -> None:
        self.cube = self.add_block()

    def _reset_scene(self, rng: np.random.Generator) -> None:
        (xy,) = self.sample_positions(rng, 1)
        self.place_body(self.cube, [*xy, _CUBE_HALF], rng.uniform(-math.pi / 2, math.pi / 2))

    def _is_success(self) -> bool:
        return bool(np.linalg.norm(self.gripper_position - self.body_position(self.cube)) < self.success_distance)

    def _planner_action(self) -> np.ndarray:
        cube = self.body_position(self.cube)
        target = cube + np.array([0.0, 0.0, 0.02])
        yaw = self.body_yaw(self.cube)
        above = np.array([cube[0], cube[1], max(self.gripper_position[2] - STEP_SIZE, cube[2] + 0.05)])
        if np.linalg.norm(self.gripper_position[:2] - cube[:2]) > 0.01:
            # approach from above so that the open fingers do not knock the cube
            return self.move_action(above, yaw, yaw_period=math.pi / 2)
        return self.move_action(target, yaw, yaw_period=math.pi / 2)
