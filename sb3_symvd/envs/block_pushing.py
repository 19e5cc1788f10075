"""Block pushing: push a cube onto a goal square drawn into the heightmap."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from sb3_symvd.envs.base import ManipulationEnv, rotate_points

_CUBE_HALF = 0.025
#: The goal pad (visual only, no physics): BulletArm's 7.7 cm square, drawn 1 cm tall.
GOAL_HALF_EXTENTS = (0.0385, 0.0385, 0.005)
#: The push starts this far behind the cube's centre (metres).
PUSH_OFFSET = 0.06


class BlockPushingEnv(ManipulationEnv):
    """One 5 cm cube and a goal at least 0.09 m away, both in the central 0.17 m square. The goal is a visual-only
    7.7 x 7.7 cm pad, 1 cm tall (no collision shape), drawn in the heightmap and the front view (BulletArm draws it
    as a 2 cm dip, which a heightmap of heights above the floor cannot show).
    Success: the cube's centre is within 0.05 m of the goal's centre in the plane.

    Expert: jaw across the push line, gripper half closed, 6 cm behind the cube's centre on the far side from the
    goal (clear of a turned cube's corners, close enough that the push starts slowly, without a flick), down to
    z 0.025, push to 3.5 cm past the goal.
    """

    task_name = "block_pushing"
    instruction = "Push the block onto the goal square."
    success_distance = 0.05
    min_goal_distance = 0.09
    edge_padding = 0.065

    def _build_scene(self) -> None:
        self.cube = self.add_block()

        def create_goal(client: int) -> int:
            visual = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=GOAL_HALF_EXTENTS, rgbaColor=(0.2, 0.8, 0.3, 1.0), physicsClientId=client
            )
            return pb.createMultiBody(0.0, -1, visual, [5.0, 5.0, 0.0], physicsClientId=client)

        self.goal_marker = self.add_marker(create_goal)
        self.goal = np.zeros(3)

    def _reset_scene(self, rng: np.random.Generator) -> None:
        cube, goal = self.sample_positions(rng, 2, min_distance=self.min_goal_distance)
        self.place_body(self.cube, [*cube, _CUBE_HALF], rng.uniform(-math.pi / 2, math.pi / 2))
        self._set_goal(np.array([*goal, GOAL_HALF_EXTENTS[2]]))

    def _set_goal(self, goal: np.ndarray) -> None:
        self.goal = np.asarray(goal, dtype=np.float64)
        self.set_marker_pose(self.goal_marker, self.goal)

    def _task_points(self) -> dict[str, np.ndarray]:
        return {"goal": self.goal.copy()}

    def _rotate_task_state(self, quarter_turns: int) -> None:
        self._set_goal(rotate_points(self.goal, quarter_turns))

    def scene_angle(self) -> float:
        """The polar angle of the goal about the workspace centre."""
        x, y = self.goal[:2] - self.workspace_centre
        return math.atan2(y, x)

    def _is_success(self) -> bool:
        return bool(np.linalg.norm(self.body_position(self.cube)[:2] - self.goal[:2]) < self.success_distance)

    def _planner_action(self) -> np.ndarray:
        cube = self.body_position(self.cube)[:2]
        u = (self.goal[:2] - cube) / max(np.linalg.norm(self.goal[:2] - cube), 1e-9)
        return self.sweep_action(
            cube - PUSH_OFFSET * u, self.goal[:2] + 0.035 * u, z_low=0.025, yaw=math.atan2(u[1], u[0]), opening=0.5
        )
