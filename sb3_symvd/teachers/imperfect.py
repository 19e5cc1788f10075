"""Teachers of controlled quality: a base teacher (the planner by default) degraded the way real teachers fail.

Three mechanisms, applied in this order to each action of the base teacher:

1. ``epsilon``: with probability ``epsilon`` the action is replaced by a uniformly random one.
2. ``noise_std``: Gaussian noise ``N(0, noise_std^2)`` is added to every component.
3. ``bias`` (a planar vector ``(b_x, b_y)`` in action units, multiplied by ``bias_scale``): a *symmetry-breaking*
   error on ``(dx, dy)`` — the case SymVD is designed for.

   * ``bias_mode="world"``: ``(dx, dy) += b``, a fixed world-frame drift. Rotating the scene does not rotate it,
     so the teacher is not C4-equivariant, and none of the error survives the orbit average (its mean over the
     four quarter turns is zero, :meth:`ImperfectTeacher.orbit_averaged_bias`): an equivariant student fitting
     the teacher on all rotations of a scene learns the unbiased planner.
   * ``bias_mode="orientation"``: the error depends on where the scene makes the teacher go. With ``phi`` the
     direction of the base teacher's planar move, ``b`` is read in that move's frame (``b_x`` along the move,
     ``b_y`` to its left) and weighted by ``(1 + cos(phi - bias_direction)) / 2``: full error for moves towards
     ``bias_direction`` (radians from world +x), none for moves the opposite way. Rotated copies of a scene thus
     get different errors, but half of the error is the same in every copy: its orbit average is ``b / 2`` read
     in the move's frame, a constant veer that an equivariant student inherits with the naive loss.

The result is clipped to the action box. Randomness is deterministic given ``seed``: episode ``k`` of sub-env ``i``
draws from ``numpy.random.default_rng([seed, i, k])`` and every step draws the same numbers whatever the parameters,
so two teachers that differ only in a parameter are coupled (common random numbers); ``reset`` advances ``k``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from tqdm.auto import tqdm

from sb3_symvd.symmetry import ActionLayout, SymmetryGroup, action_layout_of
from sb3_symvd.teachers.base import PlannerTeacher, Teacher
from sb3_symvd.teachers.evaluation import EvaluationResult, evaluate_teacher

BIAS_MODES = ("world", "orientation")
CALIBRATABLE = ("epsilon", "noise_std", "bias_scale")


class ImperfectTeacher(Teacher):
    """A base teacher with epsilon-random actions, Gaussian noise and a planar bias (see the module docstring).

    :param base: the teacher to degrade (default: the environment's planner).
    :param epsilon: probability of a uniformly random action, in [0, 1].
    :param noise_std: standard deviation of the additive Gaussian noise, in action units (>= 0).
    :param bias: planar bias ``(b_x, b_y)`` in action units, or ``None`` for no bias.
    :param bias_scale: multiplier of ``bias`` (the parameter ``calibrate`` searches for bias teachers).
    :param bias_mode: ``"world"`` or ``"orientation"``.
    :param bias_direction: for ``"orientation"``: the move direction (radians from world +x) of largest error.
    :param seed: seed of the teacher's random numbers.
    :param layout: where the planar ``(dx, dy)`` components are (an ``ActionLayout`` or its ``to_dict()``);
        ``None``: the env's ``action_layout`` (:func:`~sb3_symvd.symmetry.action_layout_of`).
    """

    reads = "its base teacher's state (the planner's privileged state by default) and per-env random streams"

    def __init__(
        self,
        base: Teacher | None = None,
        epsilon: float = 0.0,
        noise_std: float = 0.0,
        bias: Sequence[float] | None = None,
        bias_scale: float = 1.0,
        bias_mode: str = "world",
        bias_direction: float = 0.0,
        seed: int = 0,
        layout: ActionLayout | Mapping[str, Any] | None = None,
    ):
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        if noise_std < 0.0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        if bias_mode not in BIAS_MODES:
            raise ValueError(f"bias_mode must be one of {BIAS_MODES}, got {bias_mode!r}")
        self.bias = np.zeros(2) if bias is None else np.asarray(bias, dtype=np.float64)
        if self.bias.shape != (2,):
            raise ValueError(f"bias must be a planar vector (b_x, b_y), got shape {self.bias.shape}")
        self.base = base if base is not None else PlannerTeacher()
        self.epsilon, self.noise_std, self.bias_scale = float(epsilon), float(noise_std), float(bias_scale)
        self.bias_mode, self.bias_direction, self.seed = bias_mode, float(bias_direction), int(seed)
        self.layout = None if layout is None else ActionLayout.from_dict(layout)
        self.name = f"imperfect_{self.base.name}"
        self._episodes: np.ndarray = np.zeros(0, dtype=np.int64)
        self._rngs: list[np.random.Generator] = []

    def _rng(self, env_index: int) -> np.random.Generator:
        if env_index >= len(self._rngs):
            for i in range(len(self._rngs), env_index + 1):
                self._rngs.append(np.random.default_rng([self.seed, i, 0]))
            self._episodes = np.concatenate([self._episodes, np.zeros(env_index + 1 - len(self._episodes), int)])
        return self._rngs[env_index]

    def reset(self, env_indices: np.ndarray) -> None:
        self.base.reset(env_indices)
        for i in np.asarray(env_indices, dtype=int).ravel():
            self._rng(i)
            self._episodes[i] += 1
            self._rngs[i] = np.random.default_rng([self.seed, int(i), int(self._episodes[i])])

    def planar_bias(self, planar: np.ndarray) -> np.ndarray:
        """The bias added to base planar actions ``planar`` of shape ``(n, 2)``; returns ``(n, 2)``."""
        bias = self.bias_scale * self.bias
        if self.bias_mode == "world":
            return np.broadcast_to(bias, planar.shape).copy()
        phi = np.arctan2(planar[:, 1], planar[:, 0])
        weight = 0.5 * (1.0 + np.cos(phi - self.bias_direction))
        weight[np.linalg.norm(planar, axis=1) < 1e-6] = 0.0
        cos, sin = np.cos(phi), np.sin(phi)
        along_left = np.stack([cos * bias[0] - sin * bias[1], sin * bias[0] + cos * bias[1]], axis=1)
        return weight[:, None] * along_left

    def orbit_averaged_bias(self, planar: np.ndarray, group: SymmetryGroup | None = None) -> np.ndarray:
        """``mean_g R_g^-1 bias(R_g a)`` for base planar moves ``planar`` ``(n, 2)``: the part of the error that is
        equivariant, which is what remains of it in the orbit average of the teacher when its base is equivariant
        (the planner), before clipping. Zero for ``"world"``; ``b / 2`` in the move's frame for ``"orientation"``.

        :param group: the symmetry group (default ``C4``).
        """
        group = group or SymmetryGroup(4)
        planar = np.asarray(planar, dtype=np.float64)
        total = np.zeros_like(planar)
        for g in group.elements:
            matrix = group.planar_matrix(g)
            total += self.planar_bias(planar @ matrix.T) @ np.linalg.inv(matrix).T
        return total / group.order

    def act(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        actions = np.asarray(self.base.act(env, observations), dtype=np.float64).copy()
        low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
        for i in range(actions.shape[0]):
            rng = self._rng(i)
            uniform, random_action = rng.random(), rng.uniform(low, high)
            noise = rng.standard_normal(actions.shape[1])
            if uniform < self.epsilon:
                actions[i] = random_action
            actions[i] += self.noise_std * noise
        layout = self.layout or action_layout_of(env)
        if layout.dim != actions.shape[1]:
            raise ValueError(
                f"ImperfectTeacher: action layout {layout.names} does not fit the env's {actions.shape[1]}-d actions; "
                "pass layout=ActionLayout(...)"
            )
        planar_indices = list(layout.planar)
        planar = actions[:, planar_indices]
        actions[:, planar_indices] = planar + self.planar_bias(planar)
        return np.clip(actions, low, high).astype(np.float32)

    def spec(self) -> dict[str, Any]:
        """The ``make_teacher`` spec of this teacher (planner base only)."""
        return {
            "kind": "imperfect_planner",
            "epsilon": self.epsilon,
            "noise_std": self.noise_std,
            "bias": self.bias.tolist(),
            "bias_scale": self.bias_scale,
            "bias_mode": self.bias_mode,
            "bias_direction": self.bias_direction,
            "seed": self.seed,
            **({} if self.layout is None else {"layout": self.layout.to_dict()}),
        }


@dataclass
class CalibrationResult:
    """The parameter value found, the reward it measured, and every evaluation of the search."""

    parameter: str
    value: float
    mean_reward: float
    target: float
    tolerance: float
    within_tolerance: bool
    teacher_kwargs: dict[str, Any]
    history: list[tuple[float, float]] = field(default_factory=list)
    evaluation: EvaluationResult | None = None

    def spec(self) -> dict[str, Any]:
        return ImperfectTeacher(**self.teacher_kwargs).spec()


def calibrate(
    env: VecEnv | Callable[[], VecEnv],
    target: float = 0.4,
    parameter: str = "epsilon",
    low: float = 0.0,
    high: float | None = None,
    n_episodes: int = 100,
    tolerance: float = 0.05,
    search_tolerance: float | None = None,
    max_iterations: int = 12,
    base: Teacher | None = None,
    progress_bar: bool = False,
    **teacher_kwargs: Any,
) -> CalibrationResult:
    """Find the value of ``parameter`` for which the teacher's mean reward over ``n_episodes`` is ``target``.

    The reward is assumed to fall as the parameter grows (more randomness, noise or bias). Every candidate is
    evaluated on the same episodes (pass an env from ``make_seeded_vec_env``, or a factory of one, so the initial
    states repeat) with the same teacher seed, and the search is a bisection on ``[low, high]`` that stops at the
    first value whose measured reward is within ``search_tolerance`` (default ``tolerance / 2``) of the target.

    :param env: a seeded ``VecEnv`` or a zero-argument factory returning a fresh one per evaluation.
    :param teacher_kwargs: the other ``ImperfectTeacher`` arguments (e.g. ``bias=(1, 0)`` for ``bias_scale``).
    :return: the found value, its measured reward and the search history; ``within_tolerance`` says whether the
        measured reward is within ``tolerance`` of the target.
    """
    if parameter not in CALIBRATABLE:
        raise ValueError(f"parameter must be one of {CALIBRATABLE}, got {parameter!r}")
    if parameter in teacher_kwargs:
        raise ValueError(f"{parameter!r} is the calibrated parameter: do not pass it in teacher_kwargs")
    if parameter == "bias_scale" and teacher_kwargs.get("bias") is None:
        raise ValueError("calibrating bias_scale needs a bias direction, e.g. bias=(1.0, 0.0)")
    high = {"epsilon": 1.0, "noise_std": 2.0, "bias_scale": 2.0}[parameter] if high is None else high
    search_tolerance = tolerance / 2 if search_tolerance is None else search_tolerance
    history: list[tuple[float, float]] = []
    evaluations: dict[float, EvaluationResult] = {}

    def measure(value: float) -> float:
        vec_env = env() if callable(env) and not isinstance(env, VecEnv) else env
        teacher = ImperfectTeacher(base=base, **{parameter: value}, **teacher_kwargs)
        evaluations[value] = evaluate_teacher(teacher, vec_env, n_episodes)
        history.append((value, evaluations[value].mean_reward))
        bar.update(1)
        bar.set_postfix({parameter: f"{value:.4g}", "reward": f"{evaluations[value].mean_reward:.3f}"})
        return evaluations[value].mean_reward

    with tqdm(total=max_iterations + 2, desc=f"calibrate {parameter}", disable=not progress_bar) as bar:
        reward_low, reward_high = measure(low), measure(high)
        if reward_low < target - search_tolerance:
            best = low
        elif reward_high > target + search_tolerance:
            best = high
        else:
            best = low if abs(reward_low - target) <= abs(reward_high - target) else high
            lo, hi = low, high
            for _ in range(max_iterations):
                if abs(evaluations[best].mean_reward - target) <= search_tolerance:
                    break
                mid = 0.5 * (lo + hi)
                reward = measure(mid)
                if abs(reward - target) < abs(evaluations[best].mean_reward - target):
                    best = mid
                lo, hi = (mid, hi) if reward > target else (lo, mid)
    reward = evaluations[best].mean_reward
    if best in (low, high) and abs(reward - target) > tolerance:
        side = "even the least" if best == low else "even the most"
        raise ValueError(
            f"calibrate: {side} degraded teacher ({parameter}={best}) has mean reward {reward:.3f}, "
            f"not within {tolerance} of the target {target}; change [low, high] = [{low}, {high}] or the mechanism"
        )
    return CalibrationResult(
        parameter=parameter,
        value=float(best),
        mean_reward=reward,
        target=target,
        tolerance=tolerance,
        within_tolerance=abs(reward - target) <= tolerance,
        teacher_kwargs={**teacher_kwargs, parameter: float(best)},
        history=history,
        evaluation=evaluations[best],
    )
