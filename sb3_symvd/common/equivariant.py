"""Regular-representation layers of a planar group ``G`` (``C_k`` or ``D_k``, a
:class:`~sb3_symvd.symmetry.SymmetryGroup`, C4 by default) in plain PyTorch.

Conventions (those of :mod:`sb3_symvd.symmetry`; ``|G|`` is the group order, 4 for C4 and 8 for D4 or C8):

* a *regular* feature map has field-major channels ``|G| * f + i`` (element ``i`` of field ``f``); ``g`` turns every
  map by ``L_g`` and permutes the elements, ``out[h] = in[g^-1 h]`` (:meth:`SymmetryGroup.transform_regular`; for
  C4's generator: ``torch.rot90(., 1, dims=(-2, -1))`` and ``r -> r + 1``);
* a *standard* field is a channel pair ``(u, v)`` that transforms like ``(dx, dy)`` (for C4's generator
  ``(u, v) -> (-v, u)``); a *sign* channel (dtheta under D4) flips under reflections;
* a *trivial* (invariant) channel does not change under ``g`` (apart from turning its map).

Every layer takes ``group`` and stores free parameters for the identity element, expanded into a full filter with the
group structure: a filter for element ``h`` is the identity's filter turned by ``L_h`` (``transform_image``: ``rot90``
and flips, exact; bilinear resampling for C8's eighth turns), its input elements permuted like a regular field. The
expansion is written once, readably (``_expand_from``), and run at construction on parameter *indices*: for a group
that is exact on the pixel grid (C4, D4) what it returns is a fixed signed selection, so each forward builds the filter
with one ``index_select`` (bit-identical values, one op instead of about ten, and a cheap backward). When it is not a
selection (C8: bilinear filter rotation, ``cos 45`` in the standard representation; a probe at construction tells),
each expansion runs ``_expand_from`` itself. Forwards that need no gradient
with respect to the filter (eval ``predict``, SAC's target and next-action passes, a frozen critic) reuse the last
expansion while a snapshot of the parameter values matches it exactly, so an optimizer step, ``load_state_dict``, a
polyak update through ``.data`` (which bypasses version counters) or ``.to(device)`` invalidates it.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th
import torch.nn.functional as F
from torch import nn

from sb3_symvd.symmetry import C4, SymmetryGroup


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
        :meth:`expand` is ``[p]``, or ``[p, -p, 0]`` when there are negations or zeros. An expansion that is not such
        a selection (it mixes parameters: bilinear filter rotation) fails a random probe; then ``_index`` is ``None``.
        """
        params = self._filter_params()
        sizes = [p.numel() for p in params]
        n = sum(sizes)
        ids = th.arange(1, n + 1, dtype=th.float64).split(sizes)
        probe = th.randn(n, dtype=th.float64, generator=th.Generator().manual_seed(0))  # leaves the global RNG alone
        with th.no_grad():
            codes = self._expand_from(*(i.view(p.shape) for i, p in zip(ids, params))).round().long().clamp(-n, n)
            reference = self._expand_from(*(q.view(p.shape) for q, p in zip(probe.split(sizes), params)))
        signed_index = th.where(codes > 0, codes - 1, th.where(codes < 0, n - codes - 1, 2 * n))
        if not th.equal(th.cat([probe, -probe, probe.new_zeros(1)]).take(signed_index), reference):
            self.register_buffer("_index", None, persistent=False)
            return
        self._signed = bool((codes <= 0).any())
        index = signed_index if self._signed else codes - 1
        self.register_buffer("_index", index.to(self._filter_params()[0].device), persistent=False)

    def expand(self) -> th.Tensor:
        """The full filter built from the free parameters (differentiable; equal to :meth:`_expand_from`'s)."""
        params = self._filter_params()
        if self._index is None:
            return self._expand_from(*params)
        flat = params[0].reshape(-1) if len(params) == 1 else th.cat([p.reshape(-1) for p in params])
        if self._signed:
            flat = th.cat([flat, -flat, flat.new_zeros(1)])
        # index_select: the values of take(index), ~3x faster forward and a cheaper backward (index_add_, not put_)
        return flat.index_select(0, self._index.view(-1)).view(self._index.shape)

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


