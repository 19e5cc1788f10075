"""Image encoders (SB3 ``BaseFeaturesExtractor`` s): the equivariant one (C4 by default, D4 or C8 with ``group=``), its
plain twin, the Dict combination, and DrQ's encoder (:class:`DrQEncoder`, used by DrQ-fD and TD3+BC).

Both image encoders build the layer list of :func:`encoder_spec` for square ``(C, S, S)`` images and end at 1x1 with
``n_hidden`` fields, i.e. ``features_dim = |G| * n_hidden`` features (``|G| = 4`` for C4, 8 for D4 and C8; the plain
twin has the width of the C4 encoder):

* ``"reference"``: the Equi-SAC stack, stride-1 3x3 convs and 2x2 max-pools. For 128x128 inputs:
  n/8, n/4, n/2, n fields, each followed by pooling, then 2n (pad 1), n (valid, pool), n (valid) -> 1x1.
  Other sides ``8 * 2**L`` drop the narrowest pooled stages (64x64: n/4, n/2, n, ...).
* ``"strided"``: the FLOP budget of SB3's NatureCNN: 8x8 stride 4 (n/2 fields), 3x3 stride 2 (n fields) down to
  3x3, then 3x3 valid -> 1x1. Exact because ``(side + 2 pad - kernel) % stride == 0`` at every layer; sides 32, 64,
  128, 256.

SB3's ``features_extractor_kwargs=dict(features_dim=d)`` is honoured exactly: ``d`` must be a multiple of ``|G|`` and
means ``n_hidden = d / |G|`` fields (an equivariant output is a whole number of regular fields).

Groups (:data:`SUPPORTED_GROUPS`): ``"C4"`` and ``"D4"`` are exact on the pixel grid (quarter turns and reflections
permute pixels); ``"C8"``'s eighth turns resample images and filters bilinearly, so C8 encoders are equivariant only
approximately under 45 degree turns (exactly under its quarter turns), see ``tests/test_groups.py``.
"""

from __future__ import annotations

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_symvd.common.equivariant import GroupConv, LiftingConv, RegularLinear
from sb3_symvd.symmetry import BULLETARM_LAYOUT, C4, ActionLayout, SymmetryGroup

ENCODERS = ("reference", "strided")
DEFAULT_FIELDS = 64
#: The groups of the equivariant networks: exact ``"C4"`` (the paper's) and ``"D4"``, approximate ``"C8"``.
SUPPORTED_GROUPS = ("C4", "D4", "C8")


def network_group(group: str | SymmetryGroup, layout: ActionLayout = BULLETARM_LAYOUT) -> SymmetryGroup:
    """The :class:`SymmetryGroup` named ``group`` (one of :data:`SUPPORTED_GROUPS`) acting on ``layout``."""
    name = group.name if isinstance(group, SymmetryGroup) else group
    if name not in SUPPORTED_GROUPS:
        raise ValueError(
            f"group={group!r} is not supported by the equivariant networks; expected one of {SUPPORTED_GROUPS}"
        )
    return SymmetryGroup.from_name(name, layout)


#: Batch pixels (``B * H * W``) from which :class:`EquiCnnExtractor` and :class:`PlainCnnExtractor` run
#: channels-last: below, oneDNN's contiguous kernels are faster on CPU (one 64x64 observation through the CPU preset:
#: ~0.65 vs ~0.8 ms); one 128x128 observation through the reference encoder (n = 64) and every training batch are
#: faster channels-last.
CHANNELS_LAST_MIN_PIXELS = 128 * 128


def channels_last_if_large(observations: th.Tensor) -> th.Tensor:
    """``observations`` ``(B, C, H, W)`` in channels-last memory when the batch has at least
    :data:`CHANNELS_LAST_MIN_PIXELS` pixels (the same values; oneDNN then picks its faster NHWC kernels)."""
    pixels = observations.shape[0] * observations.shape[-2] * observations.shape[-1]
    if pixels >= CHANNELS_LAST_MIN_PIXELS:
        return observations.contiguous(memory_format=th.channels_last)
    return observations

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


def check_image_space(observation_space: spaces.Space) -> tuple[int, int]:
    """``(channels, side)`` of a square channels-first image ``Box``; ``ValueError`` otherwise."""
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
        raise ValueError(
            f"the C4 image encoders need a Box observation space of shape (C, H, W), got {observation_space}"
        )
    channels, height, width = observation_space.shape
    if height != width:
        raise ValueError(
            f"the C4 image encoders need square images (H == W) for exact C4 equivariance, got (C, H, W) = "
            f"{observation_space.shape}"
        )
    return channels, height


