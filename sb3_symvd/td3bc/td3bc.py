"""TD3+BC (Fujimoto & Gu, 2021) on SB3's TD3, with planner demonstrations pre-filled into the replay buffer."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3.policies import CnnPolicy
from torch.nn import functional as F

from sb3_symvd.common.atomic import AtomicSaveMixin
from sb3_symvd.common.distillation import distillation_loss
from sb3_symvd.common.hyperparams import typed_init
from sb3_symvd.common.teaching import TeacherArg, TeachingMixin, image_buffer_defaults
from sb3_symvd.common.torch_layers import DrQEncoder


class TD3BCCnnPolicy(CnnPolicy):
    """TD3's ``CnnPolicy`` with the DrQ encoder and float observations used as they are."""

    def __init__(self, *args, features_extractor_class=DrQEncoder, normalize_images: bool = False, **kwargs):
        super().__init__(
            *args, features_extractor_class=features_extractor_class, normalize_images=normalize_images, **kwargs
        )


class TD3BC(TeachingMixin, AtomicSaveMixin, TD3):
    """TD3 with the actor loss ``-lambda mean Q1(s, pi(s)) + mean_demo ||pi(s) - a||^2``, ``lambda = alpha / mean|Q|``.

    ``lambda`` is computed on each batch and detached (the paper's ``alpha = 2.5``). The Q term uses the whole
    batch (demonstrations and the agent's own transitions); the BC term uses its demonstration rows (``a`` = the
    demonstrator's action, both in [-1, 1], summed over action dims). Critic updates are TD3's.

    :param demo_teacher: the demonstrator (a ``Teacher`` or a ``make_teacher`` spec; default the exact planner;
        ``None``: the task's default teacher, see :class:`~sb3_symvd.common.teaching.TeachingMixin`), kept as
        ``teacher``; its measured reward is ``teacher_reward``.
    :param n_demo_episodes: demonstration episodes stored before learning (paper: 500+).
    :param alpha: TD3+BC's ``alpha``.
    :param exploration_std: std of the Gaussian exploration noise when no ``action_noise`` is given.

    The other parameters are TD3's, with the image defaults of ``image_buffer_defaults``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {**TD3.policy_aliases, "DrQCnnPolicy": TD3BCCnnPolicy}

    @typed_init  # keyword types and names checked before anything is built
    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        demo_teacher: TeacherArg = "planner",
        n_demo_episodes: int = 500,
        alpha: float = 2.5,
        exploration_std: float = 0.1,
        action_noise: ActionNoise | None = None,
        **kwargs: Any,
    ):
        self._init_teaching(demo_teacher, n_demo_episodes)
        self.alpha = alpha
        self.exploration_std = exploration_std
        super().__init__(policy, env, action_noise=action_noise, **image_buffer_defaults(kwargs))

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.action_noise is None and self.exploration_std > 0:
            dim = self.action_space.shape[0]
            self.action_noise = NormalActionNoise(np.zeros(dim), self.exploration_std * np.ones(dim))

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        ones = th.ones(self.action_space.shape[0], device=self.device)
        actor_losses, critic_losses, bc_losses, lambdas = [], [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = data.discounts if data.discounts is not None else self.gamma
            with th.no_grad():
                noise = data.actions.clone().data.normal_(0, self.target_policy_noise)
                noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
                next_actions = (self.actor_target(data.next_observations) + noise).clamp(-1, 1)
                next_q_values = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
                next_q_values, _ = th.min(next_q_values, dim=1, keepdim=True)
                target_q_values = data.rewards + (1 - data.dones) * discounts * next_q_values
            current_q_values = self.critic(data.observations, data.actions)
            critic_loss = sum(F.mse_loss(current_q, target_q_values) for current_q in current_q_values)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if self._n_updates % self.policy_delay == 0:
                actions_pi = self.actor(data.observations)
                q_pi = self.critic.q1_forward(data.observations, actions_pi)
                lam = self.alpha / q_pi.abs().mean().detach().clamp(min=1e-6)
                bc_loss = distillation_loss(actions_pi, data.teacher_actions, ones)
                actor_loss = -lam * q_pi.mean() + bc_loss
                actor_losses.append(actor_loss.item())
                bc_losses.append(bc_loss.item())
                lambdas.append(lam.item())
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
            self.logger.record("train/bc_loss", np.mean(bc_losses))
            self.logger.record("train/lambda", np.mean(lambdas))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
