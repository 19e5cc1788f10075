"""Long runs survive a stop: a run SIGKILLed after a checkpoint resumes from it, with every evaluation step once."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from test_faults import ENV, TINY, wait_for

from sb3_symvd import SymVDSAC
from sb3_symvd.experiments import get_preset, plan_runs, run_one
from sb3_symvd.experiments.checkpoints import latest_checkpoint, save_checkpoint
from sb3_symvd.experiments.cli import main

#: 2 envs, 120 env steps, an evaluation every 10 and a checkpoint every 30 (each vector step: 2 env steps)
RESUMABLE = {
    **TINY,
    "total_timesteps": 120,
    "n_envs": 2,
    "eval_freq": 10,
    "checkpoint_freq": 30,
    "final_eval": True,
    "n_final_eval_episodes": 2,
}


def resumable_spec(tmp_path: Path, delay: float = 0.0, config: str = "symvd_demo_bc"):
    env_kwargs = {"size": 32, "max_steps": 6, "delay": delay}
    preset = get_preset("cpu").with_overrides({**RESUMABLE, "env_kwargs": env_kwargs})
    return plan_runs("reference", ["test_faults:SlowEnv"], [0], preset, tmp_path, configs=[config])[0]


def _run_in_child(spec) -> subprocess.Popen:
    code = (
        "import pickle, sys; from sb3_symvd.experiments import run_one; "
        "run_one(pickle.loads(bytes.fromhex(sys.argv[1])))"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code, pickle.dumps(spec).hex()], env=ENV, cwd=Path(__file__).parent.parent
    )


def _evaluated_steps(run_dir: Path) -> list[int]:
    return pd.read_csv(run_dir / "progress.csv")["step"].tolist()


def test_a_killed_run_resumes_from_its_checkpoint_without_repeated_or_missing_rows(tmp_path):
    spec = resumable_spec(tmp_path, delay=0.02)
    child = _run_in_child(spec)
    try:
        # kill it once it has evaluated past its first checkpoint: those rows must be dropped and redone
        wait_for(
            lambda: (
                latest_checkpoint(spec.path) is not None
                and (spec.path / "progress.csv").is_file()
                and max(_evaluated_steps(spec.path)) > latest_checkpoint(spec.path).step
            ),
            timeout=240,
            what="an evaluation after the first checkpoint",
        )
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    checkpoint = latest_checkpoint(spec.path)
    assert checkpoint is not None and not (spec.path / "done.json").exists()
    assert checkpoint.step % 30 == 0 and 0 < checkpoint.step < 120
    stopped_after = max(_evaluated_steps(spec.path))
    assert stopped_after > checkpoint.step

    summary = run_one(spec)  # the sweep's rerun: resumes, in this process
    steps = _evaluated_steps(spec.path)
    assert steps == list(range(0, 121, 10))  # every evaluation once: none repeated, none missing
    frame = pd.read_csv(spec.path / "progress.csv")
    assert frame["updates"].is_monotonic_increasing and frame["cpu_seconds"].is_monotonic_increasing
    # one update per vector step of 2 envs, across both processes; a row counts those done before its evaluation
    assert frame["updates"].iloc[-1] == 59
    assert summary["resumed_at"] == [checkpoint.step] and summary["updates"] == 60
    assert summary["final_step"] == 120 and set(summary["final_eval"]) == {"final"}
    assert latest_checkpoint(spec.path) is None  # a finished run keeps only its final model
    model = SymVDSAC.load(spec.path / "model.zip")
    assert model.num_timesteps == 120 and model.demo_bc


def test_a_checkpoint_carries_the_lambda_controller_and_the_counters(tmp_path):
    spec = resumable_spec(tmp_path, config="symvd")
    run_one(spec)
    model = SymVDSAC.load(spec.path / "model.zip")
    model.lambda_controller.update(0.0)  # a state of its own, not the default
    save_checkpoint(model, tmp_path / "copy", {"step": model.num_timesteps})
    restored = SymVDSAC.load(latest_checkpoint(tmp_path / "copy").model_path)
    assert restored.lambda_controller.state_dict() == model.lambda_controller.state_dict()
    assert (restored.num_timesteps, restored._n_updates) == (model.num_timesteps, model._n_updates) == (120, 60)


def test_a_checkpoint_of_other_settings_is_refused_not_mixed(tmp_path):
    spec = resumable_spec(tmp_path, config="symvd")
    run_one(spec)
    (spec.path / "done.json").unlink()
    model = SymVDSAC.load(spec.path / "model.zip")
    save_checkpoint(model, spec.path, {"step": 30})
    other = dataclasses.replace(spec, preset=spec.preset.with_overrides({"n_eval_episodes": 2}))
    with pytest.raises(ValueError, match="checkpoint of a run with other settings"):
        run_one(other)
    assert latest_checkpoint(spec.path) is not None  # nothing the first run made is deleted


def test_checkpoint_freq_must_follow_an_evaluation():
    with pytest.raises(ValueError, match="checkpoint_freq must be a multiple of eval_freq"):
        get_preset("cpu").with_overrides({"eval_freq": 10, "checkpoint_freq": 25})


def test_a_finished_run_folder_is_evaluated_again_by_one_command(tmp_path, capsys):
    spec = resumable_spec(tmp_path, config="symvd")
    run_one(spec)
    assert main(["evaluate", str(spec.path), "--episodes", "3"]) == 0
    result = json.loads((spec.path / "evaluation.json").read_text())
    assert result["n_episodes"] == 3 and 0.0 <= result["mean_reward"] <= 1.0
    assert "mean reward" in capsys.readouterr().out
