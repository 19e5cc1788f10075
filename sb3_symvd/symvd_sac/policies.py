"""``EquiCnnPolicy``: a SAC policy with an exactly C4-equivariant actor and an invariant twin critic.

For every rotation ``g`` of C4 (``L_g`` on images, ``R_g`` on actions, see :mod:`sb3_symvd.symmetry`):

* actor: ``pi(. | L_g s) = R_g pi(. | s)`` exactly. The (dx, dy) mean is a standard-representation output, the other
  means are invariant; the planar log-stds come from one regular field ``psi`` (``log sigma_x`` from
  ``psi_0 + psi_2``, ``log sigma_y`` from ``psi_1 + psi_3``), so they swap under a 90 degree turn as the rotated
  Gaussian's do; the other log-stds are invariant. tanh squashing commutes with 90 degree turns of the box.
* critic: ``Q_i(L_g s, R_g a) = Q_i(s, a)`` for each of the ``n_critics`` heads.

Encoders (``encoder=`` in ``policy_kwargs``), both exact on the pixel grid, ``n = n_hidden`` regular fields out:

* ``"reference"``: the Equi-SAC stack, stride-1 3x3 convs and 2x2 max-pools. For 128x128 inputs:
  n/8, n/4, n/2, n fields, each followed by pooling, then 2n (pad 1), n (valid, pool), n (valid) -> 1x1.
  Other sides ``8 * 2**L`` drop the narrowest pooled stages (64x64: n/4, n/2, n, ...).
* ``"strided"``: the FLOP budget of SB3's NatureCNN: 8x8 stride 4 (n/2 fields), 3x3 stride 2 (n fields) down to
  3x3, then 3x3 valid -> 1x1. Exact because ``(side + 2 pad - kernel) % stride == 0`` at every layer; sides 32, 64,
  128, 256.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn

from sb3_symvd.common.equivariant import (
    N_ROT,
    GroupConv,
    GroupPool,
    LiftingConv,
    RegularLinear,
    RegularToStandard,
    RegularToTrivial,
    StandardTrivialToRegular,
)
from sb3_symvd.symmetry import BULLETARM_LAYOUT, ActionLayout, SymmetryGroup

#: ``policy_kwargs`` presets for CPU runs (numbers: one SAC update, batch 64, 64x64x2, process CPU time on one
#: thread of the shared 2-core machine, ``benchmarks/bench_sac_update.py``):
#: ``cpu``: the reference stack with 16 fields, for 64x64 images (~280-350 ms, 20-25 GFLOP per update);
#: ``fast``: the NatureCNN-budget strided encoder with 32 fields, 64x64 or 128x128 (~130-160 ms, 7.5-9 GFLOP).
CPU_PRESET_POLICY_KWARGS: dict[str, dict[str, Any]] = {
    "cpu": dict(n_hidden=16, encoder="reference"),
    "fast": dict(n_hidden=32, encoder="strided"),
}

ENCODERS = ("reference", "strided")

# One encoder layer: (out_fields, kernel, stride, padding, max_pool_after)
LayerSpec = tuple[int, int, int, int, bool]


def _power_of_two_exponent(value: int) -> int | None:
    return value.bit_length() - 1 if value > 0 and value & (value - 1) == 0 else None


def encoder_spec(encoder: str, side: int, n_hidden: int) -> list[LayerSpec]:
    """The layer list of an encoder for ``side x side`` images; raises ``ValueError`` when not exact."""
    if encoder == "reference":
        levels = _power_of_two_exponent(side // 8) if side % 8 == 0 else None
        if levels is None or levels < 1:
            raise ValueError(
                f"encoder 'reference' needs square images of side 8 * 2**L (16, 32, 64, 128, 256, ...), got {side}"
            )
        if n_hidden % 2 ** (levels - 1):
            raise ValueError(f"encoder 'reference' at side {side} needs n_hidden divisible by {2 ** (levels - 1)}")
        widths = [n_hidden // 2 ** (levels - 1 - i) for i in range(levels)]
        return [(w, 3, 1, 1, True) for w in widths] + [
            (2 * n_hidden, 3, 1, 1, False),
            (n_hidden, 3, 1, 0, True),
            (n_hidden, 3, 1, 0, False),
        ]
    if encoder == "strided":
        exponent = _power_of_two_exponent(side)
        if exponent is None or exponent < 5:
            raise ValueError(f"encoder 'strided' needs square images whose side is a power of two >= 32, got {side}")
        if n_hidden % 2:
            raise ValueError(f"encoder 'strided' needs an even n_hidden, got {n_hidden}")
        # 2**e -> k8/s4 -> 2**(e-2) - 1 -> k3/s2 ... -> 3 -> k3 -> 1
        return (
            [(n_hidden // 2, 8, 4, 0, False)]
            + [(n_hidden, 3, 2, 0, False)] * (exponent - 4)
            + [(n_hidden, 3, 1, 0, False)]
        )
    raise ValueError(f"unknown encoder {encoder!r}; expected one of {ENCODERS}")


def _check_exact(spec: list[LayerSpec], side: int) -> None:
    size = side
    for fields, kernel, stride, padding, pool in spec:
        if (size + 2 * padding - kernel) % stride:
            raise ValueError(f"layer {fields} fields k{kernel}/s{stride}/p{padding} is not exact at side {size}")
        size = (size + 2 * padding - kernel) // stride + 1
        if pool:
            if size % 2:
                raise ValueError(f"2x2 max-pool on odd side {size} is not equivariant")
            size //= 2
    if size != 1:
        raise ValueError(f"the encoder ends at {size}x{size}, expected 1x1")


class EquiCnnExtractor(BaseFeaturesExtractor):
    """C4-equivariant image encoder: ``(B, C, S, S)`` -> ``(B, 4 * n_hidden)`` regular features (field-major).

    :param observation_space: a ``Box`` of shape ``(C, S, S)`` (channels first, square).
    :param n_hidden: ``n``, regular fields of the last layer.
    :param encoder: ``"reference"`` (stride 1 + max-pool) or ``"strided"`` (NatureCNN budget).
    :param channels_last: run the convolutions in channels-last memory format (1.6-1.7x faster SAC updates on a
        2-core CPU, see ``benchmarks/bench_sac_update.py``).
    """

    def __init__(
        self, observation_space: spaces.Box, n_hidden: int = 64, encoder: str = "reference", channels_last: bool = True
    ):
        channels, side = check_image_space(observation_space)
        spec = encoder_spec(encoder, side, n_hidden)
        _check_exact(spec, side)
        super().__init__(observation_space, features_dim=N_ROT * spec[-1][0])
        self.n_fields = spec[-1][0]
        self.channels_last = channels_last
        layers: list[nn.Module] = []
        in_fields = None
        for fields, kernel, stride, padding, pool in spec:
            if in_fields is None:
                layers.append(LiftingConv(channels, fields, kernel, stride, padding))
            else:
                layers.append(GroupConv(in_fields, fields, kernel, stride, padding))
            layers.append(nn.ReLU(inplace=True))
            if pool:
                layers.append(nn.MaxPool2d(2))
            in_fields = fields
        self.cnn = nn.Sequential(*layers)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        if self.channels_last:
            observations = observations.contiguous(memory_format=th.channels_last)
        return self.cnn(observations).flatten(1)


def check_image_space(observation_space: spaces.Space) -> tuple[int, int]:
    """``(channels, side)`` of a square channels-first image ``Box``; ``ValueError`` otherwise."""
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
        raise ValueError(f"EquiCnnPolicy needs a Box observation space of shape (C, H, W), got {observation_space}")
    channels, height, width = observation_space.shape
    if height != width:
        raise ValueError(
            f"EquiCnnPolicy needs square images (H == W) for exact C4 equivariance, got (C, H, W) = "
            f"{observation_space.shape}"
        )
    return channels, height


def check_action_space(action_space: spaces.Space, layout: ActionLayout) -> None:
    """``ValueError`` unless ``action_space`` is a 1-d ``Box`` matching ``layout`` with planar bounds that rotate."""
    if not isinstance(action_space, spaces.Box) or action_space.shape != (layout.dim,):
        raise ValueError(
            f"EquiCnnPolicy needs a Box action space of shape ({layout.dim},) with layout {layout.names}, got "
            f"{action_space}; pass policy_kwargs=dict(action_layout=ActionLayout(...)) for another layout"
        )
    ix, iy = layout.planar
    bounds = {float(action_space.low[i]) for i in (ix, iy)} | {-float(action_space.high[i]) for i in (ix, iy)}
    if len(bounds) != 1:
        raise ValueError(
            f"the planar action bounds must be one symmetric interval [-b, b] for both (dx, dy) so that a 90 degree "
            f"turn maps the box onto itself, got low={action_space.low[[ix, iy]]}, high={action_space.high[[ix, iy]]}"
        )


def _regular_mlp(in_fields: int, widths: list[int], activation_fn: type[nn.Module]) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    for width in widths:
        layers += [RegularLinear(in_fields, width), activation_fn()]
        in_fields = width
    return nn.Sequential(*layers), in_fields


class _LayoutHead(nn.Module):
    """Assemble a standard pair (at ``layout.planar``) and invariant outputs (elsewhere) into ``(B, d)``."""

    def __init__(self, in_fields: int, layout: ActionLayout, planar: nn.Module):
        super().__init__()
        self.planar = planar
        self.trivial = RegularToTrivial(in_fields, layout.dim - 2)
        others = [i for i in range(layout.dim) if i not in layout.planar]
        order = [*layout.planar, *others]
        self.register_buffer("inverse_order", th.tensor([order.index(i) for i in range(layout.dim)]), persistent=False)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.cat([self.planar(x), self.trivial(x)], dim=1).index_select(1, self.inverse_order)


class SwappingLogStd(nn.Module):
    """One regular field ``psi`` -> ``(log sigma_x, log sigma_y) = (psi_0 + psi_2, psi_1 + psi_3) / 2``.

    A 90 degree turn shifts ``psi`` by one rotation, which swaps the two outputs, as it swaps the variances of a
    rotated axis-aligned Gaussian; a 180 degree turn leaves them.
    """

    def __init__(self, in_fields: int):
        super().__init__()
        self.psi = RegularLinear(in_fields, 1)

    def forward(self, x: th.Tensor) -> th.Tensor:
        psi = self.psi(x)
        return 0.5 * th.stack([psi[:, 0] + psi[:, 2], psi[:, 1] + psi[:, 3]], dim=1)


class EquiActor(Actor):
    """SAC actor whose squashed Gaussian is exactly C4-equivariant (see the module docstring).

    ``net_arch`` lists the widths (regular fields) of hidden 1x1 layers between the encoder and the heads.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        layout: ActionLayout = BULLETARM_LAYOUT,
        **kwargs: Any,
    ):
        if use_sde:
            raise ValueError("EquiCnnPolicy does not support gSDE (use_sde=True): its noise is not equivariant")
        super().__init__(observation_space, action_space, [], features_extractor, features_dim, activation_fn, **kwargs)
        self.net_arch = net_arch
        self.layout = layout
        self.latent_pi, fields = _regular_mlp(features_dim // N_ROT, net_arch, activation_fn)
        self.mu = _LayoutHead(fields, layout, RegularToStandard(fields, 1))
        self.log_std = _LayoutHead(fields, layout, SwappingLogStd(fields))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "layout": self.layout}


