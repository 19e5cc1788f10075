"""Replay buffers whose transitions carry the teacher's action for their own observation, stored compactly.

Every row ``(s_t, a_t, r_t, s_{t+1}, done_t)`` also holds ``a_T(s_t)``, the teacher's action for ``s_t`` scaled to
[-1, 1] exactly like SB3 scales the agent's actions (``policy.scale_action``), and an ``is_demo`` flag (the
transition was acted by the teacher during the demonstration prefill). Rows without a teacher label hold NaN.

One buffer per SB3 buffer, each a drop-in for it (same constructor arguments, same sampled fields first):

* :class:`TeacherReplayBuffer` (SB3's ``ReplayBuffer``): Box, Discrete, MultiDiscrete, MultiBinary observations;
* :class:`TeacherNStepReplayBuffer` (``NStepReplayBuffer``): the same, with n-step returns;
* :class:`TeacherDictReplayBuffer` (``DictReplayBuffer``): Dict observations (``MultiInputPolicy``);
* :class:`TeacherHerReplayBuffer` (``HerReplayBuffer``): goal-conditioned Dict observations.

:func:`teacher_buffer_class` picks one. Writing: the algorithm calls ``stage_labels`` before SB3's
``_store_transition`` adds the row, and ``end_segments`` before it resets the env mid-episode (the cut row then
counts as a time-limit truncation: it bootstraps and ends n-step windows and HER episodes).

Storage (``obs_storage``): Box observations can be stored as ``uint8`` (linear quantisation of ``[low, high]`` to
0..255, so the error is at most half a step, ``(high - low) / 510``) or ``float16``; in a Dict, one storage applies
to the image keys (3-d Box) and vector keys keep their dtype, unless given per key. ``optimize_memory_usage=True``
(Box only) keeps one copy of each observation (the next observation of row ``t`` is the observation of row
``t + 1``); unlike SB3's variant it keeps the true last observation of every episode aside, so it also works with
``handle_timeout_termination=True``. Pickling (``save_replay_buffer``) writes only the filled rows;
:meth:`TeacherLabelled.right_size` fits the capacity to a run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples, TensorDict
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

OBS_STORAGE = ("auto", "float32", "float16", "uint8")
#: Observation spaces the teacher buffers store (those SB3's SAC accepts).
SUPPORTED_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Dict)
HER_GOAL_KEYS = ("achieved_goal", "desired_goal")


class TeacherReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` fields (same order, ``discounts`` included) plus the teacher labels.

    ``teacher_actions``: ``(batch, action_dim)`` in [-1, 1], NaN where the row has no label;
    ``is_demo``: ``(batch, 1)``, 1.0 for rows collected by the teacher during the demonstration prefill.
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None
    teacher_actions: th.Tensor
    is_demo: th.Tensor


class TeacherDictReplayBufferSamples(NamedTuple):
    """SB3's ``DictReplayBufferSamples`` fields (same order) plus the teacher labels, as in
    :class:`TeacherReplayBufferSamples`."""

    observations: TensorDict
    actions: th.Tensor
    next_observations: TensorDict
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None
    teacher_actions: th.Tensor
    is_demo: th.Tensor


# ------------------------------------------------------------------------------------------ observation storage
class ObsCodec(NamedTuple):
    """How one observation array is stored: ``storage`` (one of :data:`OBS_STORAGE`) and, for ``"uint8"``, the
    quantisation ``stored = round((obs - low) / step)``."""

    storage: str = "auto"
    low: float = 0.0
    step: float = 1.0

    @classmethod
    def for_space(cls, space: spaces.Space, storage: str, bounds: tuple[float, float] | None = None) -> ObsCodec:
        if storage not in OBS_STORAGE:
            raise ValueError(f"obs_storage must be one of {OBS_STORAGE}, got {storage!r}")
        if storage != "auto" and not isinstance(space, spaces.Box):
            raise ValueError(f"obs_storage={storage!r} is for Box observations, got {space}: use 'auto'")
        if storage != "uint8":
            return cls(storage)
        if bounds is None:
            low, high = float(np.min(space.low)), float(np.max(space.high))
            if not (np.isfinite(low) and np.isfinite(high)):
                raise ValueError(
                    f"obs_storage='uint8' needs finite observation bounds, the space has [{low}, {high}]: "
                    "pass obs_bounds=(low, high)"
                )
        else:
            low, high = float(bounds[0]), float(bounds[1])
        if not high > low:
            raise ValueError(f"obs_bounds must satisfy low < high, got ({low}, {high})")
        return cls(storage, low, (high - low) / 255.0)

    def storage_space(self, space: spaces.Space) -> spaces.Space:
        """The space whose dtype SB3 allocates the storage with."""
        if self.storage == "auto":
            return space
        if self.storage == "uint8":
            return spaces.Box(0, 255, space.shape, dtype=np.uint8)
        return spaces.Box(-np.inf, np.inf, space.shape, dtype=np.dtype(self.storage))

    def encode(self, obs: np.ndarray) -> np.ndarray:
        """Observations -> stored representation (``"auto"``: unchanged)."""
        if self.storage == "auto":
            return obs
        if self.storage != "uint8":
            return np.asarray(obs, dtype=self.storage)
        quantised = np.rint((np.asarray(obs, dtype=np.float32) - self.low) / self.step)
        return np.clip(quantised, 0, 255).astype(np.uint8)

    def decode(self, stored: np.ndarray) -> np.ndarray:
        """Stored representation -> observations (float32 when stored compactly)."""
        if self.storage == "uint8":
            return (stored.astype(np.float32) * self.step + self.low).astype(np.float32)
        if self.storage == "float16":
            return stored.astype(np.float32)
        return stored


def _is_image(space: spaces.Space) -> bool:
    """SB3's convention for image observations: a 3-d Box (channels, height, width)."""
    return isinstance(space, spaces.Box) and len(space.shape) == 3


