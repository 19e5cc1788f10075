"""Results of an Optuna study: the best hyperparameters as a YAML entry for ``zoo_configs/``, and Optuna's plots.

Plots use ``optuna.visualization.matplotlib`` (no plotly needed) and are saved as PNG files. Parameter importances
use fANOVA when scikit-learn is installed and PED-ANOVA (pure numpy) otherwise; the evaluator used is printed and
written into the plot title.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from sb3_symvd.extras import OptionalModule

if TYPE_CHECKING:
    import optuna
else:
    optuna = OptionalModule("optuna", extra="zoo", feature="the zoo's Optuna study report")

from sb3_symvd.common.atomic import atomic_write

#: Trial system attribute set on a trial failed because its worker died (see ``experiment.fail_dead_trials``).
STALE_ATTR = "stale"
#: Trial user attribute holding the error of a trial whose objective raised (``experiment.ZooExperimentManager``).
ERROR_ATTR = "error"
#: Fewer complete trials than this: no importance plot; below :data:`RELIABLE_IMPORTANCE_TRIALS`, a warning.
MIN_IMPORTANCE_TRIALS, RELIABLE_IMPORTANCE_TRIALS = 2, 3


def is_stale(trial: optuna.trial.FrozenTrial) -> bool:
    """A FAIL trial whose worker died: failed by the dead-worker sweep or by Optuna's heartbeat (no error)."""
    failed = trial.state == optuna.trial.TrialState.FAIL
    return failed and (STALE_ATTR in trial.system_attrs or ERROR_ATTR not in trial.user_attrs)


def open_storage(storage: str) -> str | optuna.storages.BaseStorage:
    """An Optuna storage from rl-zoo3's ``--storage`` string: a ``*.log`` journal file, else an RDB URL."""
    if storage.endswith(".log"):
        Path(storage).parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))
    return storage


@dataclass
class StudyReport:
    """What :func:`write_study_report` found and wrote."""

    n_complete: int
    n_pruned: int
    n_failed: int = 0
    n_stale: int = 0
    n_running: int = 0
    best_value: float | None = None
    best_hyperparams: dict[str, Any] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def counts(self) -> str:
        """``"2 complete, 1 pruned, 1 failed (1 of them stale: its worker died)"``."""
        text = f"{self.n_complete} complete, {self.n_pruned} pruned, {self.n_failed} failed"
        if self.n_stale:
            text += f" ({self.n_stale} of them stale: worker died)"
        if self.n_running:
            text += f", {self.n_running} running"
        return text

    def summary(self) -> str:
        lines = [f"trials: {self.counts()}"]
        if self.best_value is not None:
            best = ", ".join(
                f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.best_hyperparams.items()
            )
            lines.append(f"best value {self.best_value:.4g}: {best}")
        lines += [f"{name}: {path}" for name, path in self.files.items()]
        lines += self.notes
        return "\n".join(lines)


def _yaml_ready(value: Any) -> Any:
    """Plain YAML types (``OrderedDict`` -> ``dict``, tuples -> lists) so that ``yaml.safe_dump`` accepts them."""
    if isinstance(value, Mapping):
        return {str(k): _yaml_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_yaml_ready(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def best_config_snippet(env_id: str, base_hyperparams: Mapping[str, Any], best_hyperparams: Mapping[str, Any]) -> str:
    """The YAML entry ``env_id: {...}``: the run's hyperparameters with the tuned ones replaced."""
    entry = _yaml_ready({**base_hyperparams, **best_hyperparams})
    return yaml.safe_dump({env_id: entry}, sort_keys=True, default_flow_style=False)


def _importance_evaluator() -> tuple[optuna.importance.BaseImportanceEvaluator, str]:
    try:
        return optuna.importance.FanovaImportanceEvaluator(), "fANOVA"
    except ImportError:
        return optuna.importance.PedAnovaImportanceEvaluator(), "PED-ANOVA (scikit-learn not installed, no fANOVA)"


def history_axes(study: optuna.Study) -> Any:
    """Optuna's optimisation-history plot (matplotlib axes) with whole-number trial ticks."""
    import matplotlib.ticker
    from optuna.visualization import matplotlib as optuna_plots

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        ax = optuna_plots.plot_optimization_history(study)
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))  # trial numbers are whole
    return ax


