"""SAC policies of SymVDSAC: ``EquiCnnPolicy`` (exactly C4-equivariant actor, invariant twin critic; D4 or C8 with
``group=``) and a ``CnnPolicy`` that takes float images.

For every element ``g`` of the group (``L_g`` on images, ``R_g`` on actions, see :mod:`sb3_symvd.symmetry`):

* actor: ``pi(. | L_g s) = R_g pi(. | s)`` exactly. The (dx, dy) mean is a standard-representation output, dtheta's
  is a sign (pseudo-scalar) output under reflections (D4), the other means are invariant; the planar log-stds come
  from one regular field ``psi`` (``log sigma_x`` from the elements with an even number of quarter turns, C4:
  ``psi_0 + psi_2``, ``log sigma_y`` from the odd ones, ``psi_1 + psi_3``), so they swap under a 90 degree turn as
  the rotated Gaussian's do; the other log-stds are invariant. tanh squashing commutes with 90 degree turns and
  reflections of the box.
* critic: ``Q_i(L_g s, R_g a) = Q_i(s, a)`` for each of the ``n_critics`` heads.

``group="C8"`` adds eighth turns: the planar Gaussian is isotropic (no axis-aligned one is equivariant under 45
degrees), the heads are exact on the group axis, and the encoder is approximate (bilinear resampling); tanh squashing
does not commute with a 45 degree turn of the box, so only the pre-squash Gaussian is (approximately) equivariant.

The encoders (``encoder="reference"`` or ``"strided"``, both exact on the pixel grid) are in
:mod:`sb3_symvd.common.torch_layers`. ``Dict`` observations (SB3's ``MultiInputPolicy`` case) go through
:class:`~sb3_symvd.common.torch_layers.EquiCombinedExtractor`: the image key is turned by ``L_g``, every other key
(e.g. the gripper state) is invariant.
"""

from __future__ import annotations

from typing import Any, Literal

import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.policies import BaseModel, ContinuousCritic
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, NatureCNN
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.sac import policies as sac_policies
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn

from sb3_symvd.common.equivariant import (
    GroupPool,
    RegularLinear,
    RegularToSign,
    RegularToStandard,
    RegularToTrivial,
    StandardTrivialToRegular,
)
from sb3_symvd.common.torch_layers import (
    ENCODERS,
    EquiCnnExtractor,
    EquiCombinedExtractor,
    check_image_space,
    encoder_spec,
    find_image_key,
    network_group,
    resolve_fields,
)
from sb3_symvd.symmetry import BULLETARM_LAYOUT, C4, ActionLayout, SymmetryGroup

# The encoders lived here before common/torch_layers.py; these names stay importable from this module.
__all__ = [
    "CPU_PRESET_POLICY_KWARGS",
    "CRITIC_TRAINED_ENCODER",
    "ENCODERS",
    "POLICY_ALIASES",
    "CnnPolicy",
    "EquiCnnExtractor",
    "EquiCnnPolicy",
    "check_action_space",
    "check_image_space",
    "encoder_spec",
]

#: ``policy_kwargs`` presets for CPU runs (numbers: one SAC update, batch 64, 64x64x2, process CPU time on one
#: thread of the shared 2-core machine, ``benchmarks/bench_sac_update.py``):
#: ``cpu``: the reference stack with 16 fields, for 64x64 images (~280-350 ms, 20-25 GFLOP per update);
#: ``fast``: the NatureCNN-budget strided encoder with 32 fields, 64x64 or 128x128 (~130-160 ms, 7.5-9 GFLOP).
CPU_PRESET_POLICY_KWARGS: dict[str, dict[str, Any]] = {
    "cpu": dict(n_hidden=16, encoder="reference"),
    "fast": dict(n_hidden=32, encoder="strided"),
}


#: ``share_features_extractor`` value for one encoder trained by the critic loss (DrQ / SAC-AE).
CRITIC_TRAINED_ENCODER = "critic"

#: The smallest image side SB3's NatureCNN accepts (8x8/4, 4x4/2, 3x3/1 convolutions).
NATURE_CNN_MIN_SIDE = 36


