"""``share_features_extractor="critic"``: one encoder for actor and critic, trained by the critic loss only (DrQ /
SAC-AE); the actor reads its features without gradient, the target critic keeps its own polyak copy."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure
from test_equi_policy import DotImageEnv, assert_equivariant, make_model, random_obs
from test_symvd_sac import EQUI, _env, _fill, assert_updates_match_sac

from sb3_symvd import SymVDSAC
from sb3_symvd.symvd_sac.policies import CRITIC_TRAINED_ENCODER, EquiCnnPolicy

CRITIC_TRAINED = dict(EQUI, share_features_extractor=CRITIC_TRAINED_ENCODER)


def _optimized(optimizer: th.optim.Optimizer) -> set[int]:
    return {id(p) for group in optimizer.param_groups for p in group["params"]}


def test_the_critic_optimizer_holds_the_one_encoder_and_the_target_its_own_copy():
    model = make_model(share_features_extractor="critic")
    policy = model.policy
    encoder = policy.actor.features_extractor
    assert policy.critic.features_extractor is encoder
    assert policy.critic_target.features_extractor is not encoder
    encoder_ids = {id(p) for p in encoder.parameters()}
    assert encoder_ids <= _optimized(policy.critic.optimizer)
    assert not encoder_ids & _optimized(policy.actor.optimizer)
    head_ids = {id(p) for name, p in policy.actor.named_parameters() if not name.startswith("features_extractor")}
    assert head_ids == _optimized(policy.actor.optimizer)


def test_only_the_critic_loss_reaches_the_encoder():
    policy = make_model(share_features_extractor="critic").policy
    obs, actions = random_obs(), th.rand(4, 5) * 2 - 1
    encoder = list(policy.actor.features_extractor.parameters())
    policy.actor(obs).sum().backward()
    assert all(p.grad is None for p in encoder), "the actor loss trained the encoder"
    assert any(p.grad is not None for p in policy.actor.mu.parameters())
    th.cat(policy.critic(obs, actions), dim=1).sum().backward()
    assert all(p.grad is not None for p in encoder)


def test_learns_stays_equivariant_and_round_trips(tmp_path):
    model = make_model(share_features_extractor="critic")
    before = [p.detach().clone() for p in model.policy.actor.features_extractor.parameters()]
    model.learn(40)
    after = list(model.policy.actor.features_extractor.parameters())
    assert any(not th.equal(a, b) for a, b in zip(before, after)), "the critic loss moved the encoder"
    obs = random_obs()
    assert_equivariant(model.policy, obs)  # every C4 element at 1e-5
    model.save(tmp_path / "critic_encoder.zip")
    loaded = SAC.load(tmp_path / "critic_encoder.zip", device="cpu")
    assert loaded.policy.share_features_extractor == "critic"
    assert loaded.policy.critic.features_extractor is loaded.policy.actor.features_extractor
    assert_equivariant(loaded.policy, obs)
    single = DotImageEnv().reset(seed=1)[0]
    assert np.array_equal(model.predict(single, deterministic=True)[0], loaded.predict(single, deterministic=True)[0])


def test_the_update_reusing_the_critic_features_is_sb3_sacs():
    """DistilledSAC's update gives the actor the critic's features of the batch (one encoder pass fewer); the
    result is SB3 SAC's update of the same policy, bit for bit."""
    ours = SymVDSAC("EquiCnnPolicy", _env(), distill="none", policy_kwargs=CRITIC_TRAINED, batch_size=16, seed=3)
    sac = SAC(EquiCnnPolicy, _env(), policy_kwargs=CRITIC_TRAINED, batch_size=16, seed=3)
    assert_updates_match_sac(ours, sac, gradient_steps=3)


def test_a_bad_value_names_the_choices():
    with pytest.raises(ValueError, match="'critic'"):
        EquiCnnPolicy(
            DotImageEnv().observation_space,
            DotImageEnv().action_space,
            lambda _: 1e-3,
            share_features_extractor="actor",
        )


def test_one_update_makes_one_online_encoder_pass_fewer():
    """Online encoder passes per update: critic on s (with gradient, reused by the actor), actor on s', critic on s
    after its step; SB3's update of the same policy makes a fourth (the actor on s)."""
    passes = {}
    for algo in (SymVDSAC, SAC):
        kwargs = dict(distill="none") if algo is SymVDSAC else {}
        model = algo(EquiCnnPolicy, _env(), policy_kwargs=CRITIC_TRAINED, batch_size=16, seed=3, **kwargs)
        model.set_logger(configure(None, [""]))
        _fill([model.replay_buffer])
        calls: list[int] = []
        model.policy.actor.features_extractor.register_forward_hook(lambda *_, calls=calls: calls.append(1))
        model.train(gradient_steps=1, batch_size=16)
        passes[algo] = len(calls)
    assert passes == {SymVDSAC: 3, SAC: 4}
