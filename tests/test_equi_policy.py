"""EquiCnnPolicy: exact equivariance of the actor's squashed Gaussian and invariance of the twin critic (image and
Dict observations), before and after training and after save/load; the eval-mode filter cache under SB3's
train/eval toggling; SB3's ``features_dim``; the ``CnnPolicy`` alias on float heightmaps; bad inputs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.torch_layers import NatureCNN

from sb3_symvd import SymVDSAC
from sb3_symvd.common.torch_layers import EquiCnnExtractor, EquiCombinedExtractor, PlainCnnExtractor
from sb3_symvd.symmetry import DX, DY, ActionLayout, GroupElement, SymmetryGroup
from sb3_symvd.symvd_sac.policies import CPU_PRESET_POLICY_KWARGS, CnnPolicy, EquiCnnPolicy

TOL = dict(atol=1e-5, rtol=1e-5)
TINY = dict(n_hidden=8, encoder="strided")  # 32x32 -> 7 -> 3 -> 1; pass copies (SB3 writes into policy_kwargs)
SIDE = 32


class DotImageEnv(gym.Env):
    """A blurred dot on a 2-channel ``(2, side, side)`` image (channel 1 is a constant 'holding' bit); the planar action
    moves the dot (rows = +x, columns = +y) and the reward is minus its distance to the image centre."""

    metadata = {"render_modes": []}

    def __init__(self, side: int = SIDE, max_steps: int = 8):
        self.side, self.max_steps = side, max_steps
        self.observation_space = self.image_space = spaces.Box(0.0, 1.0, (2, side, side), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (5,), np.float32)
        self._pos = np.zeros(2)
        self._steps = 0
        self._grid = np.mgrid[0:side, 0:side].astype(np.float32)

    def _obs(self) -> np.ndarray:
        obs = np.empty(self.image_space.shape, np.float32)
        squared = (self._grid[0] - self._pos[0]) ** 2 + (self._grid[1] - self._pos[1]) ** 2
        obs[0] = np.exp(-squared / 8.0)  # a blob of 2 px standard deviation
        obs[1] = float(self._steps % 2)
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._pos = self.np_random.uniform(0, self.side - 1, size=2)
        self._steps = 0
        return self._obs(), {}

    def step(self, action):
        self._pos = np.clip(self._pos + 3.0 * np.asarray(action)[[DX, DY]], 0, self.side - 1)
        self._steps += 1
        reward = -float(np.linalg.norm(self._pos - (self.side - 1) / 2)) / self.side
        return self._obs(), reward, False, self._steps >= self.max_steps, {}


class DotDictEnv(DotImageEnv):
    """:class:`DotImageEnv` as a Dict observation: the image, and invariant extras (a 'gripper' Box of the step
    parity and a Discrete 'phase'), as a robot env with proprioception would give them."""

    def __init__(self, side: int = SIDE, max_steps: int = 8):
        super().__init__(side, max_steps)
        self.observation_space = spaces.Dict(
            image=self.image_space, gripper=spaces.Box(0.0, 1.0, (2,), np.float32), phase=spaces.Discrete(3)
        )

    def _obs(self) -> dict:
        parity = float(self._steps % 2)
        return dict(image=super()._obs(), gripper=np.array([parity, 1 - parity], np.float32), phase=self._steps % 3)


def random_dict_obs(batch: int = 4) -> dict[str, th.Tensor]:
    """A batch of :class:`DotDictEnv` observations as tensors (the policy one-hot encodes ``phase``)."""
    return dict(image=th.rand(batch, 2, SIDE, SIDE), gripper=th.rand(batch, 2), phase=th.randint(0, 3, (batch,)))


def make_model(use_sde: bool = False, **policy_kwargs) -> SAC:
    return SAC(
        EquiCnnPolicy,
        DotImageEnv(),
        use_sde=use_sde,
        learning_starts=16,
        batch_size=8,
        buffer_size=500,
        policy_kwargs={**TINY, **policy_kwargs},
        seed=0,
        device="cpu",
    )


Observation = th.Tensor | dict[str, th.Tensor]


def transform_obs(group: SymmetryGroup, obs: Observation, g: GroupElement) -> Observation:
    """``L_g`` on an image, or on the ``"image"`` key of a Dict observation (the other keys are invariant)."""
    if isinstance(obs, dict):
        return {**obs, "image": group.transform_image(obs["image"], g)}
    return group.transform_image(obs, g)


def assert_equivariant(policy: EquiCnnPolicy, obs: Observation) -> None:
    """The actor's pre-squash Gaussian (mean, std) equivariant and its log-likelihood invariant (with gSDE: the
    distribution of the state-dependent noise); every critic head invariant; for every g in C4."""
    group = policy.symmetry_group
    actor, critic = policy.actor, policy.critic
    batch = obs["image"].shape[0] if isinstance(obs, dict) else obs.shape[0]
    actions = th.rand(batch, 5) * 1.8 - 0.9

    def gaussian(o: Observation, a: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        mean, log_std, kwargs = actor.get_action_dist_params(o)
        dist = actor.action_dist.proba_distribution(mean, log_std, **kwargs)
        return dist.distribution.mean, dist.distribution.stddev, dist.log_prob(a)

    with th.no_grad():
        mean, std, log_prob = gaussian(obs, actions)
        q_values = critic(obs, actions)
        for g in group.elements:
            obs_g, actions_g = transform_obs(group, obs, g), group.transform_action(actions, g)
            mean_g, std_g, log_prob_g = gaussian(obs_g, actions_g)
            assert th.allclose(mean_g, group.transform_action(mean, g), **TOL), g
            swapped = std.clone()
            if g.rotation % 2:
                swapped[:, [DX, DY]] = std[:, [DY, DX]]
            assert th.allclose(std_g, swapped, **TOL), g
            assert th.allclose(log_prob_g, log_prob, **TOL), g
            for q, q_g in zip(q_values, critic(obs_g, actions_g)):
                assert th.allclose(q_g, q, **TOL), g


def random_obs(batch: int = 4, side: int = SIDE) -> th.Tensor:
    return th.rand(batch, 2, side, side)


@pytest.mark.parametrize(
    "policy_kwargs, side",
    [
        (TINY, 32),
        (dict(TINY, channels_last=False), 32),
        (dict(n_hidden=8, encoder="reference"), 32),
        (CPU_PRESET_POLICY_KWARGS["cpu"], 64),
        (CPU_PRESET_POLICY_KWARGS["fast"], 64),
    ],
    ids=["strided32", "strided32-nchw", "reference32", "cpu-preset64", "fast-preset64"],
)
def test_random_weights_are_equivariant(policy_kwargs, side):
    policy = EquiCnnPolicy(
        DotImageEnv(side).observation_space, DotImageEnv(side).action_space, lambda _: 1e-3, **policy_kwargs
    )
    policy.set_training_mode(False)
    assert_equivariant(policy, random_obs(side=side))
    policy.set_training_mode(True)
    assert_equivariant(policy, random_obs(side=side))


@pytest.mark.parametrize("batch", [1, 4], ids=["one-obs-contiguous", "batch-channels-last"])
def test_both_memory_formats_are_equivariant_and_agree(batch):
    """One 64x64 observation runs contiguous, 4 run channels-last (``CHANNELS_LAST_MIN_PIXELS``): both exact."""
    space, action_space = DotImageEnv(64).observation_space, DotImageEnv(64).action_space
    policy = EquiCnnPolicy(space, action_space, lambda _: 1e-3, **CPU_PRESET_POLICY_KWARGS["fast"])
    policy.set_training_mode(False)
    obs = random_obs(batch, side=64)
    assert_equivariant(policy, obs)
    contiguous = EquiCnnPolicy(
        space, action_space, lambda _: 1e-3, **CPU_PRESET_POLICY_KWARGS["fast"], channels_last=False
    )
    contiguous.load_state_dict(policy.state_dict())
    contiguous.set_training_mode(False)
    with th.no_grad():
        assert th.allclose(policy.actor(obs, deterministic=True), contiguous.actor(obs, deterministic=True), **TOL)


@pytest.mark.parametrize("batch", [1, 4], ids=["one-obs-contiguous", "batch-channels-last"])
def test_plain_twin_runs_channels_last_on_batches_with_the_same_features(batch):
    """The non-equivariant twin takes the same memory-format rule as the equivariant encoder: a batch of 4 64x64
    observations reaches the first convolution channels-last, one observation contiguous; the features agree."""
    space = DotImageEnv(64).observation_space
    kwargs = dict(n_hidden=CPU_PRESET_POLICY_KWARGS["fast"]["n_hidden"], encoder="strided")
    plain, contiguous = PlainCnnExtractor(space, **kwargs), PlainCnnExtractor(space, **kwargs, channels_last=False)
    contiguous.load_state_dict(plain.state_dict())
    seen: list[bool] = []
    plain.cnn[0].register_forward_pre_hook(
        lambda _, args: seen.append(args[0].is_contiguous(memory_format=th.channels_last))
    )
    obs = random_obs(batch, side=64)
    with th.no_grad():
        assert th.allclose(plain(obs), contiguous(obs), **TOL)
    assert seen == [batch > 1]


def test_paper_size_encoder_shape():
    """The reference stack at 128x128 and n=64: n/8, n/4, n/2, n, 2n, n, n regular fields, ending at 1x1."""
    space = spaces.Box(0, 1, (2, 128, 128), np.float32)
    policy = EquiCnnPolicy(space, DotImageEnv().action_space, lambda _: 1e-3)
    fields = [m.out_fields for m in policy.actor.features_extractor.cnn if hasattr(m, "out_fields")]
    assert fields == [8, 16, 32, 64, 128, 64, 64]
    assert policy.actor.features_dim == 4 * 64


def test_learn_then_equivariant_and_save_load(tmp_path):
    model = make_model()
    model.learn(40)
    assert model.policy.actor.optimizer.state, "the optimizer made steps"
    obs = random_obs()
    assert_equivariant(model.policy, obs)
    path = tmp_path / "equi_sac.zip"
    model.save(path)
    loaded = SAC.load(path, device="cpu")
    assert isinstance(loaded.policy, EquiCnnPolicy)
    assert_equivariant(loaded.policy, obs)
    model.policy.set_training_mode(False)
    with th.no_grad():
        mean, log_std, _ = model.policy.actor.get_action_dist_params(obs)
        mean_l, log_std_l, _ = loaded.policy.actor.get_action_dist_params(obs)
        actions = th.zeros(4, 5)
        assert th.allclose(model.critic_target(obs, actions)[1], loaded.critic_target(obs, actions)[1])
    assert th.allclose(mean, mean_l) and th.allclose(log_std, log_std_l)
    single = DotImageEnv().reset(seed=1)[0]
    assert np.allclose(model.predict(single, deterministic=True)[0], loaded.predict(single, deterministic=True)[0])


def test_eval_cache_follows_training_steps():
    """eval predict -> a gradient step -> eval predict must see the new weights (a stale cache would not)."""
    model = make_model()
    model.learn(20)  # fills the buffer past learning_starts
    obs = DotImageEnv().reset(seed=3)[0]
    model.policy.set_training_mode(False)
    before = model.predict(obs, deterministic=True)[0]
    assert np.array_equal(before, model.predict(obs, deterministic=True)[0])
    model.train(gradient_steps=3, batch_size=8)
    model.policy.set_training_mode(False)
    after = model.predict(obs, deterministic=True)[0]
    assert not np.allclose(before, after)
    fresh = EquiCnnPolicy(model.observation_space, model.action_space, lambda _: 1e-3, **TINY)
    fresh.load_state_dict(model.policy.state_dict())
    fresh.set_training_mode(False)
    assert np.allclose(after, fresh.predict(obs, deterministic=True)[0], atol=1e-6)


@pytest.mark.parametrize("use_sde", [False, True])
def test_deterministic_action_is_sb3s_bit_for_bit(use_sde):
    """The deterministic forward (eval ``predict``) skips the log-std head and the distribution; its action is the
    mode SB3's ``Actor.forward`` returns, bit for bit, with and without gSDE and clipped means."""
    from stable_baselines3.sac.policies import Actor

    env = DotImageEnv()
    kwargs = dict(use_sde=True, clip_mean=0.5) if use_sde else {}
    policy = EquiCnnPolicy(env.observation_space, env.action_space, lambda _: 1e-3, **TINY, **kwargs)
    obs = random_obs()
    with th.no_grad():
        assert th.equal(policy.actor(obs, deterministic=True), Actor.forward(policy.actor, obs, deterministic=True))


