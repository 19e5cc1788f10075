"""The GPU check, prepared for a machine with CUDA (none has been available to this project yet).

On a CUDA device it (1) checks the paper-sized ``EquiCnnPolicy`` (n = 64 fields, reference encoder, 128x128) for C4
equivariance on the GPU: actor means ``mu(L_g s) = R_g mu(s)`` and critic values ``Q(L_g s, R_g a) = Q(s, a)``;
(2) runs a 500-update ``SymVDSAC.learn`` on CUDA on block reaching (its default teacher and demonstrations) and
checks that every parameter and the replay samples live on the GPU and stay finite; (3) times one paper-sized SAC
update (batch 64, CUDA-synchronised wall time) for this package's build against the e2cnn and escnn builds of the
same fields (``benchmarks/bench_sac_update.py``'s variants; a library that does not import is reported as skipped).
It prints a markdown report and, with ``--out``, writes it. On a machine without CUDA it says so and exits 0.

    python benchmarks/gpu_check.py --out results/gpu_check.md
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_sac_update beside this file

PAPER = dict(n_hidden=64, encoder="reference")
#: Largest equivariance error accepted in float32 (the C4 layers are exact up to rounding).
TOLERANCE = 1e-4


def check_equivariance(device: th.device, batch: int = 8) -> list[str]:
    """The paper-sized policy's actor and critic on ``device`` under the four rotations."""
    from bench_sac_update import RandomImageEnv

    from sb3_symvd import C4, EquiCnnPolicy
    from sb3_symvd.symmetry import GroupElement

    env = RandomImageEnv(128)
    policy = EquiCnnPolicy(env.observation_space, env.action_space, lambda _: 3e-4, **PAPER).to(device).eval()
    obs = th.rand(batch, *env.observation_space.shape, device=device)
    actions = th.rand(batch, *env.action_space.shape, device=device) * 2 - 1
    lines = []
    with th.no_grad():
        mean = policy.actor(obs, deterministic=True)
        q = th.cat(policy.critic(obs, actions), dim=1)
        for k in range(1, 4):
            g = GroupElement(k)
            turned = C4.transform_image(obs, g)
            actor_error = (policy.actor(turned, deterministic=True) - C4.transform_action(mean, g)).abs().max()
            critic_error = (th.cat(policy.critic(turned, C4.transform_action(actions, g)), dim=1) - q).abs().max()
            assert turned.device == device and actor_error < TOLERANCE and critic_error < TOLERANCE, (k, actor_error)
            lines.append(f"| {90 * k} deg | {actor_error:.2e} | {critic_error:.2e} |")
    return ["| rotation | actor max error | critic max error |", "| --- | --- | --- |", *lines]


def check_learn(device: th.device, updates: int) -> list[str]:
    """``updates`` SymVDSAC updates on CUDA (one per env step), then where the model's tensors are."""
    import gymnasium as gym

    from sb3_symvd import SymVDSAC

    env = gym.make("symvd/BlockReaching-v0")  # 128x128, the package default
    model = SymVDSAC("EquiCnnPolicy", env, n_demo_episodes=5, policy_kwargs=PAPER, device=device, seed=0)
    start = time.perf_counter()
    model.learn(updates)
    th.cuda.synchronize(device)
    seconds = time.perf_counter() - start
    assert model._n_updates == updates, model._n_updates
    wrong = [name for name, p in model.policy.named_parameters() if p.device.type != "cuda" or not p.isfinite().all()]
    assert not wrong, f"parameters off the GPU or not finite: {wrong}"
    sample = model.replay_buffer.sample(8, env=model._vec_normalize_env)
    assert sample.observations.device.type == "cuda" and sample.teacher_actions.device.type == "cuda"
    return [
        f"- learn({updates}) on CUDA: {model._n_updates} updates, {seconds:.1f} s including "
        f"{model._demo_steps} demonstration steps and env stepping; lambda {model.lambda_:.3f}, parameters on the GPU "
        "and finite"
    ]


def time_updates(device: th.device, reps: int) -> list[str]:
    """Median CUDA-synchronised wall time of one paper-sized update, this package's build against e2cnn and escnn."""
    from bench_sac_update import variant_factories

    factories = variant_factories(str(device))
    lines = ["| build | median ms / update | range |", "| --- | --- | --- |"]
    for name in ("equi-n64-128", "e2cnn-n64-128", "escnn-n64-128"):
        try:
            model = factories[name]()
        except Exception as error:  # noqa: BLE001 - the library is missing or does not import here
            lines.append(f"| {name} | skipped: {type(error).__name__}: {error} | |")
            continue
        model.train(gradient_steps=1, batch_size=64)  # warm-up (cuDNN autotuning, basis caches)
        times = []
        for _ in range(reps):
            th.cuda.synchronize(device)
            start = time.perf_counter()
            model.train(gradient_steps=1, batch_size=64)
            th.cuda.synchronize(device)
            times.append(1000 * (time.perf_counter() - start))
        lines.append(f"| {name} | {statistics.median(times):.1f} | {min(times):.1f}-{max(times):.1f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=500, help="updates of the CUDA learn check")
    parser.add_argument("--reps", type=int, default=10, help="timed updates per build")
    parser.add_argument("--out", type=Path, default=None, help="also write the report to this markdown file")
    args = parser.parse_args(argv)
    if not th.cuda.is_available():
        print("gpu_check: no CUDA device here (torch.cuda.is_available() is False): nothing to check; run it on a GPU")
        return 0
    device = th.device("cuda")
    np.random.seed(0)
    th.manual_seed(0)
    report = [
        f"# GPU check: {th.cuda.get_device_name(device)}, torch {th.__version__}, CUDA {th.version.cuda}",
        "",
        "## Equivariance of the paper-sized EquiCnnPolicy on the GPU",
        *check_equivariance(device),
        "",
        "## SymVDSAC.learn on CUDA",
        *check_learn(device, args.updates),
        "",
        "## One paper-sized SAC update (batch 64)",
        *time_updates(device, args.reps),
    ]
    text = "\n".join(report) + "\n"
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