def _check_space(observation_space: spaces.Space, buffer: str) -> None:
    if not isinstance(observation_space, SUPPORTED_SPACES):
        raise ValueError(
            f"{buffer} stores {', '.join(s.__name__ for s in SUPPORTED_SPACES)} observations (those SB3's SAC "
            f"accepts), got {observation_space}"
        )


def _peek_env_indices(batch_size: int, n_envs: int) -> np.ndarray:
    """The env indices SB3's ``_get_samples`` is about to draw: its first draw from NumPy's global generator,
    replayed here (state saved and restored), so the labels are gathered from the same rows without re-implementing
    SB3's sampling (``test_buffers_*`` check the alignment for every buffer)."""
    state = np.random.get_state()
    env_indices = np.random.randint(0, high=n_envs, size=(batch_size,))
    np.random.set_state(state)
    return env_indices


# ----------------------------------------------------------------------------------------------- labelling
class TeacherLabelled:
    """Base of every replay buffer that stores teacher labels; the algorithms test ``isinstance(buffer,
    TeacherLabelled)``, so Box, Dict, n-step and HER variants all qualify.

    Mixed in before an SB3 buffer class; provides the label storage (``teacher_actions``, ``is_demo``),
    ``stage_labels``, ``end_segments``, labelled sampling, filled-rows pickling and :meth:`right_size`. Subclasses
    set ``samples_type`` and the observation codec (``encode_obs`` / ``decode_obs``).
    """

    samples_type: type = TeacherReplayBufferSamples
    #: Arrays whose first axis is the buffer row (besides ``observations`` / ``next_observations``).
    _row_fields: tuple[str, ...] = ("actions", "rewards", "dones", "timeouts", "teacher_actions", "is_demo")
    #: Arrays whose values are row indices (remapped when the buffer is unrolled by :meth:`right_size`).
    _row_index_fields: tuple[str, ...] = ()
    #: Grow (``_grow_for_add``) instead of wrapping until :meth:`right_size` fits the buffer to a run (a class
    #: default too, for buffers pickled before it existed).
    grow_on_add: bool = False

    # attributes of the SB3 buffer this is mixed into
    buffer_size: int
    n_envs: int
    action_dim: int
    pos: int
    full: bool
    optimize_memory_usage: bool
    observations: Any
    dones: np.ndarray
    timeouts: np.ndarray
    device: th.device

    def _init_labels(self) -> None:
        """Allocate the label arrays; call after the SB3 constructor."""
        self.teacher_actions = np.full((self.buffer_size, self.n_envs, self.action_dim), np.nan, dtype=np.float32)
        self.is_demo = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.max_buffer_size = self.buffer_size  # rows per env, the capacity asked for (``right_size`` bound)
        self.grow_on_add = False
        self._last_done = np.ones(self.n_envs, dtype=bool)  # whether each env's last stored row ended its episode
        self._staged: tuple[np.ndarray | None, bool] | None = None

    # ---------------------------------------------------------------------------------------------- encoding
    def encode_obs(self, obs: Any) -> Any:
        """Observations -> stored representation (identity unless overridden)."""
        return obs

    def decode_obs(self, stored: Any) -> Any:
        """Stored representation -> observations (identity unless overridden)."""
        return stored

    def _normalize_obs(self, obs: Any, env: VecNormalize | None = None) -> Any:
        # SB3's buffers pass every stored observation they return through here: decode first.
        return super()._normalize_obs(self.decode_obs(obs), env)  # type: ignore[misc]

    # ---------------------------------------------------------------------------------------------- writing
    def stage_labels(self, teacher_actions: np.ndarray | None, is_demo: bool = False) -> None:
        """Labels for the next ``add`` call (lets SB3's ``_store_transition`` call ``add`` unchanged).

        :param teacher_actions: ``(n_envs, action_dim)`` scaled to [-1, 1], or ``None`` for "no teacher".
        """
        self._staged = (teacher_actions, is_demo)

    def add(
        self,
        obs: Any,
        next_obs: Any,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        teacher_action: np.ndarray | None = None,
        is_demo: bool | None = None,
    ) -> None:
        """SB3's ``add`` plus the teacher label of ``obs``; without explicit labels the staged ones are used."""
        self._grow_for_add()
        if teacher_action is None and is_demo is None and self._staged is not None:
            teacher_action, is_demo = self._staged
        self._staged = None
        if teacher_action is None:
            self.teacher_actions[self.pos] = np.nan
        else:
            labels = np.asarray(teacher_action, dtype=np.float32)
            self.teacher_actions[self.pos] = labels.reshape(self.n_envs, self.action_dim)
        self.is_demo[self.pos] = float(bool(is_demo))
        self.timeouts[self.pos] = 0.0  # SB3 leaves it when not handling timeouts; clear an old end_segments mark
        self._last_done = np.asarray(done, dtype=bool).reshape(self.n_envs).copy()
        super().add(self.encode_obs(obs), self.encode_obs(next_obs), action, reward, done, infos)  # type: ignore[misc]

    def end_segments(self) -> None:
        """Call before the env is reset mid-episode: the last row of every env whose episode is still running
        becomes a time-limit truncation (``timeouts = 1``: it bootstraps from its stored next observation, ends
        n-step windows and HER episodes there, and stays non-terminal if SB3 later sets its ``dones``)."""
        if self.pos == 0 and not self.full:
            return
        last = (self.pos - 1) % self.buffer_size
        self.timeouts[last, ~self._last_done] = 1.0
        self._last_done[:] = True

    # ---------------------------------------------------------------------------------------------- reading
    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> Any:
        env_indices = _peek_env_indices(len(batch_inds), self.n_envs)
        samples = super()._get_samples(batch_inds, env)  # type: ignore[misc]
        self._patch_samples(samples, batch_inds, env_indices, env)
        return self._labelled(samples, batch_inds, env_indices)

    def _patch_samples(
        self, samples: Any, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None
    ) -> None:
        """Correct SB3's samples of rows ``(batch_inds, env_indices)`` in place (nothing to correct here)."""

    def _labelled(
        self, samples: ReplayBufferSamples | DictReplayBufferSamples, batch_inds: np.ndarray, env_indices: np.ndarray
    ) -> Any:
        """SB3's samples of rows ``(batch_inds, env_indices)`` with those rows' labels appended."""
        return self.samples_type(
            *samples,
            self.to_torch(self.teacher_actions[batch_inds, env_indices]),  # type: ignore[attr-defined]
            self.to_torch(self.is_demo[batch_inds, env_indices].reshape(-1, 1)),  # type: ignore[attr-defined]
        )

    # ---------------------------------------------------------------------------------------- rows and memory
    def _row_arrays(self) -> dict[str, np.ndarray | dict[str, np.ndarray]]:
        """Every array indexed by buffer row (observation dicts as dicts)."""
        names = ["observations", *(["next_observations"] if not self.optimize_memory_usage else [])]
        return {name: getattr(self, name) for name in (*names, *self._row_fields)}

    def _filled_rows(self) -> int:
        """Rows holding data: all when full, else the written ones (plus the pending next observation at ``pos``
        when ``optimize_memory_usage``)."""
        if self.full:
            return self.buffer_size
        return min(self.pos + int(self.optimize_memory_usage), self.buffer_size)

    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's arrays (the preallocated capacity, not only the filled part)."""
        arrays = [a for v in self._row_arrays().values() for a in (v.values() if isinstance(v, dict) else [v])]
        return sum(a.nbytes for a in arrays) + self._extra_nbytes()

    def _extra_nbytes(self) -> int:
        return 0

    def __getstate__(self) -> dict[str, Any]:
        """Pickle (``save_replay_buffer``) only the filled rows; ``__setstate__`` restores the full capacity."""
        state = dict(super().__getstate__())  # type: ignore[misc]
        rows = self._filled_rows()
        for name, value in self._row_arrays().items():
            state[name] = _map_arrays(value, lambda a: a[:rows])
        state["_pickled_rows"] = rows
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        rows, capacity = state.pop("_pickled_rows", None), state["buffer_size"]
        if rows is not None:  # None: pickled whole (before filled-rows pickling)
            for name in ("observations", "next_observations", *self._row_fields):
                if name in state:
                    state[name] = _map_arrays(state[name], lambda a, n=name: _resized(a, rows, capacity, n))
        parent = super()
        if hasattr(parent, "__setstate__"):
            parent.__setstate__(state)  # type: ignore[misc]
        else:
            self.__dict__.update(state)

    def right_size(self, expected_transitions: int) -> None:
        """Fit the capacity to ``min(buffer_size asked for, expected_transitions)`` transitions (all envs together,
        like ``buffer_size``), keeping every stored transition; grows back (up to the size asked for) when called
        again with more.

        Call it when a run's length is known (``total_timesteps`` + demonstration steps, an upper bound): SB3
        allocates ``buffer_size`` rows up front, which for a short run (or ``enjoy``) is mostly never written.
        A full buffer is unrolled first (oldest row first). ``max_buffer_size`` keeps the rows per env asked for.
        """
        if expected_transitions < 1:
            raise ValueError(f"expected_transitions must be >= 1, got {expected_transitions}")
        self.grow_on_add = False
        spare = int(self.optimize_memory_usage)  # the row holding the pending next observation
        stored = self.buffer_size - spare if self.full else self.pos  # transitions per env
        rows = min(self.max_buffer_size, math.ceil(expected_transitions / self.n_envs) + spare)
        keep = stored + spare
        rows = max(rows, keep, 1)
        if rows == self.buffer_size:
            return
        shift = (self.pos + spare) % self.buffer_size if self.full else 0  # oldest row first
        kept_rows = (np.arange(keep) + shift) % self.buffer_size  # copies only those (np.roll would copy all)

        def move(array: np.ndarray, name: str) -> np.ndarray:
            return _resized(array[kept_rows], keep, rows, name)

        for name, value in self._row_arrays().items():
            setattr(self, name, _map_arrays(value, lambda a, n=name: move(a, n)))
        self._remap_rows(lambda row: (row - shift) % self.buffer_size)
        self.buffer_size, self.pos = rows, stored % rows
        self.full = stored == rows

    def _grow_for_add(self) -> None:
        """With ``grow_on_add`` (the algorithms build the buffer with one row per env and ``learn`` sizes it for the
        run), a buffer smaller than the size asked for doubles, up to ``max_buffer_size``, instead of wrapping:
        filled directly (``add`` before ``learn``, as SB3 users fill offline data) it keeps every row, as a
        full-size buffer would."""
        spare = int(self.optimize_memory_usage)  # SB3 writes the next observation at pos + 1
        needed = self.pos + 2 + spare  # room for this row, without wrapping to 0 after it
        if not self.grow_on_add or self.full or self.buffer_size >= self.max_buffer_size or needed <= self.buffer_size:
            return
        rows = min(self.max_buffer_size, max(2 * self.buffer_size, needed))
        self.right_size((rows - spare) * self.n_envs)
        self.grow_on_add = True

    def _remap_rows(self, new_row: Callable[[Any], Any]) -> None:
        """Rewrite stored row indices after :meth:`right_size` unrolled the buffer (``new_row(old) -> new``)."""
        for name in self._row_index_fields:
            setattr(self, name, new_row(getattr(self, name)))


