"""Watching a sweep: the cost model and ETA (by hand), the plain log lines of a non-terminal, the rich table, and
the exit status of a sweep that could only skip busy runs."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import pytest
from rich.console import Console
from test_experiments import TOY, tiny_preset

from sb3_symvd.experiments import plan_runs, sweep
from sb3_symvd.experiments.cli import main
from sb3_symvd.experiments.estimate import PRIOR, CostModel, duration_text, estimate_text, measurement_of
from sb3_symvd.experiments.locks import this_process
from sb3_symvd.experiments.monitor import PlainDisplay, RichDisplay, SweepMonitor, latest_evaluation, make_display


def specs_of(tmp_path, configs=("sac", "naive"), seeds=(0, 1), total_timesteps=40):
    return plan_runs(
        "distillation", [TOY], list(seeds), tiny_preset(total_timesteps=total_timesteps), tmp_path, list(configs)
    )


def finish(spec, steps: int, cpu_seconds: float, wall_seconds: float) -> None:
    spec.path.mkdir(parents=True, exist_ok=True)
    summary = {"final_step": steps, "cpu_seconds": cpu_seconds, "total_wall_clock": wall_seconds}
    (spec.path / "done.json").write_text(json.dumps(summary))


def test_cost_model_prices_runs_from_the_closest_finished_ones_and_the_eta_by_hand(tmp_path):
    sac0, naive0, sac1, naive1 = specs_of(tmp_path)  # seed-major: sac/0, naive/0, sac/1, naive/1; 40 steps each
    assert CostModel.from_specs([sac0, naive0]).step_cost("sac", TOY) == PRIOR
    finish(sac0, steps=100, cpu_seconds=20.0, wall_seconds=30.0)  # 0.2 CPU s and 0.3 wall s per step
    model = CostModel.from_specs([sac0, naive0, sac1, naive1])
    assert len(model.measurements) == 1 and measurement_of(naive0) is None
    own = model.step_cost("sac", TOY)
    assert (own.cpu_s, own.wall_s) == pytest.approx((0.2, 0.3)) and "1 finished run(s) of sac on" in own.source
    assert model.step_cost("naive", TOY).source == "measured on 1 finished run(s) of all configurations"
    finish(naive0, steps=10, cpu_seconds=4.0, wall_seconds=5.0)  # 0.4 / 0.5 per step
    model.add(measurement_of(naive0))
    assert model.step_cost("naive", "other_task").source == "measured on 1 finished run(s) of naive"
    assert model.step_cost("naive", TOY).cpu_s == pytest.approx(0.4)
    # CPU: sac1 0.2 * 40 + naive1 0.4 * 40 = 24 s; ETA with naive1 running at step 30 (10 steps left, 0.5 s each)
    # and sac1 queued (40 * 0.3 = 12 s): (12 + 5) / 2 workers = 8.5 s
    assert model.cpu_seconds([sac1, naive1]) == pytest.approx(24.0)
    assert model.eta_seconds([sac1], [(naive1, 30)], workers=2) == pytest.approx(8.5)
    assert model.eta_seconds([], [(naive1, 55)], workers=1) == 0.0  # past its budget: nothing left
    text = estimate_text(model, [sac1, naive1], workers=1)
    assert text.startswith("estimate: 2 run(s), 80 env steps, ~24 s of CPU time, ~32 s wall-clock with 1 worker(s)")
    with pytest.raises(ValueError, match="workers must be >= 1"):
        model.eta_seconds([], [], workers=0)
    assert [duration_text(s) for s in (40, 720, 7500)] == ["40 s", "12 min", "2 h 05 min"]


def test_monitor_counts_running_runs_and_their_latest_evaluation(tmp_path):
    sac0, naive0 = specs_of(tmp_path, seeds=(0,))
    now = [100.0]
    monitor = SweepMonitor(1, CostModel(), lambda: (3, 1, 0), clock=lambda: now[0])
    monitor.set_total(6)
    monitor.queue([sac0, naive0])
    monitor.started(sac0)
    sac0.path.mkdir(parents=True)
    (sac0.path / "progress.csv").write_text(
        "config,task,seed,step,eval_reward\nsac,t,0,0,0.0\nsac,t,0,20,0.5\nsac,t,0,4"
    )
    assert latest_evaluation(sac0).step == 20 and latest_evaluation(naive0) is None  # a half-written row is skipped
    now[0] = 190.0
    assert monitor.running_rows() == [(sac0.name, "20/40", "0.50", "2 min")]
    # ETA with the prior: sac0 has 20 steps left, naive0 is queued (40 steps)
    assert monitor.eta_seconds() == pytest.approx(PRIOR.wall_s * 60)
    assert monitor.status_line().startswith("3/6 done, 1 running, 1 failed, 1 queued; ETA")
    assert f"  running {sac0.name}: step 20/40, eval 0.50, 2 min" in monitor.status_block()

    console = Console(file=io.StringIO(), width=160, force_terminal=False)
    console.print(RichDisplay(monitor, console).renderable())
    table = console.file.getvalue()
    assert "3/6 done" in table and sac0.name in table and "20/40" in table and "0.50" in table
    monitor.finished(sac0, "  done   x: final eval reward 0.500")
    assert not monitor.running and monitor.recent == ["done   x: final eval reward 0.500"]
    assert isinstance(make_display("auto", monitor), PlainDisplay)  # pytest's captured stdout is not a terminal
    with pytest.raises(ValueError, match="Unknown display 'fancy'"):
        make_display("fancy", monitor)


def test_a_non_terminal_sweep_prints_the_estimate_progress_lines_and_heartbeats(tmp_path):
    (spec,) = specs_of(tmp_path, configs=("naive",), seeds=(0,))
    lines: list[str] = []
    report = sweep([spec], backend="serial", log=lines.append, display="plain", heartbeat_s=0.2)
    assert report.completed == [spec.name]
    assert lines[0].startswith("estimate: 1 run(s), 40 env steps")
    assert "prior from results/cpu_reaching_1500" in lines[0]
    done = next(line for line in lines if line.startswith(f"  done   {spec.name}"))
    assert done.endswith("[1/1 done, 0 running, 0 failed, 0 queued; ETA 0 s]")
    heartbeats = [line for line in lines if line.startswith("[sweep] 0/1 done, 1 running")]
    assert heartbeats and any(f"  running {spec.name}: step " in line for line in heartbeats)
    summary = json.loads((spec.path / "done.json").read_text())
    assert 0 < summary["cpu_seconds"] and summary["final_step"] == 40

    lines.clear()  # resumed: the finished run is skipped and prices the estimate
    (other,) = specs_of(tmp_path, configs=("naive",), seeds=(1,))
    cost = CostModel.from_specs([spec]).step_cost("naive", TOY)
    estimate = estimate_text(CostModel.from_specs([spec]), [other], 1)
    assert "measured on 1 finished run(s) of naive" in estimate and cost.cpu_s > 0
    assert sweep([spec], log=lines.append).skipped == [spec.name] and lines == ["estimate: nothing to run"]


def test_a_sweep_that_only_skipped_busy_runs_exits_3_and_says_so(tmp_path, capsys):
    args = ["run", "--experiment", "distillation", "--tasks", TOY, "--seeds", "1", "--configs", "naive"]
    args += ["--backend", "serial", "--out", str(tmp_path), "--display", "plain", "--set", "total_timesteps=20"]
    (spec,) = plan_runs("distillation", [TOY], [0], tiny_preset(total_timesteps=20), tmp_path, ["naive"])
    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        spec.path.mkdir(parents=True)
        spec.lock_path.write_text(json.dumps({**this_process(), "pid": owner.pid, "started": None}))
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr("sb3_symvd.experiments.cli.get_preset", lambda name: tiny_preset(total_timesteps=20))
            assert main(args) == 3
    finally:
        owner.kill()
        owner.wait()
    out = capsys.readouterr().out
    assert "1 busy" in out and "results incomplete: 1 busy run(s)" in out and "0 completed" in out
