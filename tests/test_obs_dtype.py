"""``obs_dtype="uint8"``: the package's heightmaps as the 0..255 image space stock SB3 takes, so that plain
``SAC("CnnPolicy", env)`` builds (it asserts on the float32 observations) and learns."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import sb3_symvd.envs  # noqa: F401  (registers the symvd/ ids)

ENV_ID = "symvd/BlockReaching-v0"
SMALL = dict(obs_size=40, max_episode_steps=4)  # 40: NatureCNN needs a side of at least 36


def test_uint8_observations_are_the_float_ones_rounded_to_0_255():
    float_env, byte_env = gym.make(ENV_ID, **SMALL), gym.make(ENV_ID, obs_dtype="uint8", **SMALL)
    assert byte_env.observation_space == gym.spaces.Box(0, 255, (2, 40, 40), np.uint8)
    f, _ = float_env.reset(seed=3)
    b, _ = byte_env.reset(seed=3)
    assert b.dtype == np.uint8 and b in byte_env.observation_space
    np.testing.assert_array_equal(b, np.round(f * 255).astype(np.uint8))
    action = np.array([0.5, 0.2, -0.3, 0.0, 1.0], np.float32)
    f, *_ = float_env.step(action)
    b, *_ = byte_env.step(action)
    np.testing.assert_array_equal(b, np.round(f * 255).astype(np.uint8))
    assert b[0].max() > 0  # the block shows in the heightmap


def test_bad_obs_dtype_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"obs_dtype must be one of \('float32', 'uint8'\), got 'float16'"):
        gym.make(ENV_ID, obs_dtype="float16", **SMALL)


def test_stock_sb3_cnn_policy_trains_on_uint8_observations():
    """SB3's own SAC and CnnPolicy (NatureCNN, images divided by 255): builds, steps and updates."""
    env = gym.make(ENV_ID, obs_dtype="uint8", **SMALL)
    model = SAC("CnnPolicy", env, buffer_size=100, learning_starts=4, batch_size=8, seed=0)
    model.learn(12)
    assert model.replay_buffer.observations.dtype == np.uint8 and model._n_updates == 8


#: The reference Equi-SAC's SAC settings (``experiments.configs.SAC_KWARGS``), as a user passes them to stock SAC:
#: with SB3's default temperature (1.0) the entropy bonus swamps the sparse reward of 1.
REFERENCE_SAC = dict(learning_rate=1e-3, batch_size=64, tau=0.01, ent_coef="auto_0.01", target_entropy=-5.0)


def prefill_with_planner(model: SAC, env: gym.Env, n_episodes: int, seed: int) -> int:
    """Store ``n_episodes`` of the task's scripted planner in ``model``'s stock ``ReplayBuffer`` (uint8 rows), the
    way an SB3 user pre-fills demonstrations; returns how many succeeded."""
    successes = 0
    obs, _ = env.reset(seed=seed)
    for _ in range(n_episodes):
        while True:
            action = env.unwrapped.planner_action()
            next_obs, reward, terminated, truncated, info = env.step(action)
            model.replay_buffer.add(
                obs[None], next_obs[None], action[None], np.array([reward]), np.array([terminated]), [info]
            )
            obs = next_obs
            if terminated or truncated:
                successes += int(info["is_success"])
                obs, _ = env.reset()
                break
    return successes


@pytest.mark.slow
def test_stock_sb3_sac_learns_block_reaching_from_uint8_observations():
    """Plain ``SAC("CnnPolicy", env)`` with the reference SAC settings and 50 planner episodes in its stock buffer
    learns block reaching (64x64 uint8 heightmaps, 10-step episodes) within 1,000 steps: its deterministic policy
    gains at least 0.3 over 20 episodes (measured 0.0 -> 0.7 at seed 0; seeds 1 and 2 pass too). Without the
    demonstrations and with SB3's default temperature it measured 0.0 after 6,000 steps."""
    seed = 0
    env = gym.make(ENV_ID, obs_size=64, max_episode_steps=10, obs_dtype="uint8")
    model = SAC("CnnPolicy", env, buffer_size=5_000, learning_starts=0, seed=seed, **REFERENCE_SAC)
    assert prefill_with_planner(model, env, 50, seed=seed + 1000) == 50
    assert model.replay_buffer.observations.dtype == np.uint8
    before, _ = evaluate_policy(model, Monitor(env), n_eval_episodes=20, deterministic=True)
    model.learn(1_000)
    after, _ = evaluate_policy(model, Monitor(env), n_eval_episodes=20, deterministic=True)
    assert after >= before + 0.3, (before, after)