def _conv2d(x: th.Tensor, weight: th.Tensor, bias: th.Tensor, stride: int, padding: int) -> th.Tensor:
    """``F.conv2d``; a valid convolution whose kernel covers the whole input (a ``1x1`` output, the encoders' last
    layer) runs as one ``F.linear`` on the flattened input: the same sums, 3-4x faster forward and backward on CPU."""
    if padding == 0 and x.shape[-2:] == weight.shape[-2:]:
        return F.linear(x.flatten(1), weight.flatten(1), bias)[..., None, None]
    return F.conv2d(x, weight, bias, stride=stride, padding=padding)


def _init_uniform(weight: th.Tensor, fan_in: int) -> None:
    """He-uniform initialisation for ReLU networks, with the fan-in of the expanded filter."""
    bound = math.sqrt(6.0 / fan_in)
    nn.init.uniform_(weight, -bound, bound)


class LiftingConv(ExpandedFilter):
    """Trivial -> regular convolution: ``(B, C_in, H, W) -> (B, |G| * F_out, H', W')``.

    The filter of output element ``h`` is the identity's filter turned by ``L_h``. Exactly equivariant for a group
    that is exact on the grid when the sampling grid maps onto itself: ``(H + 2 * padding - kernel_size) % stride
    == 0`` and square inputs.
    """

    def __init__(
        self,
        in_channels: int,
        out_fields: int,
        kernel_size: int,
        stride: int = 1,
        padding: int = 0,
        group: SymmetryGroup = C4,
    ):
        super().__init__()
        self.in_channels, self.out_fields, self.group = in_channels, out_fields, group
        self.kernel_size, self.stride, self.padding = kernel_size, stride, padding
        self.weight = nn.Parameter(th.empty(out_fields, in_channels, kernel_size, kernel_size))
        self.bias = nn.Parameter(th.zeros(out_fields))
        _init_uniform(self.weight, in_channels * kernel_size**2)
        self._build_expansion()

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        w = th.stack([self.group.transform_image(weight, h) for h in self.group.elements], dim=1)
        return w.reshape(self.group.order * self.out_fields, self.in_channels, self.kernel_size, self.kernel_size)

    def forward(self, x: th.Tensor) -> th.Tensor:
        bias = self.bias.repeat_interleave(self.group.order)
        return _conv2d(x, self.weight_full(), bias, self.stride, self.padding)

    def extra_repr(self) -> str:
        shape = f"k={self.kernel_size}, s={self.stride}, p={self.padding}"
        return f"{self.in_channels} -> {self.out_fields} {self.group.name} regular, {shape}"


def _expand_group_filter(weight: th.Tensor, group: SymmetryGroup) -> th.Tensor:
    """``(F_out, F_in, |G|, k, k)`` identity filters -> ``(|G| F_out, |G| F_in, k, k)`` regular -> regular filter.

    Output element ``h`` uses ``L_h(W[:, :, h^-1 h'])`` for input element ``h'`` (C4: ``rot90^r(W[:, :, s - r])``).
    """
    f_out, f_in, order, k, _ = weight.shape
    rows = [group.transform_image(weight[:, :, group.regular_permutation(h)], h) for h in group.elements]
    return th.stack(rows, dim=1).reshape(order * f_out, order * f_in, k, k)


class GroupConv(ExpandedFilter):
    """Regular -> regular convolution: ``(B, |G| * F_in, H, W) -> (B, |G| * F_out, H', W')``.

    Exactly equivariant under the same conditions as :class:`LiftingConv`.
    """

    def __init__(
        self,
        in_fields: int,
        out_fields: int,
        kernel_size: int,
        stride: int = 1,
        padding: int = 0,
        group: SymmetryGroup = C4,
    ):
        super().__init__()
        self.in_fields, self.out_fields, self.group = in_fields, out_fields, group
        self.kernel_size, self.stride, self.padding = kernel_size, stride, padding
        self.weight = nn.Parameter(th.empty(out_fields, in_fields, group.order, kernel_size, kernel_size))
        self.bias = nn.Parameter(th.zeros(out_fields))
        _init_uniform(self.weight, group.order * in_fields * kernel_size**2)
        self._build_expansion()

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        return _expand_group_filter(weight, self.group)

    def forward(self, x: th.Tensor) -> th.Tensor:
        bias = self.bias.repeat_interleave(self.group.order)
        return _conv2d(x, self.weight_full(), bias, self.stride, self.padding)

    def extra_repr(self) -> str:
        shape = f"k={self.kernel_size}, s={self.stride}, p={self.padding}"
        return f"{self.in_fields} -> {self.out_fields} {self.group.name} regular, {shape}"


