"""sb3-symvd: symmetry-aware distillation into equivariant SAC students, for Stable-Baselines3."""

import sb3_symvd.envs  # noqa: F401  (registers the symvd/* gymnasium ids)
from sb3_symvd.symmetry import C4, ActionLayout, SymmetryGroup
from sb3_symvd.symvd_sac import EquiCnnPolicy, SymVDSAC
from sb3_symvd.teachers import PlannerTeacher, Teacher

__version__ = "0.1.0"

__all__ = ["C4", "ActionLayout", "EquiCnnPolicy", "PlannerTeacher", "SymVDSAC", "SymmetryGroup", "Teacher"]
