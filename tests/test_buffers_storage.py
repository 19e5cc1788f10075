"""Teacher buffers: compact Dict storage, filled-rows saving, right-sizing, and which class each space gets."""

import os

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer
from test_buffers_sampling import CounterEnv

from sb3_symvd.common.buffers import (
    TeacherDictReplayBuffer,
    TeacherHerReplayBuffer,
    TeacherNStepReplayBuffer,
    TeacherReplayBuffer,
    teacher_buffer_class,
)

ACTIONS = spaces.Box(-1, 1, (5,))
IMAGE = spaces.Box(0.0, 0.5, (2, 8, 8), dtype=np.float32)
DICT = spaces.Dict({"image": IMAGE, "gripper": spaces.Box(-2.0, 2.0, (3,), dtype=np.float32)})


def _add(buf, rng: np.random.Generator, n: int, done_every: int = 7) -> None:
    """``n`` labelled rows of random observations (``done`` every ``done_every`` steps)."""
    for step in range(n):
        obs, next_obs = _rand(buf.obs_space, rng, buf.n_envs), _rand(buf.obs_space, rng, buf.n_envs)
        done = np.full(buf.n_envs, step % done_every == done_every - 1)
        buf.stage_labels(rng.uniform(-1, 1, (buf.n_envs, 5)), is_demo=step < 3)
        buf.add(obs, next_obs, rng.uniform(-1, 1, (buf.n_envs, 5)), rng.random(buf.n_envs), done, [{}] * buf.n_envs)


def _rand(space: spaces.Box | spaces.Dict, rng: np.random.Generator, n_envs: int) -> np.ndarray | dict:
    if isinstance(space, spaces.Dict):
        return {key: _rand(sub, rng, n_envs) for key, sub in space.spaces.items()}
    return rng.uniform(space.low, space.high, (n_envs, *space.shape)).astype(np.float32)


def test_dict_storage_compacts_image_keys_within_the_quantisation_bound():
    rng = np.random.default_rng(0)
    obs = _rand(DICT, rng, 1)
    for storage, tol in (("uint8", 0.5 / 255 / 2 + 1e-7), ("float16", 0.5 * 2**-11)):
        buf = TeacherDictReplayBuffer(4, DICT, ACTIONS, device="cpu", obs_storage=storage)
        assert buf.observations["image"].dtype == np.dtype(storage)
        assert buf.observations["gripper"].dtype == np.float32  # vector keys keep their dtype
        buf.add(obs, obs, np.zeros((1, 5)), np.zeros(1), np.zeros(1), [{}])
        sample = buf._get_samples(np.array([0]))
        for field in (sample.observations, sample.next_observations):
            assert field["image"].dtype.is_floating_point and field["image"].numpy().dtype == np.float32
            assert np.abs(field["image"].numpy() - obs["image"]).max() <= tol
            np.testing.assert_array_equal(field["gripper"].numpy(), obs["gripper"])
        assert np.isnan(sample.teacher_actions.numpy()).all()
    # per-key choices, bounds and their errors
    buf = TeacherDictReplayBuffer(
        4, DICT, ACTIONS, obs_storage={"gripper": "uint8"}, obs_bounds={"gripper": (-2.0, 2.0)}
    )
    assert buf.observations["gripper"].dtype == np.uint8 and buf.observations["image"].dtype == np.float32
    with pytest.raises(ValueError, match=r"keys \['camera'\] not in the observation space"):
        TeacherDictReplayBuffer(4, DICT, ACTIONS, obs_storage={"camera": "uint8"})
    with pytest.raises(ValueError, match="obs_storage must be one of"):
        TeacherDictReplayBuffer(4, DICT, ACTIONS, obs_storage="int4")
    with pytest.raises(ValueError, match="is for Box observations"):
        TeacherReplayBuffer(4, spaces.Discrete(3), ACTIONS, obs_storage="uint8")
    with pytest.raises(ValueError, match="TeacherDictReplayBuffer"):
        TeacherReplayBuffer(4, DICT, ACTIONS)
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        TeacherDictReplayBuffer(4, DICT, ACTIONS, optimize_memory_usage=True)


