"""The PD controller of lambda: its behaviour on scripted measurement sequences (with the defaults and over the
whole zoo search space), the exact update, both sign readings, save/load, and the callback that feeds it."""

import itertools
import pickle

import numpy as np
import pytest
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from toy_env import BiasedTeacher, ToyReachGraspEnv

from sb3_symvd import SymVDSAC
from sb3_symvd.symvd_sac.lambda_controller import DEFAULT_LAMBDA_WINDOW, STATE_VERSION, PDLambdaController
from sb3_symvd.zoo.sampler import PDSearchSpace

TEACHER = 0.6
TARGET = 1.05 * TEACHER  # the paper's R_target


def _run(ctrl: PDLambdaController, measurements: list[float]) -> list[float]:
    return [ctrl.update(r) for r in measurements]


def _paper_corners() -> list[dict[str, float]]:
    """Every corner of the paper-sign search space of ``python -m sb3_symvd.zoo optimize``."""
    space = PDSearchSpace()
    ranges = {name: getattr(space, name) for name in ("kp", "kd", "lambda_max", "ema_factor")}
    return [dict(zip(ranges, corner)) for corner in itertools.product(*((r.low, r.high) for r in ranges.values()))]


SETTINGS = [{}, *_paper_corners()]  # {} = the defaults


@pytest.mark.parametrize("settings", SETTINGS, ids=lambda s: "defaults" if not s else "corner")
def test_student_steadily_above_target_halves_lambda_within_10_measurements(settings):
    ctrl = PDLambdaController(target_reward=TARGET, **settings)
    assert min(_run(ctrl, [1.0] * 10)) <= 0.5


@pytest.mark.parametrize("settings", SETTINGS, ids=lambda s: "defaults" if not s else "corner")
def test_student_steadily_below_target_keeps_lambda_high(settings):
    ctrl = PDLambdaController(target_reward=TARGET, **settings)
    assert min(_run(ctrl, [0.0, 0.2, 0.4, 0.3, 0.5] * 4)) >= 0.9


@pytest.mark.parametrize("settings", SETTINGS, ids=lambda s: "defaults" if not s else "corner")
def test_sudden_drop_below_the_running_average_raises_lambda(settings):
    ctrl = PDLambdaController(target_reward=TARGET, **settings)
    before = _run(ctrl, [1.0] * 3)[-1]
    assert ctrl.update(0.0) > before


def test_defaults_moderate_drop_raises_lambda():
    ctrl = PDLambdaController(target_reward=TARGET)
    before = _run(ctrl, [0.9] * 4)[-1]
    assert ctrl.update(0.5) > before


def test_exact_sequence_with_clipping_and_previous_average():
    ctrl = PDLambdaController(
        lambda_init=0.5, lambda_max=2.0, kp=0.1, kd=0.2, target_reward=1.0, ema_factor=0.5, kd_deadband=0.0
    )
    # reward -> expected (lambda, R_avg after), by hand: delta = 2 * (0.1 (1 - R_avg_prev) + 0.2 max(0, R_avg_prev - r))
    script = [
        (0.2, 0.66, 0.2),  # first measurement: R_avg_prev = 0.2 (itself), D = 0
        (0.6, 0.82, 0.4),  # above the average: D = 0
        (0.0, 1.10, 0.2),  # 2 (0.06 + 0.08)
        (-4.0, 2.0, -1.9),  # 2 (0.08 + 0.84) = 1.84 -> clipped at lambda_max
        (10.0, 2.0, 4.05),  # P still uses R_avg_prev = -1.9 (raises, clipped): the EMA is refreshed afterwards
        (10.0, 1.39, 7.025),  # 2 * 0.1 * (1 - 4.05)
        (10.0, 0.185, 8.5125),  # 2 * 0.1 * (1 - 7.025)
        (10.0, 0.0, 9.25625),  # -1.5025 -> clipped at 0
    ]
    for reward, lam, avg in script:
        assert ctrl.update(reward) == pytest.approx(lam, abs=1e-12)
        assert ctrl.reward_avg == pytest.approx(avg, abs=1e-12)
    assert ctrl.n_updates == len(script)


