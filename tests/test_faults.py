"""Fault injection with real processes: honest exit codes, no stale Optuna trials, sweeps that survive crashes.

Every probe kills or interrupts a real process (spawned sweep workers, the sweep's own process, a zoo worker on a
shared SQLite study) and checks what the survivors report. Runs are tiny (the toy env, a few dozen steps); most of
the time is Python start-up in the child processes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import yaml
from toy_env import ToyReachGraspEnv

from sb3_symvd.experiments import get_preset, plan_runs, runs, sweep
from sb3_symvd.experiments.cli import exit_status
from sb3_symvd.experiments.locks import RunLock, RunLocked, holder, is_alive, this_process

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
ENV = {
    **os.environ,
    "OMP_NUM_THREADS": "1",
    "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
}
#: preset overrides of every sweep here (the CLI's --set form)
TINY = {
    "total_timesteps": 40,
    "eval_freq": 20,
    "n_eval_episodes": 1,
    "teacher": {"kind": "planner"},
    "algo_kwargs.n_demo_episodes": 1,
    "algo_kwargs.buffer_size": 200,
    "algo_kwargs.batch_size": 8,
}


class SlowEnv(ToyReachGraspEnv):
    """The toy env, ``delay`` seconds per step: keeps a run in flight long enough to be killed."""

    def __init__(self, delay: float = 0.0, **kwargs):
        super().__init__(**kwargs)
        self.delay = delay

    def step(self, action):
        time.sleep(self.delay)
        return super().step(action)


class SigkillOnceEnv(ToyReachGraspEnv):
    """SIGKILLs the worker process that builds it the first time (the marker file does not exist yet)."""

    def __init__(self, marker: str, **kwargs):
        super().__init__(**kwargs)
        if not os.path.exists(marker):
            Path(marker).touch()
            os.kill(os.getpid(), signal.SIGKILL)


def tiny_specs(tmp_path: Path, task: str, seeds=(0,), **env_kwargs):
    preset = get_preset("cpu").with_overrides({**TINY, "env_kwargs": {"size": 32, "max_steps": 6, **env_kwargs}})
    return plan_runs("distillation", [task], list(seeds), preset, tmp_path, configs=["naive"])


def sweep_command(out: Path, delay: float, seeds: int = 2) -> list[str]:
    settings = {**TINY, "env_kwargs": {"size": 32, "max_steps": 6, "delay": delay}}
    return [
        sys.executable,
        "-m",
        "sb3_symvd.experiments",
        "run",
        "--configs",
        "naive",
        "--tasks",
        "test_faults:SlowEnv",
        "--seeds",
        str(seeds),
        "--workers",
        "2",
        "--retries",
        "0",
        "--out",
        str(out),
        "--set",
        *(f"{k}={json.dumps(v)}" for k, v in settings.items()),
    ]


def wait_for(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def lock_owners(out: Path, n: int) -> list[dict] | None:
    owners = [RunLock(p).owner() for p in sorted(out.rglob("owner.lock"))]
    return owners if len(owners) == n and all(owners) else None


def pid_gone(pid: int) -> bool:
    return not is_alive({**this_process(), "pid": pid, "started": None})


# ------------------------------------------------------------------------------------------------- sweeps (point 5)
def test_a_sigkilled_worker_costs_a_retry_only_for_its_own_run(tmp_path):
    good = tiny_specs(tmp_path, "toy_env:ToyReachGraspEnv", seeds=(0, 1))
    killed = tiny_specs(tmp_path, "test_faults:SigkillOnceEnv", marker=str(tmp_path / "killed_once"))
    report = sweep(killed + good, workers=2, retries=1, log=lambda _: None)
    assert report.ok and sorted(report.completed) == sorted(s.name for s in killed + good)
    assert report.attempts == {killed[0].name: 2, good[0].name: 1, good[1].name: 1}  # no cascade to the others
    assert "died without a result: killed by SIGKILL" in (killed[0].path / "attempt_1.error").read_text()
    assert not list(tmp_path.rglob("owner.lock")), "a lock file was left behind"


def test_ctrl_c_stops_a_real_sweep_cleanly_with_one_line_per_interrupted_run(tmp_path):
    sweep_process = subprocess.Popen(
        sweep_command(tmp_path, delay=0.5), env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    owners = wait_for(lambda: lock_owners(tmp_path, 2), 120, "two runs in flight")
    sweep_process.send_signal(signal.SIGINT)
    output, _ = sweep_process.communicate(timeout=60)
    assert sweep_process.returncode == 130, output
    assert "Traceback" not in output, output
    interrupted = [line for line in output.splitlines() if line.strip().startswith("interrupted ")]
    assert len(interrupted) == 2, output
    assert "0 completed, 0 skipped (already done), 0 failed, 2 interrupted" in output
    assert all(pid_gone(o["pid"]) for o in owners) and not list(tmp_path.rglob("owner.lock"))


def test_workers_die_with_a_killed_sweep_and_a_rerun_takes_their_runs_over(tmp_path):
    sweep_process = subprocess.Popen(sweep_command(tmp_path, delay=0.5), env=ENV, stdout=subprocess.DEVNULL)
    owners = wait_for(lambda: lock_owners(tmp_path, 2), 120, "two runs in flight")
    sweep_process.kill()
    sweep_process.wait(10)
    wait_for(lambda: all(pid_gone(o["pid"]) for o in owners), 10, "the orphaned workers to die")
    assert len(list(tmp_path.rglob("owner.lock"))) == 2  # left by the dead workers: stale, not busy
    assert all(holder(p) is None for p in tmp_path.rglob("owner.lock"))

    rerun = subprocess.run(sweep_command(tmp_path, delay=0.0), env=ENV, capture_output=True, text=True, timeout=240)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert "2 completed" in rerun.stdout
    for done in tmp_path.rglob("done.json"):
        assert len(list((done.parent / "tb").rglob("events.out.tfevents.*"))) == 1  # one writer per run


def test_a_run_written_by_a_live_process_is_skipped_and_a_dead_owner_is_taken_over(tmp_path):
    (spec,) = tiny_specs(tmp_path, "toy_env:ToyReachGraspEnv")
    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        spec.path.mkdir(parents=True)
        record = {**this_process(), "pid": owner.pid}
        record["started"] = None  # the live process itself is enough; the start-time check is for reused pids
        spec.lock_path.write_text(json.dumps(record))
        with pytest.raises(RunLocked, match=f"pid {owner.pid}"):
            RunLock(spec.lock_path).acquire()
        report = sweep([spec], workers=1, log=lambda _: None)
        assert list(report.busy) == [spec.name] and not report.completed and not (spec.path / "progress.csv").exists()
        assert "BUSY" in report.summary()
    finally:
        owner.kill()
        owner.wait()
    report = sweep([spec], workers=1, log=lambda _: None)  # the owner is dead: its lock is taken over
    assert report.completed == [spec.name] and not spec.lock_path.exists()


@pytest.mark.parametrize("backend", ["local", "serial"])
def test_a_run_locked_after_the_sweep_found_it_free_is_busy_not_failed(tmp_path, backend):
    """Two sweeps on one --out folder: the other one takes the run's lock between this sweep's check and its
    worker's start. The run is busy (CLI exit 3), not a failure (exit 1), and is not retried."""
    (spec,) = tiny_specs(tmp_path, "toy_env:ToyReachGraspEnv")
    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])

    def take_lock_once_planned(line: str) -> None:
        if line.startswith("attempt 1"):  # after the sweep's own check found no owner
            spec.path.mkdir(parents=True, exist_ok=True)
            spec.lock_path.write_text(json.dumps({**this_process(), "pid": owner.pid, "started": None}))

    try:
        report = sweep([spec], backend=backend, workers=1, retries=1, log=take_lock_once_planned)
    finally:
        owner.kill()
        owner.wait()
    assert list(report.busy) == [spec.name] and not report.failed and report.attempts[spec.name] == 1
    assert f"pid {owner.pid}" in report.busy[spec.name] and exit_status(report) == 3
    assert not list(spec.path.glob("attempt_*.error"))


