"""The smoke subset, run against an installed sb3_symvd from outside the checkout (scripts/check_floors.sh): import,
a 50-step ``learn`` on a package task, save / load / predict, and ``python -m sb3_symvd.zoo train --help``.

    python scripts/smoke.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from importlib.metadata import version
from pathlib import Path

import numpy as np

import sb3_symvd
from sb3_symvd import SymVDSAC
from sb3_symvd.envs import make_env

#: The distributions whose versions the report line names (what the floors pin).
REPORTED = ("stable-baselines3", "sb3-contrib", "gymnasium", "torch", "numpy", "pybullet", "rl-zoo3", "optuna")


def main() -> int:
    env = make_env("BlockReaching", obs_size=32, max_episode_steps=10)
    small = dict(buffer_size=200, learning_starts=10, batch_size=4, n_demo_episodes=1)
    model = SymVDSAC("EquiCnnPolicy", env, policy_kwargs=dict(n_hidden=4, encoder="reference"), seed=0, **small)
    model.learn(50)
    assert model.num_timesteps == 50, model.num_timesteps
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "model.zip"
        model.save(path)
        loaded = SymVDSAC.load(path, env=env)
        again, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(again, action, atol=1e-6)
    zoo = subprocess.run(
        [sys.executable, "-m", "sb3_symvd.zoo", "train", "--help"], capture_output=True, text=True, timeout=300
    )
    assert zoo.returncode == 0 and "--preset" in zoo.stdout, zoo.stdout + zoo.stderr
    installed = ", ".join(f"{name} {_version(name)}" for name in REPORTED)
    print(f"smoke ok: sb3_symvd {sb3_symvd.__version__} ({sb3_symvd.__file__}) with {installed}")
    return 0


def _version(distribution: str) -> str:
    try:
        return version(distribution)
    except Exception:  # noqa: BLE001 - not installed
        return "absent"


if __name__ == "__main__":
    raise SystemExit(main())