class EpisodeRecorder:
    """Stands in for a teacher-labelled buffer while demonstrations are filtered: SB3's ``_store_transition`` adds
    to it as to the buffer, and it keeps each env's transitions per finished episode (``episodes``, in the order
    they ended); :meth:`write_to` then stores the chosen ones in the real buffer.

    The episodes written are dealt, whole and in order, to the buffer's env columns (each to the shortest column) and
    written row by row through the buffer's own ``add``, so every column is a sequence of episodes. The columns are
    cut to the shortest one's length (a row holds one transition per env): the cut episodes keep their first
    transitions, which end as time-limit truncations (``end_segments``).
    """

    def __init__(self, n_envs: int):
        self.n_envs = n_envs
        self._running: list[list[tuple[Any, ...]]] = [[] for _ in range(n_envs)]
        self.episodes: list[list[tuple[Any, ...]]] = []  # finished, in the order they ended
        self._staged: np.ndarray | None = None

    def stage_labels(self, teacher_actions: np.ndarray | None, is_demo: bool = False) -> None:
        self._staged = teacher_actions

    def add(
        self,
        obs: Any,
        next_obs: Any,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Record one vector step: per env ``(obs, next_obs, action, reward, done, info, label)``."""
        labels = self._staged
        self._staged = None
        for idx in range(self.n_envs):
            row = _map_arrays(obs, lambda a, i=idx: np.array(a[i]))
            next_row = _map_arrays(next_obs, lambda a, i=idx: np.array(a[i]))
            label = None if labels is None else np.array(labels[idx])
            self._running[idx].append((row, next_row, action[idx], reward[idx], done[idx], infos[idx], label))
            if done[idx]:
                self.episodes.append(self._running[idx])
                self._running[idx] = []

    def write_to(self, buffer: TeacherLabelled, episodes: list[list[tuple[Any, ...]]]) -> int:
        """Store ``episodes`` (some of :attr:`episodes`) in ``buffer`` as demonstrations; returns how many
        transitions were stored (rows times ``n_envs``)."""
        columns: list[list[tuple[Any, ...]]] = [[] for _ in range(self.n_envs)]
        for episode in episodes:
            min(columns, key=len).extend(episode)
        rows = min(len(column) for column in columns)
        for t in range(rows):
            step = [column[t] for column in columns]
            labels = None if step[0][6] is None else np.stack([s[6] for s in step])
            buffer.stage_labels(labels, is_demo=True)
            buffer.add(  # type: ignore[attr-defined]
                _stack([s[0] for s in step]),
                _stack([s[1] for s in step]),
                np.stack([s[2] for s in step]),
                np.stack([s[3] for s in step]),
                np.stack([s[4] for s in step]),
                [s[5] for s in step],
            )
        buffer.end_segments()
        return rows * self.n_envs


def _stack(values: list[Any]) -> Any:
    """Per-env observations -> one ``(n_envs, ...)`` array (per key for Dict observations)."""
    if isinstance(values[0], dict):
        return {key: np.stack([v[key] for v in values]) for key in values[0]}
    return np.stack(values)


def _map_arrays(value: Any, fn: Callable[[np.ndarray], np.ndarray]) -> Any:
    """``fn`` applied to an array, or to each array of an observation dict."""
    return {key: fn(array) for key, array in value.items()} if isinstance(value, dict) else fn(value)


def _resized(array: np.ndarray, rows: int, capacity: int, name: str) -> np.ndarray:
    """The first ``rows`` rows of ``array`` in a new array of ``capacity`` rows (unlabelled rows NaN)."""
    shape = (capacity, *array.shape[1:])
    # np.zeros commits pages only when written, so a mostly empty buffer stays small in memory too
    out = np.full(shape, np.nan, array.dtype) if name == "teacher_actions" else np.zeros(shape, array.dtype)
    out[:rows] = array[:rows]
    return out


# --------------------------------------------------------------------------------------------- Box buffers
class TeacherReplayBuffer(TeacherLabelled, ReplayBuffer):
    """``ReplayBuffer`` with a teacher action and a demonstration flag per transition, and compact image storage.

    :param obs_storage: ``"auto"`` (the observation space's dtype), ``"float32"``, ``"float16"`` or ``"uint8"``
        (Box observations only).
    :param obs_bounds: ``(low, high)`` quantisation range for ``"uint8"``; defaults to the observation space's
        bounds, which must then be finite.
    :param optimize_memory_usage: store each observation once (see the module docstring).

    Other parameters (and ``**kwargs``, for the SB3 base) as SB3's ``ReplayBuffer``.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        obs_storage: str = "auto",
        obs_bounds: tuple[float, float] | None = None,
        **kwargs: Any,
    ):
        _check_space(observation_space, type(self).__name__)
        if isinstance(observation_space, spaces.Dict):
            raise ValueError(
                f"{type(self).__name__} is for non-Dict observations, got {observation_space}: use "
                "TeacherDictReplayBuffer (or teacher_buffer_class(observation_space))"
            )
        self.obs_storage = obs_storage
        self.obs_space = observation_space
        self.codec = ObsCodec.for_space(observation_space, obs_storage, obs_bounds)
        # SB3 refuses optimize_memory_usage with timeouts because it loses the last observation of an episode;
        # this buffer keeps those aside (``_episode_end_obs``), so the combination is fine here.
        super().__init__(
            buffer_size,
            self.codec.storage_space(observation_space),
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination and not optimize_memory_usage,
            **kwargs,
        )
        self.handle_timeout_termination = handle_timeout_termination
        self._init_labels()
        #: ``(row, env) -> stored next observation`` for rows whose next observation is not row + 1's observation.
        self._episode_end_obs: dict[tuple[int, int], np.ndarray] = {}

    def encode_obs(self, obs: np.ndarray) -> np.ndarray:
        """Observations (``obs_space`` units) -> stored representation."""
        return self.codec.encode(obs)

    def decode_obs(self, stored: np.ndarray) -> np.ndarray:
        """Stored representation -> observations in ``obs_space`` units (float32 unless stored as-is)."""
        return self.codec.decode(stored)

    def _extra_nbytes(self) -> int:
        return sum(v.nbytes for v in self._episode_end_obs.values())

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        teacher_action: np.ndarray | None = None,
        is_demo: bool | None = None,
    ) -> None:
        if self.optimize_memory_usage:  # row + 1 will hold the reset observation: keep the episode's last aside
            next_obs = np.asarray(next_obs).reshape((self.n_envs, *self.obs_shape))
            for env_idx in range(self.n_envs):
                self._episode_end_obs.pop((self.pos, env_idx), None)
            for env_idx in np.flatnonzero(done):
                self._episode_end_obs[(self.pos, int(env_idx))] = self.encode_obs(next_obs[env_idx])
        super().add(obs, next_obs, action, reward, done, infos, teacher_action, is_demo)

    def end_segments(self) -> None:
        """Also keeps the last rows' next observations aside with ``optimize_memory_usage`` (the next ``add``
        would overwrite them)."""
        if self.optimize_memory_usage and (self.pos > 0 or self.full):
            last = (self.pos - 1) % self.buffer_size
            for env_idx in range(self.n_envs):
                self._episode_end_obs.setdefault((last, env_idx), self.observations[self.pos, env_idx].copy())
        super().end_segments()

    def _patch_samples(
        self, samples: Any, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None
    ) -> None:
        """SB3 reads the next observation of a memory-optimised row from row + 1: not for episode ends."""
        if not self._episode_end_obs:
            return
        for k, key in enumerate(zip(batch_inds.tolist(), env_indices.tolist())):
            if key in self._episode_end_obs:
                samples.next_observations[k] = self.to_torch(self._normalize_obs(self._episode_end_obs[key], env))

    def _remap_rows(self, new_row: Callable[[Any], Any]) -> None:
        super()._remap_rows(new_row)
        self._episode_end_obs = {(int(new_row(r)), e): v for (r, e), v in self._episode_end_obs.items()}


