"""rl-zoo3's ``ExperimentManager`` with the plugin's checks, paper defaults and study report.

* Before anything is built (no env, no model, no log folder): the env id must have an entry in the YAML, every
  hyperparameter must be a keyword of the algorithm with a value of its type (:mod:`sb3_symvd.common.hyperparams`;
  numeric strings such as YAML 1.1's ``3e-5`` are converted), the teacher spec must resolve, ``--optimize`` needs a
  sampler registered for the algorithm, and the K_P/K_D search ranges must lie within the lambda controller's limits.
* Stale trials: each trial records its worker process; at study start the RUNNING trials of workers on this host
  that are dead are marked FAIL, and RDB (SQLite, ...) studies run Optuna's heartbeat, so any worker's dead trial
  is failed by the next trial that starts. Neither counts as complete or towards ``--max-total-trials``.
* ``--optimize`` without ``--storage`` stores the study in a local SQLite file ``<log-folder>/<algo>/optuna.db``
  (rl-zoo3 alone would keep it in memory), with the study name ``<algo>_<env>`` unless ``--study-name`` is given,
  so that any number of workers can join it; without ``--n-evaluations`` the trials are evaluated (and can be
  pruned) every 500 steps, the paper's evaluation period.
* After the optimisation: the summary counts complete, pruned, failed and stale trials (the command exits
  non-zero when none completed); the best hyperparameters as a ready-to-paste YAML entry and Optuna's plots (PNG,
  matplotlib) in ``<log-folder>/<algo>/<study-name>_*``; rl-zoo3's own plotly figures are not opened.
"""

from __future__ import annotations

import copy
import random
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.callbacks import CheckpointCallback

from sb3_symvd.common.hyperparams import check_hyperparams, coerce
from sb3_symvd.experiments.locks import is_alive, this_process
from sb3_symvd.extras import missing_extra
from sb3_symvd.zoo.errors import ZooConfigError, ZooRunError
from sb3_symvd.zoo.registry import RL_ZOO3_FEATURE
from sb3_symvd.zoo.report import ERROR_ATTR, STALE_ATTR, open_storage, write_study_report
from sb3_symvd.zoo.sampler import PDSearchSpace

try:  # this module extends rl-zoo3's ExperimentManager: it cannot exist without rl-zoo3 (which needs Optuna)
    import optuna
    from optuna.trial import TrialState
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS, get_class_by_name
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
    """Validate a teacher spec (its kind, arguments and saved model file; nothing is built or loaded), so that a bad
    one fails before any env or model."""
    from sb3_symvd.teachers import Teacher, check_teacher_spec

    if spec is None or isinstance(spec, Teacher):
        return
    try:
        check_teacher_spec(spec)
    except (ValueError, TypeError, FileNotFoundError) as error:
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


#: rl-zoo3's own keys, still in the hyperparameters after its preprocessing (action noise is built later).
ZOO_KEYS = {"noise_type": str, "noise_std": float}
#: rl-zoo3's keys read before its preprocessing, with their types.
ZOO_COUNTS = {"n_timesteps": int, "n_envs": int, "frame_stack": int}

#: Heartbeat of RDB studies: a RUNNING trial without a beat for ``grace`` seconds is failed by the next trial.
HEARTBEAT_INTERVAL_S, HEARTBEAT_GRACE_S = 10, 60
#: The trial user attribute naming the worker process that runs it (``locks.this_process``).
WORKER_ATTR = "worker"


def check_zoo_hyperparams(algo_class: type, hyperparams: dict[str, Any], algo: str) -> dict[str, Any]:
    """rl-zoo3's preprocessed hyperparameters checked against ``algo_class``; raises :class:`ZooConfigError`."""
    zoo = {k: coerce(v, ZOO_KEYS[k], k) for k, v in hyperparams.items() if k in ZOO_KEYS}
    model = {k: v for k, v in hyperparams.items() if k not in ZOO_KEYS}
    return {**check_hyperparams(algo_class, model, what=f"algo {algo!r} ({algo_class.__name__})"), **zoo}


