"""Teacher labels stay with their own observation in every buffer kind (Box, Discrete, MultiDiscrete, MultiBinary,
Dict, n-step, HER), through SB3's own rollout collection with auto-resets of envs of different episode lengths;
n-step returns match hand-computed ones; HER's relabelled rows are unlabelled."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_symvd.common.buffers import (
    TeacherDictReplayBuffer,
    TeacherDictReplayBufferSamples,
    TeacherHerReplayBuffer,
    TeacherLabelled,
    TeacherNStepReplayBuffer,
    TeacherReplayBuffer,
    TeacherReplayBufferSamples,
)

N_ENVS = 3
BITS = 5  # MultiBinary: 5 bits each for env id, episode and step


def encode(kind: str, state: np.ndarray) -> np.ndarray | dict:
    """The observation of ``state = (env_id, episode, t)`` for each observation kind."""
    env_id, episode, t = (int(v) for v in state)
    if kind == "box":
        return state.astype(np.float32) / 100
    if kind == "discrete":
        return np.int64(env_id * 10_000 + episode * 100 + t)
    if kind == "multidiscrete":
        return state.astype(np.int64)
    if kind == "multibinary":
        return np.array([(v >> b) & 1 for v in (env_id, episode, t) for b in range(BITS)], dtype=np.int8)
    image = np.broadcast_to(np.array([t, episode], dtype=np.float32)[:, None, None] / 100, (2, 4, 4)).copy()
    obs = {"image": image, "vec": state.astype(np.float32) / 100}
    return {**obs, "achieved_goal": np.array([t / 100], np.float32), "desired_goal": np.array([0.03], np.float32)}


def decode(kind: str, obs) -> np.ndarray:
    """``(batch, 3)`` states ``(env_id, episode, t)`` of a batch of stored or sampled observations."""
    if kind == "box":
        return np.asarray(obs) * 100
    if kind == "discrete":
        flat = np.asarray(obs).reshape(-1).astype(np.int64)
        return np.stack([flat // 10_000, flat // 100 % 100, flat % 100], axis=1)
    if kind == "multidiscrete":
        return np.asarray(obs, dtype=np.float64)
    if kind == "multibinary":
        bits = np.asarray(obs).reshape(-1, 3, BITS)
        return (bits * (1 << np.arange(BITS))).sum(axis=2)
    return np.asarray(obs["vec"]) * 100


class CounterEnv(gym.Env):
    """Observes ``(env_id, episode, t)``; episode lengths differ per env and per episode, some end by time limit.

    ``label()`` is the privileged state the test teacher reads, ``(env_id, episode, t) / 100``."""

    def __init__(self, env_id: int, kind: str):
        self.env_id, self.kind, self.episode, self.t = env_id, kind, -1, 0
        self.observation_space = {
            "box": spaces.Box(-1.0, 1.0, (3,), dtype=np.float32),
            "discrete": spaces.Discrete(100_000),
            "multidiscrete": spaces.MultiDiscrete([N_ENVS, 100, 100]),
            "multibinary": spaces.MultiBinary(3 * BITS),
        }.get(kind) or spaces.Dict(
            {
                "image": spaces.Box(0.0, 1.0, (2, 4, 4), dtype=np.float32),
                "vec": spaces.Box(-1.0, 1.0, (3,), dtype=np.float32),
                **{k: spaces.Box(0.0, 1.0, (1,), dtype=np.float32) for k in ("achieved_goal", "desired_goal")},
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)

    def label(self) -> np.ndarray:
        return np.array([self.env_id, self.episode, self.t], dtype=np.float32) / 100

    def _obs(self):
        return encode(self.kind, np.array([self.env_id, self.episode, self.t]))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        length = 3 + self.env_id + self.episode % 2
        truncated = self.t >= length and self.episode % 3 == 0
        terminated = self.t >= length and not truncated
        reward = float(self.compute_reward(np.array([self.t / 100]), np.array([0.03]), {}))
        return self._obs(), reward, terminated, truncated, {}

    def compute_reward(self, achieved_goal, desired_goal, info):
        return -(np.abs(np.asarray(achieved_goal) - desired_goal).sum(axis=-1) > 0.005).astype(np.float32)


class LabellingSAC(SAC):
    """SB3's SAC staging each env's privileged state as the teacher label of the observation it acts on, as the
    package's algorithms do: the label is read before the step and staged before ``_store_transition``."""

    def _sample_action(self, *args, **kwargs):
        self._labels = np.stack(self.env.env_method("label"))
        self._is_demo = self.num_timesteps < 12  # the first 4 rows count as demonstrations
        return super()._sample_action(*args, **kwargs)

    def _store_transition(self, replay_buffer, *args):
        replay_buffer.stage_labels(self._labels, is_demo=self._is_demo)
        super()._store_transition(replay_buffer, *args)