def test_shared_features_extractor_learns_and_stays_equivariant():
    model = make_model(share_features_extractor=True)
    assert model.policy.critic.features_extractor is model.policy.actor.features_extractor
    model.learn(40)
    assert_equivariant(model.policy, random_obs())


def test_symvdsac_alias_learns():
    env = DotImageEnv()
    check_env(env)
    model = SymVDSAC(
        "EquiCnnPolicy",
        env,
        distill="none",
        learning_starts=16,
        batch_size=8,
        buffer_size=200,
        policy_kwargs=dict(TINY),
    )
    model.learn(32)
    assert isinstance(model.policy, EquiCnnPolicy)
    assert model.policy.symmetry_group.invariant_mask().tolist() == [1.0, 0.0, 0.0, 1.0, 1.0]


@pytest.mark.parametrize("use_expln", [False, True])
def test_gsde_is_equivariant_in_distribution(use_expln):
    """gSDE (``use_sde=True``): the tied log-std makes the noise distribution exactly equivariant, also for random
    per-field values; SAC learns with it and stays equivariant."""
    env = DotImageEnv()
    policy = EquiCnnPolicy(
        env.observation_space, env.action_space, lambda _: 1e-3, use_sde=True, use_expln=use_expln, **TINY
    )
    with th.no_grad():
        policy.actor.sde_log_std.free.normal_()
    assert policy.actor.log_std.shape == (4 * TINY["n_hidden"], 5)
    assert_equivariant(policy, random_obs())
    model = make_model(use_sde=True, use_expln=use_expln)
    model.learn(40)
    assert_equivariant(model.policy, random_obs())