class InvariantQHead(nn.Module):
    """``(B, 4 F + d)`` = [regular features, action] -> ``(B, 1)``, invariant under ``(L_g s, R_g a)``.

    The action enters as standard ⊕ trivial fields through :class:`StandardTrivialToRegular`.
    """

    def __init__(self, in_fields: int, layout: ActionLayout, net_arch: list[int], activation_fn: type[nn.Module]):
        super().__init__()
        if not net_arch:
            raise ValueError("the critic net_arch needs at least one width (the layer that merges the action)")
        self.features_dim = N_ROT * in_fields
        self.merge_features = RegularLinear(in_fields, net_arch[0], bias=False)
        self.merge_action = StandardTrivialToRegular(layout.dim, layout.planar, net_arch[0])
        self.activation = activation_fn()
        self.hidden, fields = _regular_mlp(net_arch[0], net_arch[1:], activation_fn)
        self.pool = GroupPool()
        self.out = nn.Linear(fields, 1)

    def forward(self, features_actions: th.Tensor) -> th.Tensor:
        features, actions = features_actions[:, : self.features_dim], features_actions[:, self.features_dim :]
        hidden = self.activation(self.merge_features(features) + self.merge_action(actions))
        return self.out(self.pool(self.hidden(hidden)))


class EquiCritic(ContinuousCritic):
    """Twin (``n_critics``) invariant critic on a C4-equivariant encoder; SB3's ``forward``/``q1_forward``."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        n_critics: int = 2,
        share_features_extractor: bool = True,
        layout: ActionLayout = BULLETARM_LAYOUT,
    ):
        super().__init__(
            observation_space,
            action_space,
            [],
            features_extractor,
            features_dim,
            activation_fn,
            normalize_images,
            n_critics,
            share_features_extractor,
        )
        self.q_networks = []
        for idx in range(n_critics):
            q_net = InvariantQHead(features_dim // N_ROT, layout, net_arch, activation_fn)
            self.add_module(f"qf{idx}", q_net)
            self.q_networks.append(q_net)


class EquiCnnPolicy(SACPolicy):
    """SAC policy with a C4-equivariant actor and an invariant twin critic (module docstring has the details).

    :param n_hidden: ``n``, regular fields of the encoder output (the reference Equi-SAC uses 64).
    :param encoder: ``"reference"`` or ``"strided"`` (see :func:`encoder_spec`).
    :param image_size: if given, the image side the encoder is built for; must match the observation space.
    :param action_layout: the action layout (default ``[p, dx, dy, dz, dtheta]``).
    :param channels_last: convolutions in channels-last memory format (default; faster on CPU).
    :param net_arch: hidden widths in regular fields, ``dict(pi=[...], qf=[...])`` or one list for both;
        default ``dict(pi=[], qf=[n_hidden])`` (the reference: 1x1 heads; the critic merges the action into
        ``n_hidden`` fields, group-pools, and maps to Q).
    Other arguments are those of :class:`stable_baselines3.sac.policies.SACPolicy`
    (``share_features_extractor=True`` trains the shared encoder with the actor loss only, as in SB3).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        n_hidden: int = 64,
        encoder: str = "reference",
        image_size: int | None = None,
        action_layout: ActionLayout = BULLETARM_LAYOUT,
        channels_last: bool = True,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = EquiCnnExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ):
        _, side = check_image_space(observation_space)
        if image_size is not None and image_size != side:
            raise ValueError(f"policy_kwargs image_size={image_size} but the observations are {side}x{side}")
        check_action_space(action_space, action_layout)
        if not issubclass(features_extractor_class, EquiCnnExtractor):
            raise ValueError(
                f"EquiCnnPolicy needs an equivariant features extractor (EquiCnnExtractor or a subclass), got "
                f"{features_extractor_class.__name__}"
            )
        self.n_hidden, self.encoder, self.image_size = n_hidden, encoder, side
        self.action_layout, self.channels_last = action_layout, channels_last
        self.symmetry_group = SymmetryGroup(N_ROT, layout=action_layout)
        extractor_kwargs = dict(n_hidden=n_hidden, encoder=encoder, channels_last=channels_last)
        extractor_kwargs.update(features_extractor_kwargs or {})
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=dict(pi=[], qf=[n_hidden]) if net_arch is None else net_arch,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=extractor_kwargs,
            **kwargs,
        )

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> EquiActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return EquiActor(**actor_kwargs, layout=self.action_layout).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> EquiCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return EquiCritic(**critic_kwargs, layout=self.action_layout).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_hidden=self.n_hidden,
            encoder=self.encoder,
            image_size=self.image_size,
            action_layout=self.action_layout,
            channels_last=self.channels_last,
            share_features_extractor=self.share_features_extractor,
        )
        return data


#: Policy aliases SymVDSAC adds to (or overrides in) ``SAC.policy_aliases``.
POLICY_ALIASES: dict[str, type[SACPolicy]] = {"EquiCnnPolicy": EquiCnnPolicy}