def test_a_queued_run_that_another_sweep_finished_meanwhile_is_not_redone(tmp_path):
    """Two sweeps on one --out folder: the second queued the run while it was unfinished, the first then finished
    it; the second's worker must return the stored result instead of wiping and re-running it."""
    (spec,) = tiny_specs(tmp_path, "toy_env:ToyReachGraspEnv")
    spec.path.mkdir(parents=True)
    (spec.path / "spec.json").write_text(json.dumps(spec.to_json(), default=str))
    (spec.path / "progress.csv").write_text("written by the other sweep\n")
    stored = {"name": spec.name, "final_eval_reward": 0.6, "cpu_seconds": 1.0}
    (spec.path / "done.json").write_text(json.dumps(stored))

    report = sweep([spec], workers=1, backend="serial", log=lambda _: None)
    assert report.skipped == [spec.name]  # planned after the other sweep finished: skipped as before
    assert runs.run_one(spec) == stored  # queued before it finished: the worker finds it done under the lock
    assert (spec.path / "progress.csv").read_text() == "written by the other sweep\n"
    assert json.loads((spec.path / "done.json").read_text()) == stored and not spec.lock_path.exists()


# --------------------------------------------------------------------------------------- Optuna (points 2 and 3)
def zoo_config(tmp_path: Path, **overrides) -> Path:
    from test_zoo import ENV_ID, small_config

    path = small_config(tmp_path, **overrides)
    assert ENV_ID in yaml.safe_load(path.read_text())
    return path