def test_saving_writes_only_the_filled_rows_and_loads_back_at_full_capacity(tmp_path):
    """Issue 16: 1,172 transitions in a 20k-row buffer of 2x64x64 float32 images (1.31 GB allocated)."""
    space = spaces.Box(0.0, 1.0, (2, 64, 64), dtype=np.float32)
    buf = TeacherReplayBuffer(20_000, space, ACTIONS, device="cpu")
    _add(buf, np.random.default_rng(0), 1172)
    path = tmp_path / "buffer.pkl"
    save_to_pkl(path, buf)  # what model.save_replay_buffer does
    row_bytes = 2 * space.shape[0] * 64 * 64 * 4  # observation + next observation
    assert buf.nbytes > 1.3e9 and os.path.getsize(path) < 1172 * row_bytes * 1.01 + 1e6
    loaded = load_from_pkl(path)
    assert (loaded.buffer_size, loaded.pos, loaded.full) == (20_000, 1172, False)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "teacher_actions", "is_demo"):
        np.testing.assert_array_equal(getattr(loaded, name)[:1172], getattr(buf, name)[:1172], err_msg=name)
        assert getattr(loaded, name).shape == getattr(buf, name).shape
    assert np.isnan(loaded.teacher_actions[1172:]).all() and not loaded.observations[1172:].any()
    _add(loaded, np.random.default_rng(1), 3)  # a working buffer: it takes rows and samples
    assert loaded.pos == 1175 and loaded.sample(8).teacher_actions.shape == (8, 5)


@pytest.mark.parametrize("optimize", [False, True])
def test_memory_optimised_and_dict_buffers_round_trip_through_pickle(tmp_path, optimize):
    for buf in (
        TeacherReplayBuffer(50, IMAGE, ACTIONS, device="cpu", n_envs=2, optimize_memory_usage=optimize),
        TeacherDictReplayBuffer(50, DICT, ACTIONS, device="cpu", n_envs=2, obs_storage="uint8"),
    ):
        _add(buf, np.random.default_rng(0), 12)
        buf.end_segments()
        save_to_pkl(tmp_path / "b.pkl", buf)
        loaded = load_from_pkl(tmp_path / "b.pkl")
        _assert_same_transitions(buf, loaded, np.arange(12))


def _assert_same_transitions(a, b, rows_a: np.ndarray, rows_b: np.ndarray | None = None) -> None:
    rows_b = rows_a if rows_b is None else rows_b
    np.random.seed(0)
    sa = a._get_samples(rows_a)
    np.random.seed(0)
    sb = b._get_samples(rows_b)
    for name, value in sa._asdict().items():
        other = getattr(sb, name)
        for x, y in zip(*(v.values() if isinstance(v, dict) else [v] for v in (value, other))):
            if x is not None:
                np.testing.assert_array_equal(x.numpy(), y.numpy(), err_msg=name)


@pytest.mark.parametrize("optimize", [False, True])
def test_right_size_keeps_every_transition_and_grows_back_up_to_the_size_asked_for(optimize):
    kwargs = dict(device="cpu", n_envs=2, optimize_memory_usage=optimize)
    buf = TeacherReplayBuffer(2_000, IMAGE, ACTIONS, **kwargs)  # 1,000 rows per env
    full_bytes = buf.nbytes
    buf.right_size(60)  # 30 transitions per env expected
    assert buf.buffer_size == 30 + optimize and buf.nbytes < 0.04 * full_bytes
    reference = TeacherReplayBuffer(buf.buffer_size * 2, IMAGE, ACTIONS, **kwargs)
    for b in (buf, reference):
        _add(b, np.random.default_rng(0), 45)  # wraps around: 15 rows overwritten
        b.end_segments()
    # a full, wrapped buffer unrolls oldest first and grows back
    order = (np.arange(reference.buffer_size - optimize) + reference.pos + optimize) % reference.buffer_size
    buf.right_size(10_000)
    assert buf.buffer_size == 1_000 and buf.pos == 30 and not buf.full
    _assert_same_transitions(reference, buf, order, np.arange(30))
    buf.right_size(1)  # never drops stored transitions
    assert buf.buffer_size == 30 + optimize
    _add(buf, np.random.default_rng(2), 3)
    assert buf.sample(4).observations.shape == (4, *IMAGE.shape)
    with pytest.raises(ValueError, match="expected_transitions must be >= 1"):
        buf.right_size(0)


