"""The non-equivariant image encoder of the CPU preset's ``CnnPolicy`` students.

SB3's ``NatureCNN`` needs images of at least 36x36 and (for float observations) ``normalize_images=False``
gymnastics; for a like-for-like comparison the non-equivariant students instead use :class:`PlainCnnExtractor`:
the *same layer list* as the equivariant encoder (:func:`sb3_symvd.symvd_sac.policies.encoder_spec`) with ordinary
convolutions of ``4 * fields`` channels where the equivariant one has ``fields`` regular fields (also ``4 * fields``
channels). So both students cost about the same FLOPs per update; the plain one has ~4x the free weights (the
equivariant kernels are tied across rotations).
"""

from __future__ import annotations

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_symvd.common.equivariant import N_ROT
from sb3_symvd.symvd_sac.policies import check_image_space, encoder_spec


class PlainCnnExtractor(BaseFeaturesExtractor):
    """``(B, C, S, S)`` -> ``(B, 4 * n_hidden)``: ``encoder_spec(encoder, S, n_hidden)`` with plain convolutions.

    :param n_hidden: fields of the matching equivariant encoder; every layer has ``4 * fields`` channels.
    :param encoder: ``"reference"`` (stride 1 + max-pool) or ``"strided"``.
    """

    def __init__(self, observation_space: spaces.Box, n_hidden: int = 16, encoder: str = "reference"):
        channels, side = check_image_space(observation_space)
        spec = encoder_spec(encoder, side, n_hidden)
        super().__init__(observation_space, features_dim=N_ROT * spec[-1][0])
        layers: list[nn.Module] = []
        in_channels = channels
        for fields, kernel, stride, padding, pool in spec:
            layers += [nn.Conv2d(in_channels, N_ROT * fields, kernel, stride, padding), nn.ReLU(inplace=True)]
            if pool:
                layers.append(nn.MaxPool2d(2))
            in_channels = N_ROT * fields
        layers.append(nn.Flatten())
        self.cnn = nn.Sequential(*layers)
        with th.no_grad():
            n_out = self.cnn(th.zeros(1, *observation_space.shape)).shape[1]
        if n_out != self.features_dim:
            raise ValueError(f"encoder {encoder!r} at side {side} ends with {n_out} features, expected 1x1 output")

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.cnn(observations)
