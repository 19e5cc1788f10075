"""``WorldBiasTeacher``: any teacher with a constant world-frame drift added to its planar move.

``(dx, dy) <- clip((dx, dy) + b)``, every other component unchanged: the symmetry-breaking error of
``ImperfectTeacher(bias_mode="world")``, but deterministic and on top of any teacher, so that an observation-acting
teacher (a learned policy) stays observation-acting. Its orbit average is then the base teacher's orbit average
exactly, wherever the clip does not bind: ``mean_g R_g^-1 (a_T(L_g s) + b) = a_bar(s) + P b`` and ``P b = 0`` for
every planar rotation group (``C_k``, ``D_k`` with ``k >= 2``). Where ``a + b`` leaves the action box the clip keeps
part of the bias (it shortens the drift of saturated moves).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_symvd.symmetry import BULLETARM_LAYOUT, ActionLayout
from sb3_symvd.teachers.base import ActionTransformTeacher, Teacher


class WorldBiasTeacher(ActionTransformTeacher):
    """``teacher`` with the constant world-frame planar bias ``bias`` added, clipped to ``[low, high]``.

    :param teacher: the teacher to bias.
    :param bias: the planar bias ``(b_x, b_y)`` in action units, world frame (rows world +x, columns world +y).
    :param layout: where the planar ``(dx, dy)`` components are (an ``ActionLayout`` or its ``to_dict()``);
        default :data:`~sb3_symvd.symmetry.BULLETARM_LAYOUT`, the layout of every env of this package.
    :param low: lower bound of the action box (every component), the package envs' ``-1``.
    :param high: upper bound of the action box (every component), the package envs' ``1``.
    """

    def __init__(
        self,
        teacher: Teacher,
        bias: Sequence[float],
        layout: ActionLayout | Mapping[str, Any] | None = None,
        low: float = -1.0,
        high: float = 1.0,
    ):
        super().__init__(teacher)
        self.bias = np.asarray(bias, dtype=np.float64)
        if self.bias.shape != (2,) or not np.all(np.isfinite(self.bias)):
            raise ValueError(f"WorldBiasTeacher: bias must be a finite planar vector (b_x, b_y), got {bias!r}")
        if not low < high:
            raise ValueError(f"WorldBiasTeacher: the action box needs low < high, got low={low}, high={high}")
        self.layout = BULLETARM_LAYOUT if layout is None else ActionLayout.from_dict(layout)
        self.low, self.high = float(low), float(high)
        self.name = f"world_bias_{teacher.name}"

    def transform(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` ``(n, d)`` of the base teacher with the bias added to ``(dx, dy)`` and clipped; float32."""
        actions = np.array(actions, dtype=np.float64)
        if actions.ndim != 2 or actions.shape[1] != self.layout.dim:
            raise ValueError(
                f"{self.name}: base actions of shape {actions.shape}, expected (n, {self.layout.dim}) for the "
                f"action layout {self.layout.names}; pass layout=ActionLayout(...)"
            )
        actions[:, list(self.layout.planar)] += self.bias
        return np.clip(actions, self.low, self.high).astype(np.float32)

    def __repr__(self) -> str:
        return f"WorldBiasTeacher({self.teacher!r}, bias={self.bias.tolist()})"