def test_dict_observations_are_equivariant_and_use_the_invariant_keys():
    """Dict obs: the image through the C4 encoder, gripper / phase invariant inputs; exact for every g in C4, and the
    invariant keys do change the outputs (they are not silently dropped)."""
    env = DotDictEnv()
    policy = EquiCnnPolicy(env.observation_space, env.action_space, lambda _: 1e-3, **TINY)
    assert isinstance(policy.actor.features_extractor, EquiCombinedExtractor)
    assert policy.actor.features_extractor.invariant_keys == ["gripper", "phase"]
    obs = random_dict_obs()
    for training in (False, True):
        policy.set_training_mode(training)
        assert_equivariant(policy, obs)
    with th.no_grad():
        mean = policy.actor.get_action_dist_params(obs)[0]
        other = policy.actor.get_action_dist_params({**obs, "gripper": 1 - obs["gripper"]})[0]
    assert not th.allclose(mean[:, [DX, DY]], other[:, [DX, DY]]), "the planar mean ignores the gripper state"


@pytest.mark.parametrize("policy", ["EquiCnnPolicy", "EquiMultiInputPolicy"])
def test_symvdsac_learns_on_dict_observations_and_reloads(tmp_path, policy):
    env = DotDictEnv()
    check_env(env)
    model = SymVDSAC(policy, env, learning_starts=16, batch_size=8, buffer_size=200, policy_kwargs=dict(TINY), seed=0)
    model.learn(32)
    assert isinstance(model.policy, EquiCnnPolicy)
    obs = random_dict_obs()
    assert_equivariant(model.policy, obs)
    model.save(tmp_path / "dict.zip")
    loaded = SymVDSAC.load(tmp_path / "dict.zip", device="cpu")
    assert_equivariant(loaded.policy, obs)
    single = env.reset(seed=2)[0]
    assert np.allclose(model.predict(single, deterministic=True)[0], loaded.predict(single, deterministic=True)[0])