class RegularLinear(ExpandedFilter):
    """Regular -> regular map on feature vectors (a 1x1 group conv): ``(B, |G| * F_in) -> (B, |G| * F_out)``."""

    def __init__(self, in_fields: int, out_fields: int, bias: bool = True, group: SymmetryGroup = C4):
        super().__init__()
        self.in_fields, self.out_fields, self.group = in_fields, out_fields, group
        self.weight = nn.Parameter(th.empty(out_fields, in_fields, group.order))
        self.bias = nn.Parameter(th.zeros(out_fields)) if bias else None
        _init_uniform(self.weight, group.order * in_fields)
        self._build_expansion()

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        return _expand_group_filter(weight[..., None, None], self.group)[..., 0, 0]

    def forward(self, x: th.Tensor) -> th.Tensor:
        bias = None if self.bias is None else self.bias.repeat_interleave(self.group.order)
        return F.linear(x, self.weight_full(), bias)

    def extra_repr(self) -> str:
        return f"{self.in_fields} -> {self.out_fields} {self.group.name} regular"


class RegularToRepresentation(ExpandedFilter):
    """Regular -> ``rho`` map on vectors, ``rho`` given by its matrices ``(|G|, m, m)`` in element order:
    ``(B, |G| * F_in) -> (B, m * F_out)``, output ``m``-vectors field-major.

    ``y_f = sum_{f', h} rho(h) w_{f f'} x_{f', h}``: ``m`` free parameters per input and output field, every
    equivariant linear map (``Hom(regular, rho)`` has dimension ``m``); no bias (``rho`` has no invariant vector).
    """

    def __init__(self, in_fields: int, out_fields: int, matrices: np.ndarray, name: str):
        super().__init__()
        self.in_fields, self.out_fields, self.name = in_fields, out_fields, name
        order, dim, _ = matrices.shape
        self.register_buffer("matrices", th.as_tensor(matrices, dtype=th.float64), persistent=False)
        self.weight = nn.Parameter(th.empty(out_fields, in_fields, dim))
        _init_uniform(self.weight, order * in_fields)
        self._build_expansion()

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        # rows (m f_out + c), columns (|G| f_in + h)
        out = th.einsum("hcj,oij->ocih", self.matrices.to(weight.dtype), weight)
        return out.reshape(self.out_fields * out.shape[1], self.in_fields * out.shape[3])

    def forward(self, x: th.Tensor) -> th.Tensor:
        return F.linear(x, self.weight_full())

    def extra_repr(self) -> str:
        return f"{self.in_fields} regular -> {self.out_fields} {self.name}"


class RegularToStandard(RegularToRepresentation):
    """Regular -> standard map: ``(B, |G| * F_in) -> (B, 2 * F_out)``, output pairs ``(u, v)`` that transform like
    ``(dx, dy)``; ``y = sum_{f, h} rho(h) w_f x_{f, h}`` (C4: ``rho(r) = R^r``)."""

    def __init__(self, in_fields: int, out_fields: int = 1, group: SymmetryGroup = C4):
        matrices = np.stack([group.planar_matrix(h) for h in group.elements])
        super().__init__(in_fields, out_fields, matrices, f"{group.name} standard")


class RegularToSign(RegularToRepresentation):
    """Regular -> sign map: ``(B, |G| * F_in) -> (B, F_out)`` pseudo-scalars (dtheta under D4), flipped by
    reflections; ``y = sum_{f, h} sign(h) w_f x_{f, h}``."""

    def __init__(self, in_fields: int, out_fields: int = 1, group: SymmetryGroup = C4):
        matrices = np.array([[[group.sign(h)]] for h in group.elements])
        super().__init__(in_fields, out_fields, matrices, f"{group.name} sign")


