"""Symmetry conventions shared by every part of sb3-symvd (defined here once, imported everywhere).

World and image frames
    Top-down images are indexed ``obs[..., row, col]``; rows follow world +x and columns world +y
    (the BulletArm / equi_rl convention). A rotation by ``+theta`` is counter-clockwise seen from
    above (+z), i.e. it maps world +x onto world +y.

Actions
    :class:`ActionLayout` says which component is which. :data:`BULLETARM_LAYOUT`, the layout of every env of this
    package, is ``[p, dx, dy, dz, dtheta]`` in [-1, 1]: ``p`` the gripper command (1 open, -1 closed), ``(dx, dy)``
    the planar translation in the world frame, ``dz`` the vertical one, ``dtheta`` a yaw step about +z (positive
    is counter-clockwise seen from above, like the rotations here). Under ``C4`` only ``(dx, dy)`` changes: the
    invariant mask is ``[1, 0, 0, 1, 1]``. Code never hard-codes these indices: it reads the layout of the env
    (``action_layout``, :func:`action_layout_of`) or of the policy (``policy.action_layout``).

Group actions for an element ``g`` (rotation index ``r``, optional reflection bit ``s``)
    * ``L_g`` on an image: reflect across the world x axis when ``s = 1`` (flip the columns), then rotate
      by ``r * 360/k`` degrees about the image centre. For multiples of 90 degrees this is exactly
      ``torch.rot90(obs, r * k_quarter, dims=(-2, -1))``: ``torch.rot90(obs, 1, dims=(-2, -1))`` is a
      +90 degree turn of the scene, which maps ``(dx, dy) -> (-dy, dx)``.
    * ``R_g`` on an action: rotate the planar pair ``(dx, dy)`` by the same angle (after reflecting
      ``dy -> -dy`` when ``s = 1``); the yaw ``dtheta`` flips sign under a reflection; every other
      component (gripper ``p``, ``dz``) is left alone.

Orbit targets (``distill="orbit"``)
    ``a_bar(s) = (1/|G|) sum_g R_g^-1 a_T(L_g s)``: the teacher queried on every transformed observation, each answer
    turned back into the frame of ``s`` and averaged (:meth:`SymmetryGroup.orbit_observations`,
    :meth:`SymmetryGroup.orbit_average`). It is equivariant for any teacher and equals ``a_T`` for an equivariant one.

Group law
    ``g = (r, s)`` is ``R^r F^s`` (``F`` the reflection, ``R`` the rotation by ``360/k`` degrees), so
    ``(r1, s1)(r2, s2) = (r1 + (-1)^s1 r2 mod k, s1 xor s2)`` (:meth:`SymmetryGroup.compose`): ``F R F = R^-1``.
    ``L_g`` and ``R_g`` are representations for this law (``L_a L_b = L_ab``, ``R_a R_b = R_ab``).

Representations of the equivariant networks
    * *regular* feature fields, field-major: channel ``|G| * f + i`` is element ``i`` (:meth:`SymmetryGroup.index`,
      the :attr:`~SymmetryGroup.elements` order) of field ``f``. ``g`` acts by ``L_g`` on every map and permutes the
      elements, ``out[h] = in[g^-1 h]`` (:meth:`SymmetryGroup.regular_permutation`); for ``C_k`` this shifts
      ``r -> r + g`` (e2cnn's ``regular_repr``).
    * *standard* fields: a channel pair ``(u, v) = (2f, 2f + 1)`` transformed like ``(dx, dy)``
      (:meth:`SymmetryGroup.planar_matrix`).
    * *sign* (pseudo-scalar) fields, e.g. ``dtheta`` under ``D_k``: multiplied by ``-1`` under a reflection
      (:meth:`SymmetryGroup.sign`, :attr:`SymmetryGroup.pseudo_scalars`); *trivial* ones do not change.

    Exact on the pixel grid only for rotations by multiples of 90 degrees (:attr:`SymmetryGroup.exact_on_grid`):
    ``C8``'s eighth turns resample images (and filters) bilinearly.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch as th
import torch.nn.functional as F


@dataclass(frozen=True)
class ActionLayout:
    """Which action component is which.

    :param names: one name per action dimension, in order.
    :param planar: indices of the world-frame planar translation ``(dx, dy)``.
    :param yaw: index of the rotation about +z (flips sign under reflections), or ``None``.
    """

    names: tuple[str, ...] = ("p", "dx", "dy", "dz", "dtheta")
    planar: tuple[int, int] = (1, 2)
    yaw: int | None = 4

    def __post_init__(self) -> None:
        dim = len(self.names)
        used = [*self.planar] + ([] if self.yaw is None else [self.yaw])
        if len(set(used)) != len(used) or not all(0 <= i < dim for i in used):
            raise ValueError(
                f"ActionLayout {self.names}: planar {self.planar} and yaw {self.yaw} must be distinct "
                f"indices in [0, {dim})"
            )

    @property
    def dim(self) -> int:
        return len(self.names)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able form (teacher specs, dataset metadata); :meth:`from_dict` reads it back."""
        return {"names": list(self.names), "planar": list(self.planar), "yaw": self.yaw}

    @classmethod
    def from_dict(cls, layout: ActionLayout | Mapping[str, Any]) -> ActionLayout:
        """``layout`` itself, or the layout of a :meth:`to_dict` mapping."""
        if isinstance(layout, ActionLayout):
            return layout
        return cls(names=tuple(layout["names"]), planar=tuple(layout["planar"]), yaw=layout.get("yaw"))

    def index(self, name: str) -> int:
        """The index of component ``name`` (e.g. ``"p"`` or ``"dz"``)."""
        if name not in self.names:
            raise ValueError(f"ActionLayout {self.names} has no component {name!r}")
        return self.names.index(name)


