"""THE one place that maps a VLA's 7-d action to this package's ``[p, dx, dy, dz, dtheta]`` (and back).

A VLA such as OpenVLA outputs, after un-normalisation with its ``unnorm_key`` statistics, an end-effector delta
``[x, y, z, roll, pitch, yaw, gripper]``: a translation in metres and a rotation in radians, both in the robot
*base* frame, and an absolute gripper command (Bridge/OpenVLA convention: 1 = open, 0 = closed). The environments
of this package take ``a = [p, dx, dy, dz, dtheta]`` in [-1, 1] (the mapping's ``layout``, by default
:data:`~sb3_symvd.symmetry.BULLETARM_LAYOUT`: its planar pair, its yaw and its ``"p"`` and ``"dz"`` components are
where they are written; other components stay 0): ``dx, dy, dz`` are world-frame translations as a
fraction of ``translation_scale`` metres (0.05 m by default), ``dtheta`` is a yaw step as a fraction of
``rotation_scale`` radians (pi/4 by default, the envs' ``dtheta_scale``: the paper's and BulletArm's 45 degrees),
and ``p`` is the gripper opening mapped from [0, 1] to [-1, 1] (``p = 1`` open, ``p = -1`` closed).

``VLAActionMapping`` does, in this order:

* translation: rotate ``(x, y)`` by ``frame_yaw`` (the yaw of the VLA base frame in the env's world frame; 0 when
  the VLA was fine-tuned on this package's exports), divide ``(x, y, z)`` by ``translation_scale``;
* rotation: ``dtheta = yaw / rotation_scale``; roll and pitch have no counterpart here and are dropped;
* gripper: ``open_fraction = (gripper - gripper_closed) / (gripper_open - gripper_closed)``, thresholded at 0.5
  when ``binarize_gripper`` (OpenVLA's continuous output is meant as open/close), then ``p = 2 * fraction - 1``;
* everything is clipped to [-1, 1].

``to_vla`` is the inverse (roll = pitch = 0), used to export demonstrations in the VLA's format and by the
planner-backed stand-in server; ``to_env(to_vla(a)) == a`` for any ``a`` in the box (without binarisation).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sb3_symvd.symmetry import BULLETARM_LAYOUT, ActionLayout

#: Component names of the VLA action, in order.
VLA_ACTION_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
VLA_ACTION_DIM = len(VLA_ACTION_NAMES)


@dataclass(frozen=True)
class VLAActionMapping:
    """Configurable map between 7-d VLA end-effector deltas and 5-d env actions (see the module docstring)."""

    translation_scale: float = 0.05
    rotation_scale: float = math.pi / 4
    frame_yaw: float = 0.0
    gripper_open: float = 1.0
    gripper_closed: float = 0.0
    binarize_gripper: bool = False
    #: the env's action layout (an ``ActionLayout`` or its ``to_dict()``, as in a teacher spec)
    layout: ActionLayout = BULLETARM_LAYOUT

    def __post_init__(self) -> None:
        if self.translation_scale <= 0 or self.rotation_scale <= 0:
            raise ValueError("translation_scale and rotation_scale must be > 0")
        if self.gripper_open == self.gripper_closed:
            raise ValueError("gripper_open and gripper_closed must differ")
        object.__setattr__(self, "layout", ActionLayout.from_dict(self.layout))  # frozen: set once, here
        if self.layout.yaw is None or not {"p", "dz"} <= set(self.layout.names):
            raise ValueError(
                f"VLAActionMapping needs the components 'p' (gripper), 'dz' and a yaw in the action layout, got "
                f"{self.layout.names} (yaw index {self.layout.yaw})"
            )

    @property
    def _indices(self) -> tuple[int, int, int, int, int]:
        """(gripper, dx, dy, dz, yaw) indices of the env action."""
        layout = self.layout
        return layout.index("p"), *layout.planar, layout.index("dz"), layout.yaw  # type: ignore[return-value]

    def _planar_rotation(self, angle: float) -> np.ndarray:
        c, s = math.cos(angle), math.sin(angle)
        return np.array([[c, -s], [s, c]])

    def to_env(self, vla_action: np.ndarray) -> np.ndarray:
        """``(..., 7)`` VLA actions -> ``(..., layout.dim)`` env actions in [-1, 1] (float32)."""
        vla_action = np.asarray(vla_action, dtype=np.float64)
        if vla_action.shape[-1:] != (VLA_ACTION_DIM,):
            raise ValueError(
                f"VLA action must end in {VLA_ACTION_DIM} components {VLA_ACTION_NAMES}: {vla_action.shape}"
            )
        gripper, dx, dy, dz, yaw = self._indices
        out = np.zeros(vla_action.shape[:-1] + (self.layout.dim,))
        planar = vla_action[..., :2] @ self._planar_rotation(self.frame_yaw).T
        out[..., dx], out[..., dy] = planar[..., 0], planar[..., 1]
        out[..., [dx, dy]] /= self.translation_scale
        out[..., dz] = vla_action[..., 2] / self.translation_scale
        out[..., yaw] = vla_action[..., 5] / self.rotation_scale
        fraction = (vla_action[..., 6] - self.gripper_closed) / (self.gripper_open - self.gripper_closed)
        if self.binarize_gripper:
            fraction = (fraction >= 0.5).astype(np.float64)
        out[..., gripper] = 2.0 * fraction - 1.0
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    def to_vla(self, env_action: np.ndarray) -> np.ndarray:
        """``(..., layout.dim)`` env actions -> ``(..., 7)`` VLA actions (roll = pitch = 0; float32)."""
        env_action = np.clip(np.asarray(env_action, dtype=np.float64), -1.0, 1.0)
        if env_action.shape[-1:] != (self.layout.dim,):
            raise ValueError(
                f"env action must end in {self.layout.dim} components {list(self.layout.names)}: {env_action.shape}"
            )
        gripper, dx, dy, dz, yaw = self._indices
        out = np.zeros(env_action.shape[:-1] + (VLA_ACTION_DIM,))
        planar = env_action[..., [dx, dy]] * self.translation_scale
        out[..., :2] = planar @ self._planar_rotation(-self.frame_yaw).T
        out[..., 2] = env_action[..., dz] * self.translation_scale
        out[..., 5] = env_action[..., yaw] * self.rotation_scale
        fraction = 0.5 * (env_action[..., gripper] + 1.0)
        out[..., 6] = self.gripper_closed + fraction * (self.gripper_open - self.gripper_closed)
        return out.astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON-able values (``VLAActionMapping(**mapping.to_dict())`` rebuilds it)."""
        return {**asdict(self), "layout": self.layout.to_dict()}
