"""rl-zoo3's ``ExperimentManager`` with the plugin's checks, paper defaults and study report.

* Before anything is built: the env id must have an entry in the YAML, the teacher spec must resolve, and
  ``--optimize`` needs a sampler registered for the algorithm.
* ``--optimize`` without ``--storage`` stores the study in a local SQLite file ``<log-folder>/<algo>/optuna.db``
  (rl-zoo3 alone would keep it in memory), with the study name ``<algo>_<env>`` unless ``--study-name`` is given,
  so that any number of workers can join it; without ``--n-evaluations`` the trials are evaluated (and can be
  pruned) every 500 steps, the paper's evaluation period.
* After the optimisation: the best hyperparameters as a ready-to-paste YAML entry and Optuna's plots (PNG,
  matplotlib) in ``<log-folder>/<algo>/<study-name>_*``; rl-zoo3's own plotly figures are not opened.
"""

from __future__ import annotations

import copy
import random
import time
from pathlib import Path
from typing import Any

import optuna
import yaml
from optuna.trial import TrialState

from sb3_symvd.extras import missing_extra
from sb3_symvd.zoo.errors import ZooConfigError
from sb3_symvd.zoo.registry import RL_ZOO3_FEATURE
from sb3_symvd.zoo.report import open_storage, write_study_report

try:  # this module extends rl-zoo3's ExperimentManager: it cannot exist without rl-zoo3
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import get_class_by_name
except ModuleNotFoundError as error:
    raise missing_extra(error, extra="zoo", feature=RL_ZOO3_FEATURE) from error

#: The paper evaluates every 500 training steps; trials are evaluated (and pruned) at the same period.
PAPER_EVAL_FREQ = 500


def check_env_entry(config: str, env_id: str) -> None:
    """Raise :class:`ZooConfigError` if the YAML file ``config`` has no ``env_id`` entry and no ``default`` one."""
    if not config.endswith((".yml", ".yaml")):
        return  # python configs: rl-zoo3 reports a missing entry itself
    path = Path(config)
    if not path.is_file():
        raise ZooConfigError(f"hyperparameter file {config} not found (expected a YAML file keyed by env id)")
    entries = yaml.safe_load(path.read_text()) or {}
    if env_id not in entries and "default" not in entries:
        known = sorted(map(str, entries))
        raise ZooConfigError(
            f"env id {env_id!r} has no entry in {config}; it has entries for {known}. "
            f"Add an entry '{env_id}:' to that file or pass -conf with a file that has one."
        )


#: Hyperparameters holding a teacher spec: SymVDSAC's ``teacher``, the teacher algorithms' ``demo_teacher``.
TEACHER_KEYS = ("teacher", "demo_teacher")


def check_teacher(spec: Any, key: str = "teacher") -> None:
    """Validate a teacher spec (nothing is built or loaded), so that a bad one fails before any env or model."""
    from sb3_symvd.teachers import Teacher, parse_teacher_spec

    if spec is None or isinstance(spec, Teacher):
        return
    try:
        parse_teacher_spec(spec)
    except (ValueError, TypeError) as error:
        raise ZooConfigError(f"bad teacher spec {key}={spec!r} in the hyperparameters: {error}") from None


def prepare_rdb_storage(storage: str, attempts: int = 5) -> None:
    """Create the tables of an RDB storage, retrying while another worker creates them at the same moment.

    Workers started together on a fresh database race on the schema (SQLite: ``UNIQUE constraint failed:
    alembic_version``); the loser retries and finds the tables there. Journal files (``*.log``) need nothing.
    """
    if storage.endswith(".log"):
        return
    from sqlalchemy.exc import IntegrityError, OperationalError

    for attempt in range(attempts):
        try:
            optuna.storages.RDBStorage(storage)
            return
        except (IntegrityError, OperationalError):
            if attempt == attempts - 1:
                raise
            time.sleep(0.2 * (attempt + 1) + random.random() * 0.3)


#: ``policy_kwargs`` keys whose value is a class; a ``"module.ClassName"`` string there is imported.
CLASS_POLICY_KWARGS = ("features_extractor_class", "activation_fn", "optimizer_class")


