"""sb3-symvd: symmetry-aware distillation into equivariant SAC students, for Stable-Baselines3."""

from sb3_symvd.symmetry import C4, ActionLayout, SymmetryGroup
from sb3_symvd.symvd_sac import EquiCnnPolicy, SymVDSAC
from sb3_symvd.teachers import PlannerTeacher, Teacher

__version__ = "0.1.0"

__all__ = ["C4", "ActionLayout", "EquiCnnPolicy", "PlannerTeacher", "SymVDSAC", "SymmetryGroup", "Teacher"]