class RegularToTrivial(nn.Module):
    """Regular -> trivial map on vectors: averages each field over its elements, then a linear layer.

    ``(B, |G| * F_in) -> (B, out_features)``; every invariant linear map has this form.
    """

    def __init__(self, in_fields: int, out_features: int, group: SymmetryGroup = C4):
        super().__init__()
        self.in_fields, self.group = in_fields, group
        self.linear = nn.Linear(in_fields, out_features)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.linear(x.reshape(x.shape[0], self.in_fields, self.group.order).mean(dim=-1))


class StandardTrivialToRegular(ExpandedFilter):
    """(standard ⊕ sign ⊕ trivial) -> regular map on vectors, e.g. to feed an action into a critic.

    Input ``(B, d)`` where the columns ``planar = (i_u, i_v)`` form one standard field, the columns
    ``pseudo_scalars`` are sign fields (dtheta under D4: :attr:`SymmetryGroup.pseudo_scalars`) and every other column
    is trivial; output ``(B, |G| * F_out)``: ``y_{f, h} = (rho(h) w_f) . a + b_f`` with ``rho(h)`` the input's
    representation (C4: ``(R^r w_f) . (u, v) + c_f . t + b_f``).
    """

    def __init__(
        self,
        in_features: int,
        planar: tuple[int, int],
        out_fields: int,
        group: SymmetryGroup = C4,
        pseudo_scalars: tuple[int, ...] = (),
    ):
        super().__init__()
        if len(set(planar)) != 2 or not all(0 <= i < in_features for i in planar):
            raise ValueError(f"planar must be two distinct indices in [0, {in_features}), got {planar}")
        self.in_features, self.planar, self.out_fields, self.group = in_features, tuple(planar), out_fields, group
        self.trivial = tuple(i for i in range(in_features) if i not in self.planar)
        if not set(pseudo_scalars) <= set(self.trivial):
            raise ValueError(f"pseudo_scalars must be non-planar indices in [0, {in_features}), got {pseudo_scalars}")
        self.pseudo_scalars = tuple(pseudo_scalars)
        self.weight_standard = nn.Parameter(th.empty(out_fields, 2))
        self.weight_trivial = nn.Parameter(th.empty(out_fields, len(self.trivial)))  # trivial and sign columns
        self.bias = nn.Parameter(th.zeros(out_fields))
        for w in (self.weight_standard, self.weight_trivial):
            _init_uniform(w, in_features)
        self._build_expansion()

    def _filter_params(self) -> list[nn.Parameter]:
        return [self.weight_standard, self.weight_trivial]

    def _expand_from(self, weight_standard: th.Tensor, weight_trivial: th.Tensor) -> th.Tensor:
        elements = self.group.elements
        planar = weight_standard.new_tensor(np.stack([self.group.planar_matrix(h) for h in elements]))
        signs = [[self.group.sign(h) if i in self.pseudo_scalars else 1.0 for i in self.trivial] for h in elements]
        out = weight_standard.new_zeros(self.out_fields, len(elements), self.in_features)
        out[..., list(self.planar)] = th.einsum("hcj,fj->fhc", planar, weight_standard)
        out[..., list(self.trivial)] = weight_trivial[:, None, :] * weight_trivial.new_tensor(signs)
        return out.reshape(len(elements) * self.out_fields, self.in_features)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return F.linear(x, self.weight_full(), self.bias.repeat_interleave(self.group.order))

    def extra_repr(self) -> str:
        signs = f" + sign {self.pseudo_scalars}" if self.pseudo_scalars else ""
        return f"{self.in_features} (standard {self.planar}{signs} + trivial) -> {self.out_fields} regular"


class GroupPool(nn.Module):
    """Regular -> invariant: max over the elements of each field, ``(B, |G| F, ...) -> (B, F, ...)``."""

    def __init__(self, group: SymmetryGroup = C4):
        super().__init__()
        self.group = group

    def forward(self, x: th.Tensor) -> th.Tensor:
        order = self.group.order
        return x.reshape(x.shape[0], x.shape[1] // order, order, *x.shape[2:]).amax(dim=2)
