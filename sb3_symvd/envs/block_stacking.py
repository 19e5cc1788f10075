"""Block stacking: put one cube on top of the other."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from sb3_symvd.envs.base import ManipulationEnv
from sb3_symvd.envs.grasping import carry_action, closing_yaw, forget_contacts, grasp_action
from sb3_symvd.envs.robot import MAX_OPENING

_CUBE = 0.05
#: Grasp the cube this far above its centre (keeps the palm off its top face).
GRASP_LIFT = 0.012


class BlockStackingEnv(ManipulationEnv):
    """Two 5 cm cubes (0.1 kg) in the central 0.18 m square, at least 0.12 m apart, yaws uniform.

    Success (BulletArm's rule): the gripper does not hold a cube that rests on the other one - touching it, centres
    within 2.5 cm in the plane, at least 4 cm higher - and still does after ``settle_substeps`` more physics steps.

    Expert: grasp cube 0 from 10 cm above (jaw aligned with its faces), lift it until its bottom is 5 cm above
    cube 1's top, carry it over cube 1, lower it until it almost touches (3 mm), open, back off upward. Placement is
    object-centred (the held cube, not the TCP, is steered onto the target) so that a cube held off-centre still
    lands square.
    """

    task_name = "block_stacking"
    instruction = "Pick up one block and stack it on top of the other block."
    xy_tolerance = 0.025
    settle_substeps = 100

    def _build_scene(self) -> None:
        self.cubes = (self.add_block(color=(0.9, 0.3, 0.2, 1.0)), self.add_block(color=(0.2, 0.5, 0.9, 1.0)))

    def _reset_scene(self, rng: np.random.Generator) -> None:
        forget_contacts(self, list(self.cubes))
        for cube, xy in zip(self.cubes, self.sample_positions(rng, 2)):
            self.place_body(cube, [*xy, _CUBE / 2], rng.uniform(0.0, 2 * math.pi))

    def _stacked(self, top: int, bottom: int) -> bool:
        """``top`` rests on ``bottom`` (touching, aligned in the plane, higher)."""
        pt, pb_ = self.body_position(top), self.body_position(bottom)
        return bool(
            pt[2] > pb_[2] + 0.8 * _CUBE
            and np.linalg.norm(pt[:2] - pb_[:2]) < self.xy_tolerance
            and self.bodies_touch(top, bottom)
        )

    def _is_success(self) -> bool:
        for top, bottom in (self.cubes, self.cubes[::-1]):
            if self._stacked(top, bottom) and not self.is_holding(top):
                for _ in range(self.settle_substeps):
                    pb.stepSimulation(physicsClientId=self.client)
                return self._stacked(top, bottom)
        return False

    def _planner_action(self) -> np.ndarray:
        cube, base = self.cubes
        cube_pos, base_pos = self.body_position(cube), self.body_position(base)
        if self._stacked(cube, base) and not self.is_holding(cube):
            # released on the stack: finish opening in place, then back off upward
            if self.robot.opening() < 0.9 * MAX_OPENING:
                return self.move_action(self.gripper_position, opening=1.0)
            return self.move_action(self.gripper_position + [0.0, 0.0, 0.05], opening=1.0)
        if self.is_holding(cube):
            place = base_pos + np.array([0.0, 0.0, _CUBE + 0.003])
            offset = place - cube_pos
            if np.linalg.norm(offset[:2]) < 0.006 and abs(offset[2]) < 0.006:
                return self.move_action(self.gripper_position, opening=1.0)
            return carry_action(self, cube_pos, place, clearance=base_pos[2] + _CUBE + 0.05)
        yaw = closing_yaw(self.body_yaw(cube), self.gripper_yaw, period=math.pi / 2)
        return grasp_action(self, cube_pos + np.array([0.0, 0.0, GRASP_LIFT]), yaw, _CUBE)