class CnnPolicy(sac_policies.CnnPolicy):
    """SB3's SAC ``CnnPolicy`` (``NatureCNN``), which also takes float images such as this package's heightmaps.

    ``normalize_images=None`` (the default) means: divide by 255 exactly when SB3 recognises the space as an image
    (``is_image_space``: uint8 in [0, 255], which SB3 normalises), otherwise use the observations as they are
    (``normalize_images=False``, for which SB3 lets ``NatureCNN`` take any ``(C, H, W)`` Box). SB3's own default
    (``True``) makes ``NatureCNN`` assert on float images. An explicit ``True`` / ``False`` is SB3's behaviour.
    Images smaller than NatureCNN's 36x36 raise a ``ValueError`` that names the alternatives (SB3: a torch error
    deep in the first forward pass).

    Why this and not the plain twin of ``EquiCnnPolicy``: a drop-in SAC must keep what ``"CnnPolicy"`` means to SB3
    users (``NatureCNN``, any side >= 36, ``features_extractor_kwargs=dict(features_dim=...)``, non-square images);
    the like-for-like non-equivariant encoder is one keyword away:
    ``policy_kwargs=dict(features_extractor_class=PlainCnnExtractor)``
    (:class:`~sb3_symvd.common.torch_layers.PlainCnnExtractor`).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        *args: Any,
        normalize_images: bool | None = None,
        **kwargs: Any,
    ):
        shape = observation_space.shape or ()
        nature = issubclass(kwargs.get("features_extractor_class", NatureCNN), NatureCNN)
        if nature and len(shape) == 3 and min(shape[1:]) < NATURE_CNN_MIN_SIDE:
            raise ValueError(
                f"CnnPolicy's NatureCNN needs (C, H, W) images of at least {NATURE_CNN_MIN_SIDE} pixels a side, got "
                f"{shape}: use a larger obs_size, or policy_kwargs=dict(features_extractor_class=PlainCnnExtractor) "
                "(sb3_symvd.common.torch_layers; square sides 16, 32, 64, ...), or 'EquiCnnPolicy'"
            )
        if normalize_images is None:
            normalize_images = is_image_space(observation_space)
        super().__init__(
            observation_space, action_space, lr_schedule, *args, normalize_images=normalize_images, **kwargs
        )


def _image_space(observation_space: spaces.Space, image_key: str | None) -> spaces.Space:
    """The space the C4 encoder sees: the observation space, or its image key for a ``Dict``."""
    if isinstance(observation_space, spaces.Dict):
        return observation_space[find_image_key(observation_space, image_key)]
    return observation_space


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


def _regular_mlp(
    in_fields: int, widths: list[int], activation_fn: type[nn.Module], group: SymmetryGroup
) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    for width in widths:
        layers += [RegularLinear(in_fields, width, group=group), activation_fn()]
        in_fields = width
    return nn.Sequential(*layers), in_fields


class _LayoutHead(nn.Module):
    """Assemble a standard pair (at ``layout.planar``), the pseudo-scalars (``group.pseudo_scalars``, when a
    ``pseudo`` module is given: the mean's dtheta under D4) and invariant outputs (elsewhere) into ``(B, d)``."""

    def __init__(self, in_fields: int, group: SymmetryGroup, planar: nn.Module, pseudo: nn.Module | None = None):
        super().__init__()
        layout = group.layout
        signed = group.pseudo_scalars if pseudo is not None else ()
        others = [i for i in range(layout.dim) if i not in layout.planar and i not in signed]
        self.planar, self.pseudo = planar, pseudo
        self.trivial = RegularToTrivial(in_fields, len(others), group=group)
        order = [*layout.planar, *signed, *others]
        self.register_buffer("inverse_order", th.tensor([order.index(i) for i in range(layout.dim)]), persistent=False)

    def forward(self, x: th.Tensor) -> th.Tensor:
        parts = [self.planar(x), *([] if self.pseudo is None else [self.pseudo(x)]), self.trivial(x)]
        return th.cat(parts, dim=1).index_select(1, self.inverse_order)


class SwappingLogStd(nn.Module):
    """One regular field ``psi`` -> ``(log sigma_x, log sigma_y)``, the means of ``psi`` over the elements with an even
    and with an odd number of quarter turns (C4: ``(psi_0 + psi_2, psi_1 + psi_3) / 2``).

    An odd number of quarter turns swaps the two sets of elements and so the outputs, as it swaps the variances of a
    rotated axis-aligned Gaussian; even turns and reflections leave them. Under a group with eighth turns (C8) no
    axis-aligned Gaussian is equivariant: both outputs are the mean over all elements (an isotropic planar Gaussian).
    """

    def __init__(self, in_fields: int, group: SymmetryGroup = C4):
        super().__init__()
        self.psi = RegularLinear(in_fields, 1, group=group)
        turns = [group.quarter_turns(h) for h in group.elements]
        if None in turns:
            axes = [list(range(group.order))] * 2
        else:
            axes = [[i for i, t in enumerate(turns) if t % 2 == parity] for parity in (0, 1)]
        self.register_buffer("axes", th.tensor(axes), persistent=False)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.psi(x)[:, self.axes].mean(dim=-1)


def extract_features_reusing_last(
    model: BaseModel, obs: th.Tensor | dict[str, th.Tensor], features_extractor: BaseFeaturesExtractor
) -> th.Tensor:
    """SB3's ``extract_features``, reusing the extractor's last output when it is asked again, without gradient, for
    the same observation tensor (unchanged since) and no parameter of the extractor changed value.

    For an encoder shared by the actor and the critic (``share_features_extractor=True`` or ``"critic"``) this is
    one model's pass on the other's features of the same batch: one encoder pass instead of two or three,
    bit-identical (the same function of the same values). A pass with gradient snapshots the extractor's
    parameters, so separate encoders (where it would never hit) do not use it (``reuse_features=False``).
    """
    memo = features_extractor.__dict__.get("_last_features")
    if not th.is_grad_enabled():
        if memo is not None and memo[0] is obs and memo[1] == obs._version:
            if all(th.equal(s, p) for s, p in zip(memo[2], features_extractor.parameters())):
                return memo[3]
        return BaseModel.extract_features(model, obs, features_extractor)
    features = BaseModel.extract_features(model, obs, features_extractor)
    if isinstance(obs, th.Tensor):  # remembered from passes with gradient only (not predict, not target passes)
        snapshot = [p.detach().clone() for p in features_extractor.parameters()]
        features_extractor.__dict__["_last_features"] = (obs, obs._version, snapshot, features.detach())
    return features


class ReusesSharedFeatures:
    """``extract_features`` through :func:`extract_features_reusing_last` when ``reuse_features`` is set (an encoder
    shared by the actor and the critic), SB3's otherwise. Mixed in before SB3's ``Actor`` / ``ContinuousCritic``."""

    reuse_features: bool

    def extract_features(self, obs: th.Tensor, features_extractor: BaseFeaturesExtractor) -> th.Tensor:
        if self.reuse_features:
            return extract_features_reusing_last(self, obs, features_extractor)
        return super().extract_features(obs, features_extractor)


class TiedSdeLogStd(nn.Module):
    """The gSDE log-std matrix ``(|G| F, d)`` (``(|G| F, 1)`` without ``full_std``), tied so that gSDE is exactly
    equivariant: one value per regular field (shared by its ``|G|`` elements), and one column shared by ``(dx, dy)``.

    gSDE draws ``noise = z(s) @ W`` with ``W_ij ~ N(0, std_ij^2)``, so ``Var(noise_j) = sum_i z_i(s)^2 std_ij^2``. An
    element permutes the entries of each field of ``z``, which leaves these variances unchanged, and the planar pair
    has equal variances: an isotropic planar Gaussian around an equivariant mean is equivariant (and a zero-mean
    noise is symmetric under dtheta's sign flip). (One drawn ``W`` is not; the distribution is.)
    """

    def __init__(self, fields: int, group: SymmetryGroup, full_std: bool, log_std_init: float):
        super().__init__()
        layout, self.order = group.layout, group.order
        others = [i for i in range(layout.dim) if i not in layout.planar]
        columns = [0 if i in layout.planar else 1 + others.index(i) for i in range(layout.dim)] if full_std else [0]
        self.register_buffer("columns", th.tensor(columns), persistent=False)
        self.free = nn.Parameter(th.full((fields, len(others) + 1 if full_std else 1), float(log_std_init)))

    def forward(self) -> th.Tensor:
        return self.free.repeat_interleave(self.order, dim=0).index_select(1, self.columns)


class EquiActor(ReusesSharedFeatures, Actor):
    """SAC actor whose squashed Gaussian is exactly equivariant under ``group`` (see the module docstring).

    ``net_arch`` lists the widths (regular fields) of hidden 1x1 layers between the encoder and the heads. With
    ``use_sde=True`` the exploration is gSDE on the regular features with a :class:`TiedSdeLogStd`.
    ``detach_features=True``: the encoder runs without gradient for the actor (an encoder the critic trains).
    ``reuse_features=True``: the encoder is shared with the critic, whose features of the same batch the actor
    reuses (:func:`extract_features_reusing_last`).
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
        group: str = "C4",
        detach_features: bool = False,
        reuse_features: bool = False,
        **kwargs: Any,
    ):
        self.detach_features, self.reuse_features = detach_features, reuse_features
        # SB3 builds its unstructured heads (use_sde=False); they are replaced by the equivariant ones below.
        super().__init__(observation_space, action_space, [], features_extractor, features_dim, activation_fn, **kwargs)
        self.net_arch, self.layout, self.use_sde = net_arch, layout, use_sde
        self.group = network_group(group, layout)
        self.latent_pi, fields = _regular_mlp(features_dim // self.group.order, net_arch, activation_fn, self.group)
        n_pseudo = len(self.group.pseudo_scalars)
        pseudo = RegularToSign(fields, n_pseudo, group=self.group) if n_pseudo else None
        self.mu = _LayoutHead(fields, self.group, RegularToStandard(fields, 1, group=self.group), pseudo)
        if not use_sde:
            self.log_std = _LayoutHead(fields, self.group, SwappingLogStd(fields, self.group))
            return
        del self.log_std
        self.action_dist = StateDependentNoiseDistribution(
            layout.dim, full_std=self.full_std, use_expln=self.use_expln, learn_features=True, squash_output=True
        )
        self.action_dist.latent_sde_dim = self.group.order * fields
        self.sde_log_std = TiedSdeLogStd(fields, self.group, self.full_std, self.log_std_init)
        if self.clip_mean > 0.0:  # SB3's clipping; elementwise and symmetric, so it commutes with R_g
            self.mu = nn.Sequential(self.mu, nn.Hardtanh(min_val=-self.clip_mean, max_val=self.clip_mean))
        self.reset_noise()

    @property
    def log_std(self) -> th.Tensor | nn.Module:  # type: ignore[override]
        """The log-std head, or with gSDE the tied ``(4 F, d)`` matrix: what SB3's ``Actor`` methods read as
        ``self.log_std``. (``nn.Module`` assignments and ``del`` go to ``_modules`` without this property.)"""
        return self.sde_log_std() if self.use_sde else self._modules["log_std"]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {
            **super()._get_constructor_parameters(),
            "layout": self.layout,
            "group": self.group.name,
            "detach_features": self.detach_features,
            "reuse_features": self.reuse_features,
        }

    def extract_features(self, obs: th.Tensor, features_extractor: BaseFeaturesExtractor) -> th.Tensor:
        with th.set_grad_enabled(th.is_grad_enabled() and not self.detach_features):
            return super().extract_features(obs, features_extractor)

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """SB3's ``Actor.forward``. The deterministic action is the mode of the squashed Gaussian (and of gSDE),
        ``tanh(mu(s))``, SB3's value bit for bit, computed without the log-std head and the distribution object
        (eval ``predict``); ``self.action_dist`` keeps the distribution of the last stochastic call."""
        if not deterministic:
            return super().forward(obs, deterministic)
        return th.tanh(self.mu(self.latent_pi(self.extract_features(obs, self.features_extractor))))


class InvariantQHead(nn.Module):
    """``(B, |G| F + d)`` = [regular features, action] -> ``(B, 1)``, invariant under ``(L_g s, R_g a)``.

    The action enters as standard ⊕ sign ⊕ trivial fields through :class:`StandardTrivialToRegular`.
    """

    def __init__(self, in_fields: int, group: SymmetryGroup, net_arch: list[int], activation_fn: type[nn.Module]):
        super().__init__()
        if not net_arch:
            raise ValueError("the critic net_arch needs at least one width (the layer that merges the action)")
        layout = group.layout
        self.features_dim = group.order * in_fields
        self.merge_features = RegularLinear(in_fields, net_arch[0], bias=False, group=group)
        self.merge_action = StandardTrivialToRegular(
            layout.dim, layout.planar, net_arch[0], group=group, pseudo_scalars=group.pseudo_scalars
        )
        self.activation = activation_fn()
        self.hidden, fields = _regular_mlp(net_arch[0], net_arch[1:], activation_fn, group)
        self.pool = GroupPool(group)
        self.out = nn.Linear(fields, 1)

    def forward(self, features_actions: th.Tensor) -> th.Tensor:
        features, actions = features_actions[:, : self.features_dim], features_actions[:, self.features_dim :]
        hidden = self.activation(self.merge_features(features) + self.merge_action(actions))
        return self.out(self.pool(self.hidden(hidden)))


class EquiCritic(ReusesSharedFeatures, ContinuousCritic):
    """Twin (``n_critics``) invariant critic on an equivariant encoder; SB3's ``forward``/``q1_forward``.

    ``reuse_features=True``: the encoder is shared with the actor, whose features of the same batch the critic
    reuses (:func:`extract_features_reusing_last`).
    """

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
        group: str = "C4",
        reuse_features: bool = False,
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
        self.group, self.reuse_features = network_group(group, layout), reuse_features
        self.q_networks = []
        for idx in range(n_critics):
            q_net = InvariantQHead(features_dim // self.group.order, self.group, net_arch, activation_fn)
            self.add_module(f"qf{idx}", q_net)
            self.q_networks.append(q_net)


class EquiCnnPolicy(SACPolicy):
    """SAC policy with an equivariant actor and an invariant twin critic (module docstring has the details).

    Observations: a square ``(C, S, S)`` image ``Box``, or a ``Dict`` with one such image and invariant other keys
    (then the default encoder is :class:`EquiCombinedExtractor`; alias ``"EquiMultiInputPolicy"``).

    :param n_hidden: ``n``, regular fields of the encoder output (default 64, the reference Equi-SAC's);
        SB3's ``features_extractor_kwargs=dict(features_dim=d)`` sets ``n = d / |G|`` instead (``d`` a multiple of
        ``|G|``, 4 for C4).
    :param encoder: ``"reference"`` or ``"strided"`` (see :func:`encoder_spec`).
    :param image_size: if given, the image side the encoder is built for; must match the observation space.
    :param action_layout: the action layout (default ``[p, dx, dy, dz, dtheta]``).
    :param group: the symmetry group: ``"C4"`` (default, the paper's), ``"D4"`` (adds reflections, exact) or ``"C8"``
        (eighth turns, approximate), see :data:`~sb3_symvd.common.torch_layers.SUPPORTED_GROUPS`; saved with the model.
        ``symmetry_group`` is its :class:`~sb3_symvd.symmetry.SymmetryGroup` (SymVDSAC's mask and orbit targets).
    :param channels_last: convolutions in channels-last memory format (default; faster on CPU).
    :param net_arch: hidden widths in regular fields, ``dict(pi=[...], qf=[...])`` or one list for both;
        default ``dict(pi=[], qf=[n_hidden])`` (the reference: 1x1 heads; the critic merges the action into
        ``n_hidden`` fields, group-pools, and maps to Q).
    :param features_extractor_class: :class:`EquiCnnExtractor` (images) / :class:`EquiCombinedExtractor` (``Dict``)
        or a subclass; ``features_extractor_kwargs`` go to it (they win over ``n_hidden`` / ``encoder`` /
        ``channels_last``; ``image_key`` picks the image of a ``Dict``).
    :param share_features_extractor: ``False`` (default): separate actor and critic encoders; ``True``: one encoder,
        trained by the actor loss only (SB3's meaning); ``"critic"``: one encoder trained by the critic loss only, the
        actor reading its features without gradient (DrQ / SAC-AE). The value names the loss that trains the shared
        encoder, so it is a third value of SB3's own keyword rather than a second keyword that only means something
        next to ``True``. In every case the target critic keeps its own polyak-averaged copy of the encoder.

    Other arguments are those of :class:`stable_baselines3.sac.policies.SACPolicy`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        n_hidden: int | None = None,
        encoder: str = "reference",
        image_size: int | None = None,
        action_layout: ActionLayout = BULLETARM_LAYOUT,
        channels_last: bool = True,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        group: str | SymmetryGroup = "C4",
        share_features_extractor: bool | Literal["critic"] = False,
        **kwargs: Any,
    ):
        if share_features_extractor not in (False, True, CRITIC_TRAINED_ENCODER):
            raise ValueError(
                f"share_features_extractor must be False, True (trained by the actor loss, SB3) or "
                f"{CRITIC_TRAINED_ENCODER!r} (trained by the critic loss), got {share_features_extractor!r}"
            )
        self.symmetry_group = network_group(group, action_layout)
        extractor_kwargs = dict(features_extractor_kwargs or {})
        extractor_group = network_group(extractor_kwargs.setdefault("group", self.symmetry_group.name)).name
        if extractor_group != self.symmetry_group.name:
            raise ValueError(
                f"group={group!r} but features_extractor_kwargs group={extractor_group!r}: pass one of them"
            )
        _, side = check_image_space(_image_space(observation_space, extractor_kwargs.get("image_key")))
        if image_size is not None and image_size != side:
            raise ValueError(f"policy_kwargs image_size={image_size} but the observations are {side}x{side}")
        check_action_space(action_space, action_layout)
        expected = EquiCombinedExtractor if isinstance(observation_space, spaces.Dict) else EquiCnnExtractor
        features_extractor_class = features_extractor_class or expected
        if not issubclass(features_extractor_class, expected):
            raise ValueError(
                f"EquiCnnPolicy needs an equivariant features extractor for {type(observation_space).__name__} "
                f"observations ({expected.__name__} or a subclass), got {features_extractor_class.__name__}"
            )
        extractor_n_hidden = extractor_kwargs.get("n_hidden")
        if n_hidden is not None and extractor_n_hidden is not None and n_hidden != extractor_n_hidden:
            raise ValueError(
                f"n_hidden={n_hidden} but features_extractor_kwargs n_hidden={extractor_n_hidden}: pass one of them"
            )
        fields = resolve_fields(
            extractor_n_hidden if n_hidden is None else n_hidden,
            extractor_kwargs.pop("features_dim", None),
            self.symmetry_group.order,
        )
        extractor_kwargs.update(n_hidden=fields)
        self.encoder = extractor_kwargs.setdefault("encoder", encoder)
        self.channels_last = extractor_kwargs.setdefault("channels_last", channels_last)
        self.n_hidden, self.image_size, self.action_layout = fields, side, action_layout
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=dict(pi=[], qf=[fields]) if net_arch is None else net_arch,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=extractor_kwargs,
            share_features_extractor=share_features_extractor,
            **kwargs,
        )

    @property
    def critic_trains_encoder(self) -> bool:
        """Whether the one shared encoder is trained by the critic loss (``share_features_extractor="critic"``)."""
        return self.share_features_extractor == CRITIC_TRAINED_ENCODER

    def _build(self, lr_schedule: Schedule) -> None:
        """SB3's ``SACPolicy._build``; with a critic-trained encoder the optimizers swap roles: the critic's holds the
        shared encoder, the actor's everything of the actor but the encoder."""
        if not self.critic_trains_encoder:
            super()._build(lr_schedule)
            return
        self.actor = self.make_actor()
        actor_parameters = [p for name, p in self.actor.named_parameters() if not name.startswith("features_extractor")]
        self.actor.optimizer = self.optimizer_class(actor_parameters, lr=lr_schedule(1), **self.optimizer_kwargs)
        self.critic = self.make_critic(features_extractor=self.actor.features_extractor)
        self.critic_target = self.make_critic(features_extractor=None)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic.optimizer = self.optimizer_class(
            self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
        self.critic_target.set_training_mode(False)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> EquiActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return EquiActor(
            **actor_kwargs,
            layout=self.action_layout,
            group=self.symmetry_group.name,
            detach_features=self.critic_trains_encoder,
            reuse_features=self.share_features_extractor is not False,
        ).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> EquiCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        # SB3's critic reads a shared encoder without gradient; a critic-trained one needs it.
        critic_kwargs["share_features_extractor"] = self.share_features_extractor is True
        return EquiCritic(
            **critic_kwargs,
            layout=self.action_layout,
            group=self.symmetry_group.name,
            reuse_features=features_extractor is not None,  # the actor's encoder (the target gets its own)
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_hidden=self.n_hidden,
            encoder=self.encoder,
            image_size=self.image_size,
            action_layout=self.action_layout,
            channels_last=self.channels_last,
            share_features_extractor=self.share_features_extractor,
            group=self.symmetry_group.name,
        )
        return data


#: Policy aliases SymVDSAC adds to (or overrides in) ``SAC.policy_aliases``; ``"MlpPolicy"`` and
#: ``"MultiInputPolicy"`` stay SB3's.
POLICY_ALIASES: dict[str, type[SACPolicy]] = {
    "CnnPolicy": CnnPolicy,
    "EquiCnnPolicy": EquiCnnPolicy,
    "EquiMultiInputPolicy": EquiCnnPolicy,
}
