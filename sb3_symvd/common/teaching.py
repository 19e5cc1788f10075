"""Teacher labels and demonstrations for SB3 off-policy algorithms: one mixin shared by SymVDSAC, DrQ-fD and TD3+BC.

:class:`TeachingMixin` (put it before the SB3 algorithm class) gives an algorithm a teacher
(:class:`sb3_symvd.teachers.base.Teacher`) and

* resolves it: a ``Teacher``, a ``make_teacher`` spec, or (``None``) the default teacher of the package task the
  env runs (``sb3_symvd.envs.TASK_TABLE``); on any other env, one ``logging`` warning (logger
  ``sb3_symvd.common.teaching``) and no teacher (the algorithm is then its plain SB3 self). A spec is saved with
  the model and resolved again by ``load``; an instance is not saved;
* queries it once per transition, at collection time, on the env's current state ``s_t``; checks shape, finiteness
  and range; scales the action with ``policy.scale_action`` (the units SB3's buffer stores); and stages it in a
  teacher-labelled buffer (``sb3_symvd.common.buffers.TeacherLabelled``), which stores it with the row of ``s_t``
  (with an orbit group, :meth:`TeachingMixin._orbit_group`, the label is the teacher's orbit average instead);
* before the first ``learn``, stores ``n_demo_episodes`` teacher-acted episodes (``is_demo=True``; they do not count
  in ``num_timesteps``) and measures their mean return, ``teacher_reward``;
* resets the teacher's per-env state whenever an episode ends or the env is reset.

Subclasses choose whether the student's own transitions carry labels (:meth:`TeachingMixin._labels_online`) and may
react to the measured ``teacher_reward`` (:meth:`TeachingMixin._on_demonstrations_collected`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import MaybeCallback, TrainFrequencyUnit

from sb3_symvd.common.buffers import EpisodeRecorder, TeacherLabelled, TeacherReplayBuffer, teacher_buffer_class
from sb3_symvd.symmetry import SymmetryGroup
from sb3_symvd.teachers.base import Teacher

TeacherArg = Teacher | str | dict[str, Any] | None
#: Which demonstration episodes are stored: every one (the paper), or those that end in success.
DEMO_FILTERS = ("all", "success")

logger = logging.getLogger(__name__)

# SB3's warning when a replay_buffer_class is set together with n_steps > 1 (the mixin sets both itself).
_NSTEP_IGNORED_WARNING = r"`n_steps=\d+` is ignored because a custom `replay_buffer_class`"
# SB3's warning before it marks the last row of every env as terminal, harmless after end_segments (see _setup_learn).
_TRUNCATION_WARNING = r"The last trajectory in the replay buffer will be truncated"


def image_buffer_defaults(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Off-policy keyword arguments with the learned teachers' image defaults filled in: a 50k
    ``TeacherReplayBuffer`` storing each frame once in float16, learning from the first step (demos are stored)."""
    buffer_kwargs = {"obs_storage": "float16", **(kwargs.pop("replay_buffer_kwargs", None) or {})}
    defaults = {"buffer_size": 50_000, "learning_starts": 0, "optimize_memory_usage": True}
    return {**defaults, "replay_buffer_class": TeacherReplayBuffer, **kwargs, "replay_buffer_kwargs": buffer_kwargs}