class TeacherNStepReplayBuffer(TeacherReplayBuffer, NStepReplayBuffer):
    """SB3's ``NStepReplayBuffer`` (n-step returns, ``discounts``) with teacher labels: each sampled row carries
    the label of its own ``s_t``, the first observation of its n-step window.

    ``n_steps`` and ``gamma`` as SB3's (pass them in ``replay_buffer_kwargs``), other parameters as
    :class:`TeacherReplayBuffer`'s; ``optimize_memory_usage`` is not supported (as in SB3). Windows end at episode
    ends, time limits and :meth:`end_segments`.
    """


# -------------------------------------------------------------------------------------------- Dict buffers
class TeacherDictReplayBuffer(TeacherLabelled, DictReplayBuffer):
    """``DictReplayBuffer`` with teacher labels (samples: :class:`TeacherDictReplayBufferSamples`).

    :param obs_storage: one storage for every image key (3-d Box; vector keys keep their dtype), or a
        ``{key: storage}`` dict (keys left out: ``"auto"``); values as :class:`TeacherReplayBuffer`'s.
    :param obs_bounds: ``(low, high)`` for every ``"uint8"`` key, or ``{key: (low, high)}``; defaults to each
        key's bounds.
    Other parameters (and ``**kwargs``, for the SB3 base) as SB3's ``DictReplayBuffer``.
    """

    samples_type = TeacherDictReplayBufferSamples

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        obs_storage: str | dict[str, str] = "auto",
        obs_bounds: tuple[float, float] | dict[str, tuple[float, float]] | None = None,
        **kwargs: Any,
    ):
        if not isinstance(observation_space, spaces.Dict):
            raise ValueError(
                f"{type(self).__name__} is for Dict observations, got {observation_space}: use TeacherReplayBuffer"
            )
        for key, space in observation_space.spaces.items():
            _check_space(space, f"{type(self).__name__} (key {key!r})")
        if optimize_memory_usage:
            raise ValueError(f"{type(self).__name__} does not support optimize_memory_usage=True (nor does SB3's)")
        self.obs_storage = obs_storage
        self.obs_space = observation_space
        self.codecs = _dict_codecs(observation_space, obs_storage, obs_bounds)
        storage_space = spaces.Dict({k: self.codecs[k].storage_space(s) for k, s in observation_space.spaces.items()})
        super().__init__(
            buffer_size,
            storage_space,
            action_space,
            device=device,
            n_envs=n_envs,
            handle_timeout_termination=handle_timeout_termination,
            **kwargs,
        )
        self._init_labels()

    def encode_obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Observations -> stored representation, key by key (a new dict: SB3 reshapes the one it is given)."""
        return {key: self.codecs[key].encode(value) for key, value in obs.items()}

    def decode_obs(self, stored: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Stored representation -> observations, key by key."""
        return {key: self.codecs[key].decode(value) for key, value in stored.items()}


