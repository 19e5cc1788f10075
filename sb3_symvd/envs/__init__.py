"""The seven closed-loop pybullet manipulation tasks, registered with gymnasium on ``import sb3_symvd``.

``gym.make("symvd/BlockPulling-v0", obs_size=128)`` or :func:`make_env` ("BlockPulling", "block_pulling" or the
full id). The conventions shared by all tasks are documented in :mod:`sb3_symvd.envs.base`.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym

if TYPE_CHECKING:
    from sb3_symvd.envs.base import WORKSPACE, WORKSPACE_CENTRE, ManipulationEnv, rotate_points, rotate_state

#: Names of :mod:`sb3_symvd.envs.base` offered here, imported on first access (PEP 562) rather than on
#: ``import sb3_symvd``: ``base`` imports pybullet, which prints its banner; registering the ids needs none of it.
_BASE_NAMES = frozenset({"WORKSPACE", "WORKSPACE_CENTRE", "ManipulationEnv", "rotate_points", "rotate_state"})


def __getattr__(name: str) -> Any:
    if name in _BASE_NAMES:
        from sb3_symvd.envs import base

        return getattr(base, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Task:
    """One task of the package: what every part needs to know about it, in one place.

    :param name: CamelCase name; the gymnasium id is ``symvd/<name>-v0``.
    :param entry_point: ``module:Class``; the module is imported only when the env is made.
    :param paper_teacher_reward: the average reward of the paper's lightweight teacher (Appendix table).
    :param calibrated_teacher: a ``make_teacher`` spec of an imperfect teacher calibrated to ~0.4 on this task, or
        ``None`` while none is calibrated (then :attr:`default_teacher` is :data:`UNCALIBRATED_TEACHER`).
    """

    name: str
    entry_point: str
    paper_teacher_reward: float
    calibrated_teacher: dict[str, Any] | None = None

    @property
    def id(self) -> str:
        return f"symvd/{self.name}-v0"

    @property
    def key(self) -> str:
        """The snake_case name (``"block_pulling"``), as the envs' ``task_name`` and the experiment runner use it."""
        return re.sub(r"(?<!^)(?=[A-Z])", "_", self.name).lower()

    @property
    def default_teacher(self) -> dict[str, Any]:
        """The teacher ``SymVDSAC`` uses on this task when none is given (a fresh copy of the spec)."""
        return copy.deepcopy(self.calibrated_teacher or UNCALIBRATED_TEACHER)


#: The planner with an orientation-dependent planar bias (a symmetry-breaking error, the failure mode SymVD
#: targets), of unmeasured quality: the default teacher of the tasks that have no calibrated teacher yet. Its actual
#: reward is measured on the demonstrations (``teacher_reward``) and sets ``R_target``.
UNCALIBRATED_TEACHER: dict[str, Any] = {
    "kind": "imperfect_planner",
    "bias": [0.0, 1.0],
    "bias_mode": "orientation",
    "bias_scale": 1.0,
}


def _biased_planner(bias_scale: float) -> dict[str, Any]:
    """:data:`UNCALIBRATED_TEACHER` with a calibrated ``bias_scale``."""
    return {**UNCALIBRATED_TEACHER, "bias_scale": bias_scale}


#: Every task: paper teacher rewards from the paper's Appendix table. Calibrated teachers: ``ImperfectTeacher`` with
#: an orientation bias, ``bias_scale`` found by ``sb3_symvd.teachers.calibrate`` for ~0.4 on the default settings
#: (400 seeded episodes; re-measured on 100 fresh seeds, see the docs' "Teachers" page). Calibrate the
#: other tasks the same way and put their spec here.
TASK_TABLE: dict[str, Task] = {
    task.name: task
    for task in (
        Task("BlockPulling", "sb3_symvd.envs.block_pulling:BlockPullingEnv", 0.287, _biased_planner(0.515625)),
        Task("DrawerOpening", "sb3_symvd.envs.drawer_opening:DrawerOpeningEnv", 0.441),
        Task("BlockStacking", "sb3_symvd.envs.block_stacking:BlockStackingEnv", 0.660),
        Task("BlockReaching", "sb3_symvd.envs.block_reaching:BlockReachingEnv", 0.460, _biased_planner(2.0)),
        Task("BlockPushing", "sb3_symvd.envs.block_pushing:BlockPushingEnv", 0.475),
        Task("BlockInBowl", "sb3_symvd.envs.block_in_bowl:BlockInBowlEnv", 0.514),
        Task("ObjectPicking", "sb3_symvd.envs.object_picking:ObjectPickingEnv", 0.493),
    )
}
#: Task name (CamelCase) -> ``module:Class`` entry point (a view of :data:`TASK_TABLE`).
TASKS: dict[str, str] = {name: task.entry_point for name, task in TASK_TABLE.items()}
#: The gymnasium ids of all tasks.
ENV_IDS: tuple[str, ...] = tuple(f"symvd/{name}-v0" for name in TASKS)
#: Default episode limit of the registered ids (gymnasium's TimeLimit): 50 steps, as BulletArm's closed-loop tasks
#: and the paper.
DEFAULT_MAX_EPISODE_STEPS = 50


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


def find_task(env: Any) -> Task | None:
    """The package task that ``env`` (a gymnasium env or an SB3 ``VecEnv``, wrapped or not) runs, or ``None``.

    Read from the gymnasium spec id (``symvd/<Name>-v0``) or, for envs built from the class directly, from the
    env class's ``task_name``; a ``VecEnv`` is asked about its first sub-env (all run the same task).
    """
    if hasattr(env, "get_attr"):  # a VecEnv: get_attr reaches through the wrappers of each sub-env
        spec = env.get_attr("spec", indices=[0])[0]
        names = env.get_attr("task_name", indices=[0]) if env.has_attr("task_name") else [None]
        task_name = names[0]
    else:
        spec, task_name = getattr(env, "spec", None), getattr(getattr(env, "unwrapped", env), "task_name", None)
    spec_id = getattr(spec, "id", None)
    for task in TASK_TABLE.values():
        if spec_id == task.id or task_name == task.key:
            return task
    return None


def make_env(task_name: str, **kwargs) -> gym.Env:
    """``gym.make`` of a task by name; kwargs go to ``gym.make`` (e.g. ``obs_size``, ``max_episode_steps``)."""
    return gym.make(env_id(task_name), **kwargs)


register_envs()

__all__ = [
    "ENV_IDS",
    "TASKS",
    "TASK_TABLE",
    "UNCALIBRATED_TEACHER",
    "Task",
    "WORKSPACE",
    "WORKSPACE_CENTRE",
    "ManipulationEnv",
    "env_id",
    "find_task",
    "make_env",
    "register_envs",
    "rotate_points",
    "rotate_state",
]
