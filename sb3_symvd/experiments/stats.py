"""Small-sample statistics of learning curves: mean ± standard error over seeds, and the IQM with stratified
bootstrap confidence intervals, and the probability of improvement of one configuration over another (Agarwal et
al. 2021, "Deep RL at the edge of the statistical precipice").

The interquartile mean (IQM) sorts the ``n`` scores and averages the middle ones after dropping ``floor(n / 4)`` at
each end (``scipy.stats.trim_mean(scores, 0.25)``, as ``rliable.metrics.aggregate_iqm``). Below
:data:`MIN_RUNS_FOR_IQM` scores that drops nothing: the "IQM" of 3 seeds *is* their mean, and :class:`Aggregate`
reports it under that name. ``rliable`` itself is not used: its release pins ``arch < 8``, and ``arch`` 7 fails to
import with pandas 3 (measured here: ``TypeError: deprecate_kwarg()`` on ``import rliable.library``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

#: The fewest scores from which the IQM trims anything (``floor(n / 4) >= 1``).
MIN_RUNS_FOR_IQM = 4


def standard_error(values: np.ndarray) -> float:
    """Standard error of the mean (ddof = 1); 0 for a single value."""
    values = np.asarray(values, dtype=float)
    return float(np.std(values, ddof=1) / np.sqrt(values.size)) if values.size > 1 else 0.0


def mean_se_text(values: np.ndarray, digits: int = 2, show_n: bool = True) -> str:
    """``"0.40 ± 0.05 (n=3)"``: mean ± standard error over seeds; a single seed has no spread to show:
    ``"0.40 (n=1, no spread)"``; no value: ``"–"``. With ``show_n=False`` (for tables that list the seeds beside
    it): ``"0.40 ± 0.05"`` and ``"0.40"``. Missing values (NaN) are left out."""
    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    if values.size == 0:
        return "–"
    if values.size == 1:
        return f"{values.mean():.{digits}f}" + (" (n=1, no spread)" if show_n else "")
    text = f"{values.mean():.{digits}f} ± {standard_error(values):.{digits}f}"
    return text + (f" (n={values.size})" if show_n else "")


def iqm(values: np.ndarray, axis: int | None = None) -> float | np.ndarray:
    """Interquartile mean of all ``values``, or along ``axis``: sort, drop ``floor(n / 4)`` scores at each end, average
    the rest (the plain mean when ``n < 4``)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        raise ValueError("iqm of an empty set of scores")
    if axis is None:
        return float(iqm(values.ravel(), axis=0))
    ordered = np.sort(values, axis=axis)
    n = ordered.shape[axis]
    cut = n // 4
    return np.take(ordered, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def stratified_bootstrap_ci(
    scores_per_task: Sequence[np.ndarray],
    statistic: Callable[..., float | np.ndarray] = iqm,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(point estimate, lower, upper) of ``statistic`` (called as ``statistic(scores)`` and
    ``statistic(resamples, axis=1)``) over all runs: runs are resampled with replacement *within* each task (the
    strata), so every resample keeps each task's number of runs; the interval is the percentile interval.

    :param scores_per_task: one 1-D array of run scores (one per seed) per task.
    """
    strata = [np.asarray(s, dtype=float).ravel() for s in scores_per_task]
    if not strata or any(s.size == 0 for s in strata):
        raise ValueError("stratified_bootstrap_ci needs at least one score for every task")
    _check_confidence(confidence)
    rng = np.random.default_rng(seed)
    point = statistic(np.concatenate(strata))
    resampled = np.concatenate([s[rng.integers(0, s.size, (n_resamples, s.size))] for s in strata], axis=1)
    low, high = _percentile_interval(np.asarray(statistic(resampled, axis=1)), confidence)
    return float(point), low, high


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")


def _percentile_interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    """The central ``confidence`` percentile interval of bootstrap ``values``."""
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(values, [alpha, 1.0 - alpha])
    return float(low), float(high)


@dataclass(frozen=True)
class Aggregate:
    """The IQM over ``n_runs`` pooled runs with its stratified-bootstrap interval; :attr:`statistic` says whether it
    is an IQM or, below :data:`MIN_RUNS_FOR_IQM` runs, the plain mean."""

    point: float
    low: float
    high: float
    n_runs: int
    confidence: float = 0.95

    @property
    def statistic(self) -> str:
        return "IQM" if self.n_runs >= MIN_RUNS_FOR_IQM else "mean"

    def text(self, digits: int = 2) -> str:
        """``"0.52 [0.31, 0.70] (IQM, 21 runs)"`` or ``"0.77 [0.60, 0.90] (mean: 3 runs < 4, nothing to trim)"``."""
        estimate = f"{self.point:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"
        if self.statistic == "IQM":
            return f"{estimate} (IQM, {self.n_runs} runs)"
        return f"{estimate} (mean: {self.n_runs} runs < {MIN_RUNS_FOR_IQM}, nothing to trim)"


def aggregate(scores_per_task: Sequence[np.ndarray], n_resamples: int = 2000, confidence: float = 0.95) -> Aggregate:
    """IQM of the pooled runs of every task, with its ``confidence`` stratified-bootstrap interval (strata = tasks)."""
    point, low, high = stratified_bootstrap_ci(scores_per_task, n_resamples=n_resamples, confidence=confidence)
    n_runs = sum(np.asarray(s).size for s in scores_per_task)
    return Aggregate(point, low, high, n_runs, confidence)


def probability_of_improvement(
    x_per_task: Sequence[np.ndarray],
    y_per_task: Sequence[np.ndarray],
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(point, lower, upper) of P(X > Y): per task, the chance that a run of X scores above a run of Y, ties counting
    one half (the Mann-Whitney U statistic over ``n * m`` pairs), averaged over tasks, as
    ``rliable.metrics.probability_of_improvement``. The interval resamples the runs of X and of Y independently
    within each task (percentile interval). 0.5 is no difference; with 3 runs a side the interval is wide.

    :param x_per_task: per task, a 1-D array of X's run scores; ``y_per_task`` the same tasks' scores of Y.
    """
    xs = [np.asarray(x, dtype=float).ravel() for x in x_per_task]
    ys = [np.asarray(y, dtype=float).ravel() for y in y_per_task]
    if not xs or len(xs) != len(ys) or any(a.size == 0 for a in xs + ys):
        raise ValueError(
            f"probability_of_improvement needs scores of both sides for the same tasks, got {len(xs)} and {len(ys)} "
            "task(s), each with at least one score"
        )
    _check_confidence(confidence)

    def pairwise(x: np.ndarray, y: np.ndarray) -> np.ndarray:  # x: (..., n), y: (..., m) -> (...)
        difference = x[..., :, None] - y[..., None, :]
        return (np.sign(difference) * 0.5 + 0.5).mean(axis=(-2, -1))

    point = float(np.mean([pairwise(x, y) for x, y in zip(xs, ys)]))
    rng = np.random.default_rng(seed)
    resampled = np.mean(
        [
            pairwise(
                x[rng.integers(0, x.size, (n_resamples, x.size))], y[rng.integers(0, y.size, (n_resamples, y.size))]
            )
            for x, y in zip(xs, ys)
        ],
        axis=0,
    )
    return (point, *_percentile_interval(resampled, confidence))
