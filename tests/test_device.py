"""Every tensor the package creates follows ``model.device``, checked on a CPU-only machine: inside
``torch.device("meta")`` a tensor made without an explicit device lands on ``meta`` and the update fails, so an update
and a collection that run there only made tensors on the model's device. And the prepared GPU check says, without
CUDA, that it has nothing to check and exits 0."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import torch as th

from sb3_symvd import SymVDSAC

REPO = Path(__file__).resolve().parents[1]


def test_updates_and_collection_make_tensors_only_on_the_models_device():
    env = gym.make("symvd/BlockReaching-v0", obs_size=16, max_episode_steps=3)
    model = SymVDSAC(
        "EquiCnnPolicy",
        env,
        batch_size=8,
        device=th.device("cpu"),  # a device object, not the string SB3 resolves
        n_demo_episodes=1,
        policy_kwargs=dict(n_hidden=4),
        seed=0,
    )
    model.learn(4)
    with th.device("meta"):
        model.train(gradient_steps=2, batch_size=8)
        model.learn(3, reset_num_timesteps=False)
    for name, tensor in [*model.policy.state_dict().items(), ("log_ent_coef", model.log_ent_coef)]:
        assert tensor.device == th.device("cpu") and tensor.isfinite().all(), name


@pytest.mark.skipif(th.cuda.is_available(), reason="this machine has CUDA: the check would run")
def test_the_gpu_check_says_there_is_no_cuda_and_exits_0():
    done = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "gpu_check.py")], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "no CUDA device here" in done.stdout
