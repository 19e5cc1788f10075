"""Block pulling: pull one of two flat blocks until it touches the other."""

from __future__ import annotations

import math

import numpy as np

from sb3_symvd.envs.base import ManipulationEnv

_HALF = (0.05, 0.05, 0.025)


class BlockPullingEnv(ManipulationEnv):
    """Two flat blocks (10 x 10 x 5 cm, 0.5 kg, friction 1), centres 0.17 m apart, uniform yaws, placed at least
    0.08 m from the workspace edge. Success: the blocks touch (closest distance below 2 mm).

    Expert: open gripper, jaw across the line between the blocks, behind the block nearer to the gripper on the
    far side from the other (10 cm: clear of a turned block's corners), down to z 0.03, sweep toward the other block.
    """

    task_name = "block_pulling"
    instruction = "Pull one of the two blocks to make contact with the other block."
    separation = 0.17
    edge_padding = 0.08

    def _build_scene(self) -> None:
        self.blocks = (
            self.add_block(_HALF, mass=0.5, color=(0.2, 0.5, 0.9, 1.0)),
            self.add_block(_HALF, mass=0.5, color=(0.9, 0.7, 0.2, 1.0)),
        )

    def _reset_scene(self, rng: np.random.Generator) -> None:
        for _ in range(10_000):
            (first,) = self.sample_positions(rng, 1)
            angle = rng.uniform(0.0, 2 * math.pi)
            second = first + self.separation * np.array([math.cos(angle), math.sin(angle)])
            if self.in_sampling_square(second):
                break
        for body, xy in zip(self.blocks, (first, second)):
            self.place_body(body, [*xy, _HALF[2]], rng.uniform(0.0, 2 * math.pi))

    def _is_success(self) -> bool:
        return self.bodies_touch(*self.blocks)

    def _planner_action(self) -> np.ndarray:
        a, b = (self.body_position(body)[:2] for body in self.blocks)
        gripper = self.gripper_position[:2]
        behind = {}
        for name, (pulled, other) in {"a": (a, b), "b": (b, a)}.items():
            u = (other - pulled) / np.linalg.norm(other - pulled)
            behind[name] = (pulled - 0.1 * u, other, u)
        start, end, u = min(behind.values(), key=lambda item: float(np.linalg.norm(item[0] - gripper)))
        return self.sweep_action(start, end, z_low=0.03, yaw=math.atan2(u[1], u[0]), opening=1.0)
