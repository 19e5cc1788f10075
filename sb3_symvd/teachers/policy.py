"""``PolicyTeacher``: a saved or loaded SB3 model, or any callable ``observations -> actions``, as a teacher."""

from __future__ import annotations

import importlib
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_symvd.teachers.base import Teacher

#: Algorithm names accepted by ``PolicyTeacher(path, algo=...)`` -> "module:ClassName".
ALGOS: dict[str, str] = {
    "sac": "stable_baselines3:SAC",
    "td3": "stable_baselines3:TD3",
    "ddpg": "stable_baselines3:DDPG",
    "ppo": "stable_baselines3:PPO",
    "a2c": "stable_baselines3:A2C",
    "tqc": "sb3_contrib:TQC",
    "crossq": "sb3_contrib:CrossQ",
    "symvd_sac": "sb3_symvd.symvd_sac:SymVDSAC",
    "drqfd": "sb3_symvd.drqfd:DrQfD",
    "td3bc": "sb3_symvd.td3bc:TD3BC",
}
#: Which algorithm a saved policy class's module implies, when ``algo`` is not given (first match wins).
_POLICY_MODULES = {
    "stable_baselines3.sac": "sac",
    "stable_baselines3.td3": "td3",
    "stable_baselines3.ddpg": "ddpg",
    "stable_baselines3.common.policies": "ppo",
    "stable_baselines3.ppo": "ppo",
    "stable_baselines3.a2c": "a2c",
    "sb3_contrib.tqc": "tqc",
    "sb3_contrib.crossq": "crossq",
    "sb3_symvd.symvd_sac": "symvd_sac",
}


def algorithm_class(algo: str) -> type[BaseAlgorithm]:
    """The SB3 algorithm class called ``algo`` (see ``ALGOS``)."""
    if algo.lower() not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; valid: {sorted(ALGOS)}")
    module, name = ALGOS[algo.lower()].split(":")
    return getattr(importlib.import_module(module), name)


def load_for_inference(algo_class: type[BaseAlgorithm], path: str | Path, **kwargs: Any) -> BaseAlgorithm:
    """``algo_class.load(path, **kwargs)`` for acting only: an off-policy model gets a one-row replay buffer.

    A saved model holds no buffer, but SB3's ``load`` builds an empty one of the saved ``buffer_size`` (the CPU
    preset: 1.3 GB reserved for 20k image transitions); ``predict`` never reads it (rl-zoo3's ``enjoy`` does the same
    for SB3's own off-policy algorithms).
    """
    if issubclass(algo_class, OffPolicyAlgorithm):
        kwargs.setdefault("buffer_size", 1)
    return algo_class.load(path, **kwargs)


def saved_model_path(path: str | Path) -> Path:
    """The saved model ``path`` names (``teacher`` finds ``teacher.zip``, as SB3's ``load``); ``FileNotFoundError``
    when there is none."""
    found = Path(path)
    if not found.exists() and found.with_suffix(".zip").exists():
        found = found.with_suffix(".zip")
    if not found.is_file():
        raise FileNotFoundError(f"PolicyTeacher: no saved model at {path}")
    return found


def teacher_metadata_path(model_path: str | Path) -> Path:
    """Where the learned-teacher trainers record a model's algorithm and measured reward (``<model>.teacher.json``)."""
    path = Path(model_path)
    return path.with_name(path.name.removesuffix(".zip") + ".teacher.json")


def detect_algo(path: str | Path) -> str:
    """The algorithm of a saved SB3 model: from its ``.teacher.json`` sidecar, else from its policy class's module."""
    sidecar = teacher_metadata_path(path)
    if sidecar.exists():
        return json.loads(sidecar.read_text())["algo"]
    try:
        with zipfile.ZipFile(path) as archive:
            module = json.loads(archive.read("data"))["policy_class"]["__module__"]
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: not a saved SB3 model (a .zip with a 'data' entry): {error}") from error
    for prefix, algo in _POLICY_MODULES.items():
        if module.startswith(prefix):
            return algo
    raise ValueError(
        f"{path}: cannot tell the algorithm from the policy module {module!r}; pass algo= ({sorted(ALGOS)})"
    )


class PolicyTeacher(Teacher):
    """Label states with a policy's deterministic action.

    :param policy: a saved SB3 model path (``.zip``), a loaded SB3 model, or a callable mapping observations
        ``(n_envs, *obs_shape)`` to actions ``(n_envs, action_dim)`` in action-space units.
    :param algo: the algorithm of a saved model (see ``ALGOS``); detected from the file when omitted.
    :param deterministic: use the policy's mean action (SB3 ``predict(deterministic=True)``).
    :param device: torch device for a model loaded from a path.
    """

    def __init__(
        self,
        policy: str | Path | BaseAlgorithm | Callable[[np.ndarray], np.ndarray],
        algo: str | None = None,
        deterministic: bool = True,
        device: str = "auto",
        name: str | None = None,
    ):
        self.deterministic = deterministic
        self.metadata: dict[str, Any] = {}
        if isinstance(policy, str | Path):
            path = saved_model_path(policy)
            algo = algo or detect_algo(path)
            self.model: BaseAlgorithm | None = load_for_inference(algorithm_class(algo), path, device=device)
            sidecar = teacher_metadata_path(path)
            self.metadata = json.loads(sidecar.read_text()) if sidecar.exists() else {}
            self._fn: Callable[[np.ndarray], np.ndarray] | None = None
            self.name = name or f"policy:{path.name}"
        elif isinstance(policy, BaseAlgorithm):
            self.model, self._fn = policy, None
            self.name = name or f"policy:{type(policy).__name__}"
        elif callable(policy):
            self.model, self._fn = None, policy
            self.name = name or f"policy:{getattr(policy, '__name__', type(policy).__name__)}"
        else:
            raise TypeError(
                f"PolicyTeacher: expected a model path, an SB3 model or a callable, got {type(policy).__name__}"
            )

    acts_on_observations = True

    def act(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        actions = self.act_on_observations(observations)
        expected = (env.num_envs, *env.action_space.shape)
        if actions.shape != expected:
            raise ValueError(f"{self.name}: actions of shape {actions.shape}, expected {expected} (n_envs, action_dim)")
        return actions

    def act_on_observations(self, observations: np.ndarray) -> np.ndarray:
        if self.model is not None:
            actions, _ = self.model.predict(observations, deterministic=self.deterministic)
        else:
            actions = self._fn(observations)
        return np.asarray(actions, dtype=np.float32)
