"""C4 regular-representation layers in plain PyTorch.

Conventions (those of :mod:`sb3_symvd.symmetry`):

* a *regular* feature map has field-major channels ``4 * f + r`` (rotation ``r`` of field ``f``); the generator
  ``g`` turns every map by ``torch.rot90(., 1, dims=(-2, -1))`` and shifts ``r -> r + 1``
  (:meth:`SymmetryGroup.transform_regular`);
* a *standard* field is a channel pair ``(u, v)`` that transforms like ``(dx, dy)``: ``g (u, v) = (-v, u)``;
* a *trivial* (invariant) channel does not change under ``g`` (apart from turning its map).

Every layer stores free parameters for rotation 0 and expands them into a full filter with the group structure on
each forward pass. In eval mode the expanded filter is cached and checked against a snapshot of the parameter
values, so an optimizer step, ``load_state_dict``, a polyak update through ``.data`` or ``.to(device)`` invalidates it.
"""

from __future__ import annotations

import math

import torch as th
import torch.nn.functional as F
from torch import nn

#: Order of the rotation group these layers implement.
N_ROT = 4


def _rotation_stack(vectors: th.Tensor) -> th.Tensor:
    """``R^r w`` for ``r = 0..3`` and 2-vectors ``w`` of shape ``(..., 2)``; returns ``(..., 4, 2)``.

    ``R`` is the +90 degree turn ``(u, v) -> (-v, u)`` of the standard representation.
    """
    u, v = vectors[..., 0], vectors[..., 1]
    return th.stack(
        [th.stack(pair, dim=-1) for pair in ((u, v), (-v, u), (-u, -v), (v, -u))],
        dim=-2,
    )


class ExpandedFilter(nn.Module):
    """Base for layers whose filter is expanded from free parameters; caches the expansion in eval mode.

    The cache is validated against a snapshot of the parameters' values on every eval forward. Version counters are
    not enough: SB3's ``polyak_update`` writes through ``param.data``, which bypasses them.
    """

    def __init__(self) -> None:
        super().__init__()
        self._cache: th.Tensor | None = None
        self._snapshot: list[th.Tensor] = []

    def expand(self) -> th.Tensor:
        """The full filter built from the free parameters (differentiable)."""
        raise NotImplementedError

    def _snapshot_matches(self, params: list[nn.Parameter]) -> bool:
        return len(params) == len(self._snapshot) and all(
            s.device == p.device and s.dtype == p.dtype and s.shape == p.shape and th.equal(s, p)
            for s, p in zip(self._snapshot, params)
        )

    def weight_full(self) -> th.Tensor:
        """The expanded filter: fresh in train mode or when gradients are wanted, else cached while the parameter
        values stay the same."""
        params = list(self.parameters(recurse=False))
        if self.training or (th.is_grad_enabled() and any(p.requires_grad for p in params)):
            self._cache, self._snapshot = None, []
            return self.expand()
        with th.no_grad():
            if self._cache is None or not self._snapshot_matches(params):
                self._snapshot = [p.detach().clone() for p in params]
                self._cache = self.expand()
        return self._cache


def _init_uniform(weight: th.Tensor, fan_in: int) -> None:
    """He-uniform initialisation for ReLU networks, with the fan-in of the expanded filter."""
    bound = math.sqrt(6.0 / fan_in)
    nn.init.uniform_(weight, -bound, bound)


