"""C4 regular-representation layers in plain PyTorch.

Conventions (those of :mod:`sb3_symvd.symmetry`):

* a *regular* feature map has field-major channels ``4 * f + r`` (rotation ``r`` of field ``f``); the generator
  ``g`` turns every map by ``torch.rot90(., 1, dims=(-2, -1))`` and shifts ``r -> r + 1``
  (:meth:`SymmetryGroup.transform_regular`);
* a *standard* field is a channel pair ``(u, v)`` that transforms like ``(dx, dy)``: ``g (u, v) = (-v, u)``;
* a *trivial* (invariant) channel does not change under ``g`` (apart from turning its map).

Every layer stores free parameters for rotation 0 and expands them into a full filter with the group structure. The
expansion is written once, readably (``rot90``/``roll``/``stack`` in ``_expand_from``), and run at construction on
parameter *indices*: what it returns is a fixed signed selection, so each forward builds the filter with one
``take`` (bit-identical values, one op instead of about ten, and a cheap backward). Forwards that need no gradient
with respect to the filter (eval ``predict``, SAC's target and next-action passes, a frozen critic) reuse the last
expansion while a snapshot of the parameter values matches it exactly, so an optimizer step, ``load_state_dict``, a
polyak update through ``.data`` (which bypasses version counters) or ``.to(device)`` invalidates it.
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
    """Base for layers whose filter is a fixed signed selection of free parameters (see the module docstring).

    Subclasses define :meth:`_expand_from` (the expansion, readable, linear and made of copies and negations only) and
    :meth:`_filter_params` (its arguments), and call :meth:`_build_expansion` at the end of ``__init__``.
    """

    def __init__(self) -> None:
        super().__init__()
        self._cache: th.Tensor | None = None
        self._snapshot: list[th.Tensor] = []

    def _filter_params(self) -> list[nn.Parameter]:
        """The free parameters the filter is expanded from, in :meth:`_expand_from`'s argument order."""
        return [self.weight]

    def _expand_from(self, *weights: th.Tensor) -> th.Tensor:
        """The full filter from free parameter tensors shaped like :meth:`_filter_params` (reference expansion)."""
        raise NotImplementedError

    def _build_expansion(self) -> None:
        """Run :meth:`_expand_from` on the 1-based parameter indices; store where each filter entry comes from.

        An entry ``+i`` / ``-i`` copies / negates flat parameter ``i - 1``, ``0`` is a structural zero; the source of
        :meth:`expand` is ``[p]``, or ``[p, -p, 0]`` when there are negations or zeros.
        """
        params = self._filter_params()
        sizes = [p.numel() for p in params]
        n = sum(sizes)
        ids = th.arange(1, n + 1, dtype=th.float64).split(sizes)
        with th.no_grad():
            codes = self._expand_from(*(i.view(p.shape) for i, p in zip(ids, params))).round().long()
        self._signed = bool((codes <= 0).any())
        index = th.where(codes > 0, codes - 1, th.where(codes < 0, n - codes - 1, 2 * n)) if self._signed else codes - 1
        self.register_buffer("_index", index.to(self._filter_params()[0].device), persistent=False)

    def expand(self) -> th.Tensor:
        """The full filter built from the free parameters (differentiable; equal to :meth:`_expand_from`'s)."""
        params = self._filter_params()
        flat = params[0].reshape(-1) if len(params) == 1 else th.cat([p.reshape(-1) for p in params])
        if self._signed:
            flat = th.cat([flat, -flat, flat.new_zeros(1)])
        return flat.take(self._index)

    def _snapshot_matches(self, params: list[nn.Parameter]) -> bool:
        return len(params) == len(self._snapshot) and all(
            s.device == p.device and s.dtype == p.dtype and s.shape == p.shape and th.equal(s, p)
            for s, p in zip(self._snapshot, params)
        )

    def weight_full(self) -> th.Tensor:
        """The expanded filter: fresh when a gradient with respect to it is wanted, else the last expansion while
        the parameter values are unchanged (every expansion, with or without gradient, refreshes it)."""
        params = self._filter_params()
        wants_grad = th.is_grad_enabled() and any(p.requires_grad for p in params)
        if not wants_grad and self._cache is not None and self._snapshot_matches(params):
            return self._cache
        weight = self.expand()
        self._cache, self._snapshot = weight.detach(), [p.detach().clone() for p in params]
        return weight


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
        self._build_expansion()

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        w = th.stack([th.rot90(weight, r, dims=(-2, -1)) for r in range(N_ROT)], dim=1)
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
        self._build_expansion()

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        return _expand_group_filter(weight)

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
        self._build_expansion()

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        return _expand_group_filter(weight[..., None, None])[..., 0, 0]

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
        self._build_expansion()

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        # (F_out, F_in, 4, 2) -> rows (2 f_out + c), columns (4 f_in + r)
        stack = _rotation_stack(weight)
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
        self._build_expansion()

    def _filter_params(self) -> list[nn.Parameter]:
        return [self.weight_standard, self.weight_trivial]

    def _expand_from(self, weight_standard: th.Tensor, weight_trivial: th.Tensor) -> th.Tensor:
        out = weight_standard.new_zeros(self.out_fields, N_ROT, self.in_features)
        out[..., list(self.planar)] = _rotation_stack(weight_standard)
        out[..., list(self.trivial)] = weight_trivial[:, None, :].expand(-1, N_ROT, -1)
        return out.reshape(N_ROT * self.out_fields, self.in_features)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return F.linear(x, self.weight_full(), self.bias.repeat_interleave(N_ROT))

    def extra_repr(self) -> str:
        return f"{self.in_features} (standard {self.planar} + trivial) -> {self.out_fields} regular"


class GroupPool(nn.Module):
    """Regular -> invariant: max over the rotations of each field, ``(B, 4 F, ...) -> (B, F, ...)``."""

    def forward(self, x: th.Tensor) -> th.Tensor:
        return x.reshape(x.shape[0], x.shape[1] // N_ROT, N_ROT, *x.shape[2:]).amax(dim=2)
