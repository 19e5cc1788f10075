"""Schedules of the distillation weight lambda_t and the callback that drives them.

PD controller (paper, eq. ``adaptive``), for each new reward measurement ``R_current`` covering ``n`` env steps::

    R_avg      <- R_current                                   (first measurement)
    R_avg      <- (1 - ema_factor) * R_avg + ema_factor * R_current   (afterwards)
    delta      =  n * ( K_P * (R_target - R_avg) + K_D * max(0, R_avg - R_current) )
    lambda     <- clip(lambda + delta, 0, lambda_max)

Two readings of the sign of K_P:
    * paper (``K_P > 0``): while the student is below the target the weight rises (clipped at ``lambda_max``, and
      ``lambda_0 = lambda_max = 1`` keeps it there); once the student exceeds the target it decays towards 0.
    * adaptive_bc reference (Zhao et al. 2022, ``K_P < 0``, e.g. ``-3e-5``): the weight is lowered while the student
      is below the target and raised above it; the D term raises it whenever the latest return drops below the
      average.
The step count ``n`` (the episode's length, or the env steps since the last evaluation) makes K_P and K_D rates
per env step, so the same gains fit both update sources; the reference scales its per-episode update by the
episode length the same way.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

LAMBDA_SCHEDULES = ("pd", "constant")
LAMBDA_UPDATES = ("episode", "eval")
#: Default gains (SymVDSAC, the zoo and the presets read them from here).
DEFAULT_KP = 3e-5
DEFAULT_KD = 1e-4


@dataclass
class PDLambdaController:
    """The PD controller of the distillation weight (see the module docstring for the update and the signs).

    :param lambda_init: ``lambda_0``.
    :param lambda_max: upper clip bound.
    :param kp: proportional gain per env step (either sign).
    :param kd: derivative gain per env step.
    :param target_reward: ``R_target``; ``None`` until set (``update`` refuses to run without it).
    :param ema_factor: weight of the newest measurement in ``R_avg``.
    """

    lambda_init: float = 1.0
    lambda_max: float = 1.0
    kp: float = DEFAULT_KP
    kd: float = DEFAULT_KD
    target_reward: float | None = None
    ema_factor: float = 0.05
    lam: float | None = None
    reward_avg: float | None = None
    n_updates: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.lambda_init <= self.lambda_max:
            raise ValueError(f"need 0 <= lambda_init <= lambda_max, got {self.lambda_init} and {self.lambda_max}")
        if not 0.0 < self.ema_factor <= 1.0:
            raise ValueError(f"ema_factor must be in (0, 1], got {self.ema_factor}")
        if self.lam is None:
            self.lam = float(self.lambda_init)

    def update(self, reward_current: float, n_steps: int = 1) -> float:
        """Feed one measurement (an episode return or an evaluation mean) covering ``n_steps``; returns lambda."""
        if self.target_reward is None:
            raise RuntimeError("PDLambdaController.update needs target_reward (set it or measure the teacher first)")
        if not np.isfinite(reward_current):
            raise ValueError(f"reward measurement must be finite, got {reward_current}")
        if self.reward_avg is None:
            self.reward_avg = float(reward_current)
        else:
            self.reward_avg = (1.0 - self.ema_factor) * self.reward_avg + self.ema_factor * float(reward_current)
        delta = n_steps * (
            self.kp * (self.target_reward - self.reward_avg) + self.kd * max(0.0, self.reward_avg - reward_current)
        )
        self.lam = float(np.clip(self.lam + delta, 0.0, self.lambda_max))
        self.n_updates += 1
        return self.lam

    def state_dict(self) -> dict[str, Any]:
        return asdict(self)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for key, value in state.items():
            setattr(self, key, value)


class LambdaCallback(BaseCallback):
    """Drives ``model.lambda_controller`` (a :class:`PDLambdaController`) during ``learn``.

    ``update="episode"``: one update per finished training episode, from its return and length (reads the
    ``Monitor`` ``"episode"`` info, else sums the rewards itself).
    ``update="eval"``: one update per evaluation: every ``eval_freq`` calls (env steps per env) it runs
    ``evaluate_policy`` on ``eval_env`` when given; otherwise it follows the first ``EvalCallback`` of the run
    (rl-zoo3 adds one), reading its ``last_mean_reward`` right after each of its evaluations (this callback runs
    after the run's callbacks).
    Logs ``train/lambda``, ``train/lambda_reward_avg``.
    """

    def __init__(
        self,
        update: str = "episode",
        eval_env: VecEnv | None = None,
        eval_freq: int = 500,
        n_eval_episodes: int = 10,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if update not in LAMBDA_UPDATES:
            raise ValueError(f"lambda_update must be one of {LAMBDA_UPDATES}, got {update!r}")
        self.update = update
        self.eval_env = eval_env
        self.eval_freq = eval_freq
        self.n_eval_episodes = n_eval_episodes
        self._eval_callback: EvalCallback | None = None
        self._steps_at_last_update = 0
        self._episode_returns: np.ndarray | None = None
        self._episode_lengths: np.ndarray | None = None

    def attach_eval_callback(self, callback: BaseCallback) -> None:
        """Remember the first ``EvalCallback`` in ``callback`` (searched through ``CallbackList``s)."""
        found = _find_eval_callback(callback)
        if found is not None and self._eval_callback is None:
            self._eval_callback = found

    def _on_training_start(self) -> None:
        self._steps_at_last_update = self.num_timesteps
        n_envs = self.training_env.num_envs
        self._episode_returns = np.zeros(n_envs)
        self._episode_lengths = np.zeros(n_envs, dtype=np.int64)
        if self.update == "eval" and self.eval_env is None and self._eval_callback is None:
            raise ValueError(
                "lambda_update='eval' needs an evaluation: pass lambda_eval_env=... to SymVDSAC or an "
                "EvalCallback in learn(callback=...); or use lambda_update='episode'"
            )

    @property
    def controller(self) -> PDLambdaController:
        return self.model.lambda_controller  # type: ignore[attr-defined]

    def _on_step(self) -> bool:
        if self.update == "episode":
            self._update_from_episodes()
        elif self.eval_env is not None:
            if self.n_calls % self.eval_freq == 0:
                mean_reward, _ = evaluate_policy(
                    self.model, self.eval_env, n_eval_episodes=self.n_eval_episodes, deterministic=True
                )
                self._apply(float(mean_reward), self.num_timesteps - self._steps_at_last_update)
        else:
            evaluation = self._eval_callback
            assert evaluation is not None
            # This callback runs after the run's callbacks in the same step: an evaluation happened iff its
            # schedule fired (EvalCallback evaluates when ``n_calls % eval_freq == 0``).
            if evaluation.eval_freq > 0 and evaluation.n_calls > 0 and evaluation.n_calls % evaluation.eval_freq == 0:
                self._apply(float(evaluation.last_mean_reward), self.num_timesteps - self._steps_at_last_update)
        return True

    def _update_from_episodes(self) -> None:
        rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
        self._episode_returns += rewards
        self._episode_lengths += 1
        for idx in np.flatnonzero(dones):
            episode = infos[idx].get("episode")
            ret, length = (episode["r"], episode["l"]) if episode else (self._episode_returns[idx], None)
            self._apply(float(ret), int(length or self._episode_lengths[idx]))
            self._episode_returns[idx] = 0.0
            self._episode_lengths[idx] = 0

    def _apply(self, reward: float, n_steps: int) -> None:
        self.controller.update(reward, max(int(n_steps), 1))
        self._steps_at_last_update = self.num_timesteps
        self.logger.record("train/lambda", self.controller.lam)
        self.logger.record("train/lambda_reward_avg", self.controller.reward_avg)


def _find_eval_callback(callback: BaseCallback | None) -> EvalCallback | None:
    if isinstance(callback, EvalCallback):
        return callback
    if isinstance(callback, CallbackList):
        for child in callback.callbacks:
            found = _find_eval_callback(child)
            if found is not None:
                return found
    return None