def test_exact_dead_band_of_the_d_term():
    ctrl = PDLambdaController(
        lambda_init=0.5, lambda_max=1.0, kp=0.1, kd=1.0, target_reward=1.0, ema_factor=0.5, kd_deadband=1.0
    )
    # reward -> (lambda, R_avg, var after); D = max(0, R_avg_prev - r - sqrt(var_prev)), var += 0.5 (drop^2 - var)
    script = [
        (1.0, 0.5, 1.0, 0.0),  # first measurement: no drop
        (0.6, 0.9, 0.8, 0.08),  # var_prev = 0: the whole drop 0.4 counts
        (0.6, 0.92, 0.7, 0.06),  # drop 0.2 inside the band sqrt(0.08) = 0.283: P alone, 0.1 * 0.2
        (0.0, 1.0, 0.35, 0.275),  # 0.03 + (0.7 - sqrt(0.06)) = 0.485 -> clipped at lambda_max
    ]
    for reward, lam, avg, var in script:
        assert ctrl.update(reward) == pytest.approx(lam, abs=1e-12)
        assert (ctrl.reward_avg, ctrl.reward_var) == pytest.approx((avg, var), abs=1e-12)


def _bernoulli_student(success: float, settings: dict, n_runs: int = 200, n_windows: int = 40) -> np.ndarray:
    """Final lambda of ``n_runs`` students whose episodes succeed (return 1) with probability ``success``, measured
    in windows of DEFAULT_LAMBDA_WINDOW episodes, as LambdaCallback feeds the controller."""
    rng = np.random.default_rng(0)
    finals = []
    for _ in range(n_runs):
        ctrl = PDLambdaController(target_reward=TARGET, **settings)
        episodes = rng.random((n_windows, DEFAULT_LAMBDA_WINDOW)) < success
        finals.append(_run(ctrl, list(episodes.mean(axis=1)))[-1])
    return np.array(finals)


def test_defaults_noisy_student_well_above_target_keeps_lambda_low():
    """A student at 90 % success (target 0.63) measured in 3-episode windows: lambda ends below 0.5 in most runs,
    although a quarter of its windows hold a failure. (Not at every corner of the search space: where K_D / K_P is
    40, the tail of the window noise beyond the band still wins.)"""
    assert np.median(_bernoulli_student(0.9, {})) < 0.5


def test_without_the_dead_band_window_noise_keeps_lambda_up():
    """Why the dead band: with the paper's D term the same student's failed windows lift lambda more than P lowers
    it, and lambda ends above 0.5 in most runs."""
    assert np.median(_bernoulli_student(0.9, {"kd_deadband": 0.0})) > 0.5


def test_sign_readings():
    paper = PDLambdaController(lambda_init=0.5, kp=0.1, kd=0.0, target_reward=1.0)
    reference = PDLambdaController(lambda_init=0.5, kp=-0.1, kd=0.0, target_reward=1.0)
    _run(paper, [0.2] * 3)
    _run(reference, [0.2] * 3)
    assert paper.lam > 0.5 > reference.lam  # below target: the paper raises lambda, adaptive_bc lowers it


def test_state_dict_roundtrip_pickle_and_bad_input():
    ctrl = PDLambdaController(target_reward=1.0)
    ctrl.update(0.3)
    clone = PDLambdaController()
    clone.load_state_dict(ctrl.state_dict())
    assert clone == ctrl == pickle.loads(pickle.dumps(ctrl))
    assert clone.update(0.7) == ctrl.update(0.7)
    with pytest.raises(RuntimeError, match="target_reward"):
        PDLambdaController().update(0.5)
    with pytest.raises(ValueError, match="finite"):
        ctrl.update(float("nan"))
    with pytest.raises(ValueError, match="lambda_init"):
        PDLambdaController(lambda_init=2.0, lambda_max=1.0)
    with pytest.raises(ValueError, match="kd must be >= 0"):
        PDLambdaController(kd=-1.0)
    with pytest.raises(ValueError, match="kd_deadband must be >= 0"):
        PDLambdaController(kd_deadband=-1.0)
    with pytest.raises(ValueError, match=r"lacks \['n_updates'\]"):
        clone.load_state_dict({k: v for k, v in ctrl.state_dict().items() if k != "n_updates"})


def test_version_2_state_continues_without_dead_band():
    old = PDLambdaController(target_reward=1.0, kd_deadband=0.0)
    old.update(0.3)
    state = {k: v for k, v in old.state_dict().items() if k not in ("kd_deadband", "reward_var")} | {"version": 2}
    loaded = PDLambdaController()
    loaded.load_state_dict(state)
    assert loaded.kd_deadband == 0.0 and loaded.update(0.0) == old.update(0.0)


def test_old_per_step_state_fails_clearly():
    """A controller pickled before version 2 (gains per env step, no ``version``) does not load silently."""
    old = {k: v for k, v in PDLambdaController(kp=3e-5, kd=1e-4).state_dict().items() if k != "version"}
    blank = PDLambdaController.__new__(PDLambdaController)
    with pytest.raises(ValueError, match=rf"version 1 \(gains per env step.*expected version {STATE_VERSION}"):
        blank.__setstate__(old)
    with pytest.raises(ValueError, match="custom_objects"):
        PDLambdaController().load_state_dict(old)


