"""SymVDSAC: SAC whose actor loss adds a (symmetric) teacher-distillation term with an adaptive weight."""

from __future__ import annotations

import logging
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, ConvertCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_symvd.common.atomic import AtomicSaveMixin
from sb3_symvd.common.distillation import DistilledSAC
from sb3_symvd.common.hyperparams import check_value_ranges, typed_init
from sb3_symvd.common.teaching import TeacherArg, TeachingMixin
from sb3_symvd.symmetry import SymmetryGroup, action_layout_of
from sb3_symvd.symvd_sac.lambda_controller import (
    DEFAULT_EMA_FACTOR,
    DEFAULT_KD,
    DEFAULT_KD_DEADBAND,
    DEFAULT_KP,
    DEFAULT_LAMBDA_MAX,
    DEFAULT_LAMBDA_WINDOW,
    LAMBDA_SCHEDULES,
    LambdaCallback,
    PDLambdaController,
)
from sb3_symvd.symvd_sac.policies import CPU_PRESET_POLICY_KWARGS, POLICY_ALIASES, EquiCnnPolicy

logger = logging.getLogger(__name__)

#: Constructor parameters (and saved attributes) renamed: old name -> new name.
RENAMED_PARAMETERS = {"eval_freq": "lambda_eval_freq", "n_eval_episodes": "lambda_eval_episodes"}

DISTILL_MODES = ("symmetric", "naive", "orbit", "orbit_planar", "none")
#: The modes that label each transition with the teacher's orbit over ``policy.symmetry_group``.
ORBIT_MODES = ("orbit", "orbit_planar")


