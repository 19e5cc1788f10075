"""DrQ-fD: SAC on images with DrQ's random-shift augmentation and a behaviour-cloning term on demonstrations."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_symvd.common.buffers import TeacherReplayBufferSamples
from sb3_symvd.drqfd.augment import random_rotation, random_shift
from sb3_symvd.drqfd.policies import DrQCnnPolicy
from sb3_symvd.symvd_sac.symvd_sac import distillation_loss
from sb3_symvd.teachers.base import Teacher
from sb3_symvd.teachers.demos import DemonstrationPrefillMixin, image_buffer_defaults


class DrQfD(DemonstrationPrefillMixin, SAC):
    """SAC + DrQ augmentation + ``bc_coef * ||mu(s) - a_demo||^2`` on the demonstration rows of each batch.

    Every sampled batch is augmented before the losses: optionally (``so2_augmentation``) each transition's
    observation, next observation, action and demonstration label are turned by one random angle of
    ``{2 pi k / so2_angles}`` (the symmetry module's ``L_g`` and ``R_g``); then the observation and the next
    observation get independent random shifts of up to ``image_pad`` pixels. The BC term compares the actor's
    deterministic action ``mu(s) = tanh(mean)`` with the demonstrator's action (both in [-1, 1], summed over
    action dims, averaged over the demonstration rows of the batch) and is added to SAC's actor loss.

    :param demo_teacher: the demonstrator (a ``Teacher`` or a ``make_teacher`` spec; default the planner).
    :param n_demo_episodes: demonstration episodes stored before learning (paper: 500+).
    :param bc_coef: weight of the BC term.
    :param image_pad: random-shift padding in pixels (0 = no shift).
    :param so2_augmentation: also apply the random rotation (RAD-DrQ with SO(2) augmentation).
    :param so2_angles: number of angles the rotation draws from.
    The other parameters are SAC's, with the image defaults of ``image_buffer_defaults``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {**SAC.policy_aliases, "DrQCnnPolicy": DrQCnnPolicy}

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        demo_teacher: Teacher | str | dict[str, Any] | None = "planner",
        n_demo_episodes: int = 500,
        bc_coef: float = 1.0,
        image_pad: int = 4,
        so2_augmentation: bool = False,
        so2_angles: int = 16,
        **kwargs: Any,
    ):
        self.demo_teacher, self.n_demo_episodes = demo_teacher, n_demo_episodes
        self.bc_coef, self.image_pad = bc_coef, image_pad
        self.so2_augmentation, self.so2_angles = so2_augmentation, so2_angles
        super().__init__(policy, env, **image_buffer_defaults(kwargs))

    def augment(self, data: TeacherReplayBufferSamples) -> TeacherReplayBufferSamples:
        """The batch with rotated (optional) and independently shifted observations and next observations."""
        obs, next_obs = data.observations, data.next_observations
        actions, labels = data.actions, data.teacher_actions
        if self.so2_augmentation:
            (obs, next_obs), (actions, labels) = random_rotation((obs, next_obs), (actions, labels), self.so2_angles)
        return data._replace(
            observations=random_shift(obs, self.image_pad),
            next_observations=random_shift(next_obs, self.image_pad),
            actions=actions,
            teacher_actions=labels,
        )

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        ones = th.ones(self.action_space.shape[0], device=self.device)
        ent_coef_losses, ent_coefs, actor_losses, critic_losses, bc_losses = [], [], [], [], []

        for gradient_step in range(gradient_steps):
            data = self.augment(self.replay_buffer.sample(batch_size, env=self._vec_normalize_env))
            discounts = data.discounts if data.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()
            mean_actions, log_std, dist_kwargs = self.actor.get_action_dist_params(data.observations)
            actions_pi, log_prob = self.actor.action_dist.log_prob_from_params(mean_actions, log_std, **dist_kwargs)
            log_prob = log_prob.reshape(-1, 1)

            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                ent_coef_losses.append(ent_coef_loss.item())
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef.item())

            with th.no_grad():
                next_actions, next_log_prob = self.actor.action_log_prob(data.next_observations)
                next_q_values = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
                next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
                next_q_values = next_q_values - ent_coef * next_log_prob.reshape(-1, 1)
                target_q_values = data.rewards + (1 - data.dones) * discounts * next_q_values
            current_q_values = self.critic(data.observations, data.actions)
            critic_loss = 0.5 * sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            q_values_pi = th.cat(self.critic(data.observations, actions_pi), dim=1)
            min_qf_pi, _ = th.min(q_values_pi, dim=1, keepdim=True)
            bc_loss = distillation_loss(th.tanh(mean_actions), data.teacher_actions, ones)
            actor_loss = (ent_coef * log_prob - min_qf_pi).mean() + self.bc_coef * bc_loss
            actor_losses.append(actor_loss.item())
            bc_losses.append(bc_loss.item())
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        self.logger.record("train/bc_loss", np.mean(bc_losses))
        if len(ent_coef_losses) > 0:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))