def check_search_space(space: PDSearchSpace, hyperparams: dict[str, Any]) -> None:
    """The corners of the ``lambda_max`` / ``ema_factor`` ranges must be valid for the run's lambda controller
    (``0 <= lambda_init <= lambda_max``, ``0 < ema_factor <= 1``); raises :class:`ZooConfigError` before any trial."""
    from sb3_symvd.symvd_sac.lambda_controller import PDLambdaController

    lambda_init = hyperparams.get("lambda_init", 1.0)
    for name in ("lambda_max", "ema_factor"):
        bounds = getattr(space, name)
        for value in (bounds.low, bounds.high):
            limits = {"lambda_init": lambda_init, "lambda_max": hyperparams.get("lambda_max", 1.0), name: value}
            try:
                PDLambdaController(**limits)
            except ValueError as error:
                raise ZooConfigError(
                    f"--search-space {name}={bounds.low:g},{bounds.high:g}: {name}={value:g} is outside the lambda "
                    f"controller's limits ({error}; lambda_init={lambda_init:g})"
                ) from None


def fail_dead_trials(study: optuna.Study) -> list[int]:
    """Mark FAIL the RUNNING trials whose worker (on this host) is dead; returns their numbers."""
    failed = []
    for trial in study.get_trials(deepcopy=False, states=[TrialState.RUNNING]):
        worker = trial.user_attrs.get(WORKER_ATTR)
        if worker is None or is_alive(worker):
            continue
        storage = study._storage  # Optuna has no public API to fail another process's trial
        storage.set_trial_system_attr(trial._trial_id, STALE_ATTR, f"worker pid {worker['pid']} died")
        try:
            storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
        except optuna.exceptions.UpdateFinishedTrialError:
            continue  # another worker failed it first
        failed.append(trial.number)
    return failed


def storage_with_heartbeat(storage: str) -> str | optuna.storages.BaseStorage:
    """:func:`open_storage`, with Optuna's heartbeat for RDB URLs (journal storages have no heartbeat)."""
    opened = open_storage(storage)
    if not isinstance(opened, str):
        return opened
    return optuna.storages.RDBStorage(
        opened,
        heartbeat_interval=HEARTBEAT_INTERVAL_S,
        grace_period=HEARTBEAT_GRACE_S,
        heartbeat_stale_trial_callback=_report_stale_trial,
    )


