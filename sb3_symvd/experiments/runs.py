"""One training run of the paper's protocol: build env, teacher and student, train, evaluate every ``eval_freq`` steps.

A run owns one directory::

    <run_dir>/spec.json       what was run (configuration, task, seed, preset)
    <run_dir>/progress.csv    one row per evaluation, appended and flushed as training goes
    <run_dir>/tb/             TensorBoard logs of SB3's logger (train/*, eval/mean_reward, train/lambda)
    <run_dir>/checkpoint/     with ``preset.checkpoint_freq``: the latest resumable checkpoint (``checkpoints``); a
                              rerun of an unfinished run resumes from it instead of starting again
    <run_dir>/model.zip       the final student (``SymVDSAC.load``; ``python -m sb3_symvd.experiments evaluate``)
    <run_dir>/done.json       written last: the run finished (its presence is what makes a sweep skip the run)
    <run_dir>/owner.lock      while the run is written: the owning process (``locks.RunLock``); a rerun skips the
                              run while that process lives and takes the folder over once it is dead
    <run_dir>/attempt_<k>.error   the traceback of each failed attempt (written by the sweep)
"""

from __future__ import annotations

import csv
import dataclasses
import importlib
import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from sb3_symvd.experiments.checkpoints import (
    Checkpoint,
    latest_checkpoint,
    remove_checkpoints,
    restore_rng_state,
    save_checkpoint,
)
from sb3_symvd.experiments.configs import TASKS, Preset, get_configuration
from sb3_symvd.experiments.locks import RunLock, holder

#: Columns of ``progress.csv`` and of the sweep's tidy CSV (one row per evaluation of one run): ``step`` counts env
#: steps (all envs), ``updates`` gradient updates, ``wall_clock`` training seconds (evaluations excluded),
#: ``cpu_seconds`` the run process's CPU time (evaluations and demonstrations included). Runs recorded before
#: ``updates`` and ``cpu_seconds`` existed read them as NaN.
PROGRESS_COLUMNS = ("config", "task", "seed", "step", "eval_reward", "lambda", "wall_clock", "updates", "cpu_seconds")


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs; picklable, so it travels to worker processes (or Ray tasks) unchanged.

    :param train_env_kwargs: extra env kwargs for training and the learning-curve evaluations (e.g. a restricted
        initial configuration for the generalisation test).
    :param final_eval_env_kwargs: after training, evaluate ``n_final_eval_episodes`` on each named split with these
        extra env kwargs (e.g. ``{"seen": {...}, "rotated": {...}}``), every split on the same episode seeds
        (paired); empty means no final evaluation.
    """

    experiment: str
    config: str
    task: str
    seed: int
    run_dir: str
    preset: Preset
    train_env_kwargs: dict[str, Any] = field(default_factory=dict)
    final_eval_env_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.experiment}/{self.config}/{self.task}/seed_{self.seed}"

    @property
    def path(self) -> Path:
        return Path(self.run_dir)

    def matches_stored(self) -> bool:
        """Whether the folder's ``spec.json`` records this run (:func:`_identity`); ``False`` without one."""
        stored_path = self.path / "spec.json"
        stored = json.loads(stored_path.read_text()) if stored_path.is_file() else {}
        return _identity(stored) == _identity(json.loads(json.dumps(self.to_json(), default=str)))

    def is_done(self) -> bool:
        """Whether this run has finished; raises if its folder holds a finished run with other settings."""
        if not (self.path / "done.json").is_file():
            return False
        if not self.matches_stored():
            raise ValueError(
                f"{self.path} holds a finished run with other settings than {self.name} asks for (see its spec.json): "
                "use another --out folder, or delete that run to redo it"
            )
        return True

    @property
    def lock_path(self) -> Path:
        return self.path / "owner.lock"

    def owner(self) -> dict[str, Any] | None:
        """The live process writing this run now (``locks.this_process`` record), or ``None``."""
        return holder(self.lock_path)

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _preset_defaults() -> dict[str, Any]:
    """The JSON form of each :class:`Preset` field's default."""
    defaults = {}
    for f in dataclasses.fields(Preset):
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
    return json.loads(json.dumps(defaults, default=str))


