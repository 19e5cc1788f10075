"""Per-layer D4 / C8 checks (draft)."""

import pytest
import torch as th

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
from sb3_symvd.symmetry import BULLETARM_LAYOUT, ActionLayout, SymmetryGroup

ATOL = 1e-5
D4 = SymmetryGroup.from_name("D4")
PLANAR_D4 = SymmetryGroup(4, reflections=True, layout=ActionLayout(names=("u", "v"), planar=(0, 1), yaw=None))


def regular_vector(group, x, g):
    return group.transform_regular(x[..., None, None], g)[..., 0, 0]


@pytest.mark.parametrize("g", D4.elements, ids=str)
@pytest.mark.parametrize("kernel, stride, padding, side", [(3, 1, 1, 12), (3, 1, 0, 11), (8, 4, 0, 64), (3, 2, 0, 15)])
def test_d4_convolutions(g, kernel, stride, padding, side):
    lift = LiftingConv(2, 3, kernel, stride, padding, group=D4)
    conv = GroupConv(3, 2, kernel, 1, kernel // 2, group=D4)
    x = th.randn(2, 2, side, side)
    y = lift(x)
    assert y.shape[1] == 24
    assert th.allclose(lift(D4.transform_image(x, g)), D4.transform_regular(y, g), atol=ATOL)
    z = conv(y)
    assert th.allclose(conv(D4.transform_regular(y, g)), D4.transform_regular(z, g), atol=ATOL)
    pooled = GroupPool(D4)
    assert th.equal(pooled(D4.transform_regular(z, g)), D4.transform_image(pooled(z), g))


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