#: The BulletArm action layout ``[p, dx, dy, dz, dtheta]`` used by every environment of this package.
BULLETARM_LAYOUT = ActionLayout()
#: The indices of :data:`BULLETARM_LAYOUT`'s components, for code written for that layout only (tests, examples);
#: code that can meet another layout reads it from the env or policy (:func:`action_layout_of`).
GRIPPER, DX, DY, DZ, DTHETA = (BULLETARM_LAYOUT.index(name) for name in BULLETARM_LAYOUT.names)


def action_layout_of(env: Any) -> ActionLayout:
    """The ``action_layout`` that ``env`` declares, else :data:`BULLETARM_LAYOUT`.

    ``env``: a gymnasium env (wrapped or not) or an SB3 ``VecEnv`` (asked about its first sub-env); the package's
    envs declare it as the class attribute ``ManipulationEnv.action_layout``.
    """
    if hasattr(env, "env_method"):  # a VecEnv: get_attr reaches through each sub-env's wrappers
        return env.get_attr("action_layout", indices=[0])[0] if env.has_attr("action_layout") else BULLETARM_LAYOUT
    return getattr(getattr(env, "unwrapped", env), "action_layout", BULLETARM_LAYOUT)


class GroupElement(NamedTuple):
    """``rotation`` in ``[0, n_rotations)`` (multiples of ``360/n_rotations`` degrees), ``reflection`` in {0, 1}."""

    rotation: int
    reflection: int = 0