_NO_DEFAULT = object()


def _identity(spec_json: dict[str, Any]) -> dict[str, Any]:
    """What makes two runs the same run: everything but the experiment that asked for it and where it lives. Preset
    settings at their default are left out, so a run finished before a new preset field existed still matches. Of
    the preset's teachers only the run's own counts (``teacher_for`` its task): a teacher given to another task does
    not make it another run."""
    identity = {k: v for k, v in spec_json.items() if k not in ("experiment", "run_dir")}
    defaults = _preset_defaults()
    preset = dict(identity.get("preset", {}))
    teachers = preset.pop("teachers", {})
    preset["teacher"] = teachers.get(identity.get("task"), preset.get("teacher", defaults["teacher"]))
    identity["preset"] = {k: v for k, v in preset.items() if v != defaults.get(k, _NO_DEFAULT)}
    return identity


def env_id_for(task: str) -> str:
    """The Gymnasium id of ``task``: a name of :data:`TASKS`, a registered id, a ``module:RegisteredId`` or a
    ``module:EnvClass`` entry point (registered here as ``module.EnvClass-v0``, also inside worker processes)."""
    if task in TASKS:
        importlib.import_module("sb3_symvd.envs")  # registers the symvd/ namespace
        return TASKS[task]
    if task in gym.registry:
        return task
    module_name, sep, attr = task.partition(":")
    if sep:
        module = importlib.import_module(module_name)
        if attr in gym.registry:
            return attr
        if isinstance(getattr(module, attr, None), type):
            env_id = f"{module_name}.{attr}-v0"
            if env_id not in gym.registry:
                gym.register(env_id, entry_point=task)
            return env_id
    raise ValueError(
        f"Unknown task {task!r}; expected one of {sorted(TASKS)}, a registered Gymnasium id, or 'module:EnvClass'"
    )


def make_env(spec: RunSpec, n_envs: int, seed: int, extra_kwargs: dict[str, Any] | None = None) -> VecEnv:
    """A ``DummyVecEnv`` of ``n_envs`` Monitor-wrapped copies of the run's task."""
    env_kwargs = {**spec.preset.env_kwargs, **spec.train_env_kwargs, **(extra_kwargs or {})}
    return make_vec_env(env_id_for(spec.task), n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)


