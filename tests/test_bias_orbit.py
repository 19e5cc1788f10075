"""The two planar biases of ``ImperfectTeacher`` under the C4 orbit average: the world-frame one averages to zero (an
equivariant student fitting the teacher on every rotation of a scene learns the unbiased planner), the orientation
one keeps half of itself (a constant veer in the move's frame)."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_symvd.symmetry import SymmetryGroup
from sb3_symvd.teachers import ImperfectTeacher

MOVES = np.random.default_rng(0).uniform(-1.0, 1.0, size=(16, 2))


@pytest.mark.parametrize("group", [SymmetryGroup(4), SymmetryGroup(4, reflections=True)], ids=lambda g: g.name)
def test_world_frame_bias_averages_to_zero_over_the_orbit(group):
    teacher = ImperfectTeacher(bias=(0.3, -0.2), bias_scale=1.5, bias_mode="world")
    assert np.abs(teacher.planar_bias(MOVES)).min() > 0.2  # the teacher itself is biased everywhere
    np.testing.assert_allclose(teacher.orbit_averaged_bias(MOVES, group), 0.0, atol=1e-12)


def test_orientation_bias_keeps_half_of_itself_in_the_move_frame():
    teacher = ImperfectTeacher(bias=(0.0, 1.0), bias_scale=0.5, bias_mode="orientation", bias_direction=0.0)
    # a move along +x: the four rotated moves are weighted (1 + cos(k * 90 deg)) / 2 = 1, 1/2, 0, 1/2 (mean 1/2), each
    # error 0.5 to the left of its move; turned back, all point to +y: the average is (0, 0.5 * 0.5)
    np.testing.assert_allclose(teacher.orbit_averaged_bias(np.array([[1.0, 0.0]])), [[0.0, 0.25]], atol=1e-12)
    # in general b / 2 read in the move's frame (along, left), whatever the direction of the move
    phi = np.arctan2(MOVES[:, 1], MOVES[:, 0])
    veer = 0.5 * 0.5 * np.stack([-np.sin(phi), np.cos(phi)], axis=1)
    np.testing.assert_allclose(teacher.orbit_averaged_bias(MOVES), veer, atol=1e-12)
    assert np.linalg.norm(teacher.orbit_averaged_bias(MOVES), axis=1).min() == pytest.approx(0.25)


def test_orbit_average_matches_the_teacher_on_rotated_moves():
    """The same quantity from ``act``'s arithmetic: bias the four rotated copies of a move, turn each back, average."""
    group = SymmetryGroup(4)
    for mode in ("world", "orientation"):
        teacher = ImperfectTeacher(bias=(0.2, 0.1), bias_mode=mode, bias_direction=1.0)
        turned_back = [
            (MOVES @ group.planar_matrix(g).T + teacher.planar_bias(MOVES @ group.planar_matrix(g).T))
            @ group.planar_matrix(group.inverse(g)).T
            for g in group.elements
        ]
        np.testing.assert_allclose(np.mean(turned_back, axis=0) - MOVES, teacher.orbit_averaged_bias(MOVES), atol=1e-12)


def test_the_teacher_bias_presets_differ_only_in_the_frame_of_the_bias():
    from sb3_symvd.experiments import get_experiment, get_preset
    from sb3_symvd.teachers import make_teacher

    world, orientation = (
        get_preset(f"cpu_{mode}_bias").teacher_for("block_reaching") for mode in ("world", "orientation")
    )
    shared = ("kind", "noise_std", "epsilon")
    assert {k: world.get(k) for k in shared} == {k: orientation.get(k) for k in shared}
    assert (world["bias_mode"], orientation["bias_mode"]) == ("world", "orientation")
    np.testing.assert_allclose(make_teacher(world).orbit_averaged_bias(MOVES), 0.0, atol=1e-12)
    assert (
        np.linalg.norm(make_teacher(orientation).orbit_averaged_bias(MOVES), axis=1).min() > 1.0
    )  # b/2, clipped later
    assert get_experiment("teacher_bias") == ("naive", "naive_equi", "symvd")
    with pytest.raises(ValueError, match="no teacher for task 'block_pulling'"):
        get_preset("cpu_world_bias").teacher_for("block_pulling")  # no silent fallback to the perfect planner