CASES = {  # name: (observation kind, replay_buffer_class, replay_buffer_kwargs)
    "box": ("box", TeacherReplayBuffer, {}),
    "box-optimized": ("box", TeacherReplayBuffer, {"optimize_memory_usage": True}),
    "discrete": ("discrete", TeacherReplayBuffer, {}),
    "multidiscrete": ("multidiscrete", TeacherReplayBuffer, {}),
    "multibinary": ("multibinary", TeacherReplayBuffer, {}),
    "nstep": ("box", TeacherNStepReplayBuffer, {"n_steps": 3, "gamma": 0.9}),
    "dict-uint8": ("dict", TeacherDictReplayBuffer, {"obs_storage": "uint8"}),
    "her": ("dict", TeacherHerReplayBuffer, {"n_sampled_goal": 1}),
}


def _collect(case: str, steps: int = 60) -> LabellingSAC:
    kind, buffer_class, kwargs = CASES[case]
    env = DummyVecEnv([lambda i=i: CounterEnv(i, kind) for i in range(N_ENVS)])
    kwargs = dict(kwargs)
    optimize = kwargs.pop("optimize_memory_usage", False)
    model = LabellingSAC(
        "MultiInputPolicy" if kind == "dict" else "MlpPolicy",
        env,
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=kwargs,
        optimize_memory_usage=optimize,
        learning_starts=18,
        batch_size=16,
        policy_kwargs=dict(net_arch=[8]),
        seed=0,
    )
    return model.learn(steps)  # trains on labelled batches from step 18 on


