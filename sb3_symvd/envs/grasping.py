"""Shared pieces of the pick-and-place tasks (block stacking, block in bowl, object picking; drawer opening uses the
yaw and scene helpers): reactive top-down grasping and carrying for the experts, and :func:`forget_contacts`.

The expert reads the privileged state at every step and decides from it alone (no phase memory), so it is valid
from any state a learner or an imperfect teacher leaves behind:

* not holding, gripper closed or closing on nothing: open (and rise when low);
* not above the grasp point: move (open, jaw aligned) to the pre-grasp point 10 cm above it;
* above it: descend to the grasp point; there: close.

Once :meth:`ManipulationEnv.is_holding` reports the object held, the task's own transport logic takes over.
Yaws follow :mod:`sb3_symvd.envs.robot`: the fingers close along ``(-sin yaw, cos yaw)``.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from sb3_symvd.envs.base import YAW_RANGE, ManipulationEnv, wrap_angle
from sb3_symvd.envs.robot import MAX_OPENING

#: Pre-grasp height above the grasp point (metres).
PRE_GRASP_HEIGHT = 0.1
#: The TCP counts as at the grasp point within these planar / vertical distances (metres).
XY_TOLERANCE = 0.008
Z_TOLERANCE = 0.008
#: ... and the jaw as aligned within this yaw error (radians).
YAW_TOLERANCE = 0.05


def forget_contacts(env: ManipulationEnv, bodies: list[int]) -> None:
    """Drop Bullet's cached contacts of ``bodies`` before they are placed for a new episode.

    ``restoreState`` does not reset the persistent contact manifolds, whose warm-start impulses then make the first
    steps after a reset depend on the previous episode (seen with the compound bowl). Moving the bodies far apart
    and running one collision pass discards those manifolds, so a seeded reset is exactly reproducible.
    """
    for i, body in enumerate(bodies):
        env.place_body(body, [10.0 + i, 10.0, 1.0])
    pb.performCollisionDetection(physicsClientId=env.client)


def reachable_yaw(target: float, current: float, period: float) -> float:
    """The yaw equivalent to ``target`` modulo ``period`` that lies in the hand's ``YAW_RANGE`` and is closest to
    ``current`` (``ManipulationEnv.move_action`` turns the shortest way only modulo its ``yaw_period``)."""
    base = current + wrap_angle(target - current, period)
    lo, hi = YAW_RANGE
    candidates = [base + k * period for k in range(-4, 5) if lo <= base + k * period <= hi]
    return min(candidates, key=lambda yaw: abs(yaw - current))


def closing_yaw(direction: float, current: float, period: float = math.pi) -> float:
    """The gripper yaw whose fingers close along the world angle ``direction`` (modulo ``period``)."""
    return reachable_yaw(direction - math.pi / 2, current, period)


def grasp_action(
    env: ManipulationEnv,
    grasp_point: np.ndarray,
    yaw: float,
    object_width: float,
) -> np.ndarray:
    """The next action of a top-down grasp at ``grasp_point`` (3,) with gripper ``yaw``.

    :param object_width: the object's width between the fingers (metres); a closed gripper narrower than 60% of it
        holds nothing and is opened again.
    """
    tcp = env.gripper_position
    opening = env.robot.opening()
    xy_error = float(np.linalg.norm(tcp[:2] - grasp_point[:2]))
    yaw_aligned = abs(yaw - env.gripper_yaw) < YAW_TOLERANCE
    at_grasp = xy_error < XY_TOLERANCE and abs(tcp[2] - grasp_point[2]) < Z_TOLERANCE and yaw_aligned
    missed = opening < 0.6 * object_width
    if missed or (opening < 0.9 * MAX_OPENING and not at_grasp):
        # fingers closed (or closing) on nothing: open, backing off upward when low
        up = np.array([tcp[0], tcp[1], max(tcp[2], grasp_point[2] + 0.05)])
        return env.move_action(up, opening=1.0)
    if at_grasp:
        return env.move_action(tcp, opening=0.0)
    if xy_error > XY_TOLERANCE or not yaw_aligned:
        height = grasp_point[2] + PRE_GRASP_HEIGHT
        if xy_error < 0.03:  # nearly above: keep the height, finish aligning
            height = max(tcp[2], grasp_point[2] + 0.01)
        return env.move_action([grasp_point[0], grasp_point[1], height], yaw, opening=1.0, yaw_period=2 * math.pi)
    return env.move_action(grasp_point, yaw, opening=1.0, yaw_period=2 * math.pi)


def carry_action(env: ManipulationEnv, held_position: np.ndarray, target: np.ndarray, clearance: float) -> np.ndarray:
    """Move a held object (centre at ``held_position``) toward ``target`` (3,): first up to ``clearance`` (the
    lowest safe height of the object's centre for moving sideways), then across, then down. Gripper stays closed."""
    tcp = env.gripper_position
    offset = np.asarray(target, dtype=np.float64) - held_position
    xy_error = float(np.linalg.norm(offset[:2]))
    rise = clearance - held_position[2]
    if xy_error > 0.03:
        if rise > 0.01:  # too low to move sideways: straight up first
            return env.move_action(tcp + np.array([0.0, 0.0, rise]), opening=0.0)
        offset[2] = max(clearance, target[2]) - held_position[2]
    elif xy_error > 0.01:  # nearly above: centre before going down
        offset[2] = 0.0
    return env.move_action(tcp + offset, opening=0.0)
