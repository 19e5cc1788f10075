"""The orbit experiment of issue 15: the world-frame-bias teacher (``WorldBiasTeacher``, kind ``world_bias``) whose
orbit average drops its bias, and the configuration, experiment and preset that run orbit vs symmetric vs naive."""

from __future__ import annotations

import numpy as np
import pytest
from test_orbit_distillation import GROUPS, equivariant_teacher, orbit_model, orbit_target, random_images

from sb3_symvd.experiments import get_configuration, get_experiment, get_preset, plan_runs
from sb3_symvd.experiments.runs import _identity
from sb3_symvd.symmetry import DX, DY, SymmetryGroup
from sb3_symvd.teachers import PlannerTeacher, PolicyTeacher, WorldBiasTeacher, make_teacher

BIAS = (0.3, -0.2)


def bounded_generic_teacher(obs: np.ndarray) -> np.ndarray:
    """A fixed random linear map of the image squashed into [-0.5, 0.5]: no symmetry, room for ``BIAS`` in the box."""
    obs = np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)
    weights = np.random.default_rng(3).normal(size=(obs.shape[1], 5)) / np.sqrt(obs.shape[1])
    return 0.5 * np.tanh(obs @ weights)


def biased(fn) -> WorldBiasTeacher:
    return WorldBiasTeacher(PolicyTeacher(fn), BIAS)


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
def test_the_orbit_average_of_the_biased_teacher_is_the_base_teachers(group):
    obs = random_images()
    teacher = biased(bounded_generic_teacher)
    raw = teacher.act_on_observations(obs)
    np.testing.assert_allclose(raw[:, [DX, DY]] - bounded_generic_teacher(obs)[:, [DX, DY]], [BIAS] * 3, atol=1e-6)
    np.testing.assert_allclose(
        orbit_target(group, teacher.act_on_observations, obs),
        orbit_target(group, bounded_generic_teacher, obs),
        atol=1e-6,
    )

    # over an equivariant base (its planar part scaled into the box) the label is the base's own action
    def half_equivariant(o: np.ndarray) -> np.ndarray:
        return 0.5 * equivariant_teacher(o)

    np.testing.assert_allclose(
        orbit_target(group, biased(half_equivariant).act_on_observations, obs), half_equivariant(obs), atol=1e-6
    )


def test_the_clip_keeps_part_of_the_bias_on_saturated_moves():
    def saturated(obs: np.ndarray) -> np.ndarray:
        """The equivariant teacher at full speed (planar max-norm 1, which quarter turns keep)."""
        actions = equivariant_teacher(obs)
        actions[:, [DX, DY]] /= np.abs(actions[:, [DX, DY]]).max(axis=1, keepdims=True)
        return actions

    obs, group = random_images(), SymmetryGroup(4)
    actions = biased(saturated).act_on_observations(obs)
    assert actions.max() <= 1.0 and actions.min() >= -1.0
    label = orbit_target(group, biased(saturated).act_on_observations, obs)
    assert not np.allclose(label, saturated(obs), atol=1e-3)


def test_symvd_stores_the_unbiased_orbit_label():
    model = orbit_model(biased(bounded_generic_teacher))
    model.learn(2)
    buffer, group = model.replay_buffer, model.policy.symmetry_group
    for row in range(buffer.pos):
        states = buffer.observations[row].astype(np.float64)
        np.testing.assert_allclose(
            buffer.teacher_actions[row], orbit_target(group, bounded_generic_teacher, states), atol=1e-3
        )  # float16 observations in the buffer


def test_spec_builds_the_wrapper_and_follows_its_base():
    policy = make_teacher({"kind": "world_bias", "teacher": PolicyTeacher(equivariant_teacher), "bias": [0.5, 0.0]})
    assert isinstance(policy, WorldBiasTeacher) and policy.acts_on_observations
    planner = make_teacher({"kind": "world_bias", "teacher": "planner", "bias": [0.5, 0.0]})
    assert not planner.acts_on_observations and isinstance(planner.teacher, PlannerTeacher)
    with pytest.raises(NotImplementedError, match="privileged state"):
        planner.act_on_observations(random_images())
    with pytest.raises(ValueError, match="distill='orbit' queries the teacher .*privileged state"):
        orbit_model(planner)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"bias": [0.5]}, ValueError, r"finite planar vector \(b_x, b_y\)"),
        ({"bias": [0.5, float("nan")]}, ValueError, "finite planar vector"),
        ({"bias": [0.5, 0.0], "low": 1.0, "high": -1.0}, ValueError, "low < high"),
        ({"bias": [0.5, 0.0], "scale": 2.0}, ValueError, r"does not take \['scale'\]"),
        ({}, ValueError, r"needs \['bias'\]"),
    ],
)
def test_bad_specs_are_refused(kwargs, error, match):
    with pytest.raises(error, match=match):
        make_teacher({"kind": "world_bias", "teacher": "planner", **kwargs})


def test_bad_teachers_and_layouts_are_refused():
    with pytest.raises(TypeError, match="teacher must be a Teacher"):
        WorldBiasTeacher(equivariant_teacher, BIAS)
    three_dims = WorldBiasTeacher(PolicyTeacher(lambda obs: np.zeros((len(obs), 3))), BIAS)
    with pytest.raises(ValueError, match=r"expected \(n, 5\).*pass layout="):
        three_dims.act_on_observations(random_images())


def test_the_orbit_experiment_shares_the_seven_task_runs():
    """orbit, orbit_planar, symvd and naive_equi: the same equivariant student; the symmetric and naive arms with
    the learned teacher are the very runs of the seven-task sweep (same identity, so a copied finished run is
    reused)."""
    assert get_experiment("orbit") == ("orbit", "orbit_planar", "symvd", "naive_equi")
    configurations = [get_configuration(name) for name in get_experiment("orbit")]
    assert {c.policy for c in configurations} == {"EquiCnnPolicy"} and {c.lambda_schedule for c in configurations} == {
        "pd"
    }
    assert [c.distill for c in configurations] == ["orbit", "orbit_planar", "symmetric", "naive"]
    preset = get_preset("cpu_lightweight")
    orbit = plan_runs("orbit", ["block_reaching"], [0], preset, "a")
    seven = {s.config: s for s in plan_runs("distillation", ["block_reaching"], [0], preset, "b")}
    for spec in orbit[2:]:
        assert _identity(spec.to_json()) == _identity(seven[spec.config].to_json())


def test_the_world_bias_preset_wraps_each_learned_teacher(tmp_path):
    from sb3_symvd.experiments.configs import LIGHTWEIGHT_WORLD_BIAS

    lightweight, world = get_preset("cpu_lightweight"), get_preset("cpu_lightweight_world_bias")
    assert world.teachers.keys() == lightweight.teachers.keys()
    for task, spec in world.teachers.items():
        assert spec == {
            "kind": "world_bias",
            "teacher": lightweight.teachers[task],
            "bias": list(LIGHTWEIGHT_WORLD_BIAS),
        }
    assert world.task_timesteps == lightweight.task_timesteps
    missing = world.with_overrides(
        {
            "teachers.block_reaching": {
                **world.teachers["block_reaching"],
                "teacher": {"kind": "policy", "path": str(tmp_path / "none.zip")},
            }
        }
    )
    with pytest.raises(ValueError, match="no teacher checkpoint for block_reaching"):
        plan_runs("orbit", ["block_reaching"], [0], missing, tmp_path)