def _report_stale_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    """Optuna's heartbeat failed ``trial``: its worker stopped beating (killed, or on a lost host)."""
    print(f"Trial {trial.number} failed: its worker sent no heartbeat for {HEARTBEAT_GRACE_S} s (stale)")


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
        for key, kind in ZOO_COUNTS.items():
            if key in hyperparams:
                try:
                    hyperparams[key] = coerce(hyperparams[key], kind, key)
                except ValueError as error:
                    raise ZooConfigError(f"{self.config}: {error}") from None
        for key in TEACHER_KEYS:
            check_teacher(hyperparams.get(key), key)
        if self.optimize_hyperparameters and self.n_evaluations is None:
            n_timesteps = self.n_timesteps if self.n_timesteps > 0 else hyperparams["n_timesteps"]
            self.n_evaluations = max(1, n_timesteps // PAPER_EVAL_FREQ)
            print(f"Evaluating each trial every {PAPER_EVAL_FREQ} steps: {self.n_evaluations} evaluations")
        # a copy: the model constructor later adds keys to the nested dicts (SB3 puts use_sde in policy_kwargs)
        self.base_hyperparams = copy.deepcopy(dict(saved_hyperparams))
        return hyperparams, saved_hyperparams

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):  # type: ignore[override]
        if "policy_kwargs" in hyperparams:
            hyperparams = {**hyperparams, "policy_kwargs": import_policy_classes(hyperparams["policy_kwargs"])}
        processed, *rest = super()._preprocess_hyperparams(hyperparams)
        try:
            processed = check_zoo_hyperparams(ALGOS[self.algo], processed, self.algo)
        except ValueError as error:
            raise ZooConfigError(f"{self.config}, entry {self.env_name.gym_id!r}: {error}") from None
        if self.optimize_hyperparameters and isinstance(HYPERPARAMS_SAMPLER.get(self.algo), PDSearchSpace):
            check_search_space(HYPERPARAMS_SAMPLER[self.algo], processed)
        if self._eval_env_kwargs_args is None:
            # rl-zoo3 2.9.2 keeps the eval envs on the command-line env kwargs, dropping the YAML's env_kwargs
            # (e.g. obs_size); its documented intent is "use env_kwargs if eval_env_kwargs was not specified".
            self.eval_env_kwargs = self.env_kwargs
        return (processed, *rest)

    def create_callbacks(self) -> None:
        super().create_callbacks()
        for callback in self.callbacks:
            if isinstance(callback, CheckpointCallback):
                # rl-zoo3 saves the buffer with the final model only; checkpoints honour --save-replay-buffer too
                callback.save_replay_buffer = self.save_replay_buffer

    def default_storage(self) -> str:
        """The embedded default: a SQLite file in the algorithm's log folder."""
        path = Path(self.log_folder, self.algo, "optuna.db").resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{path}"

    def _load_study(self) -> optuna.Study:
        return optuna.load_study(storage=storage_with_heartbeat(self.storage), study_name=self.study_name)

    def objective(self, trial: optuna.Trial) -> float:
        trial.set_user_attr(WORKER_ATTR, this_process())  # lets the next worker fail this trial if we die
        try:
            return super().objective(trial)
        except optuna.TrialPruned as pruned:
            if pruned.__cause__ is None:
                raise  # the pruner's decision
            error = pruned.__cause__  # rl-zoo3 prunes a trial whose learn raised ValueError/AssertionError: it failed
        except Exception as caught:  # noqa: BLE001 - any error fails the trial, with its cause recorded
            error = caught
        trial.set_user_attr(ERROR_ATTR, f"{type(error).__name__}: {error}"[:500])  # failed, not stale
        raise error

    @contextmanager
    def _heartbeat_study(self) -> Iterator[None]:
        """rl-zoo3 opens its study from the ``--storage`` string, which gives no heartbeat: open it with one (and
        fail the dead workers' trials first) for the duration of its optimisation."""
        create_study = optuna.create_study

        def with_heartbeat(*args: Any, storage: Any = None, **kwargs: Any) -> optuna.Study:
            study = create_study(*args, storage=storage_with_heartbeat(self.storage), **kwargs)
            stale = fail_dead_trials(study)
            if stale:
                print(f"Marked {len(stale)} trial(s) of dead workers FAIL: {stale}")
            return study

        optuna.create_study = with_heartbeat
        try:
            yield
        finally:
            optuna.create_study = create_study

    def hyperparameters_optimization(self) -> None:
        self.storage = self.storage or self.default_storage()
        self.study_name = self.study_name or f"{self.algo}_{self.env_name}"
        print(f"Optuna study {self.study_name!r} in {self.storage}")
        prepare_rdb_storage(self.storage)
        plots = not self.no_optim_plots
        self.no_optim_plots = True  # rl-zoo3 would open plotly figures; matplotlib images are saved below
        stopped: Exception | None = None
        try:
            with self._heartbeat_study():
                super().hyperparameters_optimization()
        except Exception as error:  # noqa: BLE001 - reported below, after the study report is written
            # a failed trial stops the study (Optuna re-raises its error); rl-zoo3 also asks for the best trial,
            # which fails while none is complete (all pruned or failed): the report below says what happened
            stopped = error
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
        reason = f"; the study stopped on: {type(stopped).__name__}: {stopped}" if stopped else ""
        if report.n_complete == 0:
            raise ZooRunError(f"no trial of study {self.study_name!r} completed ({report.counts()}){reason}")
        if stopped is not None:
            raise ZooRunError(f"study {self.study_name!r} stopped early ({report.counts()}){reason}") from stopped