def test_multi_input_policy_stays_sb3s():
    model = SymVDSAC("MultiInputPolicy", DotDictEnv(), learning_starts=16, batch_size=8, buffer_size=200, seed=0)
    model.learn(24)
    assert type(model.policy).__name__ == "MultiInputPolicy"


def test_features_dim_sets_regular_fields():
    """SB3's ``features_extractor_kwargs=dict(features_dim=d)``: ``d / 4`` regular fields, exactly ``d`` features."""
    space, actions = DotImageEnv().observation_space, DotImageEnv().action_space
    kwargs = dict(encoder="strided", features_extractor_kwargs=dict(features_dim=32))
    policy = EquiCnnPolicy(space, actions, lambda _: 1e-3, **kwargs)
    assert policy.n_hidden == 8 and policy.actor.features_dim == 32
    assert_equivariant(policy, random_obs())
    assert PlainCnnExtractor(space, features_dim=32, encoder="strided").features_dim == 32
    assert EquiCnnExtractor(space, features_dim=16).n_fields == 4
    with pytest.raises(ValueError, match="multiple of 4"):
        EquiCnnPolicy(space, actions, lambda _: 1e-3, features_extractor_kwargs=dict(features_dim=30))
    with pytest.raises(ValueError, match="disagree"):
        EquiCnnExtractor(space, n_hidden=4, features_dim=32)


