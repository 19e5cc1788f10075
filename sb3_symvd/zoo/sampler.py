"""Optuna search space of the PD lambda controller (K_P, K_D, lambda_max, EMA factor, sign of K_P).

rl-zoo3 calls a sampler as ``sampler(trial, n_actions, n_envs, additional_args) -> hyperparams`` and, to load a
finished trial (``--trial-id``), a converter ``converter(trial.params) -> hyperparams``. :class:`PDSearchSpace`
provides both. The hyperparameter names are SymVDSAC's keyword arguments: ``kp``, ``kd``, ``lambda_max``,
``ema_factor``.

Units (see :mod:`sb3_symvd.symvd_sac.lambda_controller`): ``K_P`` and ``K_D`` are fractions of ``lambda_max`` per
measurement per unit of reward. The default ranges are the ones where the controller meets its behavioural spec
(tests/test_lambda_controller.py checks every corner, paper sign): a student steadily 0.37 above the target halves
lambda within 10 measurements (``K_P >= 0.15``), and a drop from 1 to 0 raises lambda even at the fastest decay
(``K_D >= 0.6 > 0.37 * max K_P``).

Sign convention of K_P (see DESIGN.md §3): ``"paper"`` is the paper's equation,
``lambda += K_P (R_target - R_avg) + ...`` with ``K_P > 0`` (raise the weight while below target);
``"reference"`` is the authors' reference controller, the same equation with ``K_P < 0`` (lower the weight while
below target). Optuna searches ``|K_P|`` on a log scale and the sign as a categorical parameter.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from sb3_symvd.extras import OptionalModule

if TYPE_CHECKING:
    import optuna
else:
    optuna = OptionalModule("optuna", extra="zoo", feature="the zoo's Optuna search space")

#: The sign that each convention gives to K_P.
KP_SIGNS: dict[str, float] = {"paper": 1.0, "reference": -1.0}


@dataclass(frozen=True)
class FloatRange:
    """A non-empty interval ``[low, high]`` searched uniformly, or log-uniformly when ``log`` (then ``low > 0``)."""

    low: float
    high: float
    log: bool = False

    def check(self, name: str) -> None:
        """Raise ``ValueError`` naming ``name`` if the interval is empty or not valid on a log scale."""
        if not self.low < self.high:
            raise ValueError(
                f"empty search range for {name!r}: low={self.low:g} >= high={self.high:g}; expected low < high"
            )
        if self.log and self.low <= 0:
            raise ValueError(f"search range for {name!r} is log-scaled, so low must be > 0 (got low={self.low:g})")


@dataclass(frozen=True)
class PDSearchSpace:
    """Ranges searched for the PD controller (gains per measurement; see the module docstring for the bounds)."""

    kp: FloatRange = FloatRange(0.15, 1.5, log=True)  # |K_P|
    kd: FloatRange = FloatRange(0.6, 6.0, log=True)
    lambda_max: FloatRange = FloatRange(1.0, 3.0)
    ema_factor: FloatRange = FloatRange(0.1, 0.6, log=True)
    kp_signs: tuple[str, ...] = field(default=("paper", "reference"))

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, FloatRange):
                value.check(f.name)
        if not self.kp_signs:
            raise ValueError(f"empty search range for 'kp_sign': expected a non-empty subset of {sorted(KP_SIGNS)}")
        unknown = [s for s in self.kp_signs if s not in KP_SIGNS]
        if unknown:
            raise ValueError(f"unknown kp_sign {unknown}; expected a subset of {sorted(KP_SIGNS)}")

    def __call__(self, trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
        """rl-zoo3 sampler: suggest the controller's parameters for ``trial``, as SymVDSAC keyword arguments."""
        params = {
            "kp_abs": trial.suggest_float("kp_abs", self.kp.low, self.kp.high, log=self.kp.log),
            "kp_sign": trial.suggest_categorical("kp_sign", list(self.kp_signs)),
            "kd": trial.suggest_float("kd", self.kd.low, self.kd.high, log=self.kd.log),
            "lambda_max": trial.suggest_float(
                "lambda_max", self.lambda_max.low, self.lambda_max.high, log=self.lambda_max.log
            ),
            "ema_factor": trial.suggest_float(
                "ema_factor", self.ema_factor.low, self.ema_factor.high, log=self.ema_factor.log
            ),
        }
        return convert_pd_params(params)


def convert_pd_params(params: dict[str, Any]) -> dict[str, Any]:
    """rl-zoo3 converter: Optuna's trial parameters -> SymVDSAC keyword arguments (signed ``kp``)."""
    hyperparams = dict(params)
    hyperparams["kp"] = KP_SIGNS[hyperparams.pop("kp_sign")] * hyperparams.pop("kp_abs")
    return hyperparams


def parse_search_space(items: list[str] | None, kp_sign: str = "both") -> PDSearchSpace:
    """Build a :class:`PDSearchSpace` from ``NAME=LOW,HIGH`` items (e.g. ``kp=0.1,1``) and a sign choice.

    :param items: overrides of the default ranges; names are ``kp`` (|K_P|), ``kd``, ``lambda_max``, ``ema_factor``.
    :param kp_sign: ``"both"``, ``"paper"`` or ``"reference"``.
    """
    defaults = PDSearchSpace()
    ranges: dict[str, FloatRange] = {}
    for item in items or []:
        name, sep, bounds = item.partition("=")
        default = getattr(defaults, name, None)
        if not sep or not isinstance(default, FloatRange):
            names = [f.name for f in dataclasses.fields(defaults) if isinstance(getattr(defaults, f.name), FloatRange)]
            raise ValueError(f"bad --search-space item {item!r}: expected NAME=LOW,HIGH with NAME in {names}")
        try:
            low, high = (float(b) for b in bounds.split(","))
        except ValueError:
            raise ValueError(f"bad --search-space item {item!r}: expected two numbers LOW,HIGH after '='") from None
        ranges[name] = FloatRange(low, high, log=default.log)
    if kp_sign == "both":
        signs = tuple(KP_SIGNS)
    elif kp_sign in KP_SIGNS:
        signs = (kp_sign,)
    else:
        raise ValueError(f"unknown --kp-sign {kp_sign!r}; expected 'both' or one of {sorted(KP_SIGNS)}")
    return PDSearchSpace(**ranges, kp_signs=signs)