def build_model(spec: RunSpec, env: VecEnv):
    """The ``SymVDSAC`` student of the run's configuration (SAC = ``distill="none"``, still pre-filled with the
    teacher's demonstrations, as every configuration of the paper)."""
    from sb3_symvd import SymVDSAC

    configuration = get_configuration(spec.config)
    preset = spec.preset
    policy_kwargs = preset.equi_policy_kwargs if configuration.equivariant else preset.cnn_policy_kwargs
    return SymVDSAC(
        configuration.policy,
        env,
        teacher=spec.preset.teacher_for(spec.task),
        distill=configuration.distill,
        lambda_schedule=configuration.lambda_schedule,
        # the preset counts env steps, the controller callback calls (env steps per env), as SB3's EvalCallback;
        # used only with algo_kwargs lambda_update="eval" (the configurations update per episode window)
        lambda_eval_freq=max(1, preset.eval_freq // preset.n_envs),
        policy_kwargs=dict(policy_kwargs),
        seed=spec.seed,
        tensorboard_log=str(spec.path / "tb"),
        verbose=0,
        **{**preset.algo_kwargs, **configuration.algo_kwargs},
    )


def resume_model(spec: RunSpec, env: VecEnv, checkpoint: Checkpoint):
    """The run's student as ``checkpoint`` saved it (weights, optimisers, lambda controller, ``num_timesteps``,
    replay buffer), on ``env``; the global RNG states as they were at the checkpoint."""
    from sb3_symvd import SymVDSAC

    model = SymVDSAC.load(checkpoint.model_path, env=env, tensorboard_log=str(spec.path / "tb"))
    model.load_replay_buffer(checkpoint.buffer_path)
    restore_rng_state(checkpoint.state["rng"])  # last: SB3's load reseeds the global generators
    return model


def current_lambda(model: Any) -> float:
    """The distillation weight the student uses now (NaN for a student without distillation)."""
    if getattr(model, "distill", "none") == "none":
        return math.nan
    return float(model.lambda_)


class ProgressRecorder(BaseCallback):
    """Evaluates the student every ``eval_freq`` env steps (and at the start and the end) and appends a row to
    ``progress.csv``; logs ``eval/mean_reward`` to SB3's logger (hence TensorBoard). With the preset's
    ``checkpoint_freq``, a checkpoint follows the evaluation (and the gradient update) at each multiple of it, but
    the last step's. ``updates`` in a row counts the updates done when the step was evaluated.

    ``resume``: the checkpoint the run goes on from; the rows after its step (evaluated before a kill, after the
    checkpoint) are dropped, so that every evaluation step appears once. ``wall_clock`` (training seconds,
    evaluations excluded) and ``cpu_seconds`` go on from the checkpoint's.
    """

    def __init__(
        self,
        spec: RunSpec,
        eval_env: VecEnv,
        csv_path: Path,
        resume: Checkpoint | None = None,
        origin: tuple[float, float] | None = None,
    ):
        """:param origin: ``(time.perf_counter(), time.process_time())`` when this attempt at the run started (the
        run's clocks: ``total_wall_clock`` and ``cpu_seconds``); default: now."""
        super().__init__()
        self.spec = spec
        self.eval_env = eval_env
        self.csv_path = csv_path
        self.resume = resume
        self.last_eval_step = -1
        self.last_checkpoint_step = 0
        self.rows: list[dict[str, Any]] = []
        self._origin = origin or (time.perf_counter(), time.process_time())
        self._start = 0.0
        self._excluded_seconds = 0.0  # evaluations and checkpoints
        before = {} if resume is None else resume.state
        self._before = {key: float(before.get(key, 0.0)) for key in ("wall_clock", "total_wall_clock", "cpu_seconds")}
        self.resumed_at = [*before.get("resumed_at", []), *([] if resume is None else [resume.step])]

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()
        if self.resume is None:
            with self.csv_path.open("w", newline="") as handle:
                csv.writer(handle).writerow(PROGRESS_COLUMNS)
            self._evaluate()
            return
        step = self.resume.step
        with self.csv_path.open(newline="") as handle:
            self.rows = [row for row in csv.DictReader(handle) if int(row["step"]) <= step]
        with self.csv_path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, PROGRESS_COLUMNS, restval="")
            writer.writeheader()
            writer.writerows(self.rows)
        self.last_eval_step = self.last_checkpoint_step = step

    def _on_step(self) -> bool:
        if self.num_timesteps // self.spec.preset.eval_freq > self.last_eval_step // self.spec.preset.eval_freq:
            self._evaluate()
        return True

    def _on_rollout_start(self) -> None:
        # here, not right after the evaluation: the gradient update of the evaluated step has run, so a resumed
        # run does exactly the updates of an uninterrupted one
        self._maybe_checkpoint()

    def _on_training_end(self) -> None:
        if self.last_eval_step != self.num_timesteps:
            self._evaluate()

    @property
    def wall_clock(self) -> float:
        """Training seconds of the whole run so far (all attempts), evaluations and checkpoints excluded."""
        return self._before["wall_clock"] + time.perf_counter() - self._start - self._excluded_seconds

    @property
    def total_wall_clock(self) -> float:
        """Seconds of the whole run so far (all attempts), everything included."""
        return self._before["total_wall_clock"] + time.perf_counter() - self._origin[0]

    @property
    def cpu_seconds(self) -> float:
        """CPU seconds of the run's processes so far (all attempts)."""
        return self._before["cpu_seconds"] + time.process_time() - self._origin[1]

    def _evaluate(self) -> None:
        started = time.perf_counter()
        mean_reward, _ = evaluate_policy(
            self.model, self.eval_env, n_eval_episodes=self.spec.preset.n_eval_episodes, deterministic=True
        )
        self._excluded_seconds += time.perf_counter() - started
        row = {
            "config": self.spec.config,
            "task": self.spec.task,
            "seed": self.spec.seed,
            "step": self.num_timesteps,
            "eval_reward": float(mean_reward),
            "lambda": current_lambda(self.model),
            "wall_clock": round(self.wall_clock, 3),
            "updates": int(self.model._n_updates),
            "cpu_seconds": round(self.cpu_seconds, 3),
        }
        self.rows.append(row)
        with self.csv_path.open("a", newline="") as handle:
            csv.DictWriter(handle, PROGRESS_COLUMNS).writerow(row)
        self.last_eval_step = self.num_timesteps
        self.logger.record("eval/mean_reward", row["eval_reward"])
        self.logger.dump(self.num_timesteps)

    def _maybe_checkpoint(self) -> None:
        every, step = self.spec.preset.checkpoint_freq, self.num_timesteps
        due = every and step == self.last_eval_step and step // every > self.last_checkpoint_step // every
        if not due or step >= self.spec.preset.total_timesteps:
            return
        started = time.perf_counter()
        state = {
            "step": step,
            "wall_clock": self.wall_clock,
            "total_wall_clock": self.total_wall_clock,
            "cpu_seconds": self.cpu_seconds,
            "resumed_at": self.resumed_at,
        }
        save_checkpoint(self.model, self.spec.path, state)
        self.last_checkpoint_step = step
        self._excluded_seconds += time.perf_counter() - started


