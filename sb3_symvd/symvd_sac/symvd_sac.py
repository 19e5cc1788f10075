"""SymVDSAC: SAC whose actor loss adds a (symmetric) teacher-distillation term (work in progress)."""

from typing import ClassVar

from stable_baselines3 import SAC
from stable_baselines3.common.policies import BasePolicy

from sb3_symvd.symvd_sac.policies import EquiCnnPolicy


class SymVDSAC(SAC):
    """SAC with teacher distillation (the distillation loss, replay buffer and lambda controller follow)."""

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {**SAC.policy_aliases, "EquiCnnPolicy": EquiCnnPolicy}
