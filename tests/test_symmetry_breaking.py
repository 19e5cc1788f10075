"""The symmetry-breaking share of a teacher (``sb3_symvd.teachers.symmetry_breaking``) against known teachers."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_symvd import SymVDSAC
from sb3_symvd.symmetry import BULLETARM_LAYOUT, C4
from sb3_symvd.teachers import (
    MaskedTeacher,
    OrbitAveragedTeacher,
    PlannerTeacher,
    PolicyTeacher,
    WorldBiasTeacher,
    make_seeded_vec_env,
    symmetry_breaking,
    teacher_states,
)
from sb3_symvd.teachers.__main__ import main as teachers_main

ENV_ID = "symvd/BlockReaching-v0"
WORLD_MOVE = np.array([0.3, 0.5, 0.0, 0.0, 0.0], dtype=np.float32)  # p = 0.3, dx = 0.5 in the world frame
TINY = dict(obs_size=16, max_episode_steps=3)


@pytest.fixture(scope="module")
def equivariant_model():
    """An (untrained) exactly C4-equivariant actor: its deterministic action is equivariant on every state."""
    return SymVDSAC("EquiCnnPolicy", gym.make(ENV_ID, **TINY), seed=0)


@pytest.fixture(scope="module")
def states(equivariant_model):
    env = make_seeded_vec_env(ENV_ID, n_envs=2, seed=7, env_kwargs=TINY)
    observations = teacher_states(PolicyTeacher(equivariant_model), env, n_episodes=3)
    env.close()
    return observations


def test_teacher_states_collects_until_enough_episodes_end(states):
    # 2 sub-envs of <= 3 steps: at least 2 steps (both end at once) and at most 3 per finished pair
    assert states.ndim == 4 and states.shape[1:] == gym.make(ENV_ID, **TINY).observation_space.shape
    assert 2 * 2 <= len(states) <= 2 * 3 * 2


def test_an_equivariant_teacher_breaks_nothing(equivariant_model, states):
    shares = symmetry_breaking(PolicyTeacher(equivariant_model), states)
    assert set(shares) == {*BULLETARM_LAYOUT.names, "planar"}
    assert max(shares.values()) < 1e-8, shares


def test_a_world_bias_is_exactly_the_breaking_part(equivariant_model, states):
    base = PolicyTeacher(equivariant_model)
    own = base.act_on_observations(states).astype(np.float64)
    bias = np.array([0.05, -0.02])
    planar = list(BULLETARM_LAYOUT.planar)
    assert np.all(np.abs(own[:, planar] + bias) < 1.0)  # the clip does not bind: the bias is all that breaks
    shares = symmetry_breaking(WorldBiasTeacher(base, bias), states)
    expected = np.sum(bias**2) / np.mean(np.sum((own[:, planar] + bias) ** 2, axis=1))
    assert shares["planar"] == pytest.approx(expected, rel=1e-4)
    assert shares["p"] < 1e-8 and shares["dz"] < 1e-8 and shares["dtheta"] < 1e-8


def test_a_constant_world_frame_move_is_all_breaking(states):
    def constant(observations):  # the same world-frame move whatever the scene
        return np.tile(WORLD_MOVE, (len(observations), 1))

    shares = symmetry_breaking(PolicyTeacher(constant), states, C4)
    assert shares["planar"] == pytest.approx(1.0) and shares["dx"] == pytest.approx(1.0)
    assert shares["p"] == pytest.approx(0.0) and shares["dy"] == 0.0  # dy identically 0: reported as 0


def test_a_state_teacher_is_refused_with_the_reason(states):
    with pytest.raises(ValueError, match="acts on the simulator state.*acts_on_observations"):
        symmetry_breaking(PlannerTeacher(), states)


def test_cli_measures_a_saved_policy(equivariant_model, tmp_path, capsys):
    path = tmp_path / "student.zip"
    equivariant_model.save(path)
    spec = json.dumps({"kind": "policy", "path": str(path)})
    argv = [
        "symmetry-breaking",
        "--env",
        ENV_ID,
        "--env-kwargs",
        *(f"{k}:{v}" for k, v in TINY.items()),
        "--teacher",
        spec,
    ]
    assert teachers_main([*argv, "--episodes", "2", "--output", str(tmp_path / "shares.json")]) == 0
    record = json.loads((tmp_path / "shares.json").read_text())
    assert record["group"] == "C4" and record["n_episodes"] == 2 and record["n_states"] >= 2
    assert max(record["shares"].values()) < 1e-8


@pytest.fixture(scope="module")
def plain_teacher():
    """An untrained plain-CNN SAC actor: not equivariant (its planar share is far from 0)."""
    from stable_baselines3 import SAC

    from sb3_symvd.common.torch_layers import PlainCnnExtractor

    kwargs = dict(features_extractor_class=PlainCnnExtractor)
    return PolicyTeacher(SAC("CnnPolicy", gym.make(ENV_ID, **TINY), seed=0, buffer_size=10, policy_kwargs=kwargs))


def test_the_orbit_averaged_teacher_is_exactly_equivariant(plain_teacher, states):
    orbit_teacher = OrbitAveragedTeacher(plain_teacher)
    assert symmetry_breaking(plain_teacher, states)["planar"] > 0.01  # there is something to remove
    own = orbit_teacher.act_on_observations(states)
    for g in C4.elements:
        turned = C4.transform_image(th.as_tensor(states), g).numpy()
        np.testing.assert_allclose(orbit_teacher.act_on_observations(turned), C4.transform_action(own, g), atol=1e-6)
    planar_only = OrbitAveragedTeacher(plain_teacher, keep_own=C4.invariant_mask()).act_on_observations(states)
    raw = plain_teacher.act_on_observations(states)
    np.testing.assert_array_equal(planar_only[:, [0, 3, 4]], raw[:, [0, 3, 4]])  # the teacher's own p, dz, dtheta
    np.testing.assert_allclose(planar_only[:, [1, 2]], own[:, [1, 2]], atol=1e-7)  # the orbit-averaged planar move


def test_the_orbit_average_keeps_an_equivariant_teacher_and_drops_a_world_bias(equivariant_model, states):
    base = PolicyTeacher(equivariant_model)
    own = base.act_on_observations(states)
    np.testing.assert_allclose(OrbitAveragedTeacher(base).act_on_observations(states), own, atol=1e-6)
    biased = WorldBiasTeacher(base, [0.05, -0.02])
    np.testing.assert_allclose(OrbitAveragedTeacher(biased).act_on_observations(states), own, atol=1e-6)
    constant = OrbitAveragedTeacher(PolicyTeacher(lambda obs: np.tile(WORLD_MOVE, (len(obs), 1))))
    np.testing.assert_allclose(constant.act_on_observations(states[:2]), [[0.3, 0, 0, 0, 0]] * 2, atol=1e-7)


def test_the_orbit_averaged_teacher_refuses_a_state_teacher():
    with pytest.raises(ValueError, match="acts on observations.*privileged state"):
        OrbitAveragedTeacher(PlannerTeacher())


def test_the_masked_teacher_keeps_the_mask_and_fills_the_rest(plain_teacher, states):
    masked = MaskedTeacher(plain_teacher, C4.invariant_mask(), fill=0.25)
    own, kept = plain_teacher.act_on_observations(states), masked.act_on_observations(states)
    np.testing.assert_array_equal(kept[:, [0, 3, 4]], own[:, [0, 3, 4]])  # p, dz, dtheta: C4's invariant mask
    assert np.all(kept[:, [1, 2]] == 0.25)
    env = make_seeded_vec_env(ENV_ID, n_envs=2, seed=7, env_kwargs=TINY)  # in a rollout, through act
    obs = env.reset()
    np.testing.assert_array_equal(MaskedTeacher(PlannerTeacher(), [1, 0, 0, 1, 1]).act(env, obs)[:, 1:3], 0.0)
    env.close()
    with pytest.raises(ValueError, match=r"expected \(n, 4\)"):
        MaskedTeacher(plain_teacher, [1, 0, 0, 1]).act_on_observations(states)
