"""Why the D4 SymVD student fails block reaching (results/groups/d4_vs_c4.*): the measurements behind the README.

Run from the repository root: ``python results/groups/diagnose_d4.py`` -> ``results/groups/diagnose_d4.json``
(about 2 CPU-minutes on one thread). Every check uses block reaching at 64x64 (the CPU preset's size) and the
students of the D4-vs-C4 sweep: the strided encoder, C4 at ``n_hidden=32``, D4 at ``n_hidden=16`` (the same 128
channels), plus the other widths named below.

1. ``axes``: the image and the planner agree on the world frame: the cube's pixel offset from the image centre,
   ``(row, col)``, against the planner's ``(dx, dy)`` (cosine, over noisy-planner states).
2. ``yaw``: whether ``dtheta`` (which the D4 mask leaves to RL) matters here: the planner's success with its own,
   a zero and a random ``dtheta``.
3. ``actor_fit``: can the D4 actor represent the planner? Behaviour cloning (300 Adam steps, batch 64, lr 1e-3) of
   the squashed mean onto the planner's actions; test MSE per action dim.
4. ``critic_fit``: how fast can each critic learn an action-dependent Q? Regression (200 steps, random actions) onto
   ``Q*(s, a) = -||a_xy - a_planner_xy(s)||^2 / 2``; test MSE after 100 and 200 steps.
5. ``swap``: which network fails in RL? SymVD as in the sweep (preset ``cpu``, 150 env steps, seed 0) with the actor
   of one student and the critic (and target) of the other; the cosine between the planner's planar direction and
   the actor's mean / the critic's best of 8 planar directions, and a 10-episode evaluation.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_symvd  # noqa: F401  (registers the envs)
from sb3_symvd.experiments.configs import get_preset
from sb3_symvd.experiments.runs import RunSpec, build_model, make_env
from sb3_symvd.symmetry import DTHETA, DX, DY
from sb3_symvd.symvd_sac.policies import EquiCnnPolicy

OUT = Path(__file__).resolve().parent / "diagnose_d4.json"
OBS_SPACE = spaces.Box(0.0, 1.0, (2, 64, 64), np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, (5,), np.float32)
STUDENTS = {"C4-32": ("C4", 32), "C4-16": ("C4", 16), "D4-16": ("D4", 16), "D4-32": ("D4", 32)}
N_TRAIN = 700
#: Unit planar actions at which the critic's preferred direction is read.
DIRECTIONS = th.tensor([[np.cos(t), np.sin(t)] for t in np.linspace(0.0, 2.0 * np.pi, 9)[:-1]], dtype=th.float32)
CUBE_TOP = (0.045, 0.055)  # heightmap values (m) of the 5 cm cube's top face


def make_reaching_env() -> gym.Env:
    return gym.make("symvd/BlockReaching-v0", obs_size=64, max_episode_steps=50)


def collect(n_episodes: int = 150, seed: int = 0) -> tuple[th.Tensor, th.Tensor]:
    """Observations of a noisy planner (up to 6 steps an episode) and the planner's action at each: ``(N, 2, 64, 64)``,
    ``(N, 5)``."""
    rng, env = np.random.default_rng(seed), make_reaching_env()
    observations, labels = [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=episode)
        for _ in range(6):
            action = env.unwrapped.planner_action()
            observations.append(obs)
            labels.append(action)
            noisy = action + rng.normal(0.0, 0.6, action.shape) if rng.random() < 0.7 else rng.uniform(-1, 1, 5)
            obs, _, terminated, truncated, _ = env.step(np.clip(noisy, -1.0, 1.0).astype(np.float32))
            if terminated or truncated:
                break
    env.close()
    return th.tensor(np.array(observations)), th.tensor(np.array(labels))


def unit(v: th.Tensor) -> th.Tensor:
    return v / (v.norm(dim=-1, keepdim=True) + 1e-9)


def axes_check(obs: th.Tensor, labels: th.Tensor) -> dict[str, float]:
    heights, side = obs[:, 0], obs.shape[-1]
    rows, cols = th.meshgrid(th.arange(side), th.arange(side), indexing="ij")
    offsets, moves = [], []
    for h, a in zip(heights, labels):
        top = (h > CUBE_TOP[0]) & (h < CUBE_TOP[1])
        if top.sum() >= 5 and a[[DX, DY]].norm() > 0.3:
            centre = (side - 1) / 2
            offsets.append([rows[top].float().mean() - centre, cols[top].float().mean() - centre])
            moves.append(a[[DX, DY]])
    offsets, moves = unit(th.tensor(offsets)), unit(th.stack(moves))
    return {
        "n_states": len(moves),
        "cos_offset_rowcol_vs_dxdy": round(float((offsets * moves).sum(1).mean()), 3),
        "cos_offset_colrow_vs_dxdy": round(float((offsets.flip(1) * moves).sum(1).mean()), 3),
    }


def yaw_check(n_episodes: int = 20) -> dict[str, float]:
    rng, env, success = np.random.default_rng(0), make_reaching_env(), {}
    for mode in ("planner", "zero_dtheta", "random_dtheta"):
        wins = 0
        for episode in range(n_episodes):
            env.reset(seed=5000 + episode)
            for _ in range(50):
                action = env.unwrapped.planner_action()
                action[DTHETA] = {"planner": action[DTHETA], "zero_dtheta": 0.0, "random_dtheta": rng.uniform(-1, 1)}[
                    mode
                ]
                _, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            wins += bool(info["is_success"])
        success[mode] = wins / n_episodes
    env.close()
    return success


def policy(student: str, seed: int = 0) -> EquiCnnPolicy:
    group, fields = STUDENTS[student]
    th.manual_seed(seed)
    return EquiCnnPolicy(OBS_SPACE, ACTION_SPACE, lambda _: 1e-3, encoder="strided", group=group, n_hidden=fields)


def actor_fit(obs: th.Tensor, labels: th.Tensor, student: str, steps: int = 300) -> dict[str, Any]:
    actor, generator = policy(student).actor, th.Generator().manual_seed(0)
    optimizer = th.optim.Adam(actor.parameters(), lr=1e-3)
    for _ in range(steps):
        idx = th.randint(0, N_TRAIN, (64,), generator=generator)
        loss = ((actor(obs[idx], deterministic=True) - labels[idx]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with th.no_grad():
        mse = ((actor(obs[N_TRAIN:], deterministic=True) - labels[N_TRAIN:]) ** 2).mean(0)
    return {"test_mse_per_dim": [round(float(m), 4) for m in mse], "label_var_per_dim": _var(labels[N_TRAIN:])}


def _var(x: th.Tensor) -> list[float]:
    return [round(float(v), 4) for v in x.var(0)]


def planar_q(labels: th.Tensor, actions: th.Tensor) -> th.Tensor:
    return -((actions[:, [DX, DY]] - labels[:, [DX, DY]]) ** 2).sum(1, keepdim=True) / 2


def critic_fit(obs: th.Tensor, labels: th.Tensor, student: str, lr: float = 1e-3, steps: int = 200) -> dict[str, Any]:
    critic, generator = policy(student).critic, th.Generator().manual_seed(0)
    test_actions = th.rand(len(obs) - N_TRAIN, 5, generator=generator) * 2 - 1
    test_target = planar_q(labels[N_TRAIN:], test_actions)
    optimizer = th.optim.Adam(critic.parameters(), lr=lr)
    mse, started = {}, time.process_time()
    for step in range(1, steps + 1):
        idx, actions = th.randint(0, N_TRAIN, (64,), generator=generator), th.rand(64, 5, generator=generator) * 2 - 1
        loss = sum(((q - planar_q(labels[idx], actions)) ** 2).mean() for q in critic(obs[idx], actions))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 100 == 0:
            with th.no_grad():
                mse[step] = round(float(((critic(obs[N_TRAIN:], test_actions)[0] - test_target) ** 2).mean()), 4)
    return {
        "lr": lr,
        "test_mse": mse,
        "target_var": round(float(test_target.var()), 4),
        "cpu_s": round(time.process_time() - started, 1),
    }


def direction_agreement(model: Any, obs: th.Tensor, labels: th.Tensor) -> dict[str, float]:
    """Cosines between the planner's planar direction and the actor's mean / the critic's best unit direction."""
    planner = unit(labels[:, [DX, DY]])
    with th.no_grad():
        mean = model.policy.actor(obs, deterministic=True)
        values = []
        for direction in DIRECTIONS:
            actions = mean.clone()
            actions[:, [DX, DY]] = direction
            values.append(model.policy.critic(obs, actions)[0].squeeze(1))
        best = DIRECTIONS[th.stack(values, 1).argmax(1)]
    return {
        "cos_actor": round(float((unit(mean[:, [DX, DY]]) * planner).sum(1).mean()), 3),
        "cos_critic": round(float((best * planner).sum(1).mean()), 3),
    }


