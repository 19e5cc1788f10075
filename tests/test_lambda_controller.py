"""The PD controller of lambda: exact sequences, clipping, both sign readings, callbacks, save/load resume."""

import numpy as np
import pytest
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from toy_env import BiasedTeacher, ToyReachGraspEnv

from sb3_symvd import SymVDSAC
from sb3_symvd.symvd_sac.lambda_controller import PDLambdaController


def test_exact_sequence_with_clipping():
    ctrl = PDLambdaController(lambda_init=0.5, lambda_max=1.0, kp=0.01, kd=0.02, target_reward=1.0, ema_factor=0.5)
    # (reward, n_steps) -> expected (R_avg, lambda), computed by hand from the update rule
    script = [
        ((0.2, 1), (0.2, 0.508)),  # first measurement: avg = 0.2; +0.01*0.8
        ((0.6, 2), (0.4, 0.520)),  # avg 0.4; 2*(0.01*0.6 + 0.02*0)
        ((0.0, 1), (0.2, 0.532)),  # avg 0.2; 0.01*0.8 + 0.02*0.2
        ((0.0, 100), (0.1, 1.0)),  # +100*(0.009 + 0.002) = +1.1 -> clipped at lambda_max
        ((3.0, 100), (1.55, 0.45)),  # 100*(0.01*(1 - 1.55)) = -0.55
        ((5.0, 100), (3.275, 0.0)),  # -2.275 -> clipped at 0
    ]
    for (reward, n_steps), (avg, lam) in script:
        assert ctrl.update(reward, n_steps) == pytest.approx(lam, abs=1e-12)
        assert ctrl.reward_avg == pytest.approx(avg, abs=1e-12)
    assert ctrl.n_updates == len(script)


def test_sign_readings():
    paper = PDLambdaController(lambda_init=0.5, kp=1e-2, kd=0.0, target_reward=1.0)
    reference = PDLambdaController(lambda_init=0.5, kp=-1e-2, kd=0.0, target_reward=1.0)
    for _ in range(5):
        paper.update(0.2)
        reference.update(0.2)
    assert paper.lam > 0.5 > reference.lam  # below target: the paper raises lambda, adaptive_bc lowers it


def test_state_dict_roundtrip_and_bad_input():
    ctrl = PDLambdaController(kp=0.1, target_reward=1.0)
    ctrl.update(0.3, 2)
    clone = PDLambdaController()
    clone.load_state_dict(ctrl.state_dict())
    assert clone == ctrl
    assert clone.update(0.7) == ctrl.update(0.7)
    with pytest.raises(RuntimeError, match="target_reward"):
        PDLambdaController().update(0.5)
    with pytest.raises(ValueError, match="finite"):
        ctrl.update(float("nan"))
    with pytest.raises(ValueError, match="lambda_init"):
        PDLambdaController(lambda_init=2.0, lambda_max=1.0)


def _model(**kwargs):
    env = make_vec_env(ToyReachGraspEnv, n_envs=2, seed=0)
    defaults = dict(distill="naive", n_demo_episodes=2, batch_size=16, learning_starts=10, seed=0)
    defaults.update(kwargs)
    return SymVDSAC("MlpPolicy", env, teacher=BiasedTeacher(), policy_kwargs=dict(net_arch=[16]), **defaults)


def test_episode_updates_follow_the_training_episodes():
    model = _model(kp=-1e-2, kd=0.0, target_reward=0.5)
    model.learn(60)  # episodes last at most 12 steps -> at least 2 * 60 / 12 / 2 finished episodes
    ctrl = model.lambda_controller
    assert ctrl.n_updates == model._episode_num >= 4
    assert ctrl.lam < 1.0  # the reference sign lowers lambda while the student is below the target


def test_eval_updates_follow_an_eval_callback_and_resume_after_load(tmp_path):
    model = _model(lambda_update="eval", kp=1e-3, target_reward=0.9, lambda_init=0.2)
    eval_env = make_vec_env(ToyReachGraspEnv, n_envs=1, seed=1)
    evaluation = EvalCallback(eval_env, eval_freq=10, n_eval_episodes=2, verbose=0, log_path=str(tmp_path))
    model.learn(40, callback=[evaluation])  # 40 steps with 2 envs = 20 calls -> 2 evaluations
    ctrl = model.lambda_controller
    assert ctrl.n_updates == len(evaluation.evaluations_results) == 2
    # R_avg follows the evaluation means (EMA 0.05 after the first)
    means = [float(np.mean(r)) for r in evaluation.evaluations_results]
    assert ctrl.reward_avg == pytest.approx(0.95 * means[0] + 0.05 * means[1])
    assert ctrl.lam == pytest.approx(
        float(np.clip(0.2 + 20 * 1e-3 * (0.9 - means[0]), 0, 1))
        + 20 * (1e-3 * (0.9 - ctrl.reward_avg) + 1e-4 * max(0.0, ctrl.reward_avg - means[1]))
    )
    lam = ctrl.lam
    assert lam != 0.2
    model.save(tmp_path / "m.zip")
    loaded = SymVDSAC.load(tmp_path / "m.zip", env=model.get_env(), teacher=BiasedTeacher())
    assert loaded.lambda_ == lam and loaded.lambda_controller == ctrl and loaded.demos_collected
    loaded.learn(20, callback=[EvalCallback(eval_env, eval_freq=10, n_eval_episodes=2)], reset_num_timesteps=False)
    assert loaded.lambda_controller.n_updates == 3 and loaded.lambda_ != 1.0


def test_eval_mode_needs_an_evaluation():
    model = _model(lambda_update="eval", target_reward=0.5)
    with pytest.raises(ValueError, match="EvalCallback"):
        model.learn(10)


def test_eval_mode_with_its_own_eval_env():
    model = _model(
        lambda_update="eval",
        target_reward=0.5,
        eval_freq=5,
        n_eval_episodes=1,
        kp=0.01,
        lambda_init=0.0,
        lambda_eval_env=make_vec_env(ToyReachGraspEnv, n_envs=1, seed=3),
    )
    model.learn(20)  # 10 calls -> 2 evaluations, each covering 10 env steps
    assert model.lambda_controller.n_updates == 2
    assert model.lambda_ > 0.0


def test_constant_schedule_keeps_lambda():
    model = _model(lambda_schedule="constant", lambda_init=1.0)
    model.learn(30)
    assert model.lambda_ == 1.0 and model.lambda_controller.n_updates == 0