def test_cnn_policy_takes_float_heightmaps():
    """``SymVDSAC("CnnPolicy", env)`` on a package task (float heightmaps in [0, 1]): SB3's NatureCNN without the
    /255 normalisation; uint8 images keep it; an explicit ``normalize_images=True`` is SB3's (NatureCNN asserts)."""
    from sb3_symvd.envs import make_env

    env = make_env("BlockReaching", obs_size=64, max_episode_steps=8)
    model = SymVDSAC("CnnPolicy", env, distill="naive", n_demo_episodes=1, batch_size=8, buffer_size=100, seed=0)
    model.learn(16)
    assert isinstance(model.policy, CnnPolicy) and isinstance(model.actor.features_extractor, NatureCNN)
    assert model.policy.normalize_images is False
    assert model.logger.name_to_value["train/distill_loss"] > 0
    env.close()
    uint8 = spaces.Box(0, 255, (1, 40, 40), np.uint8)
    assert CnnPolicy(uint8, spaces.Box(-1, 1, (5,)), lambda _: 1e-3).normalize_images is True
    with pytest.raises(AssertionError, match="normalize_images=False"):
        CnnPolicy(env.observation_space, spaces.Box(-1, 1, (5,)), lambda _: 1e-3, normalize_images=True)
    small = spaces.Box(0.0, 1.0, (2, 32, 32), np.float32)
    with pytest.raises(ValueError, match="at least 36 pixels a side.*PlainCnnExtractor"):
        CnnPolicy(small, spaces.Box(-1, 1, (5,)), lambda _: 1e-3)
    plain = CnnPolicy(small, spaces.Box(-1, 1, (5,)), lambda _: 1e-3, features_extractor_class=PlainCnnExtractor)
    assert plain.actor.features_dim == 4 * 64


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")
def test_cuda():
    model = SAC(EquiCnnPolicy, DotImageEnv(), learning_starts=16, batch_size=8, policy_kwargs=dict(TINY), device="cuda")
    model.learn(32)
    assert_equivariant(model.policy, random_obs().cuda())


def test_declared_action_layout():
    """A 3-d layout [dx, dy, dz] works when declared."""
    layout = ActionLayout(names=("dx", "dy", "dz"), planar=(0, 1), yaw=None)
    obs_space = DotImageEnv().observation_space
    policy = EquiCnnPolicy(obs_space, spaces.Box(-1, 1, (3,), np.float32), lambda _: 1e-3, action_layout=layout, **TINY)
    mean, _, _ = policy.actor.get_action_dist_params(random_obs())
    assert mean.shape == (4, 3)
    assert policy.symmetry_group.invariant_mask().tolist() == [0.0, 0.0, 1.0]


