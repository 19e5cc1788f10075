import math

import numpy as np
import pytest
import torch as th

from sb3_symvd.symmetry import C4, ActionLayout, GroupElement, SymmetryGroup


def test_c4_mask_is_derived_from_the_projector():
    np.testing.assert_array_equal(C4.invariant_mask(), [1, 0, 0, 1, 1])
    np.testing.assert_allclose(C4.projector(), np.diag([1, 0, 0, 1, 1]), atol=1e-12)


def test_dihedral_drops_dtheta_from_the_mask():
    np.testing.assert_array_equal(SymmetryGroup(4, reflections=True).invariant_mask(), [1, 0, 0, 1, 0])


def test_projector_is_an_orthogonal_projector():
    for group in (C4, SymmetryGroup(8), SymmetryGroup(4, reflections=True)):
        proj = group.projector()
        np.testing.assert_allclose(proj @ proj, proj, atol=1e-12)
        np.testing.assert_allclose(proj, proj.T, atol=1e-12)


def test_generator_rotates_planar_action_by_plus_90_degrees():
    a = np.array([0.3, 1.0, 2.0, -0.5, 0.7])
    np.testing.assert_allclose(C4.transform_action(a, GroupElement(1)), [0.3, -2.0, 1.0, -0.5, 0.7])
    a_t = th.tensor(a)
    np.testing.assert_allclose(C4.transform_action(a_t, GroupElement(1)).numpy(), [0.3, -2.0, 1.0, -0.5, 0.7])


def test_action_matrices_form_a_group_representation():
    for group in (C4, SymmetryGroup(4, reflections=True), SymmetryGroup(8)):
        mats = [group.action_matrix(g) for g in group.elements]
        for m in mats:
            np.testing.assert_allclose(m @ m.T, np.eye(5), atol=1e-12)
            assert any(np.allclose(m @ n, p) for n in mats for p in mats)  # closed under products
        np.testing.assert_allclose(np.linalg.matrix_power(mats[1], group.n_rotations), np.eye(5), atol=1e-12)


def test_image_rotation_matches_world_convention():
    """A blob at world +x (a high row index) must move to world +y (a high column index) under +90 degrees."""
    img = th.zeros(1, 9, 9)
    img[0, 7, 4] = 1.0  # row 7 > centre 4: displaced along +x
    rotated = C4.transform_image(img, GroupElement(1))
    assert rotated[0, 4, 7] == 1.0  # now displaced along +y
    np.testing.assert_allclose(rotated.numpy(), th.rot90(img, 1, dims=(-2, -1)).numpy())
    # the image rotation and the action rotation agree on the displacement vector (dx, dy) = (3, 0)
    moved = C4.transform_action(np.array([0, 3.0, 0, 0, 0]), GroupElement(1))
    assert (moved[1], moved[2]) == (0.0, 3.0)


def test_bilinear_rotation_agrees_with_exact_rot90_and_moves_a_blob_by_45_degrees():
    img = th.randn(2, 3, 16, 16)
    c8 = SymmetryGroup(8)
    np.testing.assert_allclose(c8.transform_image(img, GroupElement(2)), th.rot90(img, 1, dims=(-2, -1)), atol=1e-5)
    rows, cols = th.meshgrid(th.arange(33.0), th.arange(33.0), indexing="ij")
    blob = th.exp(-((rows - 26.0) ** 2 + (cols - 16.0) ** 2) / 4.0)  # 10 px along world +x of the centre
    turned = c8.transform_image(blob, GroupElement(1))
    peak = divmod(int(turned.argmax()), 33)
    assert peak == (16 + 7, 16 + 7)  # now 10 px along the +45 degree diagonal (x and y both grow)


def test_reflection_flips_columns_and_yaw():
    d4 = SymmetryGroup(4, reflections=True)
    flip = GroupElement(0, 1)
    img = th.arange(16.0).reshape(1, 4, 4)
    np.testing.assert_allclose(d4.transform_image(img, flip), th.flip(img, dims=(-1,)))
    np.testing.assert_allclose(d4.transform_action(np.array([0, 1.0, 2.0, 0, 0.5]), flip), [0, 1.0, -2.0, 0, -0.5])


