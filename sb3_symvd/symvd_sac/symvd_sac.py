"""SymVDSAC: SAC whose actor loss adds a (symmetric) teacher-distillation term with an adaptive weight."""

from __future__ import annotations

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

from sb3_symvd.common.distillation import DistilledSAC
from sb3_symvd.common.hyperparams import typed_init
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
from sb3_symvd.symvd_sac.policies import POLICY_ALIASES

DISTILL_MODES = ("symmetric", "naive", "orbit", "orbit_planar", "none")
#: The modes that label each transition with the teacher's orbit over ``policy.symmetry_group``.
ORBIT_MODES = ("orbit", "orbit_planar")


class SymVDSAC(TeachingMixin, DistilledSAC):
    """SAC distilling a teacher into the actor: ``L_actor = L_SAC + lambda_t * L_dist`` (SymVD, eqs. overall/adaptive).

    ``L_dist`` per sample is ``sum_i m_i (mu_i(s) - a_T,i(s))^2`` with ``mu(s) = tanh(mean)`` the student's
    deterministic action and ``a_T(s)`` the stored teacher action, both in SB3's normalised [-1, 1] action space;
    it is averaged over the batch rows that carry a teacher label (sum over action dims, mean over the batch).
    ``distill="naive"``: ``m = 1`` on every dim; ``"symmetric"``: ``m`` is the invariant mask of
    ``policy.symmetry_group`` (C4: ``[1, 0, 0, 1, 1]``) or ``distill_mask``; ``"none"``: plain SAC (a teacher, if
    given, still fills the demonstrations); ``"orbit"``: ``m = 1`` on the orbit target ``a_bar(s) = mean_g R_g^-1
    a_T(L_g s)`` over ``policy.symmetry_group`` (:meth:`~sb3_symvd.symmetry.SymmetryGroup.orbit_average`), stored
    instead of ``a_T(s)``: the teacher's equivariant part on every dim, its symmetry-breaking part removed. It needs a
    teacher that acts on observations (``Teacher.acts_on_observations``: ``PolicyTeacher`` of an SB3 / DrQ-fD /
    TD3+BC model), queried once per step on the ``|G|`` transformed observations. ``"orbit_planar"``: the same, but
    only the components the group moves (C4: the planar ``dx, dy``) take the orbit target; the invariant ones keep
    the teacher's own ``a_T(s)``, as under ``"symmetric"``. Why: averaging an invariant component over ``L_g s``
    mixes in the teacher's answers on turned scenes it never saw, and for the gripper command that destroys the
    teacher (its C4 orbit average scores 0.00-0.04 on pulling, drawer and stacking against 0.32-0.60 for the
    teacher and 0.24-0.44 with only the planar move averaged: ``results/teachers/what_the_losses_keep.py``).
    Critic and entropy updates are SAC's.

    The teacher (:class:`~sb3_symvd.common.teaching.TeachingMixin`) is queried once per transition at collection
    time on the env's current state and its action is stored, scaled with ``policy.scale_action``, in a
    teacher-labelled replay buffer (:mod:`sb3_symvd.common.buffers`, chosen for the observation space and
    ``n_steps``). Before the first ``learn``, ``n_demo_episodes`` teacher-acted episodes are stored
    (``is_demo=True``); their mean return is ``teacher_reward`` and ``R_target = target_alpha * teacher_reward``
    unless ``target_reward`` is given. These demonstration steps do not count in ``num_timesteps``: ``learn(n)``
    still takes ``n`` student steps, and ``learning_starts`` counts student steps (default 0: the demonstrations are
    already in the buffer).

    Without a teacher (``teacher=None`` on an env that is not one of the package's tasks) ``SymVDSAC`` is SB3's
    ``SAC``: no demonstrations, SB3's own replay buffer, ``train/lambda`` logged as 0.

    :param teacher: a :class:`Teacher`, a spec for ``sb3_symvd.teachers.make_teacher`` (``"planner"`` or a dict such
        as ``{"kind": "planner"}``), or ``None``: the default teacher of the package task the env runs
        (``sb3_symvd.envs.TASK_TABLE``: its calibrated teacher, else its imperfect planner), or no teacher on other
        envs (one warning). A spec is saved with the model and resolved again by ``load``; an instance is not (pass
        ``teacher=`` to ``load``).
    :param distill: ``"symmetric"``, ``"naive"``, ``"orbit"``, ``"orbit_planar"`` or ``"none"``.
    :param distill_mask: explicit per-dim mask (list of 0/1) overriding the group's invariant mask; only with
        ``distill="symmetric"`` (an error otherwise).
    :param lambda_schedule: ``"pd"`` (the PD controller) or ``"constant"`` (``lambda = lambda_init``).
    :param lambda_init: ``lambda_0``.
    :param lambda_max: upper clip of lambda.
    :param kp: PD proportional gain per measurement, a fraction of ``lambda_max`` per unit of reward; positive = the
        paper's sign, negative = the adaptive_bc sign (see :mod:`~sb3_symvd.symvd_sac.lambda_controller`).
    :param kd: PD derivative gain per measurement, a fraction of ``lambda_max`` per unit of reward drop.
    :param target_reward: ``R_target``; by default ``target_alpha * teacher_reward``.
    :param target_alpha: ``alpha`` of ``R_target = alpha * R_teacher`` (paper: 1.05).
    :param ema_factor: EMA weight of the newest measurement in ``R_avg``.
    :param kd_deadband: drops within this many running standard deviations of the measurements leave the D term at 0
        (window noise); 0 is the paper's D term.
    :param lambda_update: ``"episode"`` (one measurement per ``lambda_window`` finished training episodes, their mean
        return) or ``"eval"`` (one per evaluation, its mean).
    :param lambda_window: episodes per measurement.
    :param lambda_eval_env: env evaluated every ``eval_freq`` steps for ``lambda_update="eval"``; without it the
        controller follows the run's ``EvalCallback`` (rl-zoo3 adds one).
    :param eval_freq: callback calls (env steps per env, as for SB3's ``EvalCallback``) between the controller's own
        evaluations.
    :param n_eval_episodes: episodes per evaluation.
    :param n_demo_episodes: teacher episodes stored before learning (paper: 100).

    The other parameters are SAC's (defaults as SAC's except ``buffer_size=100_000`` and ``batch_size=64``, the
    paper's, and ``learning_starts=0``).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {**SAC.policy_aliases, **POLICY_ALIASES}

    @typed_init  # keyword types and names checked before anything is built
    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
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
        eval_freq: int = 500,
        n_eval_episodes: int = 10,
        n_demo_episodes: int = 100,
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
    ):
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
        self._init_teaching(teacher, n_demo_episodes)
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
        self.distill = distill
        self.distill_mask = None if distill_mask is None else [float(m) for m in distill_mask]
        self.lambda_schedule = lambda_schedule
        self.target_alpha = target_alpha
        self.lambda_update = lambda_update
        self.lambda_window = lambda_window
        self.lambda_eval_env = None if lambda_eval_env is None else self._wrap_env(lambda_eval_env, verbose)
        self.eval_freq = eval_freq
        self.n_eval_episodes = n_eval_episodes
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
        super()._setup_model()
        if self.teacher is not None and self.distill in ORBIT_MODES:
            self._check_orbit_teacher()
        self._mask = None if self.teacher is None else th.as_tensor(self._resolve_mask(), device=self.device)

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
                eval_freq=self.eval_freq,
                n_eval_episodes=self.n_eval_episodes,
                verbose=self.verbose,
            )
            for child in callbacks:
                lambda_callback.attach_eval_callback(child)
            callback = [*callbacks, lambda_callback]
        return super()._init_callback(callback, progress_bar)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "lambda_eval_env", "_mask"]
