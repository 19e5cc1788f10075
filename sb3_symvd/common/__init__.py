"""What every algorithm of the package shares; imports neither pybullet nor optional extras.

* :mod:`~sb3_symvd.common.equivariant`: C4 regular-representation layers.
* :mod:`~sb3_symvd.common.torch_layers`: the image encoders (equivariant, plain, Dict, DrQ's).
* :mod:`~sb3_symvd.common.buffers`: teacher-labelled replay buffers (Box, n-step, Dict, HER).
* :mod:`~sb3_symvd.common.distillation`: the one SAC + distillation update (:class:`DistilledSAC`) and its loss.
* :mod:`~sb3_symvd.common.teaching`: the teacher-labelling and demonstration mixin (:class:`TeachingMixin`).
"""

from sb3_symvd.common.distillation import DistilledSAC, distillation_loss
from sb3_symvd.common.equivariant import (
    GroupConv,
    GroupPool,
    LiftingConv,
    RegularLinear,
    RegularToStandard,
    RegularToTrivial,
    StandardTrivialToRegular,
)
from sb3_symvd.common.teaching import TeachingMixin

__all__ = [
    "DistilledSAC",
    "GroupConv",
    "GroupPool",
    "LiftingConv",
    "RegularLinear",
    "RegularToStandard",
    "RegularToTrivial",
    "StandardTrivialToRegular",
    "TeachingMixin",
    "distillation_loss",
]
