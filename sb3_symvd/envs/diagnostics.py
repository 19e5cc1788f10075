"""Physics and symmetry diagnostics of the tasks (used by ``tests/test_envs_physics.py`` and
``benchmarks/env_physics.py``).

* :class:`PenetrationMeter` - the deepest interpenetration of any two bodies over the physics steps it watches;
* :func:`planner_episode` / :func:`replay` - record a planner episode's actions, replay actions in another env;
* :func:`rotated_replay_agreement` - the exact-C4 check: planner episodes replayed with ``R_g(a)`` in the k-rotated
  initial scene (``init_rotation=k``) and the fraction whose outcome is the same, per k;
* :func:`press_and_lift` - the grasp-free exploit of object picking: a closed gripper pressed onto the object, lifted.
"""

from __future__ import annotations

from collections.abc import Iterable

import gymnasium as gym
import numpy as np
import pybullet as pb

from sb3_symvd.symmetry import C4, GroupElement


class PenetrationMeter:
    """Watch every ``pybullet.stepSimulation`` call (of any client) while active and keep the deepest contact
    penetration seen, ``deepest`` (metres, >= 0). Use as a context manager::

        with PenetrationMeter() as meter:
            ...  # step envs
        print(meter.deepest)
    """

    def __init__(self):
        self.deepest = 0.0
        self._step = None

    def __enter__(self) -> PenetrationMeter:
        self._step = step = pb.stepSimulation

        def measured_step(*args, **kwargs):
            step(*args, **kwargs)
            for contact in pb.getContactPoints(physicsClientId=kwargs.get("physicsClientId", 0)):
                self.deepest = max(self.deepest, -contact[8])

        pb.stepSimulation = measured_step
        return self

    def __exit__(self, *exc) -> None:
        pb.stepSimulation = self._step


def planner_episode(env: gym.Env, seed: int) -> tuple[list[np.ndarray], bool]:
    """Run one planner episode from ``reset(seed=seed)``; return its actions and whether it succeeded."""
    env.reset(seed=seed)
    actions, done, info = [], False, {}
    while not done:
        actions.append(env.unwrapped.planner_action())
        _, _, terminated, truncated, info = env.step(actions[-1])
        done = terminated or truncated
    return actions, bool(info["is_success"])


def replay(env: gym.Env, seed: int, actions: Iterable[np.ndarray]) -> bool:
    """Step ``actions`` from ``reset(seed=seed)`` (stopping when the episode ends); whether it succeeded."""
    env.reset(seed=seed)
    info = {"is_success": False}
    for action in actions:
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return bool(info["is_success"])


def press_and_lift(env, seed: int) -> bool:
    """On the (unwrapped) object-picking ``env``: with the gripper closed, go over the object, press down onto it as
    far as the arm goes, lift to the top of the workspace. Whether that counted as a pick."""
    env.reset(seed=seed)
    item = env.body_position(env.item)
    top = env.workspace[2, 1]
    info = {"is_success": False}
    for target in [[*item[:2], 0.15]] * 4 + [[*item[:2], 0.0]] * 4 + [[*item[:2], top]] * 6:
        _, _, terminated, truncated, info = env.step(env.move_action(target, opening=0.0))
        if terminated or truncated:
            break
    return bool(info["is_success"])


def rotated_replay_agreement(
    task_id: str, seeds: Iterable[int], quarter_turns: Iterable[int] = (1, 2, 3), **env_kwargs
) -> dict[str, float | dict[int, float]]:
    """Planner episodes of ``task_id`` replayed with ``R_g(a)`` in the k-rotated initial scene, for each k.

    :return: ``{"agreement": {k: fraction of episodes with the same outcome}, "planner_success": fraction,
        "mean_length": planner steps per episode}``.
    """
    seeds = list(seeds)
    env = gym.make(task_id, **env_kwargs)
    turned = {k: gym.make(task_id, init_rotation=k, **env_kwargs) for k in quarter_turns}
    agree = dict.fromkeys(turned, 0)
    successes = steps = 0
    for seed in seeds:
        actions, success = planner_episode(env, seed)
        successes += success
        steps += len(actions)
        for k, rotated in turned.items():
            rotated_actions = [C4.transform_action(action, GroupElement(k)) for action in actions]
            agree[k] += replay(rotated, seed, rotated_actions) == success
    for each in (env, *turned.values()):
        each.close()
    return {
        "agreement": {k: count / len(seeds) for k, count in agree.items()},
        "planner_success": successes / len(seeds),
        "mean_length": steps / len(seeds),
    }
