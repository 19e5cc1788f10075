"""Schedules of the distillation weight lambda_t and the callback that drives them.

PD controller (paper, eq. ``adaptive``), once per reward *measurement* ``R_current``::

    drop    = R_avg - R_current
    delta   = lambda_max * ( K_P * (R_target - R_avg) + K_D * max(0, drop - deadband * sigma) )
    lambda <- clip(lambda + delta, 0, lambda_max)
    R_avg  <- (1 - ema_factor) * R_avg + ema_factor * R_current
    var    <- (1 - ema_factor) * var + ema_factor * drop**2,   sigma = sqrt(var)

``R_avg`` is the EMA of the *previous* measurements (the update runs before the EMA is refreshed, as in the
reference, adaptive_bc of Zhao et al. 2022); the first measurement initialises it, so its D term is 0.

Dead band of the D term (not in the paper, whose D term is ``K_D * max(0, R_avg - R_current)``; ``kd_deadband=0``
restores it exactly). The measurements are noisy means of a few episodes: for binary returns and a window of 3, a
student succeeding in 90 % of its episodes far above the target still has a failure in 27 % of its windows, a drop of
0.23 below its average. With the paper's D term each of them lifts lambda by ``K_D * 0.23``, more on average than the
P term lowers it, so lambda never stays down (simulated in ``tests/test_lambda_controller.py``; the README's demo
ended at 0.64 that way). A drop therefore counts only beyond ``kd_deadband`` running standard deviations ``sigma``
of the measurements around ``R_avg`` (an EMA variance with the same factor): the window noise of a steady student
mostly stays inside the band (one failure in 3 at 90 %: 0.23 against ``2 sigma`` = 0.35), a real drop (that student
falling to 0: 0.9) goes far beyond it.

Time scale. ``K_P`` and ``K_D`` are fractions of ``lambda_max`` per measurement per unit of reward: with
``K_P = 0.2`` a student steadily 0.3 above the target lowers lambda by 6 % of its range per measurement. A
measurement is the mean return of a window of ``window`` finished training episodes (``update="episode"``) or the
mean of an evaluation (``update="eval"``), never a single binary return, so that the D term reacts to a real drop
of the student's performance rather than to every failed episode.

Two readings of the sign of K_P (``kp`` is signed):
    * paper (``K_P > 0``, the default): "We initialize lambda_0 = 1 and gradually reduce lambda_t as the student
      approaches the target performance." While the student is below the target the weight rises (clipped at
      ``lambda_max``); once it exceeds the target it decays towards 0; a drop below the running average raises it.
    * adaptive_bc reference (``K_P < 0``): the weight is lowered while the student is below the target and raised
      above it; the D term still raises it on a drop.

Saved models: the controller pickles as its :meth:`PDLambdaController.state_dict` (with ``version``). Controllers
saved before version 2 used gains per env step (e.g. ``kp=3e-5``), which have no per-measurement equivalent, so
loading them raises a ``ValueError`` that says how to pass a new controller with ``custom_objects``. Version-2
controllers (before the dead band) load with ``kd_deadband=0`` and continue exactly as they would have.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

LAMBDA_SCHEDULES = ("pd", "constant")
LAMBDA_UPDATES = ("episode", "eval")
#: Version of :meth:`PDLambdaController.state_dict` (2: gains per measurement, relative to lambda_max; 3: the D term's
#: dead band, ``kd_deadband`` and ``reward_var``).
STATE_VERSION = 3
#: Default controller settings (SymVDSAC, the zoo and the presets read them from here): the best paired trial of the
#: Optuna study in results/optuna/ (summary.md, trial 0: kp 0.531, kd 3.11, lambda_max 2.21, ema 0.266), rounded to
#: two significant digits. The study ran with the dead band below; lambda_window was not searched.
DEFAULT_KP = 0.53
DEFAULT_KD = 3.1
DEFAULT_LAMBDA_MAX = 2.2
DEFAULT_EMA_FACTOR = 0.27
#: Dead band of the D term, in running standard deviations of the measurements (module docstring).
DEFAULT_KD_DEADBAND = 2.0
#: Finished training episodes per measurement of ``update="episode"``.
DEFAULT_LAMBDA_WINDOW = 3
#: User attributes that :class:`LambdaCallback` writes on an Optuna trial: lambda at the end of training (as a
#: fraction of ``lambda_max``), the number of measurements and the fraction of them above ``R_target``.
TRIAL_LAMBDA_ATTRS = ("lambda_final_rel", "lambda_measurements", "lambda_above_target")


@dataclass
class PDLambdaController:
    """The PD controller of the distillation weight (see the module docstring for the update, units and signs).

    :param lambda_init: ``lambda_0`` (paper: 1).
    :param lambda_max: upper clip bound; the gains are fractions of it.
    :param kp: proportional gain per measurement (fraction of ``lambda_max`` per unit of reward); > 0 is the paper's
        sign, < 0 the adaptive_bc reference's.
    :param kd: derivative gain per measurement (fraction of ``lambda_max`` per unit of reward drop), >= 0.
    :param target_reward: ``R_target``; ``None`` until set (``update`` refuses to run without it).
    :param ema_factor: weight of the newest measurement in ``R_avg`` (and in the running variance ``reward_var``).
    :param kd_deadband: drops of at most this many running standard deviations do not move the D term (0: the
        paper's D term).
    """

    lambda_init: float = 1.0
    lambda_max: float = DEFAULT_LAMBDA_MAX
    kp: float = DEFAULT_KP
    kd: float = DEFAULT_KD
    target_reward: float | None = None
    ema_factor: float = DEFAULT_EMA_FACTOR
    kd_deadband: float = DEFAULT_KD_DEADBAND
    lam: float | None = None
    reward_avg: float | None = None
    reward_var: float = 0.0
    n_updates: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.lambda_init <= self.lambda_max:
            raise ValueError(f"need 0 <= lambda_init <= lambda_max, got {self.lambda_init} and {self.lambda_max}")
        if not 0.0 < self.ema_factor <= 1.0:
            raise ValueError(f"ema_factor must be in (0, 1], got {self.ema_factor}")
        if self.kd < 0:
            raise ValueError(f"kd must be >= 0 (the D term only ever raises lambda on a drop), got {self.kd}")
        if self.kd_deadband < 0:
            raise ValueError(f"kd_deadband must be >= 0 (running standard deviations), got {self.kd_deadband}")
        if self.lam is None:
            self.lam = float(self.lambda_init)

    def update(self, reward_current: float) -> float:
        """Feed one measurement (a window mean of episode returns or an evaluation mean); returns the new lambda."""
        if self.target_reward is None:
            raise RuntimeError("PDLambdaController.update needs target_reward (set it or measure the teacher first)")
        if not np.isfinite(reward_current):
            raise ValueError(f"reward measurement must be finite, got {reward_current}")
        reward_current = float(reward_current)
        if self.reward_avg is None:
            self.reward_avg = reward_current
        drop = self.reward_avg - reward_current
        proportional = self.kp * (self.target_reward - self.reward_avg)
        derivative = self.kd * max(0.0, drop - self.kd_deadband * float(np.sqrt(self.reward_var)))
        self.lam = float(np.clip(self.lam + self.lambda_max * (proportional + derivative), 0.0, self.lambda_max))
        self.reward_avg = (1.0 - self.ema_factor) * self.reward_avg + self.ema_factor * reward_current
        self.reward_var = (1.0 - self.ema_factor) * self.reward_var + self.ema_factor * drop**2
        self.n_updates += 1
        return self.lam

    def state_dict(self) -> dict[str, Any]:
        return {**asdict(self), "version": STATE_VERSION}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; a state of another version or with other keys is a ``ValueError``. A version-2
        state (no dead band) continues exactly as saved: ``kd_deadband=0``, the paper's D term."""
        if state.get("version") == 2:
            state = {**state, "version": STATE_VERSION, "kd_deadband": 0.0, "reward_var": 0.0}
        if state.get("version") != STATE_VERSION:
            raise ValueError(
                f"lambda controller state of version {state.get('version', 1)} (gains per env step: "
                f"kp={state.get('kp')}, kd={state.get('kd')}), expected version {STATE_VERSION} (gains per "
                "measurement, relative to lambda_max); the old gains have no per-measurement equivalent. Load it with "
                "custom_objects={'lambda_controller': PDLambdaController(target_reward=..., ...)} to continue with a "
                "new controller"
            )
        expected = {f.name for f in dataclasses.fields(self)} | {"version"}
        if set(state) != expected:
            raise ValueError(
                f"lambda controller state has keys {sorted(set(state) - expected)} it should not and lacks "
                f"{sorted(expected - set(state))}; expected exactly {sorted(expected)}"
            )
        for key, value in state.items():
            if key != "version":
                setattr(self, key, value)

    # Pickling (SB3's save/load, deepcopy) goes through the versioned state dict.
    def __getstate__(self) -> dict[str, Any]:
        return self.state_dict()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.load_state_dict(state)


class LambdaCallback(BaseCallback):
    """Drives ``model.lambda_controller`` (a :class:`PDLambdaController`) during ``learn``.

    ``update="episode"``: one measurement per ``window`` finished training episodes (across all envs), their mean
    return (read from the ``Monitor`` ``"episode"`` info, else summed here).
    ``update="eval"``: one measurement per evaluation: every ``eval_freq`` calls (env steps per env) it runs
    ``evaluate_policy`` on ``eval_env`` when given; otherwise it follows the first ``EvalCallback`` of the run
    (rl-zoo3 adds one), reading its ``last_mean_reward`` right after each of its evaluations (this callback runs
    after the run's callbacks).
    Logs ``train/lambda``, ``train/lambda_reward_avg`` and ``train/lambda_reward_current``. Under an Optuna trial
    (the run's ``EvalCallback`` is rl-zoo3's ``TrialEvalCallback``, which holds the ``trial``) it also stores the
    schedule in the trial's user attributes at the end of training (:data:`TRIAL_LAMBDA_ATTRS`), so that a study can
    rank the schedules by more than the final reward.
    """

    def __init__(
        self,
        update: str = "episode",
        window: int = DEFAULT_LAMBDA_WINDOW,
        eval_env: VecEnv | None = None,
        eval_freq: int = 500,
        n_eval_episodes: int = 10,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if update not in LAMBDA_UPDATES:
            raise ValueError(f"lambda_update must be one of {LAMBDA_UPDATES}, got {update!r}")
        if window < 1:
            raise ValueError(f"lambda_window must be >= 1 episode, got {window}")
        self.update = update
        self.window = window
        self.eval_env = eval_env
        self.eval_freq = eval_freq
        self.n_eval_episodes = n_eval_episodes
        self._eval_callback: EvalCallback | None = None
        self._finished_returns: list[float] = []
        self._episode_returns: np.ndarray | None = None
        self._n_measurements = 0
        self._n_above_target = 0

    def attach_eval_callback(self, callback: BaseCallback) -> None:
        """Remember the first ``EvalCallback`` in ``callback`` (searched through ``CallbackList``s)."""
        found = _find_eval_callback(callback)
        if found is not None and self._eval_callback is None:
            self._eval_callback = found

    def _on_training_start(self) -> None:
        self._episode_returns = np.zeros(self.training_env.num_envs)
        self._finished_returns = []
        self._n_measurements = self._n_above_target = 0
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
                self._apply(float(mean_reward))
        else:
            evaluation = self._eval_callback
            assert evaluation is not None
            # This callback runs after the run's callbacks in the same step: an evaluation happened iff its
            # schedule fired (EvalCallback evaluates when ``n_calls % eval_freq == 0``).
            if evaluation.eval_freq > 0 and evaluation.n_calls > 0 and evaluation.n_calls % evaluation.eval_freq == 0:
                self._apply(float(evaluation.last_mean_reward))
        return True

    def _update_from_episodes(self) -> None:
        assert self._episode_returns is not None
        rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
        self._episode_returns += rewards
        for idx in np.flatnonzero(dones):
            episode = infos[idx].get("episode")
            self._finished_returns.append(float(episode["r"]) if episode else float(self._episode_returns[idx]))
            self._episode_returns[idx] = 0.0
        while len(self._finished_returns) >= self.window:
            self._apply(float(np.mean(self._finished_returns[: self.window])))
            del self._finished_returns[: self.window]

    def _on_training_end(self) -> None:
        trial = getattr(self._eval_callback, "trial", None)
        if trial is None:
            return
        controller = self.controller
        values = (
            controller.lam / controller.lambda_max,
            self._n_measurements,
            self._n_above_target / self._n_measurements if self._n_measurements else 0.0,
        )
        for name, value in zip(TRIAL_LAMBDA_ATTRS, values):
            trial.set_user_attr(name, value)

    def _apply(self, reward: float) -> None:
        self._n_measurements += 1
        self._n_above_target += reward > self.controller.target_reward
        self.controller.update(reward)
        self.logger.record("train/lambda", self.controller.lam)
        self.logger.record("train/lambda_reward_avg", self.controller.reward_avg)
        self.logger.record("train/lambda_reward_current", reward)


def _find_eval_callback(callback: BaseCallback | None) -> EvalCallback | None:
    if isinstance(callback, EvalCallback):
        return callback
    if isinstance(callback, CallbackList):
        for child in callback.callbacks:
            found = _find_eval_callback(child)
            if found is not None:
                return found
    return None
