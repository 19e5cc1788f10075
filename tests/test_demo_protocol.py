"""The two labelled variants of the demonstration protocol: only successful demo episodes, and BC on demo rows."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from toy_env import ToyReachGraspEnv

from sb3_symvd import SymVDSAC
from sb3_symvd.teachers import ImperfectTeacher

MLP = dict(net_arch=[16])


def _model(n_envs: int = 3, **kwargs) -> SymVDSAC:
    env = make_vec_env(ToyReachGraspEnv, n_envs=n_envs, seed=0, env_kwargs=dict(max_steps=6))
    # a teacher that fails about half its episodes on the toy task
    teacher = ImperfectTeacher(epsilon=0.5, seed=0)
    kwargs = {"distill": "naive", **kwargs}
    return SymVDSAC("MlpPolicy", env, teacher=teacher, policy_kwargs=MLP, seed=0, **kwargs)


def _demo_episodes(model: SymVDSAC) -> list[tuple[float, bool]]:
    """(return, ended) of every demo segment stored, per env column: ended = the episode ended there (success or
    time limit: ``dones``); a segment cut by ``end_segments`` is a truncation without ``dones``."""
    buffer = model.replay_buffer
    episodes = []
    for env_idx in range(buffer.n_envs):
        rows = np.flatnonzero(buffer.is_demo[: buffer.pos, env_idx])
        total = 0.0
        for row in rows:
            total += float(buffer.rewards[row, env_idx])
            if buffer.dones[row, env_idx] or buffer.timeouts[row, env_idx]:
                episodes.append((total, bool(buffer.dones[row, env_idx])))
                total = 0.0
    return episodes


def test_all_demo_episodes_are_stored_by_default():
    model = _model(n_demo_episodes=12)
    model.learn(1)
    returns = [total for total, ended in _demo_episodes(model) if ended]
    assert 0.0 < model.teacher_reward < 1.0  # the toy teacher does fail: the filter has something to drop
    assert 0.0 in returns and model.demo_episodes_stored is None


def test_demo_filter_success_stores_only_successful_episodes_and_measures_all():
    reference = _model(n_demo_episodes=12)
    reference.learn(1)
    model = _model(n_demo_episodes=12, demo_filter="success")
    model.learn(1)
    assert model.teacher_reward == pytest.approx(reference.teacher_reward)  # measured over all 12, as before
    episodes = _demo_episodes(model)
    finished = [total for total, ended in episodes if ended]
    assert finished and all(total == 1.0 for total in finished)  # every finished demo episode succeeded
    # whole successful episodes, dealt to 3 columns and cut to the shortest: at most 2 columns end mid-episode
    assert model.demo_episodes_stored == round(12 * model.teacher_reward)
    assert model.demo_episodes_stored - 2 <= len(finished) <= model.demo_episodes_stored
    demo = model.replay_buffer.is_demo[: model.replay_buffer.pos]
    assert np.all(np.isfinite(model.replay_buffer.teacher_actions[: model.replay_buffer.pos][demo > 0]))


def test_demo_filter_is_checked():
    with pytest.raises(ValueError, match="demo_filter must be one of"):
        _model(demo_filter="best")


def test_demo_bc_distils_every_dim_on_demo_rows_only():
    model = _model(n_demo_episodes=4, demo_bc=True)
    model.learn(1)
    mask = th.tensor([1.0, 0.0, 0.0, 1.0, 1.0])
    batch = model.replay_buffer.sample(32)
    rows = model._batch_mask(mask, batch)
    demo = batch.is_demo.squeeze(1) > 0
    assert rows.shape == (32, 5) and demo.any()
    assert th.all(rows[demo] == 1.0) and th.all(rows[~demo] == mask)
    plain = _model(n_demo_episodes=4)
    assert plain._batch_mask(mask, batch) is mask


def test_demo_bc_needs_a_distillation_loss():
    with pytest.raises(ValueError, match="demo_bc=True adds a BC term"):
        _model(distill="none", demo_bc=True)