class LiftingConv(ExpandedFilter):
    """Trivial -> regular convolution: ``(B, C_in, H, W) -> (B, 4 * F_out, H', W')``.

    The filter of output rotation ``r`` is the rotation-0 filter turned ``r`` quarter turns. Exactly equivariant
    when the sampling grid maps onto itself: ``(H + 2 * padding - kernel_size) % stride == 0`` and square inputs.
    """

    def __init__(self, in_channels: int, out_fields: int, kernel_size: int, stride: int = 1, padding: int = 0):
        super().__init__()
        self.in_channels, self.out_fields = in_channels, out_fields
        self.kernel_size, self.stride, self.padding = kernel_size, stride, padding
        self.weight = nn.Parameter(th.empty(out_fields, in_channels, kernel_size, kernel_size))
        self.bias = nn.Parameter(th.zeros(out_fields))
        _init_uniform(self.weight, in_channels * kernel_size**2)

    def expand(self) -> th.Tensor:
        w = th.stack([th.rot90(self.weight, r, dims=(-2, -1)) for r in range(N_ROT)], dim=1)
        return w.reshape(N_ROT * self.out_fields, self.in_channels, self.kernel_size, self.kernel_size)

    def forward(self, x: th.Tensor) -> th.Tensor:
        bias = self.bias.repeat_interleave(N_ROT)
        return F.conv2d(x, self.weight_full(), bias, stride=self.stride, padding=self.padding)

    def extra_repr(self) -> str:
        shape = f"k={self.kernel_size}, s={self.stride}, p={self.padding}"
        return f"{self.in_channels} -> {self.out_fields} regular, {shape}"


def _expand_group_filter(weight: th.Tensor) -> th.Tensor:
    """``(F_out, F_in, 4, k, k)`` rotation-0 filters -> ``(4 F_out, 4 F_in, k, k)`` regular -> regular filter.

    Output rotation ``r`` uses ``rot90^r(W[:, :, s - r])`` for input rotation ``s``.
    """
    f_out, f_in, _, k, _ = weight.shape
    rows = [th.rot90(th.roll(weight, shifts=r, dims=2), r, dims=(-2, -1)) for r in range(N_ROT)]
    return th.stack(rows, dim=1).reshape(N_ROT * f_out, N_ROT * f_in, k, k)


class GroupConv(ExpandedFilter):
    """Regular -> regular convolution: ``(B, 4 * F_in, H, W) -> (B, 4 * F_out, H', W')``.

    Exactly equivariant under the same grid condition as :class:`LiftingConv`.
    """

    def __init__(self, in_fields: int, out_fields: int, kernel_size: int, stride: int = 1, padding: int = 0):
        super().__init__()
        self.in_fields, self.out_fields = in_fields, out_fields
        self.kernel_size, self.stride, self.padding = kernel_size, stride, padding
        self.weight = nn.Parameter(th.empty(out_fields, in_fields, N_ROT, kernel_size, kernel_size))
        self.bias = nn.Parameter(th.zeros(out_fields))
        _init_uniform(self.weight, N_ROT * in_fields * kernel_size**2)

    def expand(self) -> th.Tensor:
        return _expand_group_filter(self.weight)

    def forward(self, x: th.Tensor) -> th.Tensor:
        bias = self.bias.repeat_interleave(N_ROT)
        return F.conv2d(x, self.weight_full(), bias, stride=self.stride, padding=self.padding)

    def extra_repr(self) -> str:
        return f"{self.in_fields} -> {self.out_fields} regular, k={self.kernel_size}, s={self.stride}, p={self.padding}"


class RegularLinear(ExpandedFilter):
    """Regular -> regular map on feature vectors (a 1x1 group conv): ``(B, 4 * F_in) -> (B, 4 * F_out)``."""

    def __init__(self, in_fields: int, out_fields: int, bias: bool = True):
        super().__init__()
        self.in_fields, self.out_fields = in_fields, out_fields
        self.weight = nn.Parameter(th.empty(out_fields, in_fields, N_ROT))
        self.bias = nn.Parameter(th.zeros(out_fields)) if bias else None
        _init_uniform(self.weight, N_ROT * in_fields)

    def expand(self) -> th.Tensor:
        return _expand_group_filter(self.weight[..., None, None])[..., 0, 0]

    def forward(self, x: th.Tensor) -> th.Tensor:
        bias = None if self.bias is None else self.bias.repeat_interleave(N_ROT)
        return F.linear(x, self.weight_full(), bias)

    def extra_repr(self) -> str:
        return f"{self.in_fields} -> {self.out_fields} regular"