class TeachingMixin:
    """Teacher labels and demonstrations for an SB3 off-policy algorithm (see the module docstring).

    The algorithm's ``__init__`` calls :meth:`_init_teaching` before ``super().__init__``.

    Attributes: ``teacher`` (the resolved ``Teacher`` or ``None``), ``teacher_spec`` (its spec, saved),
    ``teacher_source`` (``"argument"``, ``"task"`` for a task's default teacher, ``"none"``; ``None`` until
    resolved), ``teacher_reward`` (mean return of the demonstrations), ``demos_collected``.
    """

    def _init_teaching(self, teacher: TeacherArg, n_demo_episodes: int, demo_filter: str = "all") -> None:
        """Set the teaching state (before SB3's ``__init__``, which may already call ``_setup_model``)."""
        if n_demo_episodes < 0:
            raise ValueError(f"n_demo_episodes must be >= 0, got {n_demo_episodes}")
        if demo_filter not in DEMO_FILTERS:
            raise ValueError(f"demo_filter must be one of {DEMO_FILTERS}, got {demo_filter!r}")
        self.demo_filter = demo_filter
        self.demo_episodes_stored: int | None = None  # with demo_filter="success": how many were kept
        self.teacher: Teacher | None = teacher if isinstance(teacher, Teacher) else None
        self.teacher_spec: str | dict[str, Any] | None = None if isinstance(teacher, Teacher) else teacher
        self.teacher_source: str | None = None if teacher is None else "argument"
        self.n_demo_episodes = n_demo_episodes
        self.teacher_reward: float | None = None
        self.demos_collected = False
        self._collecting_demos = False
        self._demo_steps = 0
        self._pending_teacher_actions: np.ndarray | None = None

    # ------------------------------------------------------------------------------------------------ hooks
    def _labels_online(self) -> bool:
        """Whether the student's own transitions carry teacher labels (demonstrations always do)."""
        return False

    def _on_demonstrations_collected(self) -> None:
        """Called once ``teacher_reward`` is measured."""

    # ------------------------------------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        """Resolve the teacher; with one, the replay buffer is the teacher-labelled twin of what SAC would use (of
        ``replay_buffer_class``, or chosen for the observation space and ``n_steps``); then SB3's setup."""
        self._resolve_teacher()
        user_class = self.replay_buffer_class
        ours = self.teacher is not None and self.replay_buffer is None
        if ours:
            self.replay_buffer_class = teacher_buffer_class(self.observation_space, self.n_steps, user_class)
            if issubclass(self.replay_buffer_class, NStepReplayBuffer):  # SB3 does this for its own default only
                self.replay_buffer_kwargs = {"n_steps": self.n_steps, "gamma": self.gamma, **self.replay_buffer_kwargs}
        buffer_size = self.buffer_size
        if ours:
            # One row per env: ``learn`` allocates what the run needs (``_right_size_buffer``). SB3 would allocate
            # ``buffer_size`` rows and, for the paper's 100k 128x128 images, warn that they exceed the memory.
            self.buffer_size = self.n_envs
        try:
            with warnings.catch_warnings():
                if user_class is None:
                    warnings.filterwarnings("ignore", message=_NSTEP_IGNORED_WARNING)
                super()._setup_model()  # type: ignore[misc]
        finally:
            self.buffer_size = buffer_size
        if ours and isinstance(self.replay_buffer, TeacherLabelled):
            self.replay_buffer.max_buffer_size = max(buffer_size // self.n_envs, 1)
            self.replay_buffer.grow_on_add = True

    def _resolve_teacher(self) -> None:
        """``teacher`` from ``teacher_spec`` or, with neither given, the default teacher of the env's task."""
        if self.teacher is not None and not isinstance(self.teacher, Teacher):  # a spec passed to load(teacher=...)
            self.teacher_spec, self.teacher, self.teacher_source = self.teacher, None, "argument"
        if self.teacher is None and self.teacher_spec is None and self.teacher_source is None:
            self._use_task_teacher()
        if self.teacher is None and self.teacher_spec is not None:
            from sb3_symvd.teachers.registry import make_teacher  # noqa: PLC0415 (teachers import the algorithms)

            self.teacher = make_teacher(self.teacher_spec, env=self.env)

    def _use_task_teacher(self) -> None:
        """Take the default teacher spec of the package task ``env`` runs; warn once and go without on other envs."""
        from sb3_symvd.envs import TASK_TABLE, find_task  # noqa: PLC0415 (keeps pybullet out of the core's import)

        task = None if self.env is None else find_task(self.env)
        if task is None:
            self.teacher_source = "none"
            where = "no env" if self.env is None else f"the env {_env_name(self.env)!r}"
            # A logging warning, not warnings.warn: a drop-in SAC must not trip warning-strict code (SB3's own tests
            # run SAC cases under simplefilter("error"), users run -W error); unconfigured logging prints it once.
            logger.warning(
                "%s: no teacher given and %s is not one of this package's tasks (%s): training without a teacher, as "
                "plain %s (no demonstrations, no distillation, train/lambda = 0). Pass teacher=... (a sb3_symvd "
                "Teacher or a spec such as 'planner') to distill.",
                type(self).__name__,
                where,
                ", ".join(t.id for t in TASK_TABLE.values()),
                _sb3_base_name(self),
            )
            return
        self.teacher_spec, self.teacher_source = task.default_teacher, "task"
        if self.verbose >= 1:
            kind = "calibrated teacher" if task.calibrated_teacher is not None else "uncalibrated imperfect planner"
            print(f"{type(self).__name__}: using {task.name}'s default teacher ({kind}): {self.teacher_spec}")

    @property
    def teacher_description(self) -> str:
        """What the logs call the teacher: its spec as JSON (or its repr), and where it came from."""
        if self.teacher is None:
            return "none"
        name = json.dumps(self.teacher_spec) if self.teacher_spec is not None else repr(self.teacher)
        return f"{name} (task default)" if self.teacher_source == "task" else name

    # ------------------------------------------------------------------------------------------ collection
    def _needs_labels(self) -> bool:
        return self.teacher is not None and (self._collecting_demos or self._labels_online())

    def _query_teacher(self) -> tuple[np.ndarray, np.ndarray]:
        """The teacher's actions for the env's current states and their labels, checked, in action-space units,
        each ``(n_envs, d)``. The label is the action itself; with an :meth:`_orbit_group` it is the orbit target
        ``a_bar(s)`` (:meth:`~sb3_symvd.symmetry.SymmetryGroup.orbit_average`) of one batched
        ``act_on_observations`` call on the ``|G| * n_envs`` transformed observations, whose identity rows are the
        actions (the teacher still acts as itself in demonstrations), on all components but those of
        :meth:`_orbit_keeps_own`."""
        assert self.teacher is not None and self.env is not None
        group = self._orbit_group()
        if group is None:
            actions = self._checked_teacher_actions(self.teacher.act(self.env, self._last_obs), self.n_envs)
            return actions, actions
        orbit = group.orbit_observations(th.as_tensor(self._last_obs)).numpy()  # (|G|, n_envs, *obs_shape)
        flat = orbit.reshape(-1, *orbit.shape[2:])
        actions = self._checked_teacher_actions(self.teacher.act_on_observations(flat), len(flat))
        actions = actions.reshape(group.order, self.n_envs, -1)
        assert isinstance(self.action_space, spaces.Box)
        # the box need not be invariant under the group (C8 turns a corner out of it)
        labels = group.orbit_average(actions, keep_own=self._orbit_keeps_own(group))
        return actions[0], np.clip(labels, self.action_space.low, self.action_space.high)

    def _orbit_group(self) -> SymmetryGroup | None:
        """The group whose orbit average labels the transitions; ``None``: the teacher's own actions."""
        return None

    def _orbit_keeps_own(self, group: SymmetryGroup) -> np.ndarray | None:
        """Flags ``(d,)`` of the components whose label stays the teacher's own action under :meth:`_orbit_group`;
        ``None``: every component takes the orbit target."""
        return None

    def _checked_teacher_actions(self, actions: np.ndarray, n_rows: int) -> np.ndarray:
        """``actions`` as float32 ``(n_rows, d)`` (``(d,)`` too when ``n_rows == 1``), finite and inside the action box
        (then clipped to it); any other shape is an error, not reshaped."""
        assert self.teacher is not None
        actions = np.asarray(actions, dtype=np.float32)
        step = self._demo_steps if self._collecting_demos else self.num_timesteps
        where = f"teacher {self.teacher!r} at {'demonstration' if self._collecting_demos else 'training'} step {step}"
        expected = (n_rows, *self.action_space.shape)
        if n_rows == 1 and actions.shape == expected[1:]:
            actions = actions[None]  # one env's action without the env axis
        if actions.shape != expected:  # never reshaped: (5, 2) for 2 envs would scramble the labels
            one = f" (or {expected[1:]} for one env)" if n_rows == 1 else ""
            raise ValueError(f"{where} returned actions of shape {actions.shape}, expected {expected}{one}")
        if not np.all(np.isfinite(actions)):
            raise ValueError(f"{where} returned non-finite actions {actions.tolist()}")
        assert isinstance(self.action_space, spaces.Box)
        low, high = self.action_space.low, self.action_space.high
        if np.any(actions < low - 1e-5) or np.any(actions > high + 1e-5):
            raise ValueError(
                f"{where} returned actions {actions.tolist()} outside the action space [{low.tolist()}, "
                f"{high.tolist()}] (teachers return env units; clip or rescale them)"
            )
        return np.clip(actions, low, high)

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """SB3's exploration action (the teacher's during demonstrations); also labels the current state."""
        teacher_actions, labels = self._query_teacher() if self._needs_labels() else (None, None)
        self._pending_teacher_actions = None if labels is None else self.policy.scale_action(labels)
        if self._collecting_demos:
            assert teacher_actions is not None
            return teacher_actions, self.policy.scale_action(teacher_actions)
        return super()._sample_action(learning_starts, action_noise, n_envs)  # type: ignore[misc]

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """SB3's storage, with the teacher label of the stored observation ``s_t``; resets the teacher's per-env
        state for the envs whose episode ended."""
        if isinstance(replay_buffer, TeacherLabelled | EpisodeRecorder):
            replay_buffer.stage_labels(self._pending_teacher_actions, is_demo=self._collecting_demos)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)  # type: ignore[misc]
        if self.teacher is not None and np.any(dones):
            self.teacher.reset(np.flatnonzero(dones))

    # ---------------------------------------------------------------------------------------- demonstrations
    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        """SB3's setup; then the demonstrations, if not collected yet.

        SB3 resets the env when ``reset_num_timesteps`` (or on the first call), cutting the running episodes. A
        teacher-labelled buffer first ends its segments (``end_segments``): each env's last row keeps its true next
        observation and becomes a time-limit truncation, so it stays non-terminal although, with
        ``optimize_memory_usage``, ``OffPolicyAlgorithm._setup_learn`` then sets ``replay_buffer.dones[pos - 1] = True``
        for every env (SB3's guard for a buffer that loses that observation; its warning is silenced here).
        """
        if total_timesteps < 0:  # SB3 would return at once, after sizing the buffer below the demonstrations
            raise ValueError(f"learn: total_timesteps must be >= 0, got {total_timesteps}")
        demos_due = not self.demos_collected and self.n_demo_episodes > 0
        if self.teacher is None and self.teacher_source == "argument" and (demos_due or self._labels_online()):
            raise ValueError(
                f"{type(self).__name__} needs a teacher: this model's was given as an instance, which is not saved "
                "with the model; pass teacher=... to load"
            )
        env_reset = reset_num_timesteps or self._last_obs is None  # what BaseAlgorithm._setup_learn decides
        segments_ended = env_reset and isinstance(self.replay_buffer, TeacherLabelled)
        if segments_ended:
            self.replay_buffer.end_segments()
        self._right_size_buffer(total_timesteps, demos_due)
        with warnings.catch_warnings():
            if segments_ended:
                warnings.filterwarnings("ignore", message=_TRUNCATION_WARNING)
            total_timesteps, callback = super()._setup_learn(  # type: ignore[misc]
                total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
            )
        if self.teacher is not None:
            if env_reset:
                self.teacher.reset(np.arange(self.n_envs))
            self.logger.record("teacher/spec", self.teacher_description, exclude="stdout")
            if demos_due:
                self.collect_demonstrations(self.n_demo_episodes, progress_bar=progress_bar)
        return total_timesteps, callback

    def _right_size_buffer(self, total_timesteps: int, demos_due: bool) -> None:
        """Fit a teacher-labelled buffer to this ``learn`` (``TeacherLabelled.right_size``, capped by
        ``buffer_size``): the transitions stored, ``total_timesteps`` more plus one rollout of overshoot, and the
        demonstrations still due, each an upper bound from the env's ``TimeLimit``. Without a known limit where one
        is needed, the full ``buffer_size``. No RNG is drawn, and SB3 samples ``randint(0, pos)`` until the buffer
        is full, so the draws are those of a full-size buffer; it never fills before the bound is reached.
        """
        buffer = self.replay_buffer
        if not isinstance(buffer, TeacherLabelled):
            return
        n_envs, limit = self.n_envs, _max_episode_steps(self.env)
        per_episode = self.train_freq.unit == TrainFrequencyUnit.EPISODE
        if limit is None and (demos_due or per_episode):
            buffer.right_size(buffer.max_buffer_size * n_envs)
            _warn_if_over_memory(buffer)
            return
        rollout = self.train_freq.frequency * (limit if per_episode else 1) * n_envs
        # with several envs, demonstration episodes still running when the count is reached are stored too
        demos = math.ceil(self.n_demo_episodes / n_envs) * limit * n_envs if demos_due else 0
        buffer.right_size(buffer.size() * n_envs + total_timesteps + rollout + demos)
        _warn_if_over_memory(buffer)

    def collect_demonstrations(self, n_episodes: int, progress_bar: bool = False) -> float:
        """Store ``n_episodes`` teacher-acted episodes (``is_demo=True``) and measure ``teacher_reward``.

        Counts whole episodes; with several envs the episodes still running when the count is reached are stored
        but not counted. A return is the sum of the env's original (un-normalised) rewards. With
        ``demo_filter="success"`` only the counted episodes that end in success (``info["is_success"]``, else a
        positive return) are stored (:class:`~sb3_symvd.common.buffers.EpisodeRecorder`); ``teacher_reward`` is
        still the mean over all of them. Afterwards the
        buffer's segments are ended, the env and the teacher are reset, ``num_timesteps`` is untouched. Requires an
        env that was reset (``learn`` calls this itself).
        """
        assert self.env is not None and self.teacher is not None and self._last_obs is not None
        env, returns = self.env, []
        running = np.zeros(env.num_envs)
        bar = _progress_bar(n_episodes, f"demonstrations of {self.teacher!r}") if progress_bar else None
        if self.verbose >= 1:
            limit = _max_episode_steps(env)
            steps = (
                ""
                if limit is None
                else f" (at most {math.ceil(n_episodes / env.num_envs) * limit * env.num_envs} env steps)"
            )
            print(f"Collecting {n_episodes} demonstration episodes of {self.teacher!r}{steps} before learning ...")
        self._collecting_demos, self._demo_steps = True, 0
        filtering = self.demo_filter != "all" and isinstance(self.replay_buffer, TeacherLabelled)
        target = EpisodeRecorder(env.num_envs) if filtering else self.replay_buffer
        try:
            while len(returns) < n_episodes:
                actions, buffer_actions = self._sample_action(0, None, env.num_envs)
                new_obs, rewards, dones, infos = env.step(actions)
                vec_normalize = self._vec_normalize_env
                running += rewards if vec_normalize is None else vec_normalize.get_original_reward()
                self._demo_steps += env.num_envs
                self._store_transition(target, buffer_actions, new_obs, rewards, dones, infos)  # type: ignore[arg-type]
                for idx in np.flatnonzero(dones):
                    returns.append(float(running[idx]))
                    running[idx] = 0.0
                    if bar is not None:
                        bar.update(1)
        finally:
            self._collecting_demos = False
            if bar is not None:
                bar.close()
        if isinstance(target, EpisodeRecorder):
            self._store_successful(target, n_episodes)
        self._restart_episodes()
        self.teacher_reward = float(np.mean(returns))
        self.demos_collected = True
        self._on_demonstrations_collected()
        self.logger.record("rollout/teacher_reward", self.teacher_reward)
        if self.verbose >= 1:
            print(
                f"Teacher {self.teacher!r}: mean reward {self.teacher_reward:.3f} over {len(returns)} demonstration "
                f"episodes ({self._demo_steps} steps)"
            )
        return self.teacher_reward

    def _store_successful(self, recorder: EpisodeRecorder, n_episodes: int) -> None:
        """Store the recorded demonstration episodes (the first ``n_episodes`` to end) that end in success."""
        assert isinstance(self.replay_buffer, TeacherLabelled)
        counted = recorder.episodes[:n_episodes]
        kept = [episode for episode in counted if _succeeded(episode)]
        stored = recorder.write_to(self.replay_buffer, kept)
        self.demo_episodes_stored = len(kept)
        self.logger.record("rollout/demo_episodes_stored", self.demo_episodes_stored)
        if self.verbose >= 1:
            print(
                f"demo_filter='success': stored {len(kept)} of {len(counted)} demonstration episodes "
                f"({stored} transitions)"
            )

    def _restart_episodes(self) -> None:
        """End the buffer's segments and reset the env and the teacher (fresh episodes for the student)."""
        assert self.env is not None and self.teacher is not None
        if isinstance(self.replay_buffer, TeacherLabelled):
            self.replay_buffer.end_segments()
        self._last_obs = self.env.reset()
        self._last_episode_starts = np.ones((self.env.num_envs,), dtype=bool)
        if self._vec_normalize_env is not None:
            self._last_original_obs = self._vec_normalize_env.get_original_obs()
        self.teacher.reset(np.arange(self.env.num_envs))

    def dump_logs(self, *args: Any, **kwargs: Any) -> None:
        if self.teacher_reward is not None:
            self.logger.record("rollout/teacher_reward", self.teacher_reward)
        super().dump_logs(*args, **kwargs)  # type: ignore[misc]

    @classmethod
    def load(cls, *args: Any, **kwargs: Any) -> Any:
        """SB3's ``load``, with an empty teacher-labelled buffer cut to one row per env: SB3's ``_setup_model``
        allocates ``buffer_size`` rows, which ``predict`` never uses; ``learn`` grows it to the run
        (:meth:`_right_size_buffer`) and ``load_replay_buffer`` replaces it."""
        path = args[0] if args else kwargs.get("path")
        if isinstance(path, str | os.PathLike) and not any(Path(p).exists() for p in (path, f"{path}.zip")):
            raise FileNotFoundError(f"{cls.__name__}.load: no saved model at {path}")  # SB3 would name {path}.zip
        model = super().load(*args, **kwargs)  # type: ignore[misc]
        if isinstance(model.replay_buffer, TeacherLabelled) and model.replay_buffer.size() == 0:
            model.replay_buffer.right_size(1)
        return model

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "teacher", "_pending_teacher_actions"]  # type: ignore[misc]