class SymVDSAC(TeachingMixin, AtomicSaveMixin, DistilledSAC):
    """SAC distilling a teacher into the actor: ``L_actor = L_SAC + lambda_t * L_dist`` (SymVD, eqs. overall/adaptive).

    ``L_dist`` per sample is ``sum_i m_i (mu_i(s) - a_T,i(s))^2``, with ``mu(s) = tanh(mean)`` the student's
    deterministic action and ``a_T(s)`` the teacher's action stored with ``s`` (both in SB3's [-1, 1] action
    units), averaged over the batch rows that carry a label. The teacher
    (:class:`~sb3_symvd.common.teaching.TeachingMixin`) is queried once per transition at collection time; before the
    first ``learn``, ``n_demo_episodes`` teacher-acted episodes are stored (they do not count in ``num_timesteps``)
    and their mean return is ``teacher_reward``. Critic and entropy updates are SAC's. Without a teacher, on an env
    that is not one of the package's tasks, it is SB3's ``SAC`` (one logging warning).

    SAC's parameters come first, in SAC's order and with SAC's defaults except ``buffer_size``, ``batch_size`` (the
    paper's) and ``learning_starts``; SymVD's are keyword-only.

    :param policy: the policy model to use (``EquiCnnPolicy``, ``CnnPolicy``, ``MlpPolicy``, ...)
    :param env: the environment to learn from (a package env id such as ``"symvd/BlockReaching-v0"`` works as a string)
    :param learning_rate: learning rate of the Adam optimisers (a float or a schedule of the progress remaining)
    :param buffer_size: size of the replay buffer (paper: 100,000); with a teacher, ``learn`` allocates what the run
        needs, at most this
    :param learning_starts: student steps before learning starts (0: the demonstrations are already stored)
    :param batch_size: minibatch size of each gradient update (paper: 64)
    :param tau: the soft update coefficient ("Polyak update", between 0 and 1)
    :param gamma: the discount factor
    :param train_freq: update the model every ``train_freq`` steps, or a tuple such as ``(5, "step")``
    :param gradient_steps: gradient updates after each rollout (-1: as many as env steps collected)
    :param action_noise: the action noise (``None`` by default), see SB3's ``common.noise``
    :param replay_buffer_class: replay buffer class; with a teacher, its teacher-labelled twin is used
        (:func:`~sb3_symvd.common.buffers.teacher_buffer_class`)
    :param replay_buffer_kwargs: keyword arguments of the replay buffer (e.g. ``obs_storage="uint8"``)
    :param optimize_memory_usage: store each observation once in the replay buffer
    :param n_steps: n-step returns for the critic (SB3's ``NStepReplayBuffer``) when > 1
    :param ent_coef: entropy coefficient, or ``"auto"`` / ``"auto_0.1"`` to learn it (from that initial value)
    :param target_update_interval: gradient steps between target network updates
    :param target_entropy: target entropy when learning ``ent_coef``
    :param use_sde: use generalized State Dependent Exploration (gSDE) instead of action noise
    :param sde_sample_freq: sample a new gSDE noise matrix every n steps (-1: once per rollout)
    :param use_sde_at_warmup: use gSDE instead of uniform sampling before learning starts
    :param stats_window_size: window size of the rollout logging (episodes)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments of the policy (``EquiCnnPolicy``: ``n_hidden``, ``encoder``, ...)
    :param verbose: 0 no output, 1 info messages (the teacher, the demonstrations), 2 debug messages
    :param seed: seed of the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code runs; ``"auto"``: the GPU if possible
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    :param teacher: a :class:`~sb3_symvd.teachers.base.Teacher`, a ``make_teacher`` spec (``"planner"``, a dict), or
        ``None``: the default teacher of the package task the env runs. A spec is saved with the model, an instance
        is not (pass ``teacher=`` to ``load``)
    :param distill: ``"symmetric"`` (mask ``m``: the invariant dims of the policy's group), ``"naive"`` (every dim),
        ``"orbit"`` / ``"orbit_planar"`` (the teacher's orbit average as target) or ``"none"`` (plain SAC)
    :param distill_mask: explicit 0/1 mask per action dim, only with ``distill="symmetric"``
    :param lambda_schedule: ``"pd"`` (the PD controller) or ``"constant"`` (``lambda = lambda_init``)
    :param lambda_init: ``lambda_0``
    :param lambda_max: upper clip of lambda
    :param kp: PD proportional gain per measurement, a fraction of ``lambda_max`` per unit of reward (signed)
    :param kd: PD derivative gain per measurement, a fraction of ``lambda_max`` per unit of reward drop
    :param target_reward: ``R_target``; by default ``target_alpha * teacher_reward``
    :param target_alpha: ``alpha`` of ``R_target = alpha * R_teacher`` (paper: 1.05)
    :param ema_factor: EMA weight of the newest measurement in ``R_avg``
    :param kd_deadband: running standard deviations a drop must exceed to count in the D term (0: the paper's)
    :param lambda_update: ``"episode"`` (one measurement per ``lambda_window`` training episodes) or ``"eval"``
    :param lambda_window: training episodes per measurement
    :param lambda_eval_env: env the controller evaluates on for ``lambda_update="eval"`` (else the run's
        ``EvalCallback``)
    :param lambda_eval_freq: callback calls (env steps per env) between the controller's own evaluations
    :param lambda_eval_episodes: episodes per controller evaluation
    :param n_demo_episodes: teacher episodes stored before learning (paper: 100)
    :param demo_filter: ``"all"`` (the paper: every demonstration episode is stored) or ``"success"`` (only those
        that end in success; ``teacher_reward`` is still measured over all of them)
    :param demo_bc: distil every action dim on the demonstration rows (a full-action BC term, as SACfD's expert
        loss), ``distill``'s mask on the student's own rows; ``False`` (the paper): one mask for all rows
    :param eval_freq: deprecated name of ``lambda_eval_freq``
    :param n_eval_episodes: deprecated name of ``lambda_eval_episodes``
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {**SAC.policy_aliases, **POLICY_ALIASES}

    @typed_init  # keyword types and names checked before anything is built
    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 100_000,
        learning_starts: int = 0,
        batch_size: int = 64,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        *,
        teacher: TeacherArg = None,
        distill: str = "symmetric",
        distill_mask: list[float] | None = None,
        lambda_schedule: str = "pd",
        lambda_init: float = 1.0,
        lambda_max: float = DEFAULT_LAMBDA_MAX,
        kp: float = DEFAULT_KP,
        kd: float = DEFAULT_KD,
        target_reward: float | None = None,
        target_alpha: float = 1.05,
        ema_factor: float = DEFAULT_EMA_FACTOR,
        kd_deadband: float = DEFAULT_KD_DEADBAND,
        lambda_update: str = "episode",
        lambda_window: int = DEFAULT_LAMBDA_WINDOW,
        lambda_eval_env: GymEnv | None = None,
        lambda_eval_freq: int = 500,
        lambda_eval_episodes: int = 10,
        n_demo_episodes: int = 100,
        demo_filter: str = "all",
        demo_bc: bool = False,
        eval_freq: int | None = None,
        n_eval_episodes: int | None = None,
    ):
        lambda_eval_freq = _renamed("eval_freq", eval_freq, lambda_eval_freq)
        lambda_eval_episodes = _renamed("n_eval_episodes", n_eval_episodes, lambda_eval_episodes)
        check_value_ranges(locals(), type(self).__name__)  # positional arguments too, before anything is built
        if distill not in DISTILL_MODES:
            raise ValueError(f"distill must be one of {DISTILL_MODES}, got {distill!r}")
        if distill_mask is not None and distill != "symmetric":
            # naive/orbit distil every dim and none distils nothing: a mask there would be silently ignored
            raise ValueError(
                f"distill_mask selects the dims of distill='symmetric', but distill={distill!r}: drop distill_mask, "
                "or use distill='symmetric'"
            )
        if lambda_schedule not in LAMBDA_SCHEDULES:
            raise ValueError(f"lambda_schedule must be one of {LAMBDA_SCHEDULES}, got {lambda_schedule!r}")
        if demo_bc and distill == "none":
            raise ValueError("demo_bc=True adds a BC term to the distillation loss, but distill='none' has none")
        self._init_teaching(teacher, n_demo_episodes, demo_filter)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=None if policy_kwargs is None else dict(policy_kwargs),  # SB3 writes use_sde into it
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if verbose >= 1 and str(device).startswith("cuda") and self.device.type != "cuda":
            print(f"{type(self).__name__}: device={device!r} requested but CUDA is not available: using {self.device}")
        self.distill = distill
        self.distill_mask = None if distill_mask is None else [float(m) for m in distill_mask]
        self.demo_bc = demo_bc
        self.lambda_schedule = lambda_schedule
        self.target_alpha = target_alpha
        self.lambda_update = lambda_update
        self.lambda_window = lambda_window
        self.lambda_eval_env = None if lambda_eval_env is None else self._wrap_env(lambda_eval_env, verbose)
        self.lambda_eval_freq = lambda_eval_freq
        self.lambda_eval_episodes = lambda_eval_episodes
        self.lambda_controller = PDLambdaController(
            lambda_init=lambda_init,
            lambda_max=lambda_max,
            kp=kp,
            kd=kd,
            target_reward=target_reward,
            ema_factor=ema_factor,
            kd_deadband=kd_deadband,
        )
        self._mask: th.Tensor | None = None
        if _init_setup_model:
            self._setup_model()
            if target_reward is not None:
                self._check_target_reward(target_reward)

    # ------------------------------------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        for old, new in RENAMED_PARAMETERS.items():  # a model saved under the old names (load sets them)
            if old in self.__dict__:
                setattr(self, new, self.__dict__.pop(old))
        super()._setup_model()
        if self.teacher is not None and self.distill in ORBIT_MODES:
            self._check_orbit_teacher()
        self._mask = None if self.teacher is None else th.as_tensor(self._resolve_mask(), device=self.device)

    def _setup_learn(self, total_timesteps: int, *args: Any, **kwargs: Any) -> tuple[int, BaseCallback]:
        _note_paper_network_on_cpu(self.policy, self.device)
        return super()._setup_learn(total_timesteps, *args, **kwargs)

    def _check_orbit_teacher(self) -> None:
        """The orbit modes need a group, image observations to transform and a teacher that acts on them."""
        assert self.teacher is not None
        if getattr(self.policy, "symmetry_group", None) is None:
            raise ValueError(
                f"distill={self.distill!r} averages the teacher over a symmetry group, but "
                f"{type(self.policy).__name__} has no `symmetry_group`: use policy='EquiCnnPolicy'"
            )
        if not isinstance(self.observation_space, spaces.Box) or len(self.observation_space.shape) < 2:
            raise ValueError(
                f"distill={self.distill!r} transforms image observations (..., H, W), got {self.observation_space}"
            )
        if not self.teacher.acts_on_observations:
            raise ValueError(
                f"distill={self.distill!r} queries the teacher on the transformed observations L_g s, but "
                f"{self.teacher!r} reads {self.teacher.reads}. Use a teacher that acts on the student's observation "
                "(PolicyTeacher of an SB3, DrQ-fD or TD3+BC model), or distill='symmetric'"
            )

    def _orbit_group(self) -> SymmetryGroup | None:
        return self.policy.symmetry_group if self.distill in ORBIT_MODES else None

    def _orbit_keeps_own(self, group: SymmetryGroup) -> np.ndarray | None:
        return group.invariant_mask().astype(bool) if self.distill == "orbit_planar" else None

    def _resolve_mask(self) -> np.ndarray:
        """The per-dim distillation mask ``m``, float32 (ones for naive and the orbit modes, zeros for none)."""
        action_dim = int(np.prod(self.action_space.shape))
        if self.distill == "none":
            return np.zeros(action_dim, dtype=np.float32)
        if self.distill in ("naive", *ORBIT_MODES):
            return np.ones(action_dim, dtype=np.float32)
        if self.distill_mask is not None:
            mask = np.asarray(self.distill_mask, dtype=np.float32)
        else:
            group = getattr(self.policy, "symmetry_group", None) or self._task_group()
            if group is None:
                raise ValueError(
                    f"distill='symmetric' needs the invariant mask of a symmetry group, but "
                    f"{type(self.policy).__name__} has no `symmetry_group` and the env declares no `action_layout`: "
                    "use policy='EquiCnnPolicy', or pass distill_mask=[1, 0, 0, 1, 1] (one 0/1 per action dim), or "
                    "distill='naive'"
                )
            mask = np.asarray(group.invariant_mask(), dtype=np.float32)
        if mask.shape != (action_dim,) or not np.all(np.isin(mask, (0.0, 1.0))):
            raise ValueError(f"distill mask must be {action_dim} values in {{0, 1}}, got {mask.tolist()}")
        return mask

    def _task_group(self) -> SymmetryGroup | None:
        """C4 on the env's declared ``action_layout`` (the package's tasks), for a policy without a group: the mask
        is a property of the task's symmetry acting on actions, not of the network (configuration (2) with
        ``distill="symmetric"`` on a ``CnnPolicy``). ``None`` when the env declares no layout."""
        assert self.env is not None
        if not self.env.has_attr("action_layout"):
            return None
        return SymmetryGroup(4, layout=action_layout_of(self.env))

    def _check_target_reward(self, target: float) -> None:
        """``target`` must be finite and, if the env declares ``reward_range`` (Gymnasium >= 1.0 envs need not), lie
        in ``reward_range * max_episode_steps`` (or in ``reward_range`` itself when the spec has no step limit)."""
        if not np.isfinite(target):
            raise ValueError(f"target_reward must be finite, got {target}")
        try:
            low, high = self.env.get_attr("reward_range", indices=[0])[0]  # type: ignore[union-attr]
        except AttributeError:
            return  # Gymnasium >= 1.0 envs need not declare it; nothing to check against.
        spec = self.env.get_attr("spec", indices=[0])[0]  # type: ignore[union-attr]
        horizon = getattr(spec, "max_episode_steps", None)
        lo, hi = (low, high) if horizon is None else (min(low * horizon, low), max(high * horizon, high))
        if not lo <= target <= hi:
            over = "(no max_episode_steps: taken as the return range)" if horizon is None else f"over {horizon} steps"
            raise ValueError(
                f"target_reward={target} is outside the episode-return range [{lo}, {hi}] implied by the env's "
                f"reward_range {(low, high)} {over}"
            )

    @property
    def lambda_(self) -> float:
        """The current distillation weight ``lambda_t``."""
        return float(self.lambda_controller.lam)

    # -------------------------------------------------------------------------------------------- training
    def _distillation_term(self) -> tuple[float, th.Tensor] | None:
        """``(lambda_t, m)``; ``None`` (plain SAC) for ``distill="none"`` or without a teacher."""
        if not self._distilling():
            return None
        assert self._mask is not None
        return self.lambda_, self._mask

    def _batch_mask(self, mask: th.Tensor, replay_data: Any) -> th.Tensor:
        """With ``demo_bc``, every dim on the demonstration rows: ``(batch, d)``; else ``mask`` itself."""
        if not self.demo_bc:
            return mask
        return th.where(replay_data.is_demo > 0, th.ones_like(mask), mask)

    def _distilling(self) -> bool:
        return self.distill != "none" and self.teacher is not None

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """:class:`DistilledSAC`'s update with ``w = lambda_t``; also logs ``train/lambda`` (0 when not distilling)."""
        super().train(gradient_steps, batch_size)
        self.logger.record("train/lambda", self.lambda_ if self._distilling() else 0.0)

    # ------------------------------------------------------------------------------------------------ teaching
    def _labels_online(self) -> bool:
        return self.distill != "none"

    def _on_demonstrations_collected(self) -> None:
        if self.lambda_controller.target_reward is None:
            # not range-checked: a perfect teacher gives an unreachable target, which keeps lambda at its clip
            self.lambda_controller.target_reward = self.target_alpha * self.teacher_reward

    def _uses_pd_controller(self) -> bool:
        return self.lambda_schedule == "pd" and self._distilling()

    # ------------------------------------------------------------------------------------------- callbacks
    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's callback setup, plus the :class:`LambdaCallback` driving the PD controller (after the user's)."""
        if self._uses_pd_controller():
            if self.lambda_controller.target_reward is None and (self.demos_collected or self.n_demo_episodes == 0):
                raise ValueError(
                    "lambda_schedule='pd' needs R_target: pass target_reward=..., or n_demo_episodes > 0 to measure "
                    "the teacher (R_target = target_alpha * teacher_reward)"
                )
            callbacks = [] if callback is None else list(callback) if isinstance(callback, list) else [callback]
            callbacks = [c if isinstance(c, BaseCallback) else ConvertCallback(c) for c in callbacks]
            lambda_callback = LambdaCallback(
                update=self.lambda_update,
                window=self.lambda_window,
                eval_env=self.lambda_eval_env,
                eval_freq=self.lambda_eval_freq,
                n_eval_episodes=self.lambda_eval_episodes,
                verbose=self.verbose,
            )
            for child in callbacks:
                lambda_callback.attach_eval_callback(child)
            callback = [*callbacks, lambda_callback]
        return super()._init_callback(callback, progress_bar)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "lambda_eval_env", "_mask"]


_cpu_note_given = False


def _note_paper_network_on_cpu(policy: BasePolicy, device: th.device) -> None:
    """Once per process: training the paper-sized ``EquiCnnPolicy`` on a CPU takes seconds per update. The paper's
    size stays the default (a saved model's architecture should not depend on the machine it was built on); the
    note names the CPU preset instead."""
    global _cpu_note_given
    paper_sized = isinstance(policy, EquiCnnPolicy) and policy.n_hidden >= 64 and policy.encoder == "reference"
    if _cpu_note_given or device.type != "cpu" or not paper_sized or (policy.image_size or 0) < 128:
        return
    _cpu_note_given = True
    logger.warning(
        "SymVDSAC: training the paper-sized EquiCnnPolicy (n_hidden=%d, encoder='reference', %dx%d images) on the "
        "CPU takes seconds per update (time it: python benchmarks/bench_sac_update.py --only symvdsac-n64-128). For "
        "a CPU-sized network pass policy_kwargs=%r (sb3_symvd.symvd_sac.policies.CPU_PRESET_POLICY_KWARGS['fast']).",
        policy.n_hidden,
        policy.image_size,
        policy.image_size,
        CPU_PRESET_POLICY_KWARGS["fast"],
    )


def _renamed(old: str, old_value: int | None, new_value: int) -> int:
    """The value of a renamed parameter: the deprecated name's, with a warning, when it was given."""
    if old_value is None:
        return new_value
    new = RENAMED_PARAMETERS[old]
    logger.warning(
        "SymVDSAC: %s is deprecated and will be removed in a future release; use %s=%r (the lambda controller's "
        "evaluations, not EvalCallback's)",
        old,
        new,
        old_value,
    )
    return old_value
