"""The DrQ image encoder and the ``DrQCnnPolicy`` of DrQ-fD (SAC's ``CnnPolicy`` with that encoder)."""

from __future__ import annotations

import gymnasium as gym
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import CnnPolicy
from torch import nn


class DrQEncoder(BaseFeaturesExtractor):
    """DrQ's encoder: four 3x3 convolutions (``channels`` each; DrQ's strides ``(2, 1, 1, 1)``), a linear layer,
    LayerNorm, tanh.

    Takes ``(B, C, H, W)`` float observations as they are (no division by 255). ``strides=(2, 2, 1, 1)`` and
    ``channels=16`` cut the cost about 15x, a preset for CPUs.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        features_dim: int = 50,
        channels: int = 32,
        strides: tuple[int, int, int, int] = (2, 1, 1, 1),
    ):
        super().__init__(observation_space, features_dim)
        layers: list[nn.Module] = []
        in_channels = observation_space.shape[0]
        for stride in strides:
            layers += [nn.Conv2d(in_channels, channels, 3, stride=stride), nn.ReLU()]
            in_channels = channels
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with th.no_grad():
            n_flat = self.convs(th.zeros(1, *observation_space.shape)).shape[1]
        self.head = nn.Sequential(nn.Linear(n_flat, features_dim), nn.LayerNorm(features_dim), nn.Tanh())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.head(self.convs(observations))


class DrQCnnPolicy(CnnPolicy):
    """SAC's ``CnnPolicy`` with :class:`DrQEncoder` and float observations used as they are."""

    def __init__(self, *args, features_extractor_class=DrQEncoder, normalize_images: bool = False, **kwargs):
        super().__init__(
            *args, features_extractor_class=features_extractor_class, normalize_images=normalize_images, **kwargs
        )
