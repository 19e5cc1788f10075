"""SymVDSAC: SAC with (symmetric) teacher distillation, and its equivariant policy."""

from sb3_symvd.symvd_sac.policies import EquiCnnPolicy
from sb3_symvd.symvd_sac.symvd_sac import SymVDSAC

__all__ = ["EquiCnnPolicy", "SymVDSAC"]
