"""The ``DrQCnnPolicy`` of DrQ-fD: SAC's ``CnnPolicy`` with DrQ's encoder (``sb3_symvd.common.torch_layers``)."""

from __future__ import annotations

from stable_baselines3.sac.policies import CnnPolicy

from sb3_symvd.common.torch_layers import DrQEncoder


class DrQCnnPolicy(CnnPolicy):
    """SAC's ``CnnPolicy`` with :class:`DrQEncoder` and float observations used as they are."""

    def __init__(self, *args, features_extractor_class=DrQEncoder, normalize_images: bool = False, **kwargs):
        super().__init__(
            *args, features_extractor_class=features_extractor_class, normalize_images=normalize_images, **kwargs
        )