def teacher_reward_of(model: Any) -> float:
    """The teacher's average reward as the student measured it while pre-filling its buffer (NaN if none)."""
    value = getattr(model, "teacher_reward", None)
    return math.nan if value is None else float(value)


#: Seed of the first final-evaluation episode, after the run's own seed (training envs: ``seed``, periodic
#: evaluations: ``seed + 10_000``).
FINAL_EVAL_SEED_OFFSET = 20_000


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Train and evaluate one run; returns (and writes to ``done.json``) its summary. Raises on any failure, and
    :class:`~sb3_symvd.experiments.locks.RunLocked` when another live process is writing the run.

    A run that another process finished after this one's sweep queued it is not redone: its stored summary is
    returned. Without this check, two sweeps sharing an ``--out`` folder re-ran (and, starting from scratch, deleted)
    each other's finished runs whenever one queued a run that the other then finished."""
    with RunLock(spec.lock_path):
        if spec.is_done():
            return json.loads((spec.path / "done.json").read_text())
        return _run_locked(spec)


#: Seed offsets of the training envs and the evaluation env of a resumed run, plus the checkpoint's step: fresh
#: scenes, not the run's first ones again (a resumed run is the same run statistically, not bit for bit).
RESUME_TRAIN_SEED_OFFSET = 1_000_000
RESUME_EVAL_SEED_OFFSET = 2_000_000


