"""SymVDSAC: SAC whose actor loss adds a (symmetric) teacher-distillation term with an adaptive weight."""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, ConvertCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_symvd.common.buffers import TeacherReplayBuffer, TeacherReplayBufferSamples
from sb3_symvd.symvd_sac.lambda_controller import (
    DEFAULT_KD,
    DEFAULT_KP,
    LAMBDA_SCHEDULES,
    LambdaCallback,
    PDLambdaController,
)
from sb3_symvd.symvd_sac.policies import POLICY_ALIASES
from sb3_symvd.teachers.base import Teacher
from sb3_symvd.teachers.demos import collect_teacher_episodes

SelfSymVDSAC = TypeVar("SelfSymVDSAC", bound="SymVDSAC")

DISTILL_MODES = ("symmetric", "naive", "none")


class DistilledSAC(SAC):
    """SAC whose actor loss adds a weighted distillation term, ``L_actor = L_SAC + w * L_dist``: the update shared by
    :class:`SymVDSAC` (``w = lambda_t``) and DrQ-fD (``w = bc_coef``).

    ``L_dist`` is :func:`distillation_loss` of the student's ``mu(s) = tanh(mean)`` and the batch's stored teacher
    actions (only the rows with a label count). Subclasses set ``(w, m)`` in :meth:`_distillation_term` (``None``:
    plain SAC; otherwise batches must be :class:`TeacherReplayBufferSamples`), may transform every sampled batch in
    :meth:`_sample_batch` (e.g. augmentation) and name the logged term with ``distill_log_key``.
    """

    replay_buffer: ReplayBuffer
    distill_log_key: ClassVar[str] = "train/distill_loss"

    def _sample_batch(self, batch_size: int) -> ReplayBufferSamples | TeacherReplayBufferSamples:
        """The replay batch of one gradient step (SB3's sampling)."""
        return self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)

    def _distillation_term(self) -> tuple[float, th.Tensor] | None:
        """``(w, m)`` for this ``train`` call: the weight and the ``(action_dim,)`` 0/1 mask; ``None``: plain SAC."""
        return None

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """SAC's update; the actor loss adds ``w * L_dist``. The actor's distribution parameters are computed once
        per step and reused for the SAC term and the distillation term; the critic's weights get no gradient from
        the actor loss."""
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)

        logs: dict[str, list[float]] = {k: [] for k in ("ent_coef", "ent_coef_loss", "sac", "dist", "actor", "critic")}
        term = self._distillation_term()
        for gradient_step in range(gradient_steps):
            replay_data = self._sample_batch(batch_size)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()

            mean_actions, log_std, dist_kwargs = self.actor.get_action_dist_params(replay_data.observations)
            actions_pi, log_prob = self.actor.action_dist.log_prob_from_params(mean_actions, log_std, **dist_kwargs)
            log_prob = log_prob.reshape(-1, 1)

            ent_coef = self._update_ent_coef(log_prob, logs)

            with th.no_grad():
                next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
                next_q_values = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
                next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
                next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values

            current_q_values = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = 0.5 * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            assert isinstance(critic_loss, th.Tensor)
            logs["critic"].append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            trainable = [p for p in self.critic.parameters() if p.requires_grad]
            for param in trainable:
                param.requires_grad_(False)
            try:
                q_values_pi = th.cat(self.critic(replay_data.observations, actions_pi), dim=1)
            finally:
                for param in trainable:
                    param.requires_grad_(True)
            min_qf_pi, _ = th.min(q_values_pi, dim=1, keepdim=True)
            sac_loss = (ent_coef * log_prob - min_qf_pi).mean()
            actor_loss = sac_loss
            if term is not None:
                weight, mask = term
                dist_loss = distillation_loss(th.tanh(mean_actions), replay_data.teacher_actions, mask)
                actor_loss = sac_loss + weight * dist_loss
                logs["dist"].append(dist_loss.item())
            logs["sac"].append(sac_loss.item())
            logs["actor"].append(actor_loss.item())
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(logs["ent_coef"]))
        self.logger.record("train/actor_loss", np.mean(logs["actor"]))
        self.logger.record("train/sac_actor_loss", np.mean(logs["sac"]))
        self.logger.record("train/critic_loss", np.mean(logs["critic"]))
        if logs["dist"]:
            self.logger.record(self.distill_log_key, np.mean(logs["dist"]))
        if logs["ent_coef_loss"]:
            self.logger.record("train/ent_coef_loss", np.mean(logs["ent_coef_loss"]))

    def _update_ent_coef(self, log_prob: th.Tensor, logs: dict[str, list[float]]) -> th.Tensor:
        """SAC's entropy-temperature step; returns the (detached) coefficient used by this gradient step."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            logs["ent_coef"].append(self.ent_coef_tensor.item())
            return self.ent_coef_tensor
        ent_coef = th.exp(self.log_ent_coef.detach())
        ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        logs["ent_coef"].append(ent_coef.item())
        logs["ent_coef_loss"].append(ent_coef_loss.item())
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        self.ent_coef_optimizer.step()
        return ent_coef


class SymVDSAC(DistilledSAC):
    """SAC distilling a teacher into the actor: ``L_actor = L_SAC + lambda_t * L_dist`` (SymVD, eqs. overall/adaptive).

    ``L_dist`` per sample is ``sum_i m_i (mu_i(s) - a_T,i(s))^2`` with ``mu(s) = tanh(mean)`` the student's
    deterministic action and ``a_T(s)`` the stored teacher action, both in SB3's normalised [-1, 1] action space;
    it is averaged over the batch rows that carry a teacher label (sum over action dims, mean over the batch).
    ``distill="naive"``: ``m = 1`` on every dim; ``"symmetric"``: ``m`` is the invariant mask of
    ``policy.symmetry_group`` (C4: ``[1, 0, 0, 1, 1]``) or ``distill_mask``; ``"none"``: plain SAC (a teacher, if
    given, still fills the demonstrations). Critic and entropy updates are SAC's.

    The teacher is queried once per transition at collection time on the env's current state and its action is
    stored, scaled with ``policy.scale_action``, in a :class:`TeacherReplayBuffer`. Before the first ``learn``,
    ``n_demo_episodes`` teacher-acted episodes are stored (``is_demo=True``); their mean return is
    ``teacher_reward`` and ``R_target = target_alpha * teacher_reward`` unless ``target_reward`` is given. These
    demonstration steps do not count in ``num_timesteps``: ``learn(n)`` still takes ``n`` student steps, and
    ``learning_starts`` counts student steps (default 0: the demonstrations are already in the buffer).

    :param teacher: a :class:`Teacher`, or a spec for ``sb3_symvd.teachers.make_teacher`` (``"planner"`` or a
        dict such as ``{"kind": "planner"}``), resolved when the model is set up; not saved with the model (a spec is,
        and is resolved again by ``load``; otherwise pass ``teacher=`` to ``load``).
    :param distill: ``"symmetric"``, ``"naive"`` or ``"none"``.
    :param distill_mask: explicit per-dim mask (list of 0/1) overriding the group's invariant mask.
    :param lambda_schedule: ``"pd"`` (the PD controller) or ``"constant"`` (``lambda = lambda_init``).
    :param lambda_init: ``lambda_0``. :param lambda_max: upper clip of lambda.
    :param kp: PD proportional gain per env step; positive = the paper's sign, negative = the adaptive_bc sign.
    :param kd: PD derivative gain per env step.
    :param target_reward: ``R_target``; by default ``target_alpha * teacher_reward``.
    :param target_alpha: ``alpha`` of ``R_target = alpha * R_teacher`` (paper: 1.05).
    :param ema_factor: EMA weight of the newest reward in ``R_avg`` (reference: 0.05).
    :param lambda_update: ``"episode"`` (every finished training episode, the reference's choice) or ``"eval"``.
    :param lambda_eval_env: env evaluated every ``eval_freq`` steps for ``lambda_update="eval"``; without it the
        controller follows the run's ``EvalCallback`` (rl-zoo3 adds one).
    :param eval_freq: callback calls (env steps per env, as for SB3's ``EvalCallback``) between the controller's own
        evaluations. :param n_eval_episodes: episodes per evaluation.
    :param n_demo_episodes: teacher episodes stored before learning (paper: 100).
    The other parameters are SAC's (defaults as SAC's except ``buffer_size=100_000`` and ``batch_size=64``, the
    paper's, and ``learning_starts=0``; ``n_steps`` must stay 1).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {**SAC.policy_aliases, **POLICY_ALIASES}

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        teacher: Teacher | str | dict[str, Any] | None = None,
        distill: str = "symmetric",
        distill_mask: list[float] | None = None,
        lambda_schedule: str = "pd",
        lambda_init: float = 1.0,
        lambda_max: float = 1.0,
        kp: float = DEFAULT_KP,
        kd: float = DEFAULT_KD,
        target_reward: float | None = None,
        target_alpha: float = 1.05,
        ema_factor: float = 0.05,
        lambda_update: str = "episode",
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
        if lambda_schedule not in LAMBDA_SCHEDULES:
            raise ValueError(f"lambda_schedule must be one of {LAMBDA_SCHEDULES}, got {lambda_schedule!r}")
        if n_demo_episodes < 0:
            raise ValueError(f"n_demo_episodes must be >= 0, got {n_demo_episodes}")
        if n_steps != 1:
            raise ValueError(f"SymVDSAC uses 1-step returns (TeacherReplayBuffer), got n_steps={n_steps}")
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
            replay_buffer_class=replay_buffer_class or TeacherReplayBuffer,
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
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.teacher = teacher if isinstance(teacher, Teacher) else None
        self.teacher_spec = None if isinstance(teacher, Teacher) else teacher
        self.distill = distill
        self.distill_mask = None if distill_mask is None else [float(m) for m in distill_mask]
        self.lambda_schedule = lambda_schedule
        self.target_alpha = target_alpha
        self.lambda_update = lambda_update
        self.lambda_eval_env = None if lambda_eval_env is None else self._wrap_env(lambda_eval_env, verbose)
        self.eval_freq = eval_freq
        self.n_eval_episodes = n_eval_episodes
        self.n_demo_episodes = n_demo_episodes
        self.lambda_controller = PDLambdaController(
            lambda_init=lambda_init,
            lambda_max=lambda_max,
            kp=kp,
            kd=kd,
            target_reward=target_reward,
            ema_factor=ema_factor,
        )
        self.teacher_reward: float | None = None
        self.demos_collected = False
        self._collecting_demos = False
        self._demo_steps = 0
        self._pending_teacher_actions: np.ndarray | None = None
        self._mask: th.Tensor | None = None
        if _init_setup_model:
            if distill != "none" and teacher is None:
                raise ValueError(
                    f"distill={distill!r} needs a teacher: pass teacher=<Teacher> or a spec such as "
                    "{'kind': 'planner'}, or use distill='none' for plain SAC"
                )
            self._setup_model()
            if target_reward is not None:
                self._check_target_reward(target_reward)

    # ------------------------------------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        super()._setup_model()
        if self.teacher is not None and not isinstance(self.teacher, Teacher):
            self.teacher_spec, self.teacher = self.teacher, None  # a spec passed to `load(..., teacher=spec)`
        if self.teacher is None and self.teacher_spec is not None:
            self.teacher = _make_teacher(self.teacher_spec, self.env)
        if self.teacher is not None and not isinstance(self.replay_buffer, TeacherReplayBuffer):
            raise TypeError(
                f"a teacher needs replay_buffer_class=TeacherReplayBuffer (or a subclass), got "
                f"{type(self.replay_buffer).__name__}"
            )
        self._mask = th.as_tensor(self._resolve_mask(), dtype=th.float32, device=self.device)
        if self.verbose >= 1 and isinstance(self.replay_buffer, TeacherReplayBuffer):
            print(f"TeacherReplayBuffer: {self.replay_buffer.nbytes / 1e9:.2f} GB allocated")

    def _resolve_mask(self) -> np.ndarray:
        """The per-dim distillation mask ``m`` (ones for naive, zeros for none)."""
        action_dim = int(np.prod(self.action_space.shape))
        if self.distill == "none":
            return np.zeros(action_dim, dtype=np.float32)
        if self.distill == "naive":
            return np.ones(action_dim, dtype=np.float32)
        if self.distill_mask is not None:
            mask = np.asarray(self.distill_mask, dtype=np.float32)
        else:
            group = getattr(self.policy, "symmetry_group", None)
            if group is None:
                raise ValueError(
                    f"distill='symmetric' needs the invariant mask of a symmetry group, but "
                    f"{type(self.policy).__name__} has no `symmetry_group`: use policy='EquiCnnPolicy', "
                    "or pass distill_mask=[1, 0, 0, 1, 1] (one 0/1 per action dim), or distill='naive'"
                )
            mask = np.asarray(group.invariant_mask(), dtype=np.float32)
        if mask.shape != (action_dim,) or not np.all(np.isin(mask, (0.0, 1.0))):
            raise ValueError(f"distill mask must be {action_dim} values in {{0, 1}}, got {mask.tolist()}")
        return mask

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
        """``(lambda_t, m)``; ``None`` (plain SAC) for ``distill="none"`` or a buffer without teacher labels."""
        if self.distill == "none" or not isinstance(self.replay_buffer, TeacherReplayBuffer):
            return None
        assert self._mask is not None
        return self.lambda_, self._mask

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """:class:`DistilledSAC`'s update with ``w = lambda_t``; also logs ``train/lambda``."""
        super().train(gradient_steps, batch_size)
        self.logger.record("train/lambda", self.lambda_)

    # ------------------------------------------------------------------------------------------ collection
    def _needs_labels(self) -> bool:
        return self.teacher is not None and (self._collecting_demos or self.distill != "none")

    def _query_teacher(self) -> np.ndarray:
        """The teacher's actions for the env's current states, checked, in action-space units ``(n_envs, d)``."""
        assert self.teacher is not None and self.env is not None
        actions = np.asarray(self.teacher.act(self.env, self._last_obs), dtype=np.float32)
        where = (
            f"teacher {self.teacher!r} at {'demonstration' if self._collecting_demos else 'training'} step "
            f"{self.num_timesteps if not self._collecting_demos else self._demo_steps}"
        )
        expected = (self.n_envs, *self.action_space.shape)
        if actions.shape != expected:
            actions = actions.reshape(expected) if actions.size == np.prod(expected) else actions
        if actions.shape != expected:
            raise ValueError(f"{where} returned actions of shape {actions.shape}, expected {expected}")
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
        """SAC's exploration action (or the teacher's during demonstrations); also labels the current state."""
        teacher_actions = self._query_teacher() if self._needs_labels() else None
        self._pending_teacher_actions = None if teacher_actions is None else self.policy.scale_action(teacher_actions)
        if self._collecting_demos:
            assert teacher_actions is not None and self._pending_teacher_actions is not None
            return teacher_actions, self._pending_teacher_actions
        return super()._sample_action(learning_starts, action_noise, n_envs)

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """SB3's storage, with the teacher label of the stored observation ``s_t``; resets the teacher's
        per-env state for the envs whose episode ended."""
        if isinstance(replay_buffer, TeacherReplayBuffer):
            replay_buffer.stage_labels(self._pending_teacher_actions, is_demo=self._collecting_demos)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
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
        if self.distill != "none" and self.teacher is None:
            raise ValueError(
                f"distill={self.distill!r} needs a teacher: this model has none (teachers are not saved with the "
                "model; pass teacher=... to load)"
            )
        env_reset = reset_num_timesteps or self._last_obs is None  # what BaseAlgorithm._setup_learn decides
        if env_reset and isinstance(self.replay_buffer, TeacherReplayBuffer):
            self.replay_buffer.end_segments()  # the env is about to be reset mid-episode
        total_timesteps, callback = super()._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        if self.teacher is not None:
            if env_reset:
                self.teacher.reset(np.arange(self.n_envs))
            if not self.demos_collected and self.n_demo_episodes > 0:
                self.collect_demonstrations(self.n_demo_episodes, progress_bar=progress_bar)
        if self.lambda_schedule == "pd" and self.distill != "none" and self.lambda_controller.target_reward is None:
            raise ValueError(
                "lambda_schedule='pd' needs R_target: pass target_reward=..., or n_demo_episodes > 0 to measure "
                "the teacher (R_target = target_alpha * teacher_reward)"
            )
        return total_timesteps, callback

    def collect_demonstrations(self, n_episodes: int, progress_bar: bool = False) -> float:
        """Store ``n_episodes`` teacher-acted episodes (``is_demo=True``) and measure ``teacher_reward``.

        Counts whole episodes (with several envs, the episodes running when the count is reached are stored but
        not counted, and the env is reset). Sets ``R_target = target_alpha * teacher_reward`` unless a target was
        given. Requires ``_setup_learn`` to have reset the env (``learn`` calls this itself).
        """
        assert self.env is not None and self.teacher is not None and self._last_obs is not None
        env = self.env
        pbar = _progress_bar(n_episodes, "teacher demonstrations") if progress_bar else None

        def act() -> tuple[np.ndarray, np.ndarray]:
            return self._sample_action(0, None, env.num_envs)

        def store(buffer_actions, new_obs, rewards, dones, infos) -> None:  # noqa: ANN001
            self._demo_steps += env.num_envs
            self._store_transition(self.replay_buffer, buffer_actions, new_obs, rewards, dones, infos)

        self._collecting_demos, self._demo_steps = True, 0
        try:
            returns = collect_teacher_episodes(self, act, store, n_episodes, pbar)
        finally:
            self._collecting_demos = False
            if pbar is not None:
                pbar.close()
        self.teacher.reset(np.arange(env.num_envs))
        self.teacher_reward = float(np.mean(returns))
        self.demos_collected = True
        if self.lambda_controller.target_reward is None:
            # not range-checked: a perfect teacher gives an unreachable target, which keeps lambda at its clip
            self.lambda_controller.target_reward = self.target_alpha * self.teacher_reward
        self.logger.record("rollout/teacher_reward", self.teacher_reward)
        if self.verbose >= 1:
            print(
                f"Teacher {self.teacher!r}: mean reward {self.teacher_reward:.3f} over {len(returns)} episodes "
                f"({self._demo_steps} steps); R_target = {self.lambda_controller.target_reward:.3f}"
            )
        return self.teacher_reward

    def dump_logs(self) -> None:
        if self.teacher_reward is not None:
            self.logger.record("rollout/teacher_reward", self.teacher_reward)
        super().dump_logs()

    # ------------------------------------------------------------------------------------------- callbacks
    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's callback setup, plus the :class:`LambdaCallback` driving the PD controller (after the user's)."""
        if self.lambda_schedule == "pd" and self.distill != "none":
            callbacks = [] if callback is None else list(callback) if isinstance(callback, list) else [callback]
            callbacks = [c if isinstance(c, BaseCallback) else ConvertCallback(c) for c in callbacks]
            lambda_callback = LambdaCallback(
                update=self.lambda_update,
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
        return [*super()._excluded_save_params(), "teacher", "lambda_eval_env", "_mask", "_pending_teacher_actions"]


def distillation_loss(student_actions: th.Tensor, teacher_actions: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """``mean_b sum_i m_i (mu_bi - a_T,bi)^2`` over the rows with a teacher label (finite ``teacher_actions``).

    :param student_actions: ``(batch, d)`` the student's deterministic actions in [-1, 1].
    :param teacher_actions: ``(batch, d)`` teacher actions in [-1, 1], NaN rows = unlabelled.
    :param mask: ``(d,)`` 0/1 per action dim.
    :return: a scalar; 0 (with a graph) when no row is labelled.
    """
    labelled = th.isfinite(teacher_actions).all(dim=1)
    diff = (student_actions - th.nan_to_num(teacher_actions)) * mask
    per_row = (diff**2).sum(dim=1)
    return (per_row * labelled).sum() / labelled.sum().clamp(min=1)


def _make_teacher(spec: str | dict[str, Any], env: Any) -> Teacher:
    """Resolve a teacher spec with ``sb3_symvd.teachers.make_teacher`` (imported here: teachers may import SymVD)."""
    try:
        from sb3_symvd.teachers.registry import make_teacher  # noqa: PLC0415
    except ImportError as err:
        raise ValueError(
            f"teacher spec {spec!r} needs sb3_symvd.teachers.make_teacher, which is not available; "
            "pass a Teacher instance instead"
        ) from err
    return make_teacher(spec, env=env)


def _progress_bar(total: int, desc: str) -> Any:
    """A tqdm.rich bar like SB3's ``ProgressBarCallback`` (plain tqdm when rich is missing)."""
    import warnings  # noqa: PLC0415

    try:
        from tqdm import TqdmExperimentalWarning  # noqa: PLC0415
        from tqdm.rich import tqdm  # noqa: PLC0415

        warnings.filterwarnings("ignore", category=TqdmExperimentalWarning)
    except ImportError:
        from tqdm import tqdm  # noqa: PLC0415
    return tqdm(total=total, desc=desc)
