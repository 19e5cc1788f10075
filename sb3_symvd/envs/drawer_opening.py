"""Drawer opening: pull the drawer's tray out by its handle."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from sb3_symvd.envs.assets import DRAWER_JOINT, drawer_opening, handle_pose, load_drawer
from sb3_symvd.envs.base import WORKSPACE_CENTRE, ManipulationEnv
from sb3_symvd.envs.grasping import YAW_TOLERANCE, forget_contacts, reachable_yaw

#: The closed fingers hook the bar from behind: the TCP sits this far on the cabinet side of the bar's axis ...
HOOK_BACK = 0.027
#: ... and this far below it (metres).
HOOK_DROP = 0.004
#: BulletArm's placement: the drawer's centre this far from the workspace centre along the drawer's axis ...
DISTANCE_RANGE = (0.15, 0.2)
#: ... and up to this far to either side of it (metres).
SIDEWAYS_RANGE = (-0.1, 0.1)


class DrawerOpeningEnv(ManipulationEnv):
    """A drawer (:func:`sb3_symvd.envs.assets.load_drawer`: fixed 21 x 23 x 11 cm cabinet, 20 x 21 x 8.5 cm tray on a
    prismatic joint, grip bar 5 cm up on 7 cm posts) placed as in BulletArm: for a uniform direction ``u`` its centre
    is 0.15-0.2 m from the workspace centre along ``u`` plus up to +-0.1 m across it, its handle facing back along
    ``-u`` (so its yaw is uniform in [0, 2 pi); the handle starts 2.5-10.9 cm from the gripper). Success: the tray is
    out by more than 0.15 m.

    Expert: closed gripper, hand turned so that its thin side faces the bar; go 10 cm above the hook point between
    the bar and the tray front, down, then pull along the drawer's axis.
    """

    task_name = "drawer_opening"
    instruction = "Pull the handle to open the drawer."
    success_opening = 0.15

    def _build_scene(self) -> None:
        self.drawer = self.add_body(load_drawer)
        # no joint motor: the tray slides freely apart from its joint damping
        pb.setJointMotorControl2(self.drawer, DRAWER_JOINT, pb.VELOCITY_CONTROL, force=0.0, physicsClientId=self.client)

    def _reset_scene(self, rng: np.random.Generator) -> None:
        forget_contacts(self, [self.drawer])
        direction = rng.uniform(0.0, 2 * math.pi)
        along, across = rng.uniform(*DISTANCE_RANGE), rng.uniform(*SIDEWAYS_RANGE)
        u = np.array([math.cos(direction), math.sin(direction)])
        xy = WORKSPACE_CENTRE + along * u + across * np.array([-u[1], u[0]])
        self.place_body(self.drawer, [*xy, 0.0], direction + math.pi)  # local +x (the handle) toward the centre
        pb.resetJointState(self.drawer, DRAWER_JOINT, 0.0, 0.0, physicsClientId=self.client)

    def opening(self) -> float:
        """How far the tray is out (metres)."""
        return drawer_opening(self.client, self.drawer)

    def _is_success(self) -> bool:
        return self.opening() > self.success_opening

    def _planner_action(self) -> np.ndarray:
        handle, axis = handle_pose(self.client, self.drawer)
        hook = handle - HOOK_BACK * axis - np.array([0.0, 0.0, HOOK_DROP])
        yaw = reachable_yaw(math.atan2(axis[1], axis[0]), self.gripper_yaw, math.pi)
        tcp = self.gripper_position
        rel = tcp - hook
        along = float(rel[:2] @ axis[:2])
        lateral = abs(float(rel[0] * axis[1] - rel[1] * axis[0]))
        aligned = abs(yaw - self.gripper_yaw) < YAW_TOLERANCE
        # hooked: between the tray front (which may run ahead after a pull) and the bar, at hook height
        if aligned and -0.035 < along < 0.025 and lateral < 0.03 and abs(rel[2]) < 0.015:
            return self.move_action(hook + 0.05 * axis, yaw, opening=0.0, yaw_period=2 * math.pi)
        if aligned and np.linalg.norm(rel[:2]) < 0.01:
            return self.move_action(hook, yaw, opening=0.0, yaw_period=2 * math.pi)
        above = hook + np.array([0.0, 0.0, 0.1])
        if tcp[2] < above[2] - 0.03 and np.linalg.norm(rel[:2]) > 0.03:  # low and away: clear the cabinet first
            return self.move_action([tcp[0], tcp[1], above[2]], yaw, opening=0.0, yaw_period=2 * math.pi)
        return self.move_action(above, yaw, opening=0.0, yaw_period=2 * math.pi)