def resolve_fields(n_hidden: int | None = None, features_dim: int | None = None, order: int = C4.order) -> int:
    """Regular fields ``n`` of an encoder from ``n_hidden`` and/or SB3's ``features_dim`` (``= order * n``, ``order``
    the group's: 4 for C4)."""
    if features_dim is None:
        fields = DEFAULT_FIELDS if n_hidden is None else n_hidden
    elif features_dim <= 0 or features_dim % order:
        raise ValueError(
            f"features_dim={features_dim}: the equivariant encoders output whole regular fields of {order} features, "
            f"so features_dim must be a positive multiple of {order} (it sets n_hidden = features_dim / {order})"
        )
    else:
        fields = features_dim // order
        if n_hidden is not None and n_hidden != fields:
            raise ValueError(
                f"n_hidden={n_hidden} and features_dim={features_dim} disagree: features_dim must be "
                f"{order} * n_hidden = {order * n_hidden} (pass only one of them)"
            )
    if fields < 1:
        raise ValueError(f"n_hidden must be >= 1, got {fields}")
    return fields


def _checked_spec(
    observation_space: spaces.Space, encoder: str, n_hidden: int | None, features_dim: int | None, order: int
) -> tuple[int, list[LayerSpec]]:
    """``(channels, layer list)`` of an exact encoder for this image space."""
    channels, side = check_image_space(observation_space)
    spec = encoder_spec(encoder, side, resolve_fields(n_hidden, features_dim, order))
    _check_exact(spec, side)
    return channels, spec


def _conv_stack(convs: list[nn.Module], spec: list[LayerSpec]) -> list[nn.Module]:
    """Each layer of ``spec`` as its convolution, a ReLU and, where the spec says so, a 2x2 max-pool (the layer
    order both encoders share, so their state-dict keys follow the spec)."""
    layers: list[nn.Module] = []
    for conv, (*_, pool) in zip(convs, spec):
        layers += [conv, nn.ReLU(inplace=True)] + ([nn.MaxPool2d(2)] if pool else [])
    return layers


class EquiCnnExtractor(BaseFeaturesExtractor):
    """Equivariant image encoder: ``(B, C, S, S)`` -> ``(B, |G| * n_hidden)`` regular features (field-major).

    :param observation_space: a ``Box`` of shape ``(C, S, S)`` (channels first, square).
    :param n_hidden: ``n``, regular fields of the last layer (default 64).
    :param encoder: ``"reference"`` (stride 1 + max-pool) or ``"strided"`` (NatureCNN budget).
    :param channels_last: run the convolutions in channels-last memory format (1.6-1.7x faster SAC updates on a
        2-core CPU, see ``benchmarks/bench_sac_update.py``) for batches of at least
        :data:`CHANNELS_LAST_MIN_PIXELS` input pixels; smaller ones (one 64x64 observation in ``predict``) run
        contiguous, which is faster there.
    :param features_dim: SB3's name for the output size; sets ``n_hidden = features_dim / |G|``.
    :param group: the symmetry group, one of :data:`SUPPORTED_GROUPS` (default ``"C4"``) or its ``SymmetryGroup``.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        n_hidden: int | None = None,
        encoder: str = "reference",
        channels_last: bool = True,
        features_dim: int | None = None,
        group: str | SymmetryGroup = "C4",
    ):
        group = network_group(group)
        channels, spec = _checked_spec(observation_space, encoder, n_hidden, features_dim, group.order)
        super().__init__(observation_space, features_dim=group.order * spec[-1][0])
        self.n_fields, self.group = spec[-1][0], group
        self.channels_last = channels_last
        convs = [LiftingConv(channels, *spec[0][:4], group=group)]
        convs += [GroupConv(prev[0], *layer[:4], group=group) for prev, layer in zip(spec, spec[1:])]
        self.cnn = nn.Sequential(*_conv_stack(convs, spec))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        if self.channels_last:
            observations = channels_last_if_large(observations)
        return self.cnn(observations).flatten(1)


class PlainCnnExtractor(BaseFeaturesExtractor):
    """The non-equivariant twin of :class:`EquiCnnExtractor`: ``(B, C, S, S)`` -> ``(B, 4 * n_hidden)``.

    The same layer list (:func:`encoder_spec`) with ordinary convolutions of ``4 * fields`` channels where the
    equivariant encoder has ``fields`` regular fields (also ``4 * fields`` channels): about the same FLOPs per
    update and ~4x the free weights (the equivariant kernels are tied across rotations). The like-for-like
    non-equivariant student of the experiments (``policy_kwargs=dict(features_extractor_class=PlainCnnExtractor)``).

    :param n_hidden: fields of the matching equivariant encoder (default 64).
    :param encoder: ``"reference"`` (stride 1 + max-pool) or ``"strided"``.
    :param channels_last: as for :class:`EquiCnnExtractor`, so that the twins also compare like for like in CPU
        time (one forward and backward pass of a batch of 64 through the strided n = 32 twin: ~69 ms contiguous, ~49
        ms channels-last on one thread, ``benchmarks/bench_sac_update.py --only plain-fast-64 plain-fast-64-nocl``).
    :param features_dim: SB3's name for the output size; sets ``n_hidden = features_dim / 4``.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        n_hidden: int | None = None,
        encoder: str = "reference",
        features_dim: int | None = None,
        channels_last: bool = True,
    ):
        channels, spec = _checked_spec(observation_space, encoder, n_hidden, features_dim, C4.order)
        super().__init__(observation_space, features_dim=C4.order * spec[-1][0])
        self.channels_last = channels_last
        widths = [channels] + [C4.order * layer[0] for layer in spec]
        convs = [nn.Conv2d(w_in, w_out, *layer[1:4]) for w_in, w_out, layer in zip(widths, widths[1:], spec)]
        self.cnn = nn.Sequential(*_conv_stack(convs, spec), nn.Flatten())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        if self.channels_last:
            observations = channels_last_if_large(observations)
        return self.cnn(observations)


