"""The teacher interface.

A teacher labels the *current* state of every sub-environment of a ``VecEnv`` with an action. Teachers are
queried at collection time, once per transition (never per gradient step), and may read what the student
does not see through ``env.env_method`` / ``env.get_attr``: the privileged simulator state for a planner, a
front-view RGB image and an instruction for a VLA. This works with ``DummyVecEnv`` and ``SubprocVecEnv``.

Units: ``act`` returns actions in the environment's action-space units (what ``env.step`` takes).
``SymVDSAC`` stores them in the replay buffer scaled to [-1, 1] with ``policy.scale_action``, exactly like
SB3 stores the agent's own actions. For the environments of this package both are the same [-1, 1] box.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from stable_baselines3.common.vec_env import VecEnv


class Teacher(ABC):
    """Base class of every teacher."""

    #: A short human-readable name, used in logs and error messages.
    name: str = "teacher"
    #: Whether :meth:`act_on_observations` works: the action is a function of the student's observation alone, so
    #: the teacher can be asked about observations no env shows (orbit distillation queries it on ``L_g s``).
    acts_on_observations: bool = False
    #: What the teacher reads besides the observation (the reason :meth:`act_on_observations` is unavailable).
    reads: str = "the environment's current state through the VecEnv, not only the student's observation"

    @abstractmethod
    def act(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        """Actions for the current states of all sub-envs of ``env``.

        :param env: the vectorised environment, positioned at the states that ``observations`` show.
        :param observations: the student's observations of those states, shape ``(n_envs, *obs_shape)``.
        :return: actions in action-space units, shape ``(n_envs, action_dim)``.
        """

    def act_on_observations(self, observations: np.ndarray) -> np.ndarray:
        """Actions for an arbitrary batch of student observations ``(batch, *obs_shape)``, shape ``(batch,
        action_dim)`` in action-space units; only for teachers with ``acts_on_observations``."""
        raise NotImplementedError(
            f"{self!r} cannot act on arbitrary observations (e.g. the transformed copies L_g s of orbit "
            f"distillation): it reads {self.reads}"
        )

    def reset(self, env_indices: np.ndarray) -> None:
        """Called when the episodes of ``env_indices`` have ended (their current state is a fresh reset).

        Stateful teachers (e.g. one consuming a VLA's action chunk) drop their per-env state here.
        """

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class PlannerTeacher(Teacher):
    """The scripted expert of each environment (``env.unwrapped.planner_action()``, privileged state)."""

    name = "planner"
    reads = "the simulator's privileged state (env.planner_action()), which a transformed observation does not move"

    def act(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        return np.stack(env.env_method("planner_action")).astype(np.float32)


class ActionTransformTeacher(Teacher):
    """Another teacher's actions passed through :meth:`transform`: acts on observations when that teacher does, reads
    what it reads, and is reset with it (``WorldBiasTeacher``, ``MaskedTeacher``)."""

    def __init__(self, teacher: Teacher):
        if not isinstance(teacher, Teacher):
            raise TypeError(f"{type(self).__name__}: teacher must be a Teacher, got {type(teacher).__name__}")
        self.teacher = teacher

    @abstractmethod
    def transform(self, actions: np.ndarray) -> np.ndarray:
        """The wrapped teacher's actions ``(n, d)`` -> this teacher's, ``(n, d)`` float32."""

    @property
    def acts_on_observations(self) -> bool:  # type: ignore[override]
        return self.teacher.acts_on_observations

    @property
    def reads(self) -> str:  # type: ignore[override]
        return self.teacher.reads

    def act(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        return self.transform(self.teacher.act(env, observations))

    def act_on_observations(self, observations: np.ndarray) -> np.ndarray:
        if not self.acts_on_observations:
            return super().act_on_observations(observations)  # the base class's error, naming what it reads
        return self.transform(self.teacher.act_on_observations(observations))

    def reset(self, env_indices: np.ndarray) -> None:
        self.teacher.reset(env_indices)
