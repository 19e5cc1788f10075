"""Block in bowl: put a cube into a bowl."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from sb3_symvd.envs.assets import BOWL_BASE_THICKNESS, BOWL_COM_HEIGHT, BOWL_HEIGHT, load_bowl
from sb3_symvd.envs.base import ManipulationEnv
from sb3_symvd.envs.block_stacking import GRASP_LIFT
from sb3_symvd.envs.grasping import carry_action, closing_yaw, forget_contacts, grasp_action

_CUBE = 0.05
#: The bowl counts as upright while its axis is within this angle of +z.
MAX_TILT = math.radians(20.0)
#: Carry the cube with its bottom this far above the bowl's rim.
RIM_CLEARANCE = 0.02


class BlockInBowlEnv(ManipulationEnv):
    """A 5 cm cube and the procedural bowl (22 cm across, 6.9 cm tall, 0.1 kg, dynamic), yaws uniform: the bowl's
    centre in the central 0.13 m square, the cube anywhere in the workspace square shrunk by 3 cm, at least 0.17 m
    from it.

    Success (BulletArm's; no release needed): the bowl is upright (tilt < 20 degrees) and the cube touches it with
    centres within 3 cm in the plane.

    Expert: grasp the cube from 10 cm above (fingers closing side-on to the bowl), lift, carry it over the bowl's
    centre (object-centred) and lower it onto the bowl's base.
    """

    task_name = "block_in_bowl"
    instruction = "Pick up the block and put it in the bowl."
    min_object_distance = 0.17
    bowl_padding = 0.085
    cube_padding = 0.03
    xy_tolerance = 0.03

    def _build_scene(self) -> None:
        self.cube = self.add_block()
        self.bowl = self.add_body(load_bowl)

    def _reset_scene(self, rng: np.random.Generator) -> None:
        forget_contacts(self, [self.cube, self.bowl])
        (bowl_xy,) = self.sample_positions(rng, 1, padding=self.bowl_padding)
        cube_xy = bowl_xy
        while np.linalg.norm(cube_xy - bowl_xy) < self.min_object_distance:
            (cube_xy,) = self.sample_positions(rng, 1, padding=self.cube_padding)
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
        return self._cube_in_bowl()

    def _planner_action(self) -> np.ndarray:
        cube, bowl = self.body_position(self.cube), self.body_position(self.bowl)
        if self.is_holding(self.cube):
            floor = bowl[2] - BOWL_COM_HEIGHT  # the bottom of the bowl's base
            inside = np.array([bowl[0], bowl[1], floor + BOWL_BASE_THICKNESS + _CUBE / 2])
            return carry_action(self, cube, inside, clearance=floor + BOWL_HEIGHT + _CUBE / 2 + RIM_CLEARANCE)
        # close across the pair of faces side-on to the bowl, so that the open fingers stay clear of its rim
        to_bowl = math.atan2(bowl[1] - cube[1], bowl[0] - cube[0])
        faces = (self.body_yaw(self.cube), self.body_yaw(self.cube) + math.pi / 2)
        across = max(faces, key=lambda direction: abs(math.sin(direction - to_bowl)))
        yaw = closing_yaw(across, self.gripper_yaw)
        return grasp_action(self, cube + np.array([0.0, 0.0, GRASP_LIFT]), yaw, _CUBE)
