"""Teacher buffers inside SymVDSAC: labels aligned with their own observation across auto-resets and a second
``learn``, the teacher twin of each SB3 buffer; TeacherReplayBuffer's compact storage and memory."""

import logging

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer
from test_buffers_sampling import CounterEnv, _first_rows, decode

from sb3_symvd import SymVDSAC, Teacher
from sb3_symvd.common.buffers import (
    TeacherDictReplayBuffer,
    TeacherHerReplayBuffer,
    TeacherNStepReplayBuffer,
    TeacherReplayBuffer,
    TeacherReplayBufferSamples,
)


class StateTeacher(Teacher):
    """Labels each env with its privileged state (read from the env, not from the observation it is given)."""

    name = "state"

    def __init__(self):
        self.resets: list[list[int]] = []

    def act(self, env, observations):
        return np.stack(env.env_method("label"))

    def reset(self, env_indices):
        self.resets.append(sorted(int(i) for i in env_indices))


def _counter_model(n_envs=3, kind="box", **kwargs):
    env = DummyVecEnv([lambda i=i: CounterEnv(i, kind) for i in range(n_envs)])
    teacher = StateTeacher()
    model = SymVDSAC(
        "MultiInputPolicy" if kind == "dict" else "MlpPolicy",
        env,
        teacher=teacher,
        distill="naive",
        n_demo_episodes=4,
        batch_size=8,
        seed=0,
        policy_kwargs=dict(net_arch=[8]),
        lambda_schedule="constant",
        **kwargs,
    )
    return model, teacher


@pytest.mark.parametrize("optimize_memory_usage", [False, True])
def test_teacher_action_belongs_to_its_own_observation_across_auto_reset(optimize_memory_usage):
    model, teacher = _counter_model(optimize_memory_usage=optimize_memory_usage)
    model.learn(45)
    buf = model.replay_buffer
    rows = buf.pos
    obs, labels = buf.observations[:rows], buf.teacher_actions[:rows]
    np.testing.assert_allclose(labels, obs, atol=1e-6)  # a_T(s_t) stored next to s_t, demos and student steps alike
    # the row after an episode end starts at t = 0 (the reset observation), and still carries its own label
    ends = np.argwhere(buf.dones[: rows - 1] > 0)
    assert len(ends) >= 6
    for row, env_idx in ends:
        assert obs[row + 1, env_idx, 2] == 0.0 and abs(labels[row + 1, env_idx, 2]) < 1e-6
    # demonstrations: flagged, first rows only, the teacher's own actions stored as the agent actions
    demo_rows = int(buf.is_demo[:, 0].sum())
    assert demo_rows == model._demo_steps // 3 and np.all(buf.is_demo[:demo_rows] == 1)
    assert np.all(buf.is_demo[demo_rows:rows] == 0)
    np.testing.assert_allclose(buf.actions[:demo_rows], obs[:demo_rows], atol=1e-6)
    # the teacher was reset for exactly the envs that finished, plus all envs at the start and after the prefill
    assert [0, 1, 2] in teacher.resets
    assert any(len(r) == 1 for r in teacher.resets)
    # sampled next observations: t + 1 of the same episode, or the terminal observation
    samples = buf.sample(64)
    assert isinstance(samples, TeacherReplayBufferSamples)
    t, t_next = samples.observations[:, 2], samples.next_observations[:, 2]
    episode, episode_next = samples.observations[:, 1], samples.next_observations[:, 1]
    assert np.allclose((t_next - t).numpy(), 0.01) and np.allclose(episode.numpy(), episode_next.numpy())
    np.testing.assert_allclose(samples.teacher_actions.numpy(), samples.observations.numpy(), atol=1e-6)
    # continuing the run (no env reset): the teacher keeps its per-env state, reset only where episodes ended
    n_resets, start = len(teacher.resets), buf.pos
    model.learn(12, reset_num_timesteps=False)
    ended = [np.flatnonzero(buf.dones[row]).tolist() for row in range(start, buf.pos)]
    assert teacher.resets[n_resets:] == [e for e in ended if e]


@pytest.mark.parametrize(
    "kind, kwargs, expected",
    [
        ("dict", {}, TeacherDictReplayBuffer),
        ("box", {"n_steps": 3}, TeacherNStepReplayBuffer),
        ("dict", {"replay_buffer_class": HerReplayBuffer}, TeacherHerReplayBuffer),
    ],
)
def test_symvd_sac_stores_labels_in_the_teacher_twin_of_each_sb3_buffer(kind, kwargs, expected):
    model, _ = _counter_model(kind=kind, learning_starts=10, **kwargs)
    model.learn(30)
    model.learn(15, reset_num_timesteps=True)  # env reset mid-episode: segments ended, labels still aligned
    buf = model.replay_buffer
    assert type(buf) is expected and buf.is_demo.any()
    rows = buf.pos
    stored = decode(kind, buf.decode_obs(_first_rows(buf.observations, rows)))
    np.testing.assert_allclose(buf.teacher_actions[:rows].reshape(-1, 3) * 100, stored, atol=1e-3)
    if kind == "box":
        assert model.replay_buffer.n_steps == 3 and model.replay_buffer.gamma == model.gamma


def test_symvd_sac_without_a_teacher_keeps_sb3s_plain_her_buffer(caplog):
    env = DummyVecEnv([lambda i=i: CounterEnv(i, "dict") for i in range(3)])
    with caplog.at_level(logging.WARNING, logger="sb3_symvd"):
        model = SymVDSAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, learning_starts=10, batch_size=8)
    assert "without a teacher" in caplog.text
    model.learn(20)
    assert type(model.replay_buffer) is HerReplayBuffer


