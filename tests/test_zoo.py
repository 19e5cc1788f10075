"""rl-zoo3 integration: real rl-zoo3 train/enjoy/--optimize, real Optuna storages, on the smallest real task.

Runs are shrunk (tiny image and network, a few hundred steps, 2 demonstration episodes) by writing a copy of the
shipped ``zoo_configs/cpu/symvd_sac.yml`` entry with smaller values, so the shipped YAML is what gets exercised.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS
from stable_baselines3 import SAC
from toy_env import ToyReachGraspEnv

import sb3_symvd.envs  # noqa: F401  (registers the symvd/ ids)
from sb3_symvd import SymVDSAC
from sb3_symvd.drqfd import DrQfD
from sb3_symvd.experiments.configs import TASKS
from sb3_symvd.td3bc import TD3BC
from sb3_symvd.teachers import parse_teacher_spec
from sb3_symvd.teachers import policy as policy_module
from sb3_symvd.zoo import PDSearchSpace, ZooConfigError, parse_search_space, register
from sb3_symvd.zoo.cli import main
from sb3_symvd.zoo.errors import ZooRunError
from sb3_symvd.zoo.experiment import check_zoo_hyperparams
from sb3_symvd.zoo.make_configs import main as make_configs_main
from sb3_symvd.zoo.registry import ZOO_ALGO_CONFIGURATIONS
from sb3_symvd.zoo.report import ERROR_ATTR, open_storage, write_study_report
from sb3_symvd.zoo.sampler import FloatRange, convert_pd_params

REPO = Path(__file__).resolve().parents[1]
ENV_ID = "symvd/BlockReaching-v0"
#: The shrunk settings of every run here (smallest image the equivariant encoder is exact on, 4 regular fields).
SMALL = {
    "n_timesteps": 200,
    "n_envs": 1,
    "n_demo_episodes": 2,
    "buffer_size": 2000,
    "batch_size": 16,
    "env_kwargs": {"obs_size": 32, "max_episode_steps": 10},
    "policy_kwargs": {"n_hidden": 4, "encoder": "reference"},
}
ZOO_FLAGS = ["--seed", "0", "--verbose", "0", "--eval-freq", "100", "--eval-episodes", "1", "--num-threads", "1"]
#: Optimisation trials: 100 steps each, evaluated (and prunable) twice.
TRIAL_FLAGS = ["-n", "100", "--n-evaluations", "2"]


def small_config(tmp_path: Path, algo: str = "symvd_sac", **overrides) -> Path:
    """A copy of the shipped CPU entry of ``algo`` for ENV_ID with :data:`SMALL` and ``overrides`` applied."""
    entry = yaml.safe_load((REPO / "zoo_configs" / "cpu" / f"{algo}.yml").read_text())[ENV_ID]
    entry.update(SMALL, **overrides)
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({ENV_ID: entry}))
    return path


def run_dirs(log_folder: Path, algo: str) -> list[Path]:
    return sorted((log_folder / algo).glob(f"{ENV_ID.replace('/', '-')}_*"))


# ------------------------------------------------------------------------------------------- configs and registry
def test_zoo_configs_are_generated_from_the_experiment_presets():
    assert make_configs_main(["--check"]) == 0, "zoo_configs/ is stale: run python -m sb3_symvd.zoo.make_configs"


@pytest.mark.parametrize("preset_folder", [".", "cpu"])
@pytest.mark.parametrize("algo", sorted(ZOO_ALGO_CONFIGURATIONS))
def test_every_config_covers_every_task_with_valid_keys(algo, preset_folder):
    register()
    entries = yaml.safe_load((REPO / "zoo_configs" / preset_folder / f"{algo}.yml").read_text())
    assert sorted(entries) == sorted(TASKS.values())
    algo_class = ALGOS[algo]
    assert algo_class is (SAC if algo == "sac" else SymVDSAC)
    zoo_keys = {"n_timesteps", "n_envs", "env_kwargs", "policy_kwargs"}  # consumed by rl-zoo3 itself
    for entry in entries.values():
        # names and types, as every run checks them; the shipped values need no conversion
        model_kwargs = {k: v for k, v in entry.items() if k not in zoo_keys}
        assert check_zoo_hyperparams(algo_class, model_kwargs, algo) == model_kwargs
        if "teacher" in entry:
            parse_teacher_spec(entry["teacher"])
    values = next(iter(entries.values()))
    if algo != "sac":
        assert (values["lambda_init"], values["target_alpha"]) == (1.0, 1.05)
        if preset_folder == ".":
            assert values["n_demo_episodes"] == 100
    reference = {"learning_rate": 1e-3, "batch_size": 64, "tau": 0.01, "gamma": 0.99, "ent_coef": "auto_0.01"}
    assert {k: values[k] for k in reference} == reference
    assert values["target_entropy"] == -5.0


def test_register_adds_algorithms_and_pd_sampler():
    names = register()
    assert {"symvd_sac", "naive_sac", "naive_equi_sac", "naive_sac_const"} <= set(names)
    assert all(ALGOS[n] is SymVDSAC for n in ("symvd_sac", "naive_sac", "naive_equi_sac", "naive_sac_const"))
    assert isinstance(HYPERPARAMS_SAMPLER["symvd_sac"], PDSearchSpace)
    assert "naive_sac_const" not in HYPERPARAMS_SAMPLER  # constant lambda: nothing for K_P/K_D to tune
    assert ALGOS["drqfd"] is DrQfD and ALGOS["td3bc"] is TD3BC  # the teacher algorithms


# ---------------------------------------------------------------------------------------------------- sampler
def test_pd_sampler_signs_and_converter():
    params = {"kp_abs": 2e-4, "kp_sign": "reference", "kd": 1e-3, "lambda_max": 2.0, "ema_factor": 0.1}
    assert PDSearchSpace()(optuna.trial.FixedTrial(params), 5, 1, {}) == {
        "kp": -2e-4,
        "kd": 1e-3,
        "lambda_max": 2.0,
        "ema_factor": 0.1,
    }
    assert convert_pd_params({**params, "kp_sign": "paper"})["kp"] == 2e-4
    space = parse_search_space(["kp=1e-5,1e-4", "lambda_max=1,3"], kp_sign="paper")
    assert space.kp == FloatRange(1e-5, 1e-4, log=True) and space.lambda_max == FloatRange(1, 3)
    assert space.kp_signs == ("paper",)


@pytest.mark.parametrize(
    ("items", "kp_sign", "message"),
    [
        (["kp=1e-3,1e-3"], "both", "empty search range for 'kp'"),
        (["kd=1e-2,1e-4"], "both", "empty search range for 'kd'"),
        (["ema_factor=0,0.1"], "both", "log-scaled, so low must be > 0"),
        (["gamma=0.9,0.99"], "both", "expected NAME=LOW,HIGH with NAME in"),
        (["kp=small,big"], "both", "expected two numbers"),
        (None, "sideways", "unknown --kp-sign"),
    ],
)
def test_bad_search_space_is_a_clear_error(items, kp_sign, message):
    with pytest.raises(ValueError, match=message):
        parse_search_space(items, kp_sign)


# -------------------------------------------------------------------------------------- errors before training
def test_bad_input_fails_before_anything_is_built(tmp_path):
    logs = tmp_path / "logs"
    base = ["train", "--algo", "symvd_sac", "--env", ENV_ID, "-f", str(logs), *ZOO_FLAGS]
    bad_teacher = small_config(tmp_path, teacher={"kind": "oracle_of_delphi"})
    with pytest.raises(ZooConfigError, match=r"unknown teacher kind 'oracle_of_delphi'.*valid kinds"):
        main([*base, "-conf", str(bad_teacher)])

    other_env = tmp_path / "other_env.yml"
    other_env.write_text(yaml.safe_dump({"symvd/BlockPulling-v0": {"n_timesteps": 10, "policy": "EquiCnnPolicy"}}))
    with pytest.raises(ZooConfigError, match=rf"env id '{ENV_ID}' has no entry in .*BlockPulling"):
        main([*base, "-conf", str(other_env)])

    with pytest.raises(ZooConfigError, match="empty search range for 'kd'"):
        main(["optimize", "--search-space", "kd=1e-3,1e-5", *base[1:], "-conf", str(small_config(tmp_path))])

    with pytest.raises(ZooConfigError, match="no hyperparameter sampler for algo 'naive_sac_const'"):
        main(["optimize", "--algo", "naive_sac_const", "--env", ENV_ID, "-f", str(logs), "--preset", "cpu"])

    # types and names: checked against SymVDSAC's signature before the env, the buffer or a demonstration
    with pytest.raises(ZooConfigError, match=r"n_demo_episodes='twenty' \(str\): expected int"):
        main([*base, "-conf", str(small_config(tmp_path, n_demo_episodes="twenty"))])
    with pytest.raises(ZooConfigError, match=r"has no parameter 'kpp': did you mean 'kp'"):
        main([*base, "-conf", str(small_config(tmp_path, kpp=1e-4))])
    with pytest.raises(ZooConfigError, match=r"n_timesteps='many'"):
        main([*base, "-conf", str(small_config(tmp_path, n_timesteps="many"))])

    # search ranges outside the lambda controller's limits: refused before the first trial
    optimize = ["optimize", *base[1:], "-conf", str(small_config(tmp_path)), *TRIAL_FLAGS, "--n-trials", "1"]
    with pytest.raises(ZooConfigError, match=r"lambda_max=0\.1,0\.5: lambda_max=0\.1 .*lambda_init=1"):
        main([*optimize, "--search-space", "lambda_max=0.1,0.5"])
    with pytest.raises(ZooConfigError, match=r"ema_factor=0\.5,2: ema_factor=2 .*\(0, 1\]"):
        main([*optimize, "--search-space", "ema_factor=0.5,2"])
    assert not (logs / "symvd_sac" / "optuna.db").exists(), "a study was created"
    assert not run_dirs(logs, "symvd_sac") and not run_dirs(logs, "naive_sac_const"), "a run folder was created"


def test_optimize_with_no_complete_trial_fails(tmp_path, capsys):
    logs = tmp_path / "logs"
    config = small_config(tmp_path, distill_mask=[1, 0, 0])  # passes the type check, fails when the model is built
    command = ["optimize", "--algo", "symvd_sac", "--env", ENV_ID, "-conf", str(config), "-f", str(logs)]
    with pytest.raises(ZooRunError, match=r"no trial .* completed \(0 complete, 0 pruned, 1 failed\).*distill mask"):
        main([*command, *ZOO_FLAGS, *TRIAL_FLAGS, "--n-trials", "1"])
    assert "trials: 0 complete, 0 pruned, 1 failed" in capsys.readouterr().out


# ------------------------------------------------------------------------------------------- train, enjoy, tune
def test_train_from_yaml_then_enjoy(tmp_path, capsys, monkeypatch):
    logs = tmp_path / "logs"
    config = small_config(tmp_path, kp="3e-5")
    assert "kp: 3e-5\n" in config.read_text()  # as the README writes it, which YAML 1.1 reads as a string
    # --eval-freq: rl-zoo3's EvalCallback must get the YAML's env_kwargs too (rl-zoo3 2.9.2 alone drops them)
    flags = ["-conf", str(config), "-f", str(logs), *ZOO_FLAGS, "--save-freq", "100", "--save-replay-buffer"]
    main(["train", "--algo", "symvd_sac", "--env", ENV_ID, *flags])
    (run,) = run_dirs(logs, "symvd_sac")
    model_path = run / f"{ENV_ID.replace('/', '-')}.zip"
    model = SymVDSAC.load(model_path, device="cpu")
    assert model.lambda_controller.kp == 3e-5
    # rl-zoo3's --save-replay-buffer: the final model and every checkpoint carry the buffer
    assert (run / "replay_buffer.pkl").is_file()
    assert sorted(p.name for p in run.glob("rl_model_replay_buffer_*")) == [
        "rl_model_replay_buffer_100_steps.pkl",
        "rl_model_replay_buffer_200_steps.pkl",
    ]
    assert model.num_timesteps == SMALL["n_timesteps"]
    assert (model.distill, model.lambda_schedule) == ("symmetric", "pd")
    assert model.teacher_reward is not None  # the 2 demonstration episodes were collected
    assert len(np.load(run / "evaluations.npz")["timesteps"]) == 2  # evaluated at 100 and 200 steps

    capsys.readouterr()
    loaded, load_for_inference = [], policy_module.load_for_inference

    def recording_load(algo_class, path, **kwargs):
        loaded.append(load_for_inference(algo_class, path, **kwargs))
        return loaded[-1]

    monkeypatch.setattr(policy_module, "load_for_inference", recording_load)
    main(["enjoy", "--algo", "symvd_sac", "--env", ENV_ID, "-f", str(logs), "--no-render", "-n", "60"])
    out = capsys.readouterr().out
    assert f"Loading {model_path}" in out
    assert "Episode Length" in out  # at least one full episode ran
    (enjoyed,) = loaded
    assert enjoyed.replay_buffer.buffer_size == 1  # enjoy builds no SAC-sized buffer


def test_optimize_two_trials_in_default_sqlite_storage(tmp_path):
    logs = tmp_path / "logs"
    config = small_config(tmp_path)
    main(
        ["optimize", "--algo", "symvd_sac", "--env", ENV_ID, "-conf", str(config), "-f", str(logs), *ZOO_FLAGS]
        + [*TRIAL_FLAGS, "--n-trials", "2", "--n-startup-trials", "1", "--pruner", "none"]  # both complete, any values
    )
    db = logs / "symvd_sac" / "optuna.db"
    study_name = f"symvd_sac_{ENV_ID.replace('/', '-')}"
    study = optuna.load_study(study_name=study_name, storage=f"sqlite:///{db}")
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 2
    assert all(sorted(t.intermediate_values) == [1, 2] for t in study.trials)  # what the pruner sees
    prefix = logs / "symvd_sac" / study_name
    best = yaml.safe_load(prefix.with_name(prefix.name + "_best.yml").read_text())[ENV_ID]
    assert best["kd"] == study.best_params["kd"]
    assert abs(best["kp"]) == study.best_params["kp_abs"]
    assert best["distill"] == "symmetric" and best["policy_kwargs"] == SMALL["policy_kwargs"]
    assert prefix.with_name(prefix.name + "_history.png").stat().st_size > 0


@pytest.mark.parametrize("storage_kind", ["journal", pytest.param("sqlite", marks=pytest.mark.slow)])
def test_two_worker_processes_share_one_study(tmp_path, storage_kind):
    logs = tmp_path / "logs"
    config = small_config(tmp_path)
    (tmp_path / "shared").mkdir()
    storage = {"journal": str(tmp_path / "shared" / "study.log"), "sqlite": f"sqlite:///{tmp_path}/shared/study.db"}
    command = [sys.executable, "-m", "sb3_symvd.zoo", "optimize", "--algo", "symvd_sac", "--env", ENV_ID]
    command += ["-conf", str(config), "-f", str(logs), *ZOO_FLAGS, *TRIAL_FLAGS, "--n-trials", "1"]
    command += ["--storage", storage[storage_kind], "--study-name", "shared_pd"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    workers = [  # rl-zoo3 takes the last --seed; distinct seeds, or both TPE start-up trials would be the same
        subprocess.Popen([*command, "--seed", str(seed)], env=env, stdout=subprocess.PIPE, text=True) for seed in (1, 2)
    ]
    outputs = [w.communicate(timeout=240)[0] for w in workers]
    assert [w.returncode for w in workers] == [0, 0], outputs
    study = optuna.load_study(study_name="shared_pd", storage=open_storage(storage[storage_kind]))
    assert len(study.trials) == 2
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    assert study.trials[0].params != study.trials[1].params
    best = study.best_params
    assert any(f"kd={best['kd']:.4g}" in out for out in outputs), "the best K_P/K_D is not reported"


# ------------------------------------------------------------------------------------------------- study report
def _study(values: list[float | str]) -> optuna.Study:
    """An in-memory study of K_P/K_D trials with these values; ``"error"``: a trial whose objective raised (as the
    zoo records it), ``"stale"``: one failed without an error (its worker died)."""
    study = optuna.create_study(direction="maximize")
    for i, value in enumerate(values):
        trial = study.ask()
        trial.suggest_float("kd", 1e-6, 1e-2, log=True)
        trial.suggest_float("lambda_max", 1.0, 10.0)
        if value == "error":
            trial.set_user_attr(ERROR_ATTR, "ValueError: bad")
        if isinstance(value, str):
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
        else:
            study.tell(trial, value + 0.01 * i)
    return study


def test_report_plots_have_one_title_whole_trial_ticks_and_warn_on_few_trials(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from sb3_symvd.zoo.report import StudyReport, history_axes, importance_axes

    study = _study([0.1, "error", 0.5, "stale"])
    history = history_axes(study)
    history.figure.canvas.draw()
    assert all(float(t).is_integer() for t in history.get_xticks())

    report = StudyReport(n_complete=2, n_pruned=0)
    ax = importance_axes(study, report)
    assert ax.get_title(loc="left") == "" and ax.get_title().startswith("Hyperparameter importances, ")
    assert "only 2 complete trials" in ax.get_title() and any("not meaningful" in n for n in report.notes)
    assert importance_axes(study, StudyReport(n_complete=1, n_pruned=0)) is None

    written = write_study_report(study, ENV_ID, {"kd": 1.0}, dict, prefix=tmp_path / "study")
    assert "trials: 2 complete, 0 pruned, 2 failed (1 of them stale: worker died)" in written.summary()


def test_help_lists_the_plugin_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = capsys.readouterr().out
    assert "(default: both)" in text and "(default: paper)" in text and "``" not in text


class FailsInLearnEnv(ToyReachGraspEnv):
    """Raises ``error`` on its 20th step: a trial that fails inside ``learn``, after the model was built."""

    def __init__(self, error: str = "ValueError", **kwargs):
        super().__init__(**kwargs)
        self.error, self.n_steps_taken = error, 0

    def step(self, action):
        self.n_steps_taken += 1  # over episodes (the toy env's own `steps` restarts at each reset)
        if self.n_steps_taken == 20:
            raise {"ValueError": ValueError, "RuntimeError": RuntimeError}[self.error]("simulated physics blow-up")
        return super().step(action)


@pytest.mark.parametrize("error", ["ValueError", "RuntimeError"])
def test_optimize_reports_a_trial_that_failed_in_learn_as_failed_with_its_cause(tmp_path, capsys, error):
    import gymnasium as gym

    env_id = f"test_zoo/FailsIn{error}-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=FailsInLearnEnv, kwargs={"error": error}, max_episode_steps=8)
    entry = {"policy": "MlpPolicy", "n_timesteps": 100, "buffer_size": 200, "batch_size": 8, "distill": "none"}
    entry.update(n_demo_episodes=0, policy_kwargs="dict(net_arch=[8])")
    config = tmp_path / "symvd_sac.yml"
    config.write_text(yaml.safe_dump({env_id: entry}))
    logs = tmp_path / "logs"
    command = ["optimize", "--algo", "symvd_sac", "--env", env_id, "-conf", str(config), "-f", str(logs)]
    # rl-zoo3 alone counts a ValueError in learn as "pruned" and a RuntimeError skips the report
    with pytest.raises(ZooRunError, match=rf"\(0 complete, 0 pruned, 1 failed\).*{error}: simulated physics"):
        main([*command, *ZOO_FLAGS, *TRIAL_FLAGS, "--n-trials", "2"])
    out = capsys.readouterr().out
    assert "trials: 0 complete, 0 pruned, 1 failed" in out
    assert f"trial 0 failed: {error}: simulated physics blow-up" in out
    name = f"symvd_sac_{env_id.replace('/', '-')}"
    study = optuna.load_study(study_name=name, storage=f"sqlite:///{logs}/symvd_sac/optuna.db")
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.FAIL]


def test_the_early_check_resolves_teacher_files_env_ids_and_enjoy_folders(tmp_path):
    logs = tmp_path / "logs"
    config = small_config(tmp_path, teacher={"kind": "policy", "path": str(tmp_path / "missing.zip")})
    with pytest.raises(
        ZooConfigError, match=r"bad teacher spec teacher=.*: PolicyTeacher: no saved model at .*missing"
    ):
        main(["train", "--algo", "symvd_sac", "--env", ENV_ID, "-conf", str(config), "-f", str(logs)])
    spec = {"kind": "world_bias", "bias": [0.5, 0.0], "teacher": {"kind": "policy", "path": "x.zip", "algo": "nope"}}
    with pytest.raises(ZooConfigError, match=r"no saved model at x\.zip"):
        main(["train", "--algo", "symvd_sac", "--env", ENV_ID, "-conf", str(small_config(tmp_path, teacher=spec))])
    assert not logs.exists(), "a run folder was created"
    with pytest.raises(ZooConfigError, match=r"--env 'symvd/Nope-v0' is not a registered .* did you mean 'symvd/"):
        main(["train", "--algo", "symvd_sac", "--env", "symvd/Nope-v0", "-f", str(logs)])
    with pytest.raises(ZooConfigError, match=r"enjoy: The .*empty.symvd_sac folder was not found"):
        main(["enjoy", "--algo", "symvd_sac", "--env", ENV_ID, "-f", str(tmp_path / "empty")])
    bad_env = subprocess.run(
        [sys.executable, "-m", "sb3_symvd.zoo", "train", "--algo", "symvd_sac", "--env", "symvd/Nope-v0"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert bad_env.returncode == 2 and "Traceback" not in bad_env.stderr, bad_env.stderr
    assert "is not a registered Gymnasium env id" in bad_env.stderr.strip().splitlines()[-1]