class SymmetryGroup:
    """A planar rotation group ``C_k`` (``reflections=False``) or dihedral group ``D_k`` acting on images and actions.

    :param n_rotations: ``k``, the number of rotations (4 by default).
    :param reflections: include the reflection across the world x axis (``D_k``).
    :param layout: the action layout the group acts on.
    """

    def __init__(self, n_rotations: int = 4, reflections: bool = False, layout: ActionLayout = BULLETARM_LAYOUT):
        if n_rotations < 1:
            raise ValueError(f"n_rotations must be >= 1, got {n_rotations}")
        self.n_rotations = n_rotations
        self.reflections = reflections
        self.layout = layout

    @classmethod
    def from_name(cls, name: str, layout: ActionLayout = BULLETARM_LAYOUT) -> SymmetryGroup:
        """The group ``"C<k>"`` (rotations) or ``"D<k>"`` (rotations and reflections) on ``layout``."""
        match = re.fullmatch(r"([CD])([1-9][0-9]*)", name) if isinstance(name, str) else None
        if match is None:
            raise ValueError(f"a group name is 'C<k>' or 'D<k>' (e.g. 'C4', 'D4', 'C8'), got {name!r}")
        return cls(int(match.group(2)), reflections=match.group(1) == "D", layout=layout)

    @property
    def name(self) -> str:
        return f"{'D' if self.reflections else 'C'}{self.n_rotations}"

    def __repr__(self) -> str:
        return f"SymmetryGroup({self.name}, layout={self.layout.names})"

    @property
    def elements(self) -> list[GroupElement]:
        """All elements, rotations first: ``(0,0), (1,0), ..., (k-1,0)[, (0,1), ..., (k-1,1)]``."""
        flips = (0, 1) if self.reflections else (0,)
        return [GroupElement(r, s) for s in flips for r in range(self.n_rotations)]

    @property
    def order(self) -> int:
        return len(self.elements)

    def angle(self, g: GroupElement) -> float:
        """Rotation angle of ``g`` in radians (counter-clockwise seen from +z)."""
        return 2.0 * math.pi * g.rotation / self.n_rotations

    def quarter_turns(self, g: GroupElement) -> int | None:
        """The rotation of ``g`` in quarter turns (``0..3``), or ``None`` when it is not a multiple of 90 degrees."""
        quarter_turns, remainder = divmod(4 * g.rotation, self.n_rotations)
        return quarter_turns % 4 if remainder == 0 else None

    @property
    def exact_on_grid(self) -> bool:
        """Whether every ``L_g`` is a pixel permutation (rotations by multiples of 90 degrees only)."""
        return all(self.quarter_turns(g) is not None for g in self.elements)

    # ------------------------------------------------------------------------------------------- group law
    def index(self, g: GroupElement) -> int:
        """Position of ``g`` in :attr:`elements` (and in a regular field): ``reflection * k + rotation``."""
        if not 0 <= g.rotation < self.n_rotations or g.reflection not in ((0, 1) if self.reflections else (0,)):
            raise ValueError(f"{g} is not an element of {self.name}")
        return g.reflection * self.n_rotations + g.rotation

    def compose(self, a: GroupElement, b: GroupElement) -> GroupElement:
        """The product ``a b`` (apply ``b`` first): ``(r1 + (-1)^s1 r2, s1 xor s2)``."""
        rotation = a.rotation - b.rotation if a.reflection else a.rotation + b.rotation
        return GroupElement(rotation % self.n_rotations, a.reflection ^ b.reflection)

    def inverse(self, g: GroupElement) -> GroupElement:
        """``g^-1``: a rotation turns back, a reflection ``R^r F`` is its own inverse."""
        return g if g.reflection else GroupElement(-g.rotation % self.n_rotations)

    def regular_permutation(self, g: GroupElement) -> list[int]:
        """``p`` with ``(g . f)[h] = f[p[h]]`` on a regular field, i.e. ``p[index(h)] = index(g^-1 h)``."""
        g_inv = self.inverse(g)
        return [self.index(self.compose(g_inv, h)) for h in self.elements]

    # ----------------------------------------------------------------------------------------- actions
    def planar_matrix(self, g: GroupElement) -> np.ndarray:
        """The ``(2, 2)`` matrix of ``g`` on ``(dx, dy)`` (the standard representation): rotate after the reflection
        ``dy -> -dy``; exact zeros and ones for quarter turns."""
        c, s = math.cos(self.angle(g)), math.sin(self.angle(g))
        planar = np.array([[c, -s], [s, c]]) @ (np.diag([1.0, -1.0]) if g.reflection else np.eye(2))
        planar[np.abs(planar) < 1e-12] = 0.0
        return planar

    def sign(self, g: GroupElement) -> float:
        """``g`` on a pseudo-scalar such as the yaw (the sign representation): ``-1`` for a reflection, else ``1``."""
        return -1.0 if g.reflection else 1.0

    @property
    def pseudo_scalars(self) -> tuple[int, ...]:
        """The action components that flip sign under reflections (the yaw under ``D_k``; none under ``C_k``)."""
        return (self.layout.yaw,) if self.reflections and self.layout.yaw is not None else ()

    def action_matrix(self, g: GroupElement) -> np.ndarray:
        """The matrix ``R_g`` of shape ``(d, d)`` acting on column action vectors."""
        mat = np.eye(self.layout.dim)
        ix, iy = self.layout.planar
        mat[np.ix_([ix, iy], [ix, iy])] = self.planar_matrix(g)
        for i in self.pseudo_scalars:
            mat[i, i] = self.sign(g)
        return mat

    def transform_action(self, action: np.ndarray | th.Tensor, g: GroupElement) -> np.ndarray | th.Tensor:
        """``R_g(a)`` for actions of shape ``(..., d)``; returns the same array type."""
        mat = self.action_matrix(g)
        if isinstance(action, th.Tensor):
            return action @ th.as_tensor(mat.T, dtype=action.dtype, device=action.device)
        return np.asarray(action) @ mat.T.astype(np.asarray(action).dtype, copy=False)

    def projector(self) -> np.ndarray:
        """The group-averaging projector ``P = mean_g R_g``, shape ``(d, d)``."""
        return np.mean([self.action_matrix(g) for g in self.elements], axis=0)

    def orbit_average(self, actions: np.ndarray, keep_own: np.ndarray | None = None) -> np.ndarray:
        """The orbit target ``a_bar(s) = mean_g R_g^-1 a_g`` of ``actions`` ``(|G|, batch, d)``, row ``g`` being the
        teacher's action ``a_T(L_g s)`` on the transformed observation (:meth:`orbit_observations`, same element
        order); returns ``(batch, d)``. ``a_bar`` is equivariant, ``a_bar(L_h s) = R_h a_bar(s)``, and equals
        ``a_T`` for an equivariant teacher; a world-frame constant bias ``b`` of the teacher becomes ``P b``.
        ``keep_own`` (flags ``(d,)``): where set, the identity row ``a_T(s)`` instead (``distill="orbit_planar"``
        with ``invariant_mask()``: only the components the group moves are averaged)."""
        actions = np.asarray(actions)
        if actions.shape[0] != self.order or actions.shape[-1] != self.layout.dim:
            raise ValueError(
                f"orbit_average needs actions of shape ({self.order}, batch, {self.layout.dim}) (one row per element "
                f"of {self.name}), got {actions.shape}"
            )
        inverses = np.stack([np.linalg.inv(self.action_matrix(g)) for g in self.elements])
        average = (np.einsum("gij,gbj->bi", inverses, actions) / self.order).astype(actions.dtype)
        return average if keep_own is None else np.where(np.asarray(keep_own, bool), actions[0], average)

    def invariant_mask(self) -> np.ndarray:
        """``m_i = 1`` iff ``(P a)_i = a_i`` for every ``a`` (row ``i`` of ``P`` is ``e_i``); float32 ``(d,)``."""
        proj = self.projector()
        eye = np.eye(self.layout.dim)
        return np.all(np.isclose(proj, eye, atol=1e-9), axis=1).astype(np.float32)

    # ------------------------------------------------------------------------------------------ images
    def transform_image(self, obs: th.Tensor, g: GroupElement) -> th.Tensor:
        """``L_g`` on images of shape ``(..., H, W)`` (rows world +x, columns world +y).

        Exact (a pixel permutation) for multiples of 90 degrees; bilinear resampling otherwise.
        """
        out = th.flip(obs, dims=(-1,)) if g.reflection else obs
        quarter_turns = self.quarter_turns(g)
        if quarter_turns is not None:
            return th.rot90(out, quarter_turns, dims=(-2, -1))
        return _rotate_bilinear(out, self.angle(g))

    def orbit_observations(self, obs: th.Tensor) -> th.Tensor:
        """``L_g obs`` for every element, stacked in :attr:`elements` order (the identity first): ``(..., H, W)``
        -> ``(|G|, ..., H, W)``."""
        return th.stack([self.transform_image(obs, g) for g in self.elements])

    def transform_regular(self, features: th.Tensor, g: GroupElement) -> th.Tensor:
        """``g`` on regular fields ``(B, |G| F, H, W)``: ``L_g`` on every map, elements permuted
        ``out[h] = in[g^-1 h]`` (for a rotation of ``C_k``: the rotation index shifts ``r -> r + g``)."""
        batch, channels, height, width = features.shape
        if channels % self.order:
            raise ValueError(f"{self.name} regular fields need a multiple of {self.order} channels, got {channels}")
        fields = features.reshape(batch, channels // self.order, self.order, height, width)
        permutation = th.tensor(self.regular_permutation(g), device=features.device)
        fields = self.transform_image(fields, g).index_select(2, permutation)
        return fields.reshape(batch, channels, height, width)


def _rotate_bilinear(images: th.Tensor, angle: float) -> th.Tensor:
    """Rotate ``(..., H, W)`` images counter-clockwise (in world x/y) by ``angle`` radians, zero padding."""
    lead, (height, width) = images.shape[:-2], images.shape[-2:]
    flat = images.reshape(-1, 1, height, width)
    c, s = math.cos(angle), math.sin(angle)
    # grid_sample's (x, y) are (column, row) = (world y, world x); the output pixel at world p samples R^-1 p.
    theta = th.tensor([[c, -s, 0.0], [s, c, 0.0]], dtype=flat.dtype, device=flat.device)
    grid = F.affine_grid(theta.expand(flat.shape[0], 2, 3), list(flat.shape), align_corners=False)
    return F.grid_sample(flat, grid, mode="bilinear", padding_mode="zeros", align_corners=False).reshape(
        *lead, height, width
    )


#: The default group of the paper: C4 on the BulletArm layout.
C4 = SymmetryGroup(4)