def import_policy_classes(policy_kwargs: Any) -> Any:
    """``policy_kwargs`` with ``"module.ClassName"`` strings of :data:`CLASS_POLICY_KWARGS` keys imported.

    rl-zoo3 can only ``eval`` a whole ``policy_kwargs`` string; this lets the YAML keep a plain dict instead.
    """
    if not isinstance(policy_kwargs, dict):
        return policy_kwargs
    resolved = dict(policy_kwargs)
    for key in CLASS_POLICY_KWARGS:
        name = resolved.get(key)
        if isinstance(name, str):
            try:
                resolved[key] = get_class_by_name(name)
            except (ImportError, AttributeError, ValueError) as error:
                raise ZooConfigError(
                    f"policy_kwargs.{key}: cannot import {name!r} ({error}); expected 'package.module.ClassName'"
                ) from None
    return resolved


class ZooExperimentManager(ExperimentManager):
    """``ExperimentManager`` for the plugin's algorithms (see the module docstring for what it adds)."""

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        check_env_entry(self.config, self.env_name.gym_id)
        if self.optimize_hyperparameters and self.algo not in HYPERPARAMS_SAMPLER:
            raise ZooConfigError(
                f"--optimize: rl-zoo3 has no hyperparameter sampler for algo {self.algo!r}; the K_P/K_D sampler is "
                f"registered for the adaptive-lambda configurations, samplers exist for {sorted(HYPERPARAMS_SAMPLER)}"
            )
        hyperparams, saved_hyperparams = super().read_hyperparameters()
        for key in TEACHER_KEYS:
            check_teacher(hyperparams.get(key), key)
        if self.optimize_hyperparameters and self.n_evaluations is None:
            n_timesteps = self.n_timesteps if self.n_timesteps > 0 else int(hyperparams["n_timesteps"])
            self.n_evaluations = max(1, n_timesteps // PAPER_EVAL_FREQ)
            print(f"Evaluating each trial every {PAPER_EVAL_FREQ} steps: {self.n_evaluations} evaluations")
        # a copy: the model constructor later adds keys to the nested dicts (SB3 puts use_sde in policy_kwargs)
        self.base_hyperparams = copy.deepcopy(dict(saved_hyperparams))
        return hyperparams, saved_hyperparams

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):  # type: ignore[override]
        if "policy_kwargs" in hyperparams:
            hyperparams = {**hyperparams, "policy_kwargs": import_policy_classes(hyperparams["policy_kwargs"])}
        processed = super()._preprocess_hyperparams(hyperparams)
        if self._eval_env_kwargs_args is None:
            # rl-zoo3 2.9.2 keeps the eval envs on the command-line env kwargs, dropping the YAML's env_kwargs
            # (e.g. obs_size); its documented intent is "use env_kwargs if eval_env_kwargs was not specified".
            self.eval_env_kwargs = self.env_kwargs
        return processed

    def default_storage(self) -> str:
        """The embedded default: a SQLite file in the algorithm's log folder."""
        path = Path(self.log_folder, self.algo, "optuna.db").resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{path}"

    def _load_study(self) -> optuna.Study:
        return optuna.load_study(storage=open_storage(self.storage), study_name=self.study_name)

    def hyperparameters_optimization(self) -> None:
        self.storage = self.storage or self.default_storage()
        self.study_name = self.study_name or f"{self.algo}_{self.env_name}"
        print(f"Optuna study {self.study_name!r} in {self.storage}")
        prepare_rdb_storage(self.storage)
        plots = not self.no_optim_plots
        self.no_optim_plots = True  # rl-zoo3 would open plotly figures; matplotlib images are saved below
        try:
            super().hyperparameters_optimization()
        except ValueError:
            # rl-zoo3 asks the study for its best trial, which fails while no trial is complete (all pruned)
            if self._load_study().get_trials(states=[TrialState.COMPLETE]):
                raise
        study = self._load_study()
        report = write_study_report(
            study,
            self.env_name.gym_id,
            self.base_hyperparams,
            HYPERPARAMS_CONVERTER.get(self.algo, dict),
            prefix=Path(self.log_folder, self.algo, self.study_name),
            plots=plots,
        )
        print(report.summary())
