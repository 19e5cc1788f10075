"""Block pulling: pull one of two flat blocks until it touches the other."""

from __future__ import annotations

import math

import numpy as np

from sb3_symvd.envs.base import ManipulationEnv

_HALF = (0.04, 0.04, 0.025)
#: The sweep starts this far behind the pulled block's centre (metres).
PULL_OFFSET = 0.07


class BlockPullingEnv(ManipulationEnv):
    """Two flat blocks (8 x 8 x 5 cm, 0.5 kg, friction 1) placed independently in the central 0.164 m square, centres
    at least 0.136 m apart, uniform yaws (BulletArm's scene). Success: the blocks touch (closest distance below 2 mm).

    Expert: gripper half closed (its 4 cm gap stops a block from slipping between the fingers), jaw across the line
    between the blocks, behind one block on the far side from the other (7 cm from its centre: clear of a turned
    block's corners; the block whose start point lies in the workspace and nearer to the gripper), down to z 0.03,
    sweep toward the other block.
    """

    task_name = "block_pulling"
    instruction = "Pull one of the two blocks to make contact with the other block."
    min_object_distance = 0.136
    edge_padding = 0.068

    def _build_scene(self) -> None:
        self.blocks = (
            self.add_block(_HALF, mass=0.5, color=(0.2, 0.5, 0.9, 1.0)),
            self.add_block(_HALF, mass=0.5, color=(0.9, 0.7, 0.2, 1.0)),
        )

    def _reset_scene(self, rng: np.random.Generator) -> None:
        for body, xy in zip(self.blocks, self.sample_positions(rng, 2)):
            self.place_body(body, [*xy, _HALF[2]], rng.uniform(0.0, 2 * math.pi))

    def _is_success(self) -> bool:
        return self.bodies_touch(*self.blocks)

    def _planner_action(self) -> np.ndarray:
        a, b = (self.body_position(body)[:2] for body in self.blocks)
        gripper = self.gripper_position[:2]
        options = []
        for pulled, other in ((a, b), (b, a)):
            u = (other - pulled) / np.linalg.norm(other - pulled)
            start = pulled - PULL_OFFSET * u
            outside = float(np.abs(start - np.clip(start, *self.workspace[:2].T)).max())
            options.append((outside > 0.0, float(np.linalg.norm(start - gripper)), start, other, u))
        _, _, start, end, u = min(options, key=lambda option: option[:2])
        start = np.clip(start, *self.workspace[:2].T)
        return self.sweep_action(start, end, z_low=0.03, yaw=math.atan2(u[1], u[0]), opening=0.5)
