"""Right-sized replay buffers: ``learn`` allocates ``min(buffer_size, stored + total_timesteps + demos)`` rows,
a continued ``learn`` grows it, ``load`` for inference keeps one row, and SB3's sampling draws are unchanged."""

import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit
from stable_baselines3.common.env_util import make_vec_env
from toy_env import BiasedTeacher, ToyReachGraspEnv

from sb3_symvd import SymVDSAC
from sb3_symvd.common.buffers import TeacherReplayBuffer
from sb3_symvd.drqfd import DrQfD
from sb3_symvd.td3bc import TD3BC

LIMIT = 8  # the toy env's own max_steps, declared to SB3 by a TimeLimit
DEMOS = 3


def _env(n_envs=1, time_limit=True):
    wrapper = dict(wrapper_class=TimeLimit, wrapper_kwargs={"max_episode_steps": LIMIT}) if time_limit else {}
    return make_vec_env(ToyReachGraspEnv, n_envs=n_envs, seed=0, env_kwargs={"max_steps": LIMIT}, **wrapper)


def _model(buffer_size=1_000, **kwargs):
    defaults = dict(n_demo_episodes=DEMOS, learning_starts=10_000, distill="naive", policy_kwargs={"net_arch": [8]})
    defaults["batch_size"] = 16  # <= buffer_size (50 below)
    env = kwargs.pop("env", None) or _env()
    return SymVDSAC("MlpPolicy", env, teacher=BiasedTeacher(), buffer_size=buffer_size, seed=0, **defaults | kwargs)


def _stored(buffer):
    return buffer.observations[: buffer.pos].copy(), buffer.teacher_actions[: buffer.pos].copy()


@pytest.mark.parametrize("buffer_size", [1_000, 50])
def test_learn_allocates_the_run_bound_capped_by_buffer_size(buffer_size):
    model = _model(buffer_size)
    assert model.replay_buffer.buffer_size == buffer_size  # SB3 allocates the cap up front
    model.learn(40)
    bound = 40 + 1 + DEMOS * LIMIT  # learn steps + one rollout of overshoot + demonstrations (<= 8 steps each)
    buffer = model.replay_buffer
    assert buffer.buffer_size == min(buffer_size, bound) and buffer.max_buffer_size == buffer_size
    if buffer_size >= bound:  # nothing was overwritten: every transition is stored once
        assert not buffer.full and buffer.pos == model.num_timesteps + model._demo_steps
        assert buffer.is_demo[: model._demo_steps].all() and not buffer.is_demo[model._demo_steps : buffer.pos].any()


@pytest.mark.parametrize("algo", [DrQfD, TD3BC])
def test_every_teaching_algorithm_right_sizes(algo):
    model = algo(
        "MlpPolicy",
        _env(),
        demo_teacher=BiasedTeacher(),
        n_demo_episodes=DEMOS,
        buffer_size=1_000,
        learning_starts=10_000,
        policy_kwargs={"net_arch": [8]},
        seed=0,
    )
    model.learn(40)
    spare = int(model.replay_buffer.optimize_memory_usage)  # DrQ-fD's default: one row for the pending next obs
    assert model.replay_buffer.buffer_size == 40 + 1 + DEMOS * LIMIT + spare


def test_a_continued_learn_grows_the_buffer_and_keeps_its_rows():
    model = _model().learn(40)
    before, stored = _stored(model.replay_buffer), model.replay_buffer.pos
    model.learn(30, reset_num_timesteps=False)
    buffer = model.replay_buffer
    assert buffer.buffer_size == stored + 30 + 1  # no demonstrations due any more
    np.testing.assert_array_equal(buffer.observations[:stored], before[0])
    np.testing.assert_array_equal(buffer.teacher_actions[:stored], before[1])
    assert buffer.pos == stored + 30


def test_several_envs_count_transitions_of_all_envs():
    model = _model(env=_env(n_envs=2)).learn(40)
    # per env: ceil((40 + 1 * 2 + ceil(3 / 2) * 8 * 2) / 2) = 37 rows
    assert model.replay_buffer.buffer_size == 37
    assert not model.replay_buffer.full


def test_without_a_known_episode_limit_the_buffer_is_not_shrunk():
    model = _model(env=_env(time_limit=False)).learn(40)
    assert model.replay_buffer.buffer_size == 1_000


def test_load_for_inference_keeps_one_row_and_learn_grows_it(tmp_path):
    model = _model().learn(20)
    model.save(tmp_path / "model")
    loaded = SymVDSAC.load(tmp_path / "model", env=_env(), teacher=BiasedTeacher())
    assert loaded.replay_buffer.buffer_size == 1 and loaded.replay_buffer.nbytes < model.replay_buffer.nbytes
    loaded.predict(loaded.env.reset())
    loaded.learn(30, reset_num_timesteps=False)
    assert loaded.replay_buffer.buffer_size == 30 + 1 and loaded.replay_buffer.max_buffer_size == 1_000


def test_right_sizing_leaves_sb3_sampling_unchanged():
    """SB3 draws ``randint(0, pos)`` while a buffer is not full: the same rows for any capacity."""
    env = ToyReachGraspEnv()
    buffers = [TeacherReplayBuffer(500, env.observation_space, env.action_space, device="cpu") for _ in range(2)]
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, next_obs = rng.random((2, 1, *env.observation_space.shape), dtype=np.float32)
        args = (obs, next_obs, rng.uniform(-1, 1, (1, 5)), rng.random(1), np.zeros(1), [{}])
        for buffer in buffers:
            buffer.add(*args, teacher_action=args[2])
    buffers[1].right_size(61)
    samples = []
    for buffer in buffers:
        np.random.seed(3)
        samples.append(buffer.sample(16))
    for name, a, b in zip(samples[0]._fields, *samples):
        if a is not None:  # discounts: None without n-step returns
            np.testing.assert_array_equal(a.numpy(), b.numpy(), err_msg=name)
