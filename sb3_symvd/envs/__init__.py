"""The seven closed-loop pybullet manipulation tasks, registered with gymnasium on ``import sb3_symvd``.

``gym.make("symvd/BlockPulling-v0", obs_size=128)`` or :func:`make_env` ("BlockPulling", "block_pulling" or the
full id). The conventions shared by all tasks are documented in :mod:`sb3_symvd.envs.base`.
"""

from __future__ import annotations

import re

import gymnasium as gym

from sb3_symvd.envs.base import WORKSPACE, WORKSPACE_CENTRE, ManipulationEnv, rotate_points, rotate_state

#: Task name (CamelCase) -> ``module:Class`` entry point; modules are imported only when an env is made.
TASKS: dict[str, str] = {
    "BlockPulling": "sb3_symvd.envs.block_pulling:BlockPullingEnv",
    "DrawerOpening": "sb3_symvd.envs.drawer_opening:DrawerOpeningEnv",
    "BlockStacking": "sb3_symvd.envs.block_stacking:BlockStackingEnv",
    "BlockReaching": "sb3_symvd.envs.block_reaching:BlockReachingEnv",
    "BlockPushing": "sb3_symvd.envs.block_pushing:BlockPushingEnv",
    "BlockInBowl": "sb3_symvd.envs.block_in_bowl:BlockInBowlEnv",
    "ObjectPicking": "sb3_symvd.envs.object_picking:ObjectPickingEnv",
}
#: The gymnasium ids of all tasks.
ENV_IDS: tuple[str, ...] = tuple(f"symvd/{name}-v0" for name in TASKS)
#: Default episode limit of the registered ids (gymnasium's TimeLimit; the reference uses 100).
DEFAULT_MAX_EPISODE_STEPS = 100


def register_envs() -> None:
    """Register every task id (idempotent)."""
    for name, entry_point in TASKS.items():
        env_id = f"symvd/{name}-v0"
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry_point, max_episode_steps=DEFAULT_MAX_EPISODE_STEPS)


def env_id(task_name: str) -> str:
    """The gymnasium id of a task given as ``"BlockPulling"``, ``"block_pulling"`` or ``"symvd/BlockPulling-v0"``."""
    name = re.sub(r"^symvd/|-v0$", "", task_name)
    if "_" in name or name.islower():
        name = "".join(part.capitalize() for part in name.split("_"))
    if name not in TASKS:
        valid = ", ".join(sorted(TASKS))
        raise ValueError(f"unknown task {task_name!r}; valid tasks: {valid} (or their ids {', '.join(ENV_IDS)})")
    return f"symvd/{name}-v0"


def make_env(task_name: str, **kwargs) -> gym.Env:
    """``gym.make`` of a task by name; kwargs go to ``gym.make`` (e.g. ``obs_size``, ``max_episode_steps``)."""
    return gym.make(env_id(task_name), **kwargs)


register_envs()

__all__ = [
    "ENV_IDS",
    "TASKS",
    "WORKSPACE",
    "WORKSPACE_CENTRE",
    "ManipulationEnv",
    "env_id",
    "make_env",
    "register_envs",
    "rotate_points",
    "rotate_state",
]
