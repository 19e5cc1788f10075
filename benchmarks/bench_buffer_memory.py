"""Replay-buffer memory of the CPU preset's shapes (BlockReaching, 2x64x64 float32, ``buffer_size=20_000``, 50-step
episodes): as SB3 allocates it, right-sized by ``learn`` for a run, and after ``load`` for inference.

    python benchmarks/bench_buffer_memory.py                       # learn(1500) with 100 demonstration episodes
    python benchmarks/bench_buffer_memory.py --steps 300 --demos 25

The "learn" row applies the sizing ``learn`` itself does first (``TeachingMixin._right_size_buffer``) without
training; ``nbytes`` is the buffer's arrays, RSS the process's resident memory (``/proc/self/statm``) around building
the model and around ``load``: NumPy's ``zeros`` commits a page only when it is written, so unwritten rows cost
address space (``nbytes``), not resident memory.
"""

from __future__ import annotations

import argparse
import os
import tempfile

from sb3_symvd import SymVDSAC
from sb3_symvd.envs import make_env


def _rss_mb() -> float:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _row(what: str, model: SymVDSAC) -> str:
    buffer = model.replay_buffer
    return f"| {what} | {buffer.buffer_size:,} | {buffer.nbytes / 1e6:,.0f} MB |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1_500, help="total_timesteps of the learn (default: 1500)")
    parser.add_argument("--demos", type=int, default=100, help="n_demo_episodes (default: 100)")
    parser.add_argument("--buffer-size", type=int, default=20_000, help="buffer_size (default: 20000)")
    args = parser.parse_args()

    env = make_env("BlockReaching", obs_size=64, max_episode_steps=50)
    kwargs = dict(buffer_size=args.buffer_size, n_demo_episodes=args.demos, distill="naive")
    policy_kwargs = {"net_arch": [8]}  # the policy is not measured
    SymVDSAC("MlpPolicy", env, policy_kwargs=policy_kwargs, **kwargs | {"buffer_size": 1})  # imports, first build
    rss_before = _rss_mb()
    model = SymVDSAC("MlpPolicy", env, policy_kwargs=policy_kwargs, **kwargs)
    rss_built = _rss_mb()
    print("| buffer | rows | nbytes |\n|---|---|---|")
    print(_row(f"built (`buffer_size={args.buffer_size}`)", model))
    model._right_size_buffer(args.steps, demos_due=True)
    print(_row(f"`learn({args.steps})`, {args.demos} demos of <= 50 steps", model))
    with tempfile.TemporaryDirectory() as folder:
        model.save(os.path.join(folder, "model"))
        del model
        before = _rss_mb()
        loaded = SymVDSAC.load(os.path.join(folder, "model"), env=env)
        print(_row("`SymVDSAC.load` (inference)", loaded))
        rss_loaded = _rss_mb()
    print(f"\nRSS: +{rss_built - rss_before:,.0f} MB for building the model, +{rss_loaded - before:,.0f} MB for load")


if __name__ == "__main__":
    main()