def test_samples_keep_every_sb3_field_in_order():
    assert TeacherReplayBufferSamples._fields[: len(ReplayBufferSamples._fields)] == ReplayBufferSamples._fields
    assert "discounts" in ReplayBufferSamples._fields
    buf = TeacherReplayBuffer(10, spaces.Box(0, 1, (2,)), spaces.Box(-1, 1, (2,)), device="cpu")
    buf.add(np.zeros((1, 2)), np.ones((1, 2)), np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    samples = buf.sample(4)
    assert samples.discounts is None and np.isnan(samples.teacher_actions.numpy()).all()  # no teacher -> NaN
    assert samples.is_demo.shape == (4, 1)


def _feed(buf: TeacherReplayBuffer, rng: np.random.Generator, n_steps: int, shape) -> None:
    obs = rng.random((buf.n_envs, *shape), dtype=np.float32)
    for step in range(n_steps):
        next_obs = rng.random((buf.n_envs, *shape), dtype=np.float32)
        done = rng.random(buf.n_envs) < 0.2
        infos = [{"TimeLimit.truncated": bool(d and rng.random() < 0.5)} for d in done]
        stored_next = next_obs.copy()  # SB3 stores the terminal observation as next_obs of a finished episode
        buf.add(
            obs,
            stored_next,
            rng.uniform(-1, 1, (buf.n_envs, 5)),
            rng.random(buf.n_envs),
            done,
            infos,
            teacher_action=rng.uniform(-1, 1, (buf.n_envs, 5)),
            is_demo=step < 5,
        )
        obs = np.where(done[:, None, None, None], rng.random((buf.n_envs, *shape), dtype=np.float32), next_obs)
        if step == n_steps // 2:
            buf.end_segments()  # an env reset mid-episode
            obs = rng.random((buf.n_envs, *shape), dtype=np.float32)


def test_memory_optimised_buffer_returns_the_same_transitions():
    shape, size = (2, 8, 8), 32
    kwargs = dict(
        observation_space=spaces.Box(0, 1, shape), action_space=spaces.Box(-1, 1, (5,)), device="cpu", n_envs=2
    )
    full = TeacherReplayBuffer(size, **kwargs)
    compact = TeacherReplayBuffer(size, optimize_memory_usage=True, **kwargs)
    for buf in (full, compact):
        _feed(buf, np.random.default_rng(0), 50, shape)  # wraps around
    assert compact.nbytes < 0.7 * full.nbytes  # one copy of each observation, plus the episode ends aside
    valid = np.array(
        [i for i in range(compact.buffer_size) if i != compact.pos]
    )  # the row at pos has no next observation yet
    np.random.seed(1)
    a = full._get_samples(valid)
    np.random.seed(1)
    b = compact._get_samples(valid)
    for name in TeacherReplayBufferSamples._fields:
        if getattr(a, name) is not None:
            np.testing.assert_array_equal(getattr(a, name).numpy(), getattr(b, name).numpy(), err_msg=name)
    assert compact.handle_timeout_termination and compact.timeouts.any()


def test_uint8_and_float16_storage():
    space = spaces.Box(0.0, 0.5, (2, 8, 8), dtype=np.float32)
    obs = np.random.default_rng(0).uniform(0, 0.5, (1, 2, 8, 8)).astype(np.float32)
    for storage, tol in (("uint8", 0.5 / 255 / 2 + 1e-7), ("float16", 1e-3)):
        buf = TeacherReplayBuffer(4, space, spaces.Box(-1, 1, (5,)), device="cpu", obs_storage=storage)
        buf.add(obs, obs, np.zeros((1, 5)), np.zeros(1), np.zeros(1), [{}])
        sample = buf._get_samples(np.array([0]))
        assert sample.observations.dtype.is_floating_point and sample.observations.numpy().dtype == np.float32
        assert np.abs(sample.observations.numpy() - obs).max() <= tol
        assert buf.observations.dtype == np.dtype(storage)
    with pytest.raises(ValueError, match="finite observation bounds"):
        TeacherReplayBuffer(4, spaces.Box(-np.inf, np.inf, (2, 8, 8)), spaces.Box(-1, 1, (5,)), obs_storage="uint8")
    with pytest.raises(ValueError, match="obs_storage"):
        TeacherReplayBuffer(4, space, spaces.Box(-1, 1, (5,)), obs_storage="int4")
    buf = TeacherReplayBuffer(
        4, spaces.Box(-np.inf, np.inf, (2, 8, 8)), spaces.Box(-1, 1, (5,)), obs_storage="uint8", obs_bounds=(0.0, 0.5)
    )
    assert buf.decode_obs(buf.encode_obs(np.full((2, 8, 8), 0.5))).max() == pytest.approx(0.5)


def test_memory_of_a_100k_buffer_of_2x128x128_images():
    space, actions = spaces.Box(0.0, 1.0, (2, 128, 128), dtype=np.float32), spaces.Box(-1, 1, (5,))
    compact = TeacherReplayBuffer(100_000, space, actions, obs_storage="uint8", optimize_memory_usage=True)
    assert compact.nbytes < 3.4e9  # 100k x 2 x 128 x 128 bytes = 3.28 GB (+ episode ends kept aside)
    del compact
