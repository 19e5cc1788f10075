"""Building blocks shared by the algorithms: C4 regular-representation layers."""

from sb3_symvd.common.equivariant import (
    GroupConv,
    GroupPool,
    LiftingConv,
    RegularLinear,
    RegularToStandard,
    RegularToTrivial,
    StandardTrivialToRegular,
)

__all__ = [
    "GroupConv",
    "GroupPool",
    "LiftingConv",
    "RegularLinear",
    "RegularToStandard",
    "RegularToTrivial",
    "StandardTrivialToRegular",
]