class RegularToStandard(ExpandedFilter):
    """Regular -> standard map on vectors: ``(B, 4 * F_in) -> (B, 2 * F_out)``, output pairs ``(u, v)``.

    ``y = sum_{f, r} R^r w_f x_{f, r}``, two free parameters per input and output field; no bias (a constant
    vector is not equivariant).
    """

    def __init__(self, in_fields: int, out_fields: int = 1):
        super().__init__()
        self.in_fields, self.out_fields = in_fields, out_fields
        self.weight = nn.Parameter(th.empty(out_fields, in_fields, 2))
        _init_uniform(self.weight, N_ROT * in_fields)

    def expand(self) -> th.Tensor:
        # (F_out, F_in, 4, 2) -> rows (2 f_out + c), columns (4 f_in + r)
        stack = _rotation_stack(self.weight)
        return stack.permute(0, 3, 1, 2).reshape(2 * self.out_fields, N_ROT * self.in_fields)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return F.linear(x, self.weight_full())

    def extra_repr(self) -> str:
        return f"{self.in_fields} regular -> {self.out_fields} standard"


class RegularToTrivial(nn.Module):
    """Regular -> trivial map on vectors: averages each field over its rotations, then a linear layer.

    ``(B, 4 * F_in) -> (B, out_features)``; every invariant linear map has this form.
    """

    def __init__(self, in_fields: int, out_features: int):
        super().__init__()
        self.in_fields = in_fields
        self.linear = nn.Linear(in_fields, out_features)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.linear(x.reshape(x.shape[0], self.in_fields, N_ROT).mean(dim=-1))


class StandardTrivialToRegular(ExpandedFilter):
    """(standard ⊕ trivial) -> regular map on vectors, e.g. to feed an action into a critic.

    Input ``(B, d)`` where the columns ``planar = (i_u, i_v)`` form one standard field and every other column is
    trivial; output ``(B, 4 * F_out)``: ``y_{f, r} = (R^r w_f) . (u, v) + c_f . t + b_f``.
    """

    def __init__(self, in_features: int, planar: tuple[int, int], out_fields: int):
        super().__init__()
        if len(set(planar)) != 2 or not all(0 <= i < in_features for i in planar):
            raise ValueError(f"planar must be two distinct indices in [0, {in_features}), got {planar}")
        self.in_features, self.planar, self.out_fields = in_features, tuple(planar), out_fields
        self.trivial = tuple(i for i in range(in_features) if i not in self.planar)
        self.weight_standard = nn.Parameter(th.empty(out_fields, 2))
        self.weight_trivial = nn.Parameter(th.empty(out_fields, len(self.trivial)))
        self.bias = nn.Parameter(th.zeros(out_fields))
        for w in (self.weight_standard, self.weight_trivial):
            _init_uniform(w, in_features)

    def expand(self) -> th.Tensor:
        out = self.weight_standard.new_zeros(self.out_fields, N_ROT, self.in_features)
        out[..., list(self.planar)] = _rotation_stack(self.weight_standard)
        out[..., list(self.trivial)] = self.weight_trivial[:, None, :].expand(-1, N_ROT, -1)
        return out.reshape(N_ROT * self.out_fields, self.in_features)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return F.linear(x, self.weight_full(), self.bias.repeat_interleave(N_ROT))

    def extra_repr(self) -> str:
        return f"{self.in_features} (standard {self.planar} + trivial) -> {self.out_fields} regular"


class GroupPool(nn.Module):
    """Regular -> invariant: max over the rotations of each field, ``(B, 4 F, ...) -> (B, F, ...)``."""

    def forward(self, x: th.Tensor) -> th.Tensor:
        return x.reshape(x.shape[0], x.shape[1] // N_ROT, N_ROT, *x.shape[2:]).amax(dim=2)
