"""The one SAC + distillation update shared by the algorithms, and the distillation loss.

``L_actor = L_SAC + w * L_dist`` with ``L_dist = mean_b sum_i m_i (mu_bi - a_T,bi)^2`` (the paper's eqs.
distill_naive / distill_main: ``m = 1`` is naive distillation, the group's invariant mask is SymVD's symmetric one).
Actions are in SB3's normalised [-1, 1] space; the teacher labels come from a teacher-labelled replay buffer
(:mod:`sb3_symvd.common.buffers`, NaN rows = unlabelled).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_symvd.common.buffers import TeacherReplayBufferSamples


def distillation_loss(student_actions: th.Tensor, teacher_actions: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """``mean_b sum_i m_i (mu_bi - a_T,bi)^2`` over the rows with a teacher label (finite ``teacher_actions``).

    :param student_actions: ``(batch, d)`` the student's deterministic actions in [-1, 1].
    :param teacher_actions: ``(batch, d)`` teacher actions in [-1, 1], NaN rows = unlabelled.
    :param mask: ``(d,)`` 0/1 per action dim, or ``(batch, d)`` per row.
    :return: a scalar; 0 (with a graph) when no row is labelled.
    """
    labelled = th.isfinite(teacher_actions).all(dim=1)
    diff = (student_actions - th.nan_to_num(teacher_actions)) * mask
    per_row = (diff**2).sum(dim=1)
    return (per_row * labelled).sum() / labelled.sum().clamp(min=1)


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

    def _batch_mask(self, mask: th.Tensor, replay_data: Any) -> th.Tensor:
        """The mask of this batch's distillation term, ``(d,)`` or ``(batch, d)``: ``mask`` itself unless overridden
        (e.g. another mask on the demonstration rows)."""
        return mask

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
        critic_trains_encoder = getattr(self.policy, "critic_trains_encoder", False)
        for gradient_step in range(gradient_steps):
            replay_data = self._sample_batch(batch_size)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()

            # The pass that trains a shared encoder goes first and the other reuses its features of the batch (one
            # encoder pass instead of two): the actor's in SB3's sharing, the critic's with a critic-trained encoder.
            # The critic draws no random numbers, so its place in the step changes no value.
            current_q_values = None
            if critic_trains_encoder:
                current_q_values = self.critic(replay_data.observations, replay_data.actions)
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

            if current_q_values is None:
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
                batch_mask = self._batch_mask(mask, replay_data)
                dist_loss = distillation_loss(th.tanh(mean_actions), replay_data.teacher_actions, batch_mask)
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