def importance_axes(study: optuna.Study, report: StudyReport) -> Any | None:
    """Optuna's parameter-importance plot with one title naming the evaluator (and a warning for few trials), or
    ``None`` with a note in ``report`` when there are too few complete trials or the evaluator fails."""
    from optuna.visualization import matplotlib as optuna_plots

    if report.n_complete < MIN_IMPORTANCE_TRIALS:
        report.notes.append(f"parameter importances: skipped, they need >= {MIN_IMPORTANCE_TRIALS} complete trials")
        return None
    few = report.n_complete < RELIABLE_IMPORTANCE_TRIALS
    if few:
        report.notes.append(
            f"WARNING: parameter importances from {report.n_complete} complete trials are not meaningful "
            f"(run at least {RELIABLE_IMPORTANCE_TRIALS}, better tens)"
        )
    evaluator, evaluator_name = _importance_evaluator()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            ax = optuna_plots.plot_param_importances(study, evaluator=evaluator)
    except (RuntimeError, ValueError) as error:  # e.g. all trials with the same value
        report.notes.append(f"parameter importances: skipped ({evaluator_name}: {error})")
        return None
    ax.set_title("", loc="left")  # Optuna's own title sits on the left, where ours (centred) would overlap it
    title = f"Hyperparameter importances, {evaluator_name}"
    ax.set_title(title + (f"\n(only {report.n_complete} complete trials: not meaningful)" if few else ""))
    report.notes.append(f"importance evaluator: {evaluator_name}")
    return ax


def _save_plots(study: optuna.Study, prefix: Path, report: StudyReport) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for name, suffix, ax in (
        ("optimisation history", "_history.png", history_axes(study)),
        ("parameter importances", "_importances.png", importance_axes(study, report)),
    ):
        if ax is not None:
            path = prefix.with_name(prefix.name + suffix)
            ax.figure.savefig(path, bbox_inches="tight")
            plt.close(ax.figure)
            report.files[name] = path


def write_study_report(
    study: optuna.Study,
    env_id: str,
    base_hyperparams: Mapping[str, Any],
    convert: Callable[[dict[str, Any]], dict[str, Any]],
    prefix: Path,
    plots: bool = True,
) -> StudyReport:
    """Write ``<prefix>_best.yml`` and ``<prefix>_history.png`` / ``<prefix>_importances.png``.

    :param study: the (shared) study, with all workers' trials.
    :param env_id: the env id that keys the YAML entry.
    :param base_hyperparams: the run's unprocessed hyperparameters (the YAML entry with command-line overrides).
    :param convert: Optuna's trial parameters -> hyperparameters (rl-zoo3's converter of the algorithm).
    :param prefix: path prefix of the files written; its folder is created.
    """
    prefix.parent.mkdir(parents=True, exist_ok=True)
    trials = study.get_trials(deepcopy=False)
    report = StudyReport(
        n_complete=sum(t.state == optuna.trial.TrialState.COMPLETE for t in trials),
        n_pruned=sum(t.state == optuna.trial.TrialState.PRUNED for t in trials),
        n_failed=sum(t.state == optuna.trial.TrialState.FAIL for t in trials),
        n_stale=sum(is_stale(t) for t in trials),
        n_running=sum(t.state == optuna.trial.TrialState.RUNNING for t in trials),
    )
    report.notes += [
        f"trial {t.number} failed: {t.user_attrs[ERROR_ATTR]}"
        for t in trials
        if t.state == optuna.trial.TrialState.FAIL and ERROR_ATTR in t.user_attrs
    ]
    if report.n_complete == 0:
        report.notes.append("no complete trial yet: no best hyperparameters to write")
    else:
        best = study.best_trial
        report.best_value = best.value
        report.best_hyperparams = convert(dict(best.params))
        path = prefix.with_name(prefix.name + "_best.yml")
        header = (
            f"# Best of study {study.study_name!r}: trial {best.number}, value {best.value:.6g}, "
            f"trials: {report.counts()}.\n"
            f"# Paste this entry into zoo_configs/<algo>.yml (it replaces the entry of the same env id).\n"
        )
        with atomic_write(path) as file:
            file.write(header + best_config_snippet(env_id, base_hyperparams, report.best_hyperparams))
        report.files["best hyperparameters"] = path
    if plots and trials:
        _save_plots(study, prefix, report)
    return report
