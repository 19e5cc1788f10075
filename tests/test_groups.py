"""D4 and C8 students (``EquiCnnPolicy(group=...)``): exact equivariance of every layer and of the whole actor / critic
for every element of D4 (1e-5); C8's measured error under 45 degree turns of smooth images (exact on its quarter
turns); the D4 distillation mask; the group saved with the model; a clear error for unsupported groups; C4 unchanged.

Group maths (composition, the regular permutation, the sign of dtheta) is in ``sb3_symvd/symmetry.py`` and tested in
``tests/test_symmetry.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_symvd import SymVDSAC
from sb3_symvd.common.equivariant import (
    GroupConv,
    GroupPool,
    LiftingConv,
    RegularLinear,
    RegularToSign,
    RegularToStandard,
    RegularToTrivial,
    StandardTrivialToRegular,
)
from sb3_symvd.common.torch_layers import SUPPORTED_GROUPS, EquiCnnExtractor
from sb3_symvd.symmetry import BULLETARM_LAYOUT, ActionLayout, GroupElement, SymmetryGroup
from sb3_symvd.symvd_sac.policies import EquiCnnPolicy
from sb3_symvd.teachers import PolicyTeacher
from tests.test_equi_policy import TINY, DotDictEnv, DotImageEnv, assert_equivariant, random_dict_obs, random_obs
from tests.toy_env import ToyReachGraspEnv

ATOL = 1e-5
D4 = SymmetryGroup.from_name("D4")
C8 = SymmetryGroup.from_name("C8")
PLANAR_D4 = SymmetryGroup(4, reflections=True, layout=ActionLayout(names=("u", "v"), planar=(0, 1), yaw=None))
IMAGE, ACTIONS = spaces.Box(0.0, 1.0, (2, 32, 32), np.float32), spaces.Box(-1.0, 1.0, (5,), np.float32)
#: Bounds on C8's relative equivariance errors under 45 degree turns of :func:`smooth_images`: about 1.2x the largest
#: of 10 initialisations measured by ``python results/groups/c8_equivariance.py`` (results/groups/c8_equivariance.json).
C8_LAYER_BOUNDS = dict(lifting=0.7, group_conv=0.6)
C8_POLICY_BOUNDS = dict(mean=0.65, log_std=0.35, q=0.6)


def regular_vector(group: SymmetryGroup, x: th.Tensor, g: GroupElement) -> th.Tensor:
    """``transform_regular`` on feature vectors ``(B, |G| F)`` (1x1 maps)."""
    return group.transform_regular(x[..., None, None], g)[..., 0, 0]


def relative_error(value: th.Tensor, expected: th.Tensor) -> float:
    return float((value - expected).norm() / expected.norm())


def smooth_images(batch: int = 4, side: int = 32, sigma: float = 2.5) -> th.Tensor:
    """``(B, 2, side, side)`` sums of three Gaussian blobs (``sigma`` pixels) per channel, all within 0.3 ``side`` of
    the centre, so that a 45 degree bilinear turn of the image itself is accurate (no content at the corners)."""
    generator = th.Generator().manual_seed(0)
    centred = th.arange(side) - (side - 1) / 2
    rows, cols = th.meshgrid(centred, centred, indexing="ij")
    radius = 0.3 * side * th.rand(batch, 2, 3, 1, 1, generator=generator)
    angle = 2 * math.pi * th.rand(batch, 2, 3, 1, 1, generator=generator)
    squared = (rows - radius * th.cos(angle)) ** 2 + (cols - radius * th.sin(angle)) ** 2
    return th.exp(-squared / (2 * sigma**2)).sum(dim=2)


# ------------------------------------------------------------------------------------------------ D4 layers
@pytest.mark.parametrize("g", D4.elements, ids=str)
@pytest.mark.parametrize("kernel, stride, padding, side", [(3, 1, 1, 12), (3, 1, 0, 11), (8, 4, 0, 64), (3, 2, 0, 15)])
def test_d4_convolutions_and_pooling(g, kernel, stride, padding, side):
    lift = LiftingConv(2, 3, kernel, stride, padding, group=D4)
    conv = GroupConv(3, 2, kernel, 1, kernel // 2, group=D4)
    x = th.randn(2, 2, side, side)
    y = lift(x)
    assert y.shape[1] == 8 * 3
    assert th.allclose(lift(D4.transform_image(x, g)), D4.transform_regular(y, g), atol=ATOL)
    z = conv(y)
    assert th.allclose(conv(D4.transform_regular(y, g)), D4.transform_regular(z, g), atol=ATOL)
    pool = GroupPool(D4)
    assert th.equal(pool(D4.transform_regular(z, g)), D4.transform_image(pool(z), g))


@pytest.mark.parametrize("g", D4.elements, ids=str)
def test_d4_vector_maps(g):
    x = th.randn(5, 8 * 3)
    xg = regular_vector(D4, x, g)
    lin, std = RegularLinear(3, 2, group=D4), RegularToStandard(3, 2, group=D4)
    sign, triv = RegularToSign(3, 2, group=D4), RegularToTrivial(3, 4, group=D4)
    assert th.allclose(lin(xg), regular_vector(D4, lin(x), g), atol=ATOL)
    pairs = std(x).reshape(5, 2, 2)
    assert th.allclose(std(xg), PLANAR_D4.transform_action(pairs, g).reshape(5, 4), atol=ATOL)
    assert th.allclose(sign(xg), D4.sign(g) * sign(x), atol=ATOL)
    assert th.allclose(triv(xg), triv(x), atol=ATOL)
    a = th.randn(5, 5)
    lift = StandardTrivialToRegular(5, BULLETARM_LAYOUT.planar, 3, group=D4, pseudo_scalars=D4.pseudo_scalars)
    assert th.allclose(lift(D4.transform_action(a, g)), regular_vector(D4, lift(a), g), atol=ATOL)


class FlipBlindLiftingConv(LiftingConv):
    """A broken D4 expansion: turns the filters of the reflected elements but forgets to flip them."""

    def _expand_from(self, weight: th.Tensor) -> th.Tensor:
        turned = [th.rot90(weight, g.rotation, dims=(-2, -1)) for g in self.group.elements]
        return th.stack(turned, dim=1).reshape(-1, self.in_channels, self.kernel_size, self.kernel_size)


def test_the_d4_check_catches_a_missing_flip():
    x, flip = th.randn(1, 2, 9, 9), GroupElement(0, 1)
    errors = [
        (conv(D4.transform_image(x, flip)) - D4.transform_regular(conv(x), flip)).abs().max()
        for conv in (LiftingConv(2, 2, 3, 1, 1, group=D4), FlipBlindLiftingConv(2, 2, 3, 1, 1, group=D4))
    ]
    assert errors[0] < ATOL and errors[1] > 1e-2


def test_d4_maps_have_every_free_parameter():
    """``Hom(regular, standard)`` has dimension 2 and ``Hom(regular, sign)`` dimension 1, per pair of fields."""
    std, sign = RegularToStandard(1, 1, group=D4), RegularToSign(1, 1, group=D4)
    assert std.weight.numel() == 2 and th.linalg.matrix_rank(std.expand()) == 2
    assert sign.weight.numel() == 1 and sign.expand().tolist() == [
        [w * s for s in (1,) * 4 + (-1,) * 4] for w in sign.weight.flatten().tolist()
    ]


def test_exact_groups_expand_by_selection_and_c8_as_written():
    """D4's filters are signed selections of the free parameters (one ``take``); C8's bilinear ones are not."""
    assert LiftingConv(2, 3, 3, group=D4)._index is not None and GroupConv(3, 2, 3, group=D4)._index is not None
    c8 = LiftingConv(2, 3, 3, group=C8)
    assert c8._index is None and th.equal(c8.expand(), c8._expand_from(c8.weight))


# ------------------------------------------------------------------------------------------------ C8 layers
def test_c8_convolutions_exact_on_quarter_turns_and_bounded_on_eighth_turns():
    th.manual_seed(0)
    lift, conv = LiftingConv(2, 4, 3, 1, 1, group=C8), GroupConv(4, 4, 3, 1, 1, group=C8)
    x = smooth_images()
    with th.no_grad():
        y = lift(x)
        z = conv(y)
        for g in C8.elements:
            errors = (
                relative_error(lift(C8.transform_image(x, g)), C8.transform_regular(y, g)),
                relative_error(conv(C8.transform_regular(y, g)), C8.transform_regular(z, g)),
            )
            print(f"C8 layers, {45 * g.rotation:3d} degrees: lifting {errors[0]:.3g}, group conv {errors[1]:.3g}")
            if g.rotation % 2 == 0:
                assert max(errors) < ATOL, g
            else:
                assert errors[0] < C8_LAYER_BOUNDS["lifting"] and errors[1] < C8_LAYER_BOUNDS["group_conv"], g


# ------------------------------------------------------------------------------------------------ policies
def d4_model(env=None, **kwargs) -> SymVDSAC:
    return SymVDSAC(
        "EquiCnnPolicy",
        env or DotImageEnv(),
        distill="none",
        learning_starts=16,
        batch_size=8,
        buffer_size=200,
        policy_kwargs=dict(TINY, group="D4"),
        seed=0,
        device="cpu",
        **kwargs,
    )


@pytest.mark.parametrize("use_sde", [False, True], ids=["gaussian", "gsde"])
def test_d4_actor_and_critic_are_exact_for_every_element(use_sde):
    policy = d4_model(use_sde=use_sde).policy
    assert policy.symmetry_group.name == "D4" and policy.actor.features_dim == 8 * TINY["n_hidden"]
    assert_equivariant(policy, random_obs())  # every one of the 8 elements, 1e-5


def test_d4_dict_observations_are_exact_for_every_element():
    assert_equivariant(d4_model(DotDictEnv()).policy, random_dict_obs())


def test_d4_learns_stays_exact_and_saves_its_group(tmp_path):
    model = d4_model()
    model.learn(40)
    assert model.policy.actor.optimizer.state, "the optimizer made steps"
    obs = random_obs()
    assert_equivariant(model.policy, obs)
    model.save(tmp_path / "d4.zip")
    loaded = SymVDSAC.load(tmp_path / "d4.zip", device="cpu")
    assert loaded.policy.symmetry_group.name == "D4"
    assert loaded.policy._get_constructor_parameters()["group"] == "D4"
    assert_equivariant(loaded.policy, obs)
    state, loaded_state = model.policy.state_dict(), loaded.policy.state_dict()
    assert list(state) == list(loaded_state) and all(th.equal(state[k], loaded_state[k]) for k in state)
    single = DotImageEnv().reset(seed=1)[0]
    assert np.array_equal(model.predict(single, deterministic=True)[0], loaded.predict(single, deterministic=True)[0])


def test_d4_mask_and_orbit():
    """The symmetric loss keeps ``p, dz`` only (dtheta flips sign under reflections); orbit labels query all 8."""
    batches = []

    def teacher(obs: np.ndarray) -> np.ndarray:
        batches.append(len(obs))
        return np.zeros((len(obs), 5), dtype=np.float32)

    def model(distill: str) -> SymVDSAC:
        env = DummyVecEnv([lambda: ToyReachGraspEnv(size=32, max_steps=4)])
        kwargs = dict(n_demo_episodes=1, learning_starts=100, policy_kwargs=dict(TINY, group="D4"), seed=0)
        return SymVDSAC("EquiCnnPolicy", env, teacher=PolicyTeacher(teacher), distill=distill, **kwargs)

    assert model("symmetric")._mask.tolist() == [1.0, 0.0, 0.0, 1.0, 0.0]
    model("orbit").learn(2)
    assert batches and set(batches) == {8}  # one call per step on the 8 transformed observations


def c8_errors(policy: EquiCnnPolicy, obs: th.Tensor, g: GroupElement) -> dict[str, float]:
    """Relative errors of the pre-squash mean (against ``R_g mean``), the log-std (invariant: isotropic planar) and
    the first critic head (invariant) when the observation is turned by ``g`` of C8."""
    actions = th.rand(len(obs), 5, generator=th.Generator().manual_seed(1)) * 1.8 - 0.9
    with th.no_grad():
        mean, log_std, _ = policy.actor.get_action_dist_params(obs)
        q = policy.critic(obs, actions)[0]
        obs_g = C8.transform_image(obs, g)
        mean_g, log_std_g, _ = policy.actor.get_action_dist_params(obs_g)
        q_g = policy.critic(obs_g, C8.transform_action(actions, g))[0]
    return dict(
        mean=relative_error(mean_g, C8.transform_action(mean, g)),
        log_std=relative_error(log_std_g, log_std),
        q=relative_error(q_g, q),
    )


def test_c8_policy_exact_on_quarter_turns_and_bounded_on_eighth_turns():
    """C8's pre-squash Gaussian and critic under every element (tanh squashing does not commute with 45 degree turns
    of the action box, so the squashed policy is not compared)."""
    th.manual_seed(0)
    policy, obs = EquiCnnPolicy(IMAGE, ACTIONS, lambda _: 1e-3, **TINY, group="C8"), smooth_images()
    for g in C8.elements[1:]:
        measured = c8_errors(policy, obs, g)
        print(f"C8 policy, {45 * g.rotation:3d} degrees: " + ", ".join(f"{k} {v:.3g}" for k, v in measured.items()))
        if g.rotation % 2 == 0:
            assert max(measured.values()) < ATOL, g
        else:
            assert all(measured[k] < bound for k, bound in C8_POLICY_BOUNDS.items()), (g, measured)


# ------------------------------------------------------------------------------------------------ API
def test_default_group_is_c4_and_bit_identical_to_naming_it():
    def state(**kwargs):
        th.manual_seed(0)
        policy = EquiCnnPolicy(IMAGE, ACTIONS, lambda _: 1e-3, **TINY, **kwargs)
        return policy, policy.state_dict()

    (default, default_state), (_, named_state) = state(), state(group="C4")
    assert default.symmetry_group.name == "C4" and default._get_constructor_parameters()["group"] == "C4"
    assert list(default_state) == list(named_state)
    assert all(th.equal(default_state[k], named_state[k]) for k in default_state)


def test_c8_group_round_trips_through_save_and_load(tmp_path):
    model = SymVDSAC("EquiCnnPolicy", DotImageEnv(), distill="none", policy_kwargs=dict(TINY, group="C8"), seed=0)
    model.save(tmp_path / "c8.zip")
    loaded = SymVDSAC.load(tmp_path / "c8.zip", device="cpu")
    assert loaded.policy.symmetry_group.name == "C8" and loaded.policy.actor.features_dim == 8 * TINY["n_hidden"]
    obs = random_obs()
    with th.no_grad():
        for a, b in zip(
            model.policy.actor.get_action_dist_params(obs)[:2], loaded.policy.actor.get_action_dist_params(obs)[:2]
        ):
            assert th.equal(a, b)


@pytest.mark.parametrize("group", ["D3", "C6", "c4", "SO2", 4])
def test_unsupported_groups_name_the_supported_ones(group):
    with pytest.raises(ValueError, match=r"expected one of \('C4', 'D4', 'C8'\)"):
        EquiCnnPolicy(IMAGE, ACTIONS, lambda _: 1e-3, **TINY, group=group)
    assert SUPPORTED_GROUPS == ("C4", "D4", "C8")


def test_group_arguments_must_agree_and_features_dim_counts_the_group_order():
    with pytest.raises(ValueError, match="group='D4' but features_extractor_kwargs group='C4'"):
        EquiCnnPolicy(IMAGE, ACTIONS, lambda _: 1e-3, **TINY, group="D4", features_extractor_kwargs=dict(group="C4"))
    extractor = EquiCnnExtractor(IMAGE, encoder="strided", features_dim=32, group="D4")
    assert extractor.features_dim == 32 and extractor.n_fields == 4
    with pytest.raises(ValueError, match="multiple of 8"):
        EquiCnnExtractor(IMAGE, encoder="strided", features_dim=36, group="D4")