def _dict_codecs(
    space: spaces.Dict,
    storage: str | dict[str, str],
    bounds: tuple[float, float] | dict[str, tuple[float, float]] | None,
) -> dict[str, ObsCodec]:
    """One :class:`ObsCodec` per key (a single ``storage`` applies to image keys only)."""
    keys = set(space.spaces)
    for name, given in (("obs_storage", storage), ("obs_bounds", bounds)):
        if isinstance(given, dict) and not set(given) <= keys:
            raise ValueError(f"{name} names keys {sorted(set(given) - keys)} not in the observation space {space}")
    per_key = storage if isinstance(storage, dict) else {k: storage for k, s in space.spaces.items() if _is_image(s)}
    return {
        key: ObsCodec.for_space(sub, per_key.get(key, "auto"), bounds.get(key) if isinstance(bounds, dict) else bounds)
        for key, sub in space.spaces.items()
    }


class TeacherHerReplayBuffer(TeacherDictReplayBuffer, HerReplayBuffer):
    """SB3's ``HerReplayBuffer`` with teacher labels.

    Real transitions keep their labels; relabelled (virtual) transitions are unlabelled (NaN): the teacher acted
    for the episode's own goal, not for the goal HER substitutes, so its action is no target for that goal.
    ``is_demo`` keeps the collected row's flag (who acted is a fact about collection). Samples: real rows first,
    then virtual ones, as SB3's. The goal keys are stored as given (``compute_reward`` reads them raw). Parameters
    as SB3's ``HerReplayBuffer``, plus ``obs_storage`` / ``obs_bounds`` as :class:`TeacherDictReplayBuffer`'s (all
    after ``env`` by keyword).
    """

    _row_fields = (*TeacherLabelled._row_fields, "infos", "ep_start", "ep_length")
    _row_index_fields = ("ep_start", "_current_ep_start")

    def __init__(
        self, buffer_size: int, observation_space: spaces.Dict, action_space: spaces.Space, env: Any, **kwargs
    ):
        super().__init__(buffer_size, observation_space, action_space, env=env, **kwargs)
        if any(self.codecs[key].storage != "auto" for key in HER_GOAL_KEYS):
            raise ValueError(
                f"{type(self).__name__} stores the goal keys {HER_GOAL_KEYS} as given (compute_reward reads them), "
                f"got obs_storage={self.obs_storage!r}"
            )

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> TeacherDictReplayBufferSamples:  # type: ignore[override]
        samples = super().sample(batch_size, env)
        (real_rows, real_envs), (virtual_rows, virtual_envs) = self._sampled_real, self._sampled_virtual
        unlabelled = np.full((len(virtual_rows), self.action_dim), np.nan, dtype=np.float32)
        labels = np.concatenate([self.teacher_actions[real_rows, real_envs], unlabelled])
        is_demo = np.concatenate([self.is_demo[real_rows, real_envs], self.is_demo[virtual_rows, virtual_envs]])
        return TeacherDictReplayBufferSamples(*samples, self.to_torch(labels), self.to_torch(is_demo.reshape(-1, 1)))

    # SB3's ``sample`` splits the batch into real and virtual rows; these record which rows went where.
    def _get_real_samples(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        self._sampled_real = (batch_indices, env_indices)
        return super()._get_real_samples(batch_indices, env_indices, env)

    def _get_virtual_samples(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        self._sampled_virtual = (batch_indices, env_indices)
        return super()._get_virtual_samples(batch_indices, env_indices, env)

    def end_segments(self) -> None:
        """Also closes the cut episodes, so that HER samples them (SB3's ``truncate_last_trajectory``, but the
        cut rows stay non-terminal)."""
        running = np.flatnonzero(~self._last_done)
        super().end_segments()
        for env_idx in running:
            self._compute_episode_length(int(env_idx))


# --------------------------------------------------------------------------------------------- selection
#: SB3 buffer class -> its teacher-labelled twin (what :func:`teacher_buffer_class` maps a user's choice to).
TEACHER_TWINS: dict[type[ReplayBuffer], type[ReplayBuffer]] = {
    ReplayBuffer: TeacherReplayBuffer,
    NStepReplayBuffer: TeacherNStepReplayBuffer,
    DictReplayBuffer: TeacherDictReplayBuffer,
    HerReplayBuffer: TeacherHerReplayBuffer,
}


def teacher_buffer_class(
    observation_space: spaces.Space, n_steps: int = 1, replay_buffer_class: type[ReplayBuffer] | None = None
) -> type[ReplayBuffer]:
    """The teacher-labelled buffer class for an observation space and an n-step return length.

    :param replay_buffer_class: the user's choice, if any: SB3's ``ReplayBuffer``, ``NStepReplayBuffer``,
        ``DictReplayBuffer`` or ``HerReplayBuffer`` map to their teacher twins (:data:`TEACHER_TWINS`), a
        :class:`TeacherLabelled` class is returned as is. With ``n_steps > 1`` the caller passes ``n_steps`` and
        ``gamma`` in ``replay_buffer_kwargs`` (SB3 does that only for its own default buffer).
    :raises ValueError: a space SAC does not store, n-step returns with Dict observations (SB3 2.9 has no n-step
        Dict buffer) or with HER, or a custom buffer class without teacher labels.
    """
    _check_space(observation_space, "teacher_buffer_class")
    if not isinstance(n_steps, int | np.integer) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    is_dict = isinstance(observation_space, spaces.Dict)
    if replay_buffer_class is None:
        chosen = TeacherDictReplayBuffer if is_dict else TeacherReplayBuffer
    elif issubclass(replay_buffer_class, TeacherLabelled):
        chosen = replay_buffer_class
    elif replay_buffer_class in TEACHER_TWINS:
        chosen = TEACHER_TWINS[replay_buffer_class]
    else:
        raise ValueError(
            f"replay_buffer_class={replay_buffer_class.__name__} stores no teacher labels: use one of "
            f"{', '.join(c.__name__ for c in TEACHER_TWINS)} (mapped to their teacher twins) or a subclass of "
            "sb3_symvd.common.buffers.TeacherLabelled"
        )
    if n_steps > 1 and (is_dict or issubclass(chosen, DictReplayBuffer)):
        raise ValueError(
            f"n_steps={n_steps} needs Box, Discrete, MultiDiscrete or MultiBinary observations without HER (SB3 has "
            f"no n-step Dict or HER buffer), got {type(observation_space).__name__} observations and "
            f"{chosen.__name__}: use n_steps=1"
        )
    if n_steps > 1 and chosen is TeacherReplayBuffer:
        chosen = TeacherNStepReplayBuffer
    if issubclass(chosen, DictReplayBuffer) != is_dict:
        kind = "Dict" if issubclass(chosen, DictReplayBuffer) else "non-Dict"
        raise ValueError(f"{chosen.__name__} is for {kind} observations, got {observation_space}")
    return chosen