def zoo_command(tmp_path: Path, config: Path, *extra: str) -> list[str]:
    from test_zoo import ENV_ID, TRIAL_FLAGS, ZOO_FLAGS

    command = [sys.executable, "-m", "sb3_symvd.zoo", "optimize", "--algo", "symvd_sac", "--env", ENV_ID]
    return [*command, "-conf", str(config), "-f", str(tmp_path / "logs"), *ZOO_FLAGS, *TRIAL_FLAGS, *extra]


def test_a_worker_killed_mid_trial_leaves_no_running_trial_behind(tmp_path):
    storage = f"sqlite:///{tmp_path}/study.db"
    shared = ["--storage", storage, "--study-name", "shared"]
    config = zoo_config(tmp_path)
    # -n 100000: a trial that runs until it is killed
    worker = subprocess.Popen(
        zoo_command(tmp_path, config, *shared, "-n", "100000"), env=ENV, stdout=subprocess.DEVNULL
    )

    def running_trial():
        try:
            trials = optuna.load_study(study_name="shared", storage=storage).get_trials(deepcopy=False)
        except Exception:  # noqa: BLE001 - the study does not exist yet
            return None
        return [t for t in trials if t.state == optuna.trial.TrialState.RUNNING and "worker" in t.user_attrs]

    wait_for(running_trial, 120, "a running trial")
    worker.kill()
    worker.wait(10)

    # --max-total-trials 1: the dead trial must not count, or this worker would run nothing
    survivor = subprocess.run(
        zoo_command(tmp_path, config, *shared, "--max-total-trials", "1", "--seed", "3"),
        env=ENV,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert survivor.returncode == 0, survivor.stdout + survivor.stderr
    assert "Marked 1 trial(s) of dead workers FAIL: [0]" in survivor.stdout
    assert "trials: 1 complete, 0 pruned, 1 failed (1 of them stale: worker died)" in survivor.stdout
    states = [t.state for t in optuna.load_study(study_name="shared", storage=storage).trials]
    assert states == [optuna.trial.TrialState.FAIL, optuna.trial.TrialState.COMPLETE]


def test_failed_jobs_exit_non_zero_and_bad_input_exits_2(tmp_path):
    failing = subprocess.run(
        zoo_command(tmp_path, zoo_config(tmp_path, distill_mask=[1, 0, 0]), "--n-trials", "1"),
        env=ENV,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert failing.returncode == 1, failing.stdout + failing.stderr
    assert "sb3_symvd.zoo: failed: no trial of study" in failing.stderr and "distill mask" in failing.stderr

    bad_range = subprocess.run(
        zoo_command(tmp_path, zoo_config(tmp_path), "--search-space", "lambda_max=0.1,0.5"),
        env=ENV,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert bad_range.returncode == 2 and "Traceback" not in bad_range.stderr
    assert "lambda_max=0.1,0.5" in bad_range.stderr.strip().splitlines()[-1]

    broken_run = sweep_command(tmp_path / "sweep", delay=0.0, seeds=1)
    broken_run[broken_run.index("test_faults:SlowEnv")] = "test_experiments:AlwaysFailsEnv"
    result = subprocess.run(broken_run, env=ENV, capture_output=True, text=True, timeout=240)
    assert result.returncode == 1 and "FAILED distillation/naive" in result.stdout

    teachers = [sys.executable, "-m", "sb3_symvd.teachers"]
    bad_spec = subprocess.run(
        [*teachers, "evaluate", "--env", "symvd/BlockReaching-v0", "--teacher", '{"kind": "oracle"}'],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad_spec.returncode == 2 and "unknown teacher kind 'oracle'" in bad_spec.stderr
    unreachable = subprocess.run(
        [*teachers, "calibrate", "--env", "symvd/BlockReaching-v0", "--env-kwargs", '{"max_episode_steps": 5}']
        + ["--target", "0.99", "--tolerance", "0.001", "--episodes", "1", "--max-iterations", "1"]
        + ["--verify-episodes", "0"],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert unreachable.returncode == 1, unreachable.stdout + unreachable.stderr
    assert "not within 0.001 of the target 0.99" in unreachable.stderr.splitlines()[-1]


# --------------------------------------------------------------------------------------------- soak (point 6/8)
def resident_mb() -> float:
    """This process's resident set size in MB (Linux ``/proc/self/statm``)."""
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="reads the resident set size from /proc")
def test_soak_resident_memory_stays_flat_once_the_buffer_is_full(capsys):
    """20k steps of the CPU preset (block reaching, 64x64, its calibrated teacher) with a 4,000-row buffer, full
    after ~3k student steps: from then on the resident memory may not grow (no leak per step or per episode).
    ``SYMVD_SOAK_STEPS`` shortens it; the curve is printed and, as it grows, appended to ``SYMVD_SOAK_LOG``."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_symvd import SymVDSAC
    from sb3_symvd.experiments import TASKS

    steps = int(os.environ.get("SYMVD_SOAK_STEPS", 20_000))
    log = os.environ.get("SYMVD_SOAK_LOG")
    preset = get_preset("cpu")
    env = make_vec_env(TASKS["block_reaching"], n_envs=1, seed=0, env_kwargs=preset.env_kwargs)
    model = SymVDSAC(
        "EquiCnnPolicy",
        env,
        teacher=preset.teacher_for("block_reaching"),
        policy_kwargs=preset.equi_policy_kwargs,
        seed=0,
        **{**preset.algo_kwargs, "buffer_size": 4_000},
    )

    class Resident(BaseCallback):
        def __init__(self):
            super().__init__()
            self.curve: list[tuple[int, bool, float]] = []

        def _on_step(self) -> bool:
            if self.num_timesteps % 500 == 0:
                self.curve.append((self.num_timesteps, bool(self.model.replay_buffer.full), resident_mb()))
                if log:  # the curve so far, for a run that may be stopped before its end
                    with open(log, "a") as handle:
                        handle.write(f"{self.curve[-1]} {time.strftime('%H:%M:%S')}\n")
            return True

    recorder = Resident()
    model.learn(steps, callback=recorder)
    curve = "\n".join(f"step {s:6d}  buffer full: {full!s:5}  RSS {mb:7.1f} MB" for s, full, mb in recorder.curve)
    with capsys.disabled():
        print("\n" + curve)
    after_full = [mb for _, full, mb in recorder.curve if full]
    assert len(after_full) >= 4, f"the buffer was full for too little of the run:\n{curve}"
    growth = max(after_full[1:]) - after_full[0]  # from the first sample with a full buffer
    assert growth < max(50.0, 0.05 * after_full[0]), f"resident memory grew by {growth:.1f} MB:\n{curve}"


# ------------------------------------------------------------------------------ clear errors, not tracebacks (issue 27)
ENV_ID = "symvd/BlockReaching-v0"


def test_clear_errors_of_the_command_lines_are_one_line(tmp_path):
    def run(*command: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", *command], env=ENV, capture_output=True, text=True, timeout=240)

    closed_port = json.dumps({"kind": "vla_http", "url": "http://127.0.0.1:9", "retries": 0})  # port 9: discard
    cases = [
        (run("sb3_symvd.demo", "--config", "/x.yml", "--out", str(tmp_path / "demo")), 2, "Unknown configuration"),
        (run("sb3_symvd.teachers", "serve", "--planner-env", ENV_ID, "--port", "99999"), 2, "port 0-65535"),
        (
            run("sb3_symvd.teachers", "evaluate", "--env", ENV_ID, "--episodes", "1", "--teacher", closed_port),
            1,
            "failed: VLA server at http://127.0.0.1:9/act failed",
        ),
        (run("sb3_symvd.experiments", "run", "--tasks", "nonexistent", "--out", str(tmp_path / "s")), 2, "nonexistent"),
    ]
    for done, code, message in cases:
        assert done.returncode == code and "Traceback" not in done.stderr, done.stderr
        assert message in done.stderr.strip().splitlines()[-1], done.stderr
    assert not (tmp_path / "demo").exists() and not (tmp_path / "s").exists()


def test_load_names_the_missing_file_and_a_cuda_fallback_is_said_at_verbose_1(tmp_path, capsys):
    from sb3_symvd import SymVDSAC

    with pytest.raises(FileNotFoundError, match=r"SymVDSAC.load: no saved model at .*none\.zip$"):
        SymVDSAC.load(tmp_path / "none.zip")
    if torch_cuda_available():
        pytest.skip("CUDA is available: nothing falls back")
    SymVDSAC("MlpPolicy", ToyReachGraspEnv(), teacher=None, device="cuda", verbose=1, distill="none")
    assert "device='cuda' requested but CUDA is not available: using cpu" in capsys.readouterr().out


def torch_cuda_available() -> bool:
    import torch as th

    return th.cuda.is_available()