def test_regular_field_action_shifts_the_rotation_index():
    feats = th.randn(2, 3 * 4, 5, 5)
    out = C4.transform_regular(feats, GroupElement(1))
    fields_in = feats.reshape(2, 3, 4, 5, 5)
    fields_out = out.reshape(2, 3, 4, 5, 5)
    for r in range(4):
        np.testing.assert_allclose(fields_out[:, :, (r + 1) % 4], th.rot90(fields_in[:, :, r], 1, dims=(-2, -1)))


def test_bad_layout_is_rejected():
    with pytest.raises(ValueError, match="distinct"):
        ActionLayout(names=("a", "b"), planar=(0, 0), yaw=None)
    with pytest.raises(ValueError, match="n_rotations"):
        SymmetryGroup(0)


def test_angles():
    assert C4.angle(GroupElement(1)) == pytest.approx(math.pi / 2)
    assert C4.order == 4 and SymmetryGroup(4, reflections=True).order == 8


GROUPS = [SymmetryGroup(4), SymmetryGroup(4, reflections=True), SymmetryGroup(8), SymmetryGroup(8, reflections=True)]


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
def test_group_law_is_the_law_of_the_representations(group):
    """``compose`` is the product that ``R_g``, ``L_g`` (exact groups) and the regular permutation represent."""
    img, feats = th.randn(1, 6, 6), th.randn(2, 3 * group.order, 6, 6)
    for a in group.elements:
        assert group.compose(a, group.inverse(a)) == GroupElement(0, 0)
        for b in group.elements:
            ab = group.compose(a, b)
            np.testing.assert_allclose(
                group.action_matrix(ab), group.action_matrix(a) @ group.action_matrix(b), atol=1e-12
            )
            p_a, p_b, p_ab = (np.array(group.regular_permutation(g)) for g in (a, b, ab))
            np.testing.assert_array_equal(p_b[p_a], p_ab)  # (a.(b.f))[h] = f[p_b[p_a[h]]]
            if group.exact_on_grid:
                assert th.equal(group.transform_image(group.transform_image(img, b), a), group.transform_image(img, ab))
                twice = group.transform_regular(group.transform_regular(feats, b), a)
                assert th.equal(twice, group.transform_regular(feats, ab))


def test_reflection_conjugates_rotations_and_is_its_own_inverse():
    d4 = SymmetryGroup(4, reflections=True)
    flip, turn = GroupElement(0, 1), GroupElement(1)
    assert d4.compose(d4.compose(flip, turn), flip) == d4.inverse(turn)  # F R F = R^-1
    assert d4.inverse(GroupElement(3, 1)) == GroupElement(3, 1)
    assert d4.pseudo_scalars == (4,) and C4.pseudo_scalars == ()
    assert d4.exact_on_grid and not SymmetryGroup(8).exact_on_grid
    assert [d4.sign(g) for g in d4.elements] == [1.0] * 4 + [-1.0] * 4


def test_regular_permutation_of_c4_shifts_the_rotation_index():
    assert C4.regular_permutation(GroupElement(1)) == [3, 0, 1, 2]  # out[r] = in[r - 1]


def test_transform_regular_flips_maps_and_permutes_d4_fields():
    d4 = SymmetryGroup(4, reflections=True)
    feats = th.randn(1, 8, 5, 5)
    out = d4.transform_regular(feats, GroupElement(0, 1)).reshape(1, 1, 8, 5, 5)
    # F^-1 (r, s) = (-r, 1 - s): element (r, 0) of the output is element (-r, 1) of the input, flipped
    for r in range(4):
        np.testing.assert_array_equal(out[0, 0, r], th.flip(feats[0, 4 + (-r % 4)], dims=(-1,)))


def test_group_names():
    assert SymmetryGroup.from_name("D4").order == 8 and SymmetryGroup.from_name("C8").n_rotations == 8
    assert SymmetryGroup.from_name("C4", ActionLayout(names=("u", "v"), planar=(0, 1), yaw=None)).layout.dim == 2
    for bad in ("c4", "D0", "SO2", 4):
        with pytest.raises(ValueError, match="'C<k>' or 'D<k>'"):
            SymmetryGroup.from_name(bad)
    with pytest.raises(ValueError, match="not an element of C4"):
        C4.index(GroupElement(0, 1))
