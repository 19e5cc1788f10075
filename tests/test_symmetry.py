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
