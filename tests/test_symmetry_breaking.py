"""The symmetry-breaking share of a teacher (``sb3_symvd.teachers.symmetry_breaking``) against known teachers."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from sb3_symvd import SymVDSAC
from sb3_symvd.symmetry import BULLETARM_LAYOUT, C4
from sb3_symvd.teachers import (
    PlannerTeacher,
    PolicyTeacher,
    WorldBiasTeacher,
    make_seeded_vec_env,
    symmetry_breaking,
    teacher_states,
)
from sb3_symvd.teachers.__main__ import main as teachers_main

ENV_ID = "symvd/BlockReaching-v0"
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
    def constant(observations):  # dx = 0.5 in the world frame whatever the scene; p = 0.3
        return np.tile(np.array([0.3, 0.5, 0.0, 0.0, 0.0], dtype=np.float32), (len(observations), 1))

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
    argv = ["symmetry-breaking", "--env", ENV_ID, "--env-kwargs", json.dumps(TINY), "--teacher", spec]
    assert teachers_main([*argv, "--episodes", "2", "--output", str(tmp_path / "shares.json")]) == 0
    record = json.loads((tmp_path / "shares.json").read_text())
    assert record["group"] == "C4" and record["n_episodes"] == 2 and record["n_states"] >= 2
    assert max(record["shares"].values()) < 1e-8