def find_image_key(observation_space: spaces.Dict, image_key: str | None = None) -> str:
    """The key of the image in a ``Dict`` space: ``image_key`` if given, else its only 3-d ``Box``."""
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(f"expected a Dict observation space, got {observation_space}")
    if image_key is not None:
        if image_key not in observation_space.spaces:
            raise ValueError(f"image_key={image_key!r} is not a key of {list(observation_space.spaces)}")
        return image_key
    images = [k for k, s in observation_space.spaces.items() if isinstance(s, spaces.Box) and len(s.shape) == 3]
    if len(images) != 1:
        raise ValueError(
            f"a Dict observation needs exactly one (C, S, S) image Box for the C4 encoder, found {images or 'none'} "
            f"in {list(observation_space.spaces)}; name it with features_extractor_kwargs=dict(image_key=...)"
        )
    return images[0]


class EquiCombinedExtractor(BaseFeaturesExtractor):
    """Equivariant encoder for ``Dict`` observations: one image key through :class:`EquiCnnExtractor`, every other key
    (e.g. the gripper state) an invariant input. ``-> (B, |G| * n_hidden)`` regular features.

    Each invariant scalar (after SB3's preprocessing: Box flattened, Discrete one-hot, ...) enters as a regular field
    that is constant over its ``|G|`` elements, the embedding of the trivial representation in the regular one; one
    1x1 group layer (+ ReLU) fuses them with the image fields, so that the equivariant heads can depend on them
    (a linear standard output of a constant field is zero).

    :param image_key: the image's key (default: the only 3-d ``Box``). The other arguments: :class:`EquiCnnExtractor`.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        n_hidden: int | None = None,
        encoder: str = "reference",
        channels_last: bool = True,
        features_dim: int | None = None,
        image_key: str | None = None,
        group: str | SymmetryGroup = "C4",
    ):
        key = find_image_key(observation_space, image_key)
        group = network_group(group)
        fields = resolve_fields(n_hidden, features_dim, group.order)
        super().__init__(observation_space, features_dim=group.order * fields)
        self.image_key, self.group = key, group
        self.image = EquiCnnExtractor(observation_space[key], fields, encoder, channels_last, group=group)
        self.invariant_keys = sorted(k for k in observation_space.spaces if k != key)
        n_invariant = sum(get_flattened_obs_dim(observation_space[k]) for k in self.invariant_keys)
        fuse = RegularLinear(self.image.n_fields + n_invariant, fields, group=group)
        self.fuse = nn.Sequential(fuse, nn.ReLU(inplace=True))

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        image = self.image(observations[self.image_key])
        if not self.invariant_keys:
            return self.fuse(image)
        invariant = th.cat([observations[k].flatten(1) for k in self.invariant_keys], dim=1)
        return self.fuse(th.cat([image, invariant.repeat_interleave(self.group.order, dim=1)], dim=1))


class DrQEncoder(BaseFeaturesExtractor):
    """DrQ's encoder: four 3x3 convolutions (``channels`` each; DrQ's strides ``(2, 1, 1, 1)``), a linear layer,
    LayerNorm, tanh.

    Takes ``(B, C, H, W)`` float observations as they are (no division by 255). ``strides=(2, 2, 1, 1)`` and
    ``channels=16`` cut the cost about 15x, a preset for CPUs.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        features_dim: int = 50,
        channels: int = 32,
        strides: tuple[int, int, int, int] = (2, 1, 1, 1),
    ):
        super().__init__(observation_space, features_dim)
        layers: list[nn.Module] = []
        in_channels = observation_space.shape[0]
        for stride in strides:
            layers += [nn.Conv2d(in_channels, channels, 3, stride=stride), nn.ReLU()]
            in_channels = channels
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with th.no_grad():
            n_flat = self.convs(th.zeros(1, *observation_space.shape)).shape[1]
        self.head = nn.Sequential(nn.Linear(n_flat, features_dim), nn.LayerNorm(features_dim), nn.Tanh())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.head(self.convs(observations))