def swap(obs: th.Tensor, labels: th.Tensor, actor_of: str, critic_of: str, steps: int = 150) -> dict[str, Any]:
    def student_model(name: str):
        group, fields = STUDENTS[name]
        overrides = {"equi_policy_kwargs.group": group, "equi_policy_kwargs.n_hidden": fields, "total_timesteps": steps}
        spec = RunSpec(
            "distillation",
            "symvd",
            "block_reaching",
            0,
            "/tmp/diagnose_d4",
            get_preset("cpu").with_overrides(overrides),
        )
        return build_model(spec, make_env(spec, 1, 0)), spec

    model, spec = student_model(actor_of)
    donor, _ = student_model(critic_of)
    # the critic (separate encoder) and its target are self-contained modules with their own optimizer
    model.policy.critic, model.policy.critic_target = donor.policy.critic, donor.policy.critic_target
    model.critic, model.critic_target = model.policy.critic, model.policy.critic_target
    model.learn(steps)
    reward, _ = evaluate_policy(model, make_env(spec, 1, 10_000), n_eval_episodes=10, deterministic=True)
    return {
        "actor": actor_of,
        "critic": critic_of,
        "steps": steps,
        "eval_reward": round(float(reward), 2),
        **direction_agreement(model, obs[:200], labels[:200]),
    }


def main() -> None:
    th.set_num_threads(1)
    started = time.process_time()
    obs, labels = collect()
    results: dict[str, Any] = {"n_observations": len(obs), "axes": axes_check(obs, labels), "yaw": yaw_check()}
    results["actor_fit"] = {name: actor_fit(obs, labels, name) for name in ("C4-32", "D4-16")}
    results["critic_fit"] = {name: critic_fit(obs, labels, name) for name in STUDENTS}
    results["critic_fit"]["D4-16 (lr 3e-3)"] = critic_fit(obs, labels, "D4-16", lr=3e-3)
    results["swap"] = [swap(obs, labels, "C4-32", "D4-16"), swap(obs, labels, "D4-16", "C4-32")]
    results["cpu_s"] = round(time.process_time() - started, 1)
    OUT.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