@pytest.mark.parametrize("case", list(CASES))
def test_labels_belong_to_their_own_observation_across_auto_resets(case):
    kind = CASES[case][0]
    buf = _collect(case).replay_buffer
    assert isinstance(buf, TeacherLabelled)
    rows = buf.pos
    stored = decode(kind, buf.decode_obs(_first_rows(buf.observations, rows)))
    labels = buf.teacher_actions[:rows].reshape(rows * N_ENVS, 3) * 100
    np.testing.assert_allclose(labels, stored, atol=1e-3)
    # every env finished episodes of different lengths; the row after each end is the reset observation t = 0
    ends = np.argwhere(buf.dones[: rows - 1] > 0)
    assert {int(e) for e in ends[:, 1]} == set(range(N_ENVS)) and len(ends) >= 2 * N_ENVS
    t_after = stored.reshape(rows, N_ENVS, 3)[ends[:, 0] + 1, ends[:, 1], 2]
    assert np.all(t_after == 0)
    assert np.all(buf.is_demo[: 12 // N_ENVS] == 1) and np.all(buf.is_demo[12 // N_ENVS : rows] == 0)
    # sampled batches: labels of the sampled s_t, next observation one step later in the same episode
    samples = buf.sample(64)
    expected = TeacherDictReplayBufferSamples if kind == "dict" else TeacherReplayBufferSamples
    assert isinstance(samples, expected)
    obs, next_obs = decode(kind, _numpy(samples.observations)), decode(kind, _numpy(samples.next_observations))
    real = slice(None) if case != "her" else slice(None, 64 - int(buf.her_ratio * 64))
    np.testing.assert_allclose(samples.teacher_actions.numpy()[real] * 100, obs[real], atol=1e-3)
    assert np.all(obs[:, :2] == next_obs[:, :2])  # same env, same episode
    steps_ahead = next_obs[:, 2] - obs[:, 2]
    if case == "nstep":  # windows of up to 3 steps, cut at episode ends
        assert set(steps_ahead) <= {1, 2, 3} and 3 in steps_ahead
        np.testing.assert_allclose(samples.discounts.numpy()[:, 0], 0.9**steps_ahead, rtol=1e-6)
    else:
        assert np.all(steps_ahead == 1)


def _first_rows(observations, rows: int):
    """The first ``rows`` rows of stored observations, flattened over envs."""
    if isinstance(observations, dict):
        return {key: _first_rows(array, rows) for key, array in observations.items()}
    return observations[:rows].reshape(rows * N_ENVS, *observations.shape[2:])


def _numpy(tensors):
    return {k: v.numpy() for k, v in tensors.items()} if isinstance(tensors, dict) else tensors.numpy()


def test_her_relabelled_rows_are_unlabelled_and_real_rows_keep_theirs():
    buf = _collect("her").replay_buffer
    np.random.seed(0)
    samples = buf.sample(200)
    n_virtual = int(buf.her_ratio * 200)
    labels, goals = samples.teacher_actions.numpy(), samples.observations["desired_goal"].numpy()[:, 0]
    assert np.isfinite(labels[: 200 - n_virtual]).all() and np.isnan(labels[200 - n_virtual :]).all()
    assert np.allclose(goals[: 200 - n_virtual], 0.03)  # real rows keep the episode's goal
    assert not np.allclose(goals[200 - n_virtual :], 0.03)  # relabelled with achieved goals
    assert samples.is_demo.shape == (200, 1) and set(np.unique(samples.is_demo.numpy())) == {0.0, 1.0}


def test_plain_her_buffer_still_works_with_the_same_env():
    env = DummyVecEnv([lambda i=i: CounterEnv(i, "dict") for i in range(N_ENVS)])
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, learning_starts=18, batch_size=16)
    model.learn(30)
    assert not isinstance(model.replay_buffer, TeacherLabelled)


def _scripted_nstep_buffer(gamma: float, n_steps: int):
    """Two envs, 20 steps; episode ends (terminal or time limit) and one mid-episode cut (``end_segments``)
    at known steps. Observations and labels are ``(env, step)`` so every sampled field can be traced back."""
    rng = np.random.default_rng(0)
    buf = TeacherNStepReplayBuffer(
        64, spaces.Box(-1e3, 1e3, (2,)), spaces.Box(-1, 1, (2,)), device="cpu", n_envs=2, n_steps=n_steps, gamma=gamma
    )
    rewards = rng.normal(size=(20, 2)).astype(np.float32)
    dones = np.zeros((20, 2), dtype=bool)
    dones[[4, 9, 15], 0] = True
    dones[[6, 13], 1] = True
    truncated = np.zeros_like(dones)
    truncated[9, 0] = truncated[13, 1] = True
    cut_after = 11  # end_segments after this step: every running episode is cut there
    for step in range(20):
        obs = np.array([[env, step] for env in range(2)], dtype=np.float32)
        infos = [{"TimeLimit.truncated": bool(truncated[step, env])} for env in range(2)]
        buf.stage_labels(obs / 100)
        buf.add(obs, obs + [0, 0.5], np.zeros((2, 2)), rewards[step], dones[step], infos)
        if step == cut_after:
            buf.end_segments()
    return buf, rewards, dones, truncated, cut_after


@pytest.mark.parametrize("n_steps", [1, 3, 5])
def test_nstep_returns_discounts_and_labels_match_hand_computed_ones(n_steps):
    gamma = 0.9
    buf, rewards, dones, truncated, cut_after = _scripted_nstep_buffer(gamma, n_steps)
    rows = np.arange(20)
    np.random.seed(3)
    env_indices = np.random.randint(0, 2, size=(20,))
    np.random.seed(3)
    samples = buf._get_samples(rows)
    for row, env in zip(rows, env_indices):
        ret, k = 0.0, 0
        while True:  # accumulate until the window's last step: episode end, cut, newest row or n steps
            step = row + k
            ret += gamma**k * rewards[step, env]
            boundary = dones[step, env] or (step == cut_after and not dones[step, env]) or step == 19
            if boundary or k == n_steps - 1:
                break
            k += 1
        terminal = dones[step, env] and not truncated[step, env]
        assert samples.rewards[row, 0].item() == pytest.approx(ret, rel=1e-5)
        assert samples.discounts[row, 0].item() == pytest.approx(gamma ** (k + 1), rel=1e-6)
        assert samples.dones[row, 0].item() == float(terminal)
        np.testing.assert_array_equal(samples.next_observations[row].numpy(), [env, step + 0.5])
        np.testing.assert_allclose(samples.teacher_actions[row].numpy(), [env / 100, row / 100])  # own s_t
        np.testing.assert_array_equal(samples.observations[row].numpy(), [env, row])


def test_cut_rows_stay_non_terminal_when_sb3_truncates_the_last_trajectory():
    """SB3's ``_setup_learn`` sets ``dones`` of the newest row on ``learn(reset_num_timesteps=True)`` with
    ``optimize_memory_usage``; after ``end_segments`` that row still bootstraps from its true next observation."""
    buf = TeacherReplayBuffer(16, spaces.Box(-1e3, 1e3, (1,)), spaces.Box(-1, 1, (1,)), optimize_memory_usage=True)
    for step in range(5):
        buf.add(np.array([[step]]), np.array([[step + 0.5]]), np.zeros((1, 1)), np.zeros(1), np.zeros(1), [{}])
    buf.end_segments()  # the env is about to be reset ...
    buf.dones[(buf.pos - 1) % buf.buffer_size] = True  # ... and SB3 marks the newest row done
    buf.add(np.array([[100.0]]), np.array([[101.0]]), np.zeros((1, 1)), np.zeros(1), np.zeros(1), [{}])
    samples = buf._get_samples(np.array([4]))
    assert samples.dones.item() == 0.0 and samples.next_observations.item() == 4.5