def _succeeded(episode: list[tuple[Any, ...]]) -> bool:
    """Whether a recorded episode (``EpisodeRecorder`` transitions) ended in success: its last info's
    ``is_success`` (the SB3 / rl-zoo3 convention), else a positive return."""
    info = episode[-1][5]
    if "is_success" in info:
        return bool(info["is_success"])
    return float(sum(step[3] for step in episode)) > 0.0


def _env_name(env: Any) -> str:
    """The gymnasium id of a (vectorised) env's first sub-env, else the class name of its unwrapped env."""
    spec = env.get_attr("spec", indices=[0])[0] if hasattr(env, "get_attr") else getattr(env, "spec", None)
    if spec is not None:
        return spec.id
    first = env.envs[0] if hasattr(env, "envs") else env  # DummyVecEnv keeps its envs in process
    return type(getattr(first, "unwrapped", first)).__name__


def _max_episode_steps(env: Any) -> int | None:
    """The ``TimeLimit`` of a (vectorised) env's first sub-env (its wrapper, else its spec), ``None`` if unknown."""
    if env is None:
        return None
    if env.env_is_wrapped(TimeLimit, indices=[0])[0]:
        return int(env.get_attr("_max_episode_steps", indices=[0])[0])
    spec = env.get_attr("spec", indices=[0])[0]
    return getattr(spec, "max_episode_steps", None)


