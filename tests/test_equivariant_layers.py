"""Exact C4 equivariance of every regular-representation layer, and the eval-mode filter cache."""

import pytest
import torch as th
from torch import nn

from sb3_symvd.common.equivariant import (
    GroupConv,
    GroupPool,
    LiftingConv,
    RegularLinear,
    RegularToStandard,
    RegularToTrivial,
    StandardTrivialToRegular,
)
from sb3_symvd.symmetry import BULLETARM_LAYOUT, C4, ActionLayout, SymmetryGroup

ATOL = 1e-5
ROTATIONS = C4.elements
PLANAR = SymmetryGroup(4, layout=ActionLayout(names=("u", "v"), planar=(0, 1), yaw=None))


def rotate_standard(pairs: th.Tensor, g) -> th.Tensor:
    """Standard fields ``(B, 2F)`` as (dx, dy) pairs, rotated with the symmetry module's ``R_g``."""
    return PLANAR.transform_action(pairs.reshape(pairs.shape[0], -1, 2), g).reshape(pairs.shape)


def regular_vector(x: th.Tensor, g) -> th.Tensor:
    """``transform_regular`` on feature vectors ``(B, 4F)`` (1x1 maps)."""
    return C4.transform_regular(x[..., None, None], g)[..., 0, 0]


