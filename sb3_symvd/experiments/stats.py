"""Aggregate statistics of learning curves: standard error over seeds, IQM with stratified bootstrap CIs.

The IQM (interquartile mean: the mean of the middle 50% of scores) and its stratified bootstrap follow Agarwal et al.
(2021, "Deep RL at the edge of the statistical precipice"). They are implemented here in numpy rather than via
``rliable``, whose dependencies (``arch``, ``scipy``, ``seaborn``, ``absl-py``) are more than these few lines need.
"""

from __future__ import annotations

import numpy as np


def standard_error(values: np.ndarray) -> float:
    """Standard error of the mean (ddof = 1); 0 for a single value."""
    values = np.asarray(values, dtype=float)
    return float(np.std(values, ddof=1) / np.sqrt(values.size)) if values.size > 1 else 0.0


def mean_se_text(values: np.ndarray, digits: int = 2) -> str:
    """``"0.40 ± 0.05 (n=3)"``: mean ± standard error over seeds; a single seed has no spread to show:
    ``"0.40 (n=1, no spread)"``; no value: ``"–"``."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return "–"
    if values.size == 1:
        return f"{values.mean():.{digits}f} (n=1, no spread)"
    return f"{values.mean():.{digits}f} ± {standard_error(values):.{digits}f} (n={values.size})"


def iqm(values: np.ndarray, axis: int | None = None) -> float | np.ndarray:
    """Interquartile mean of all ``values``, or along ``axis``: sort, drop ``floor(n / 4)`` scores at each end, average
    the rest (the same cut as ``scipy.stats.trim_mean(values, 0.25)``)."""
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
    scores_per_task: list[np.ndarray],
    statistic=iqm,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """(point estimate, lower, upper) of ``statistic`` (called as ``statistic(scores)`` and
    ``statistic(resamples, axis=1)``) over all runs, resampling runs with replacement *within* each
    task (the strata), so every resample keeps each task's number of runs.

    :param scores_per_task: one 1-D array of run scores (one per seed) per task.
    """
    strata = [np.asarray(s, dtype=float).ravel() for s in scores_per_task]
    if not strata or any(s.size == 0 for s in strata):
        raise ValueError("stratified_bootstrap_ci needs at least one score for every task")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    rng = np.random.default_rng(seed)
    point = statistic(np.concatenate(strata))
    resampled = np.concatenate([s[rng.integers(0, s.size, (n_resamples, s.size))] for s in strata], axis=1)
    values = statistic(resampled, axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(values, [alpha, 1.0 - alpha])
    return point, float(low), float(high)