def _sb3_base_name(model: Any) -> str:
    """The SB3 algorithm a model falls back to (``SAC``, ``TD3``)."""
    for cls in type(model).__mro__:
        if cls.__module__.startswith("stable_baselines3."):
            return cls.__name__
    return type(model).__name__


def _warn_if_over_memory(buffer: TeacherLabelled) -> None:
    """SB3's replay-buffer memory warning, for the capacity ``learn`` allocates (the constructor allocates one row
    per env, so SB3's own check at construction sees nothing)."""
    try:
        import psutil  # noqa: PLC0415 (optional, as in SB3)
    except ImportError:
        return
    available = psutil.virtual_memory().available
    if buffer.nbytes > available:
        warnings.warn(
            f"This learn's replay buffer needs {buffer.nbytes / 1e9:.2f}GB > {available / 1e9:.2f}GB available: "
            "pass a smaller buffer_size, or store observations compactly "
            "(replay_buffer_kwargs=dict(obs_storage='uint8'), optimize_memory_usage=True)",
            stacklevel=3,
        )


def _progress_bar(total: int, desc: str) -> Any:
    """A rich tqdm bar of whole episodes, like SB3's ``ProgressBarCallback`` (plain tqdm when rich is missing)."""
    try:
        from tqdm import TqdmExperimentalWarning  # noqa: PLC0415
        from tqdm.rich import tqdm  # noqa: PLC0415

        warnings.filterwarnings("ignore", category=TqdmExperimentalWarning)
    except ImportError:
        from tqdm import tqdm  # noqa: PLC0415
    return tqdm(total=total, desc=desc, unit="episodes")
