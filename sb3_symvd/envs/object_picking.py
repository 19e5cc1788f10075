"""Object picking: grasp one of a set of small household-like shapes and lift it."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from sb3_symvd.envs.assets import PICKING_OBJECTS, load_picking_object
from sb3_symvd.envs.base import ManipulationEnv
from sb3_symvd.envs.grasping import closing_yaw, forget_contacts, grasp_action


class ObjectPickingEnv(ManipulationEnv):
    """One object drawn uniformly from :data:`sb3_symvd.envs.assets.PICKING_OBJECTS` (box, cylinder, capsule,
    sphere, L, T, dumbbell; 3-13 cm, 0.1 kg), placed uniformly in the central 0.228 m square with a uniform yaw; the
    others are parked.

    Success (BulletArm's): the gripper holds the object (:meth:`ManipulationEnv.is_holding`) and the TCP is more
    than 0.08 m above the floor.

    Expert: open, jaw across the object's narrow side at its grasp point, from 10 cm above; down, close, lift.
    """

    task_name = "object_picking"
    instruction = "Pick up the object."
    lift_height = 0.08
    edge_padding = 0.036

    def _build_scene(self) -> None:
        self.items = [
            self.add_body(lambda client, i=i: load_picking_object(client, i)) for i in range(len(PICKING_OBJECTS))
        ]
        self.item_index = 0

    def _reset_scene(self, rng: np.random.Generator) -> None:
        forget_contacts(self, self.items)
        self.item_index = int(rng.integers(len(PICKING_OBJECTS)))
        (xy,) = self.sample_positions(rng, 1)
        yaw = rng.uniform(0.0, 2 * math.pi)
        for i, body in enumerate(self.items):
            # Parked items are taken out of collision detection (their resting contacts with the floor would
            # double the physics time); they fall freely out of sight and are ignored until the next reset.
            group, mask = (1, -1) if i == self.item_index else (0, 0)  # pybullet's defaults for a dynamic body
            pb.setCollisionFilterGroupMask(body, -1, group, mask, physicsClientId=self.client)
            if i != self.item_index:
                self.park(body)
        self.place_body(self.item, [*xy, PICKING_OBJECTS[self.item_index].rest_height], yaw)

    @property
    def item(self) -> int:
        """Body id of this episode's object."""
        return self.items[self.item_index]

    def _is_success(self) -> bool:
        return self.is_holding(self.item) and self.gripper_position[2] > self.lift_height

    def _planner_action(self) -> np.ndarray:
        if self.is_holding(self.item):
            return self.move_action(self.gripper_position + [0.0, 0.0, 0.05], opening=0.0)
        spec = PICKING_OBJECTS[self.item_index]
        position, orientation = self.body_pose(self.item)
        rotation = np.asarray(pb.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        grasp = position + rotation @ np.asarray(spec.grasp_offset)
        yaw = closing_yaw(self.body_yaw(self.item) + spec.grasp_yaw, self.gripper_yaw)
        return grasp_action(self, grasp, yaw, spec.grip_width)
