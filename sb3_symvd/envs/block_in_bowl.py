"""Block in bowl: put a cube into a bowl."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from sb3_symvd.envs.assets import BOWL_COM_HEIGHT, BOWL_HEIGHT, load_bowl
from sb3_symvd.envs.base import ManipulationEnv
from sb3_symvd.envs.block_stacking import GRASP_LIFT
from sb3_symvd.envs.grasping import (
    SETTLED_SPEED,
    carry_action,
    closing_yaw,
    forget_contacts,
    grasp_action,
    object_speed,
)

_CUBE = 0.05
#: The bowl counts as upright while its axis is within this angle of +z.
MAX_TILT = math.radians(20.0)
#: Release the cube with its centre this high above the bowl's rim.
RELEASE_HEIGHT = 0.05


class BlockInBowlEnv(ManipulationEnv):
    """A 5 cm cube and the procedural bowl (17 cm across, 7 cm tall, 0.1 kg, dynamic), 0.17 m apart, yaws uniform.

    Success: the bowl is upright (tilt < 20 degrees), the cube touches it with centres within 3 cm in the plane, the
    gripper has let go of the cube and it has settled (speed below 0.05 m/s).

    Expert: grasp the cube from 10 cm above, lift, carry it over the bowl's centre (object-centred) and open with the
    cube 5 cm above the rim.
    """

    task_name = "block_in_bowl"
    instruction = "Pick up the block and put it in the bowl."
    min_object_distance = 0.17
    xy_tolerance = 0.03

    def _build_scene(self) -> None:
        self.cube = self.add_block()
        self.bowl = self.add_body(load_bowl)

    def _reset_scene(self, rng: np.random.Generator) -> None:
        forget_contacts(self, [self.cube, self.bowl])
        cube_xy, bowl_xy = self.sample_positions(rng, 2)
        self.place_body(self.cube, [*cube_xy, _CUBE / 2], rng.uniform(0.0, 2 * math.pi))
        self.place_body(self.bowl, [*bowl_xy, BOWL_COM_HEIGHT], rng.uniform(0.0, 2 * math.pi))

    def bowl_tilt(self) -> float:
        """Angle between the bowl's axis and +z (radians)."""
        orientation = self.body_pose(self.bowl)[1]
        axis_z = pb.getMatrixFromQuaternion(orientation)[8]
        return math.acos(float(np.clip(axis_z, -1.0, 1.0)))

    def _cube_in_bowl(self) -> bool:
        cube, bowl = self.body_position(self.cube), self.body_position(self.bowl)
        return bool(
            self.bowl_tilt() < MAX_TILT
            and np.linalg.norm(cube[:2] - bowl[:2]) < self.xy_tolerance
            and self.bodies_touch(self.cube, self.bowl)
        )

    def _is_success(self) -> bool:
        return (
            self._cube_in_bowl()
            and not self.bodies_touch(self.robot.body, self.cube)
            and object_speed(self, self.cube) < SETTLED_SPEED
        )

    def _planner_action(self) -> np.ndarray:
        cube, bowl = self.body_position(self.cube), self.body_position(self.bowl)
        if self._cube_in_bowl() and not self.is_holding(self.cube):
            # dropped in: open fully and back off upward
            return self.move_action(self.gripper_position + [0.0, 0.0, 0.05], opening=1.0)
        if self.is_holding(self.cube):
            rim = bowl[2] - BOWL_COM_HEIGHT + BOWL_HEIGHT
            drop = np.array([bowl[0], bowl[1], rim + RELEASE_HEIGHT])
            offset = drop - cube
            if np.linalg.norm(offset[:2]) < 0.01 and abs(offset[2]) < 0.015:
                return self.move_action(self.gripper_position, opening=1.0)
            return carry_action(self, cube, drop, clearance=drop[2])
        yaw = closing_yaw(self.body_yaw(self.cube), self.gripper_yaw, period=math.pi / 2)
        return grasp_action(self, cube + np.array([0.0, 0.0, GRASP_LIFT]), yaw, _CUBE)
