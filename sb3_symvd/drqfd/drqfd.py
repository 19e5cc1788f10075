"""DrQ-fD: SAC on images with DrQ's random-shift augmentation and a behaviour-cloning term on demonstrations."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_symvd.common.atomic import AtomicSaveMixin
from sb3_symvd.common.buffers import TeacherReplayBufferSamples
from sb3_symvd.common.distillation import DistilledSAC
from sb3_symvd.common.hyperparams import typed_init
from sb3_symvd.common.teaching import TeacherArg, TeachingMixin, image_buffer_defaults
from sb3_symvd.drqfd.augment import random_rotation, random_shift
from sb3_symvd.drqfd.policies import DrQCnnPolicy
from sb3_symvd.symmetry import action_layout_of


class DrQfD(TeachingMixin, AtomicSaveMixin, DistilledSAC):
    """SAC + DrQ augmentation + ``bc_coef * ||mu(s) - a_demo||^2`` on the demonstration rows of each batch.

    Every sampled batch is augmented before the losses: optionally (``so2_augmentation``) each transition's
    observation, next observation, action and demonstration label are turned by one random angle of
    ``{2 pi k / so2_angles}`` (the symmetry module's ``L_g`` and ``R_g``); then the observation and the next
    observation get independent random shifts of up to ``image_pad`` pixels. The BC term compares the actor's
    deterministic action ``mu(s) = tanh(mean)`` with the demonstrator's action (both in [-1, 1], summed over
    action dims, averaged over the demonstration rows of the batch: only they carry a label) and is added to SAC's
    actor loss; the update is :class:`DistilledSAC`'s with ``w = bc_coef`` and ``m = 1`` (logged: ``train/bc_loss``,
    and the SAC part alone as ``train/sac_actor_loss``).

    :param demo_teacher: the demonstrator (a ``Teacher`` or a ``make_teacher`` spec; default the exact planner;
        ``None``: the task's default teacher, see :class:`~sb3_symvd.common.teaching.TeachingMixin`), kept as
        ``teacher``; its measured reward is ``teacher_reward``.
    :param n_demo_episodes: demonstration episodes stored before learning (paper: 500+).
    :param bc_coef: weight of the BC term.
    :param image_pad: random-shift padding in pixels (0 = no shift).
    :param so2_augmentation: also apply the random rotation (RAD-DrQ with SO(2) augmentation).
    :param so2_angles: number of angles the rotation draws from.

    The other parameters are SAC's, with the image defaults of ``image_buffer_defaults``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {**SAC.policy_aliases, "DrQCnnPolicy": DrQCnnPolicy}
    distill_log_key: ClassVar[str] = "train/bc_loss"

    @typed_init  # keyword types and names checked before anything is built
    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str,
        demo_teacher: TeacherArg = "planner",
        n_demo_episodes: int = 500,
        bc_coef: float = 1.0,
        image_pad: int = 4,
        so2_augmentation: bool = False,
        so2_angles: int = 16,
        **kwargs: Any,
    ):
        self._init_teaching(demo_teacher, n_demo_episodes)
        self.bc_coef, self.image_pad = bc_coef, image_pad
        self.so2_augmentation, self.so2_angles = so2_augmentation, so2_angles
        super().__init__(policy, env, **image_buffer_defaults(kwargs))

    def augment(self, data: TeacherReplayBufferSamples) -> TeacherReplayBufferSamples:
        """The batch with rotated (optional) and independently shifted observations and next observations."""
        obs, next_obs = data.observations, data.next_observations
        actions, labels = data.actions, data.teacher_actions
        if self.so2_augmentation:
            layout = action_layout_of(self.env)
            (obs, next_obs), (actions, labels) = random_rotation(
                (obs, next_obs), (actions, labels), self.so2_angles, layout
            )
        return data._replace(
            observations=random_shift(obs, self.image_pad),
            next_observations=random_shift(next_obs, self.image_pad),
            actions=actions,
            teacher_actions=labels,
        )

    def _sample_batch(self, batch_size: int) -> TeacherReplayBufferSamples:
        """A replay batch, augmented (:meth:`augment`)."""
        return self.augment(super()._sample_batch(batch_size))  # type: ignore[arg-type]

    def _distillation_term(self) -> tuple[float, th.Tensor]:
        """``(bc_coef, ones)``: BC on every action dim of the labelled (demonstration) rows."""
        return self.bc_coef, th.ones(self.action_space.shape[0], device=self.device)