def _run_locked(spec: RunSpec) -> dict[str, Any]:
    import torch as th

    th.set_num_threads(1)
    run_dir = spec.path
    resume = latest_checkpoint(run_dir) if spec.preset.checkpoint_freq else None
    if resume is not None and not spec.matches_stored():
        # a checkpoint is resumed only by the run that wrote it: other settings would silently mix two runs
        raise ValueError(
            f"{spec.path} holds a checkpoint of a run with other settings than {spec.name} asks for (see its "
            "spec.json): use another --out folder, or delete that run folder to start it again"
        )
    if resume is None:
        for stale in ("progress.csv", "done.json", "tb", "model.zip"):
            target = run_dir / stale
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
        remove_checkpoints(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "spec.json").write_text(json.dumps(spec.to_json(), indent=2, default=str))

    started, cpu_started = time.perf_counter(), time.process_time()
    train_seed, eval_seed = spec.seed, spec.seed + 10_000
    if resume is not None:
        train_seed += RESUME_TRAIN_SEED_OFFSET + resume.step
        eval_seed += RESUME_EVAL_SEED_OFFSET + resume.step
    env = make_env(spec, spec.preset.n_envs, train_seed)
    eval_env = make_env(spec, 1, eval_seed)
    try:
        model = build_model(spec, env) if resume is None else resume_model(spec, env, resume)
        recorder = ProgressRecorder(spec, eval_env, run_dir / "progress.csv", resume, (started, cpu_started))
        model.learn(
            spec.preset.total_timesteps - model.num_timesteps,
            callback=recorder,
            tb_log_name=spec.config,
            reset_num_timesteps=resume is None,
        )
        model.save(run_dir / "model.zip")  # atomic (AtomicSaveMixin): a failed save leaves the previous file whole
        # one episode-seed schedule for every split: with init_rotation, episode j of a turned split is episode j
        # of "seen" turned (tests/test_envs.py), so the splits compare the same scenes, paired
        splits = dict(spec.final_eval_env_kwargs) or ({"final": {}} if spec.preset.final_eval else {})
        final = {
            split: _mean_reward(model, spec, kwargs, spec.seed + FINAL_EVAL_SEED_OFFSET)
            for split, kwargs in splits.items()
        }
    finally:
        env.close()
        eval_env.close()
    summary = {
        "name": spec.name,
        "teacher_reward": teacher_reward_of(model),
        "final_eval_reward": float(recorder.rows[-1]["eval_reward"]),
        "final_step": int(recorder.rows[-1]["step"]),
        "updates": int(model._n_updates),
        "train_wall_clock": float(recorder.rows[-1]["wall_clock"]),
        "total_wall_clock": round(recorder.total_wall_clock, 3),
        "cpu_seconds": round(recorder.cpu_seconds, 3),  # the run's process(es): what the ETA prices
        "final_eval": final,
        "resumed_at": recorder.resumed_at,
    }
    if getattr(model, "demo_episodes_stored", None) is not None:
        summary["demo_episodes_stored"] = model.demo_episodes_stored
    (run_dir / "done.json").write_text(json.dumps(summary, indent=2))
    remove_checkpoints(run_dir)
    return summary


def load_spec(run_dir: str | Path) -> RunSpec:
    """The :class:`RunSpec` a run folder's ``spec.json`` records."""
    stored = json.loads((Path(run_dir) / "spec.json").read_text())
    return RunSpec(**{**stored, "preset": Preset(**stored["preset"]), "run_dir": str(run_dir)})


def evaluate_run(run_dir: str | Path, n_episodes: int, seed: int | None = None) -> dict[str, Any]:
    """Evaluate a finished run's ``model.zip`` again on its task (training distribution, deterministic actions)
    over ``n_episodes`` episodes seeded from ``seed`` (default: the run's final-evaluation seed); writes and returns
    ``evaluation.json``."""
    from sb3_symvd import SymVDSAC

    spec = load_spec(run_dir)
    model_path = spec.path / "model.zip"
    if not model_path.is_file():
        raise ValueError(f"{spec.path} has no model.zip: the run has not finished (or finished before runs saved one)")
    seed = spec.seed + FINAL_EVAL_SEED_OFFSET if seed is None else seed
    env = make_env(spec, 1, seed)
    try:
        model = SymVDSAC.load(model_path, env=env)
        rewards, lengths = evaluate_policy(
            model, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True
        )
    finally:
        env.close()
    result = {
        "name": spec.name,
        "n_episodes": n_episodes,
        "seed": seed,
        "mean_reward": float(np.mean(rewards)),
        "std_reward": float(np.std(rewards)),
        "mean_length": float(np.mean(lengths)),
    }
    (spec.path / "evaluation.json").write_text(json.dumps(result, indent=2))
    return result


def _mean_reward(model: Any, spec: RunSpec, env_kwargs: dict[str, Any], seed: int) -> float:
    env = make_env(spec, 1, seed, env_kwargs)
    try:
        rewards, _ = evaluate_policy(
            model,
            env,
            n_eval_episodes=spec.preset.n_final_eval_episodes,
            deterministic=True,
            return_episode_rewards=True,
        )
    finally:
        env.close()
    return float(np.mean(rewards))