@pytest.mark.parametrize(
    "obs_shape, action_space, kwargs, message",
    [
        ((2, 32, 48), spaces.Box(-1, 1, (5,)), TINY, "square"),
        ((32, 32), spaces.Box(-1, 1, (5,)), TINY, "shape \\(C, H, W\\)"),
        ((2, 48, 48), spaces.Box(-1, 1, (5,)), TINY, "power of two"),
        ((2, 40, 40), spaces.Box(-1, 1, (5,)), dict(n_hidden=8), "8 \\* 2\\*\\*L"),
        ((2, 32, 32), spaces.Box(-1, 1, (4,)), TINY, "shape \\(5,\\)"),
        ((2, 32, 32), spaces.Discrete(5), TINY, "Box action space"),
        ((2, 32, 32), spaces.Box(np.array([-1, -1, -0.5, -1, -1]), np.ones(5)), TINY, "planar action bounds"),
        ((2, 32, 32), spaces.Box(-1, 1, (5,)), dict(TINY, image_size=64), "image_size=64"),
        ((2, 32, 32), spaces.Box(-1, 1, (5,)), dict(TINY, encoder="resnet"), "unknown encoder"),
        ((2, 32, 32), spaces.Box(-1, 1, (5,)), dict(TINY, features_extractor_class=NatureCNN), "equivariant"),
    ],
)
def test_bad_inputs_raise_clear_errors(obs_shape, action_space, kwargs, message):
    obs_space = spaces.Box(0, 1, obs_shape, np.float32)
    with pytest.raises(ValueError, match=message):
        EquiCnnPolicy(obs_space, action_space, lambda _: 1e-3, **kwargs)


IMAGE = spaces.Box(0, 1, (2, SIDE, SIDE), np.float32)


@pytest.mark.parametrize(
    "obs_space, kwargs, message",
    [
        (spaces.Dict(gripper=spaces.Box(0, 1, (2,))), TINY, "exactly one .* image Box.*none"),
        (spaces.Dict(a=IMAGE, b=IMAGE), TINY, "exactly one .* found \\['a', 'b'\\].*image_key"),
        (spaces.Dict(a=IMAGE), dict(TINY, features_extractor_kwargs=dict(image_key="rgb")), "image_key='rgb'"),
        (spaces.Dict(a=IMAGE), dict(TINY, features_extractor_class=EquiCnnExtractor), "EquiCombinedExtractor"),
        (IMAGE, dict(TINY, features_extractor_class=EquiCombinedExtractor), "EquiCnnExtractor"),
        (IMAGE, dict(TINY, features_extractor_kwargs=dict(n_hidden=16)), "n_hidden=8 but"),
    ],
)
def test_bad_dict_inputs_raise_clear_errors(obs_space, kwargs, message):
    with pytest.raises(ValueError, match=message):
        EquiCnnPolicy(obs_space, spaces.Box(-1, 1, (5,)), lambda _: 1e-3, **kwargs)


@pytest.mark.slow
def test_fast_preset_learns_dot_centering():
    """~1 minute: 2000 SAC steps with the strided encoder move the dot towards the centre clearly better than at
    the start (random init: about -3.2 per episode; the optimum is about -0.8)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    model = SAC(
        EquiCnnPolicy,
        DotImageEnv(),
        learning_starts=200,
        batch_size=64,
        buffer_size=5000,
        policy_kwargs=dict(n_hidden=16, encoder="strided"),
        seed=0,
        device="cpu",
    )

    def score() -> float:
        env = DotImageEnv()
        env.reset(seed=123)  # the same start states before and after training
        return evaluate_policy(model, env, n_eval_episodes=20)[0]

    before = score()
    model.learn(2000)
    after = score()
    assert after > before + 0.3, (before, after)