def _model(**kwargs):
    env = make_vec_env(ToyReachGraspEnv, n_envs=2, seed=0)
    defaults = dict(distill="naive", n_demo_episodes=2, batch_size=16, learning_starts=10, seed=0)
    defaults.update(kwargs)
    return SymVDSAC("MlpPolicy", env, teacher=BiasedTeacher(), policy_kwargs=dict(net_arch=[16]), **defaults)


def test_episode_windows_feed_the_controller():
    model = _model(kp=-0.1, kd=0.0, target_reward=0.5, lambda_window=3)
    model.learn(60)  # episodes last at most 8 steps -> at least 2 * 60 / 8 / 2 finished episodes
    ctrl = model.lambda_controller
    assert model._episode_num >= 6 and ctrl.n_updates == model._episode_num // 3
    assert ctrl.lam < 1.0  # the reference sign lowers lambda while the student is below the target


def test_eval_updates_follow_an_eval_callback_and_resume_after_load(tmp_path):
    model = _model(
        lambda_update="eval",
        kp=0.1,
        kd=0.2,
        ema_factor=0.5,
        target_reward=0.9,
        lambda_init=0.2,
        lambda_max=1.0,
        kd_deadband=0.0,
    )
    eval_env = make_vec_env(ToyReachGraspEnv, n_envs=1, seed=1)
    evaluation = EvalCallback(eval_env, eval_freq=10, n_eval_episodes=2, verbose=0, log_path=str(tmp_path))
    model.learn(40, callback=[evaluation])  # 40 steps with 2 envs = 20 calls -> 2 evaluations
    ctrl = model.lambda_controller
    assert ctrl.n_updates == len(evaluation.evaluations_results) == 2
    first, second = (float(np.mean(r)) for r in evaluation.evaluations_results)
    lam = float(np.clip(0.2 + 0.1 * (0.9 - first), 0, 1))
    lam = float(np.clip(lam + 0.1 * (0.9 - first) + 0.2 * max(0.0, first - second), 0, 1))
    assert ctrl.reward_avg == pytest.approx(0.5 * first + 0.5 * second)
    assert ctrl.lam == pytest.approx(lam) and lam != 0.2
    model.save(tmp_path / "m.zip")
    loaded = SymVDSAC.load(tmp_path / "m.zip", env=model.get_env(), teacher=BiasedTeacher())
    assert loaded.lambda_ == lam and loaded.lambda_controller == ctrl and loaded.demos_collected
    loaded.learn(20, callback=[EvalCallback(eval_env, eval_freq=10, n_eval_episodes=2)], reset_num_timesteps=False)
    assert loaded.lambda_controller.n_updates == 3


def test_eval_mode_needs_an_evaluation():
    model = _model(lambda_update="eval", target_reward=0.5)
    with pytest.raises(ValueError, match="EvalCallback"):
        model.learn(10)


def test_eval_mode_with_its_own_eval_env():
    model = _model(
        lambda_update="eval",
        target_reward=0.5,
        lambda_eval_freq=5,
        lambda_eval_episodes=1,
        kp=0.1,
        lambda_init=0.0,
        lambda_eval_env=make_vec_env(ToyReachGraspEnv, n_envs=1, seed=3),
    )
    model.learn(20)  # 10 calls -> 2 evaluations
    assert model.lambda_controller.n_updates == 2
    assert model.lambda_ > 0.0


def test_constant_schedule_keeps_lambda():
    model = _model(lambda_schedule="constant", lambda_init=1.0)
    model.learn(30)
    assert model.lambda_ == 1.0 and model.lambda_controller.n_updates == 0


def test_an_optuna_trial_gets_the_schedule_of_its_run():
    optuna = pytest.importorskip("optuna")
    trial_eval_callback = pytest.importorskip("rl_zoo3.callbacks").TrialEvalCallback
    study = optuna.create_study(direction="maximize")
    trial = study.ask()
    model = _model(kp=-0.1, kd=0.0, target_reward=0.5, lambda_max=2.0)
    evaluation = trial_eval_callback(make_vec_env(ToyReachGraspEnv, n_envs=1, seed=1), trial, 2, eval_freq=10)
    model.learn(60, callback=[evaluation])
    ctrl = model.lambda_controller
    assert ctrl.n_updates >= 2
    assert trial.user_attrs["lambda_final_rel"] == pytest.approx(ctrl.lam / 2.0)
    assert trial.user_attrs["lambda_measurements"] == ctrl.n_updates
    assert 0.0 <= trial.user_attrs["lambda_above_target"] <= 1.0