@pytest.mark.parametrize("g", ROTATIONS, ids=str)
@pytest.mark.parametrize("kernel, stride, padding, side", [(3, 1, 1, 12), (3, 1, 0, 11), (8, 4, 0, 64), (3, 2, 0, 15)])
def test_lifting_and_group_conv(g, kernel, stride, padding, side):
    lift = LiftingConv(2, 3, kernel, stride, padding)
    conv = GroupConv(3, 2, kernel, 1, kernel // 2)
    x = th.randn(2, 2, side, side)
    y = lift(x)
    assert y.shape[1] == 12
    assert th.allclose(lift(C4.transform_image(x, g)), C4.transform_regular(y, g), atol=ATOL)
    z = conv(y)
    assert th.allclose(conv(C4.transform_regular(y, g)), C4.transform_regular(z, g), atol=ATOL)


@pytest.mark.parametrize("g", ROTATIONS, ids=str)
def test_pooling_and_pointwise_are_equivariant(g):
    y = th.randn(2, 8, 6, 6)
    assert th.allclose(GroupPool()(C4.transform_regular(y, g)), C4.transform_image(GroupPool()(y), g))
    for layer in (nn.MaxPool2d(2), nn.ReLU()):
        assert th.allclose(layer(C4.transform_regular(y, g)), C4.transform_regular(layer(y), g))


@pytest.mark.parametrize("g", ROTATIONS, ids=str)
def test_vector_maps(g):
    x = th.randn(5, 4 * 3)
    lin, std, triv = RegularLinear(3, 2), RegularToStandard(3, 2), RegularToTrivial(3, 4)
    xg = regular_vector(x, g)
    assert th.allclose(lin(xg), regular_vector(lin(x), g), atol=ATOL)
    assert th.allclose(std(xg), rotate_standard(std(x), g), atol=ATOL)
    assert th.allclose(triv(xg), triv(x), atol=ATOL)
    a = th.randn(5, 5)
    lift = StandardTrivialToRegular(5, BULLETARM_LAYOUT.planar, 3)
    assert th.allclose(lift(C4.transform_action(a, g)), regular_vector(lift(a), g), atol=ATOL)


class UnturnedGroupConv(GroupConv):
    """A broken expansion: shifts the rotation index but forgets to turn the kernels."""

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        w = th.stack([th.roll(weight, shifts=r, dims=2) for r in range(4)], dim=1)
        return w.reshape(4 * self.out_fields, 4 * self.in_fields, self.kernel_size, self.kernel_size)


def test_a_broken_filter_expansion_is_caught():
    """The equivariance check above can fail: kernels that are not turned with the rotation index break it."""
    y, g = th.randn(1, 8, 7, 7), ROTATIONS[1]
    errors = []
    for conv in (GroupConv(2, 2, 3, 1, 1), UnturnedGroupConv(2, 2, 3, 1, 1)):
        errors.append((conv(C4.transform_regular(y, g)) - C4.transform_regular(conv(y), g)).abs().max())
    assert errors[0] < ATOL and errors[1] > 1e-2


def test_standard_and_regular_maps_have_all_free_parameters():
    """Hom(regular, standard) has dimension 2 per field; every output depends on both parameters."""
    std = RegularToStandard(1, 1)
    assert std.weight.numel() == 2 and std.expand().shape == (2, 4)
    assert th.linalg.matrix_rank(std.expand()) == 2


LAYERS = [
    lambda: LiftingConv(2, 3, 8, 4),
    lambda: GroupConv(3, 2, 3, 2),
    lambda: RegularLinear(3, 2),
    lambda: RegularToStandard(3, 2),
    lambda: StandardTrivialToRegular(5, BULLETARM_LAYOUT.planar, 3),
]


@pytest.mark.parametrize("make", LAYERS, ids=lambda make: type(make()).__name__)
def test_indexed_expansion_equals_the_reference_expansion_and_its_gradient(make):
    """``expand`` (one ``index_select`` from an index built at construction) is bit-identical to ``_expand_from``."""
    layer = make()
    params = layer._filter_params()
    fast, reference = layer.expand(), layer._expand_from(*params)
    assert th.equal(fast, reference)
    probe = th.randn_like(fast)
    grads = [th.autograd.grad((w * probe).sum(), params) for w in (fast, reference)]
    for a, b in zip(*grads):
        th.testing.assert_close(a, b, rtol=0, atol=1e-6)


@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize(
    "make", [lambda: LiftingConv(8, 3, 3), lambda: GroupConv(2, 3, 3, stride=2)], ids=["lift", "group"]
)
def test_a_kernel_covering_the_input_runs_as_a_linear_map_equal_to_the_convolution(make, channels_last):
    """The encoders' last layer (valid, 3x3 input -> 1x1) takes the ``F.linear`` path: same values and gradients."""
    layer = make()
    x = th.randn(5, 8, 3, 3)
    if channels_last:
        x = x.contiguous(memory_format=th.channels_last)
    x.requires_grad_(True)
    y = layer(x)
    reference = th.nn.functional.conv2d(x, layer.expand(), layer.bias.repeat_interleave(4))
    assert y.shape == reference.shape == (5, 12, 1, 1)
    th.testing.assert_close(y, reference, rtol=0, atol=1e-5)
    probe = th.randn_like(y)
    grads = [th.autograd.grad((out * probe).sum(), [x, *layer.parameters()]) for out in (y, reference)]
    for a, b in zip(*grads):
        th.testing.assert_close(a, b, rtol=0, atol=1e-5)


def test_a_gradient_forward_leaves_an_expansion_for_the_next_no_grad_forward():
    """SAC's ``actor(obs)`` (with gradient) then ``actor(next_obs)`` (without): one expansion per parameter value."""
    conv = GroupConv(2, 3, 3, 1, 1)
    x = th.randn(1, 8, 5, 5)
    conv(x).square().sum().backward()
    with th.no_grad():
        reused = conv.weight_full()
        assert not reused.requires_grad and conv.weight_full() is reused
        assert th.equal(reused, conv.expand())
    th.optim.SGD(conv.parameters(), lr=0.1).step()
    with th.no_grad():
        assert not th.equal(conv.weight_full(), reused)
        assert th.equal(conv.weight_full(), conv.expand())


def test_eval_cache_is_reused_and_invalidated():
    conv = GroupConv(2, 3, 3, 1, 1)
    x = th.randn(1, 8, 5, 5)
    conv.eval()
    with th.no_grad():
        first = conv(x)
        cached = conv.weight_full()
        assert conv.weight_full() is cached  # reused while parameters are unchanged
    optimizer = th.optim.SGD(conv.parameters(), lr=0.1)
    conv.train()
    conv(x).square().sum().backward()
    optimizer.step()
    conv.eval()
    with th.no_grad():
        second = conv(x)
        fresh = nn.functional.conv2d(x, conv.expand(), conv.bias.repeat_interleave(4), padding=1)
    assert not th.allclose(first, second)
    assert th.allclose(second, fresh)
    # load_state_dict (an in-place copy) invalidates as well
    other = GroupConv(2, 3, 3, 1, 1)
    conv.load_state_dict(other.state_dict())
    with th.no_grad():
        assert th.allclose(conv(x), other(x))


def test_eval_cache_sees_writes_through_data():
    """SB3's polyak_update writes ``target.data`` in place, which does not bump the parameter's version counter."""
    conv = GroupConv(2, 3, 3, 1, 1).eval()
    x = th.randn(1, 8, 5, 5)
    with th.no_grad():
        first = conv(x)
        conv.weight.data.mul_(0.5)
        assert th.allclose(
            conv(x) - conv.bias.repeat_interleave(4)[:, None, None],
            0.5 * (first - conv.bias.repeat_interleave(4)[:, None, None]),
            atol=1e-6,
        )


def test_eval_mode_keeps_gradients_when_asked():
    conv = GroupConv(1, 1, 3, 1, 1).eval()
    conv(th.randn(1, 4, 5, 5)).sum().backward()
    assert conv.weight.grad is not None and conv.weight.grad.abs().sum() > 0


def test_a_shared_encoder_runs_once_for_the_actor_and_the_critic_and_stays_exact():
    """``share_features_extractor=True``: the critic reuses the actor's features of the same batch (bit-identical) and
    recomputes them after a parameter write through ``.data`` or an in-place change of the observations."""
    from gymnasium import spaces

    from sb3_symvd.symvd_sac.policies import EquiCnnPolicy

    obs_space, act_space = spaces.Box(0.0, 1.0, (2, 16, 16)), spaces.Box(-1.0, 1.0, (5,))
    policy = EquiCnnPolicy(obs_space, act_space, lambda _: 1e-3, n_hidden=4, share_features_extractor=True)
    encoder = policy.actor.features_extractor
    calls = []
    encoder.register_forward_hook(lambda *_: calls.append(1))
    obs, actions = th.rand(3, 2, 16, 16), th.rand(3, 5) * 2 - 1
    policy.actor.get_action_dist_params(obs)  # with gradient, as in the SAC update
    reused = policy.critic(obs, actions)
    assert len(calls) == 1
    encoder.__dict__.pop("_last_features")
    for a, b in zip(reused, policy.critic(obs, actions)):
        assert th.equal(a, b)
    assert len(calls) == 2
    next(encoder.parameters()).data.mul_(0.5)
    policy.critic(obs, actions)
    assert len(calls) == 3
    obs.mul_(0.5)
    policy.critic(obs, actions)
    assert len(calls) == 4


def test_separate_encoders_keep_no_feature_memo():
    """The feature memo (a parameter snapshot per pass with gradient) is for a shared encoder only: separate actor,
    critic and target encoders, where it would never hit, do not keep one."""
    from gymnasium import spaces

    from sb3_symvd.symvd_sac.policies import EquiCnnPolicy

    obs_space, act_space = spaces.Box(0.0, 1.0, (2, 16, 16)), spaces.Box(-1.0, 1.0, (5,))
    policy = EquiCnnPolicy(obs_space, act_space, lambda _: 1e-3, n_hidden=4)
    obs, actions = th.rand(3, 2, 16, 16), th.rand(3, 5) * 2 - 1
    policy.actor.get_action_dist_params(obs)
    policy.critic(obs, actions)
    policy.critic_target(obs, actions)
    for model in (policy.actor, policy.critic, policy.critic_target):
        assert "_last_features" not in model.features_extractor.__dict__