def test_right_size_and_pickle_of_a_her_buffer_keep_its_episodes(tmp_path):
    env = DummyVecEnv([lambda: CounterEnv(0, "dict")])
    space = env.observation_space
    buf = TeacherHerReplayBuffer(100, space, spaces.Box(-1, 1, (3,)), env, device="cpu", n_sampled_goal=1)
    buf.right_size(20)
    obs, _ = env.envs[0].reset()
    for _ in range(26):  # wraps; episodes of 3 and 4 steps
        state = env.envs[0].label() * 100
        next_obs, reward, terminated, truncated, _ = env.envs[0].step(None)
        buf.stage_labels(state[None] / 100)
        done = terminated or truncated
        buf.add(_batch(obs), _batch(next_obs), np.zeros((1, 3)), np.array([reward]), np.array([done]), [{}])
        obs = env.envs[0].reset()[0] if done else next_obs
    assert buf.full
    buf.right_size(100)
    assert buf.buffer_size == 100 and buf.pos == 20
    save_to_pkl(tmp_path / "her.pkl", buf)  # SB3's save_replay_buffer / load_replay_buffer + set_env
    buf = load_from_pkl(tmp_path / "her.pkl")
    buf.set_env(env)
    assert buf.buffer_size == 100 and buf.ep_length.shape == (100, 1)
    np.random.seed(0)
    samples = buf.sample(64)
    states = samples.observations["vec"].numpy() * 100
    real = 64 - int(buf.her_ratio * 64)
    np.testing.assert_allclose(samples.teacher_actions.numpy()[:real] * 100, states[:real], atol=1e-4)
    achieved = samples.observations["achieved_goal"].numpy()[:, 0] * 100
    np.testing.assert_allclose(achieved, states[:, 2], atol=1e-4)  # goals relabelled within the same episode


def _batch(obs: dict) -> dict:
    return {k: np.asarray(v)[None] for k, v in obs.items()}


SELECTION = [  # (observation space, n_steps, replay_buffer_class) -> teacher buffer class
    (IMAGE, 1, None, TeacherReplayBuffer),
    (spaces.Discrete(4), 1, None, TeacherReplayBuffer),
    (spaces.MultiDiscrete([2, 3]), 1, None, TeacherReplayBuffer),
    (spaces.MultiBinary(4), 1, None, TeacherReplayBuffer),
    (IMAGE, 3, None, TeacherNStepReplayBuffer),
    (spaces.Discrete(4), 5, ReplayBuffer, TeacherNStepReplayBuffer),
    (IMAGE, 1, NStepReplayBuffer, TeacherNStepReplayBuffer),
    (DICT, 1, None, TeacherDictReplayBuffer),
    (DICT, 1, DictReplayBuffer, TeacherDictReplayBuffer),
    (DICT, 1, HerReplayBuffer, TeacherHerReplayBuffer),
    (DICT, 1, TeacherHerReplayBuffer, TeacherHerReplayBuffer),
]


@pytest.mark.parametrize("space, n_steps, chosen, expected", SELECTION)
def test_teacher_buffer_class_for_each_space(space, n_steps, chosen, expected):
    assert teacher_buffer_class(space, n_steps, chosen) is expected


@pytest.mark.parametrize(
    "space, n_steps, chosen, message",
    [
        (DICT, 3, None, r"n_steps=3 needs Box, Discrete, MultiDiscrete or MultiBinary .* got Dict observations"),
        (DICT, 2, HerReplayBuffer, r"n_steps=2 .* TeacherHerReplayBuffer"),
        (spaces.Tuple([IMAGE]), 1, None, r"stores Box, Discrete, MultiDiscrete, MultiBinary, Dict .* got Tuple"),
        (IMAGE, 0, None, r"n_steps must be an integer >= 1, got 0"),
        (IMAGE, 2.5, None, r"n_steps must be an integer >= 1, got 2.5"),
        (IMAGE, 1, type("MyBuffer", (ReplayBuffer,), {}), r"MyBuffer stores no teacher labels"),
        (IMAGE, 1, DictReplayBuffer, r"TeacherDictReplayBuffer is for Dict observations, got Box"),
        (DICT, 1, ReplayBuffer, r"TeacherReplayBuffer is for non-Dict observations, got Dict"),
    ],
)
def test_teacher_buffer_class_names_what_was_given_and_what_is_supported(space, n_steps, chosen, message):
    with pytest.raises(ValueError, match=message):
        teacher_buffer_class(space, n_steps, chosen)
