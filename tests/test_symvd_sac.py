"""SymVDSAC: the distillation losses and their gradients, SAC equivalence, collection, errors, save/load, logging."""

import glob
import inspect
import logging
import os
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from toy_env import BiasedTeacher, ToyReachGraspEnv

from sb3_symvd import EquiCnnPolicy, PlannerTeacher, SymVDSAC, Teacher
from sb3_symvd.common.buffers import TeacherReplayBuffer
from sb3_symvd.common.distillation import distillation_loss
from sb3_symvd.symvd_sac.lambda_controller import DEFAULT_EMA_FACTOR

MLP = dict(net_arch=[16])
EQUI = dict(n_hidden=4)


def _env(n_envs=1, seed=0):
    return make_vec_env(ToyReachGraspEnv, n_envs=n_envs, seed=seed)


def _model(policy="MlpPolicy", teacher=None, **kwargs):
    defaults = dict(n_demo_episodes=2, batch_size=16, seed=0, distill="naive")
    defaults.update(kwargs)
    policy_kwargs = defaults.pop("policy_kwargs", MLP if policy == "MlpPolicy" else EQUI)
    teacher = BiasedTeacher() if teacher is None else teacher
    return SymVDSAC(
        policy, defaults.pop("env", None) or _env(), teacher=teacher, policy_kwargs=policy_kwargs, **defaults
    )


# ---------------------------------------------------------------------------------------------------------- losses
STUDENT = th.tensor([[0.5, 0.2, -0.1, 0.0, 0.3], [0.0, 0.0, 0.0, 0.0, 0.0], [0.1, 0.1, 0.1, 0.1, 0.1]])
TEACHER = th.tensor([[1.0, -0.2, 0.3, -0.5, 0.3], [0.1, 0.9, -0.9, 0.2, -0.3], [float("nan")] * 5])


def test_losses_equal_hand_computed_values():
    # row 0: squares [.25, .16, .16, .25, 0]; row 1: [.01, .81, .81, .04, .09]; row 2 has no teacher label
    naive = distillation_loss(STUDENT, TEACHER, th.ones(5))
    symmetric = distillation_loss(STUDENT, TEACHER, th.tensor([1.0, 0.0, 0.0, 1.0, 1.0]))
    assert naive.item() == pytest.approx((0.82 + 1.76) / 2)
    assert symmetric.item() == pytest.approx((0.50 + 0.14) / 2)
    unlabelled = distillation_loss(STUDENT[2:], TEACHER[2:], th.ones(5))
    assert unlabelled.item() == 0.0


def test_symmetric_gradient_is_zero_on_the_planar_mean_and_naive_on_invariant_dims():
    model = _model("EquiCnnPolicy", distill="symmetric")
    mask = model._mask
    assert mask.tolist() == [1.0, 0.0, 0.0, 1.0, 1.0]  # from the policy's group, C4
    obs = th.rand(8, *model.observation_space.shape)
    teacher = th.rand(8, 5) * 2 - 1
    grads = {}
    for name, m in (("symmetric", mask), ("naive", th.ones(5))):
        mean, _, _ = model.actor.get_action_dist_params(obs)
        mean.retain_grad()
        model.actor.zero_grad()
        distillation_loss(th.tanh(mean), teacher, m).backward()
        grads[name] = mean.grad.clone()
    sym, naive = grads["symmetric"], grads["naive"]
    assert th.all(sym[:, [1, 2]] == 0.0)
    assert th.all(naive[:, [1, 2]] != 0.0)
    th.testing.assert_close(sym[:, [0, 3, 4]], naive[:, [0, 3, 4]], rtol=0, atol=0)
    mu = th.tanh(mean.detach())
    th.testing.assert_close(naive, 2 * (mu - teacher) * (1 - mu**2) / 8)


def test_the_four_paper_configurations_are_expressible():
    configs = [
        ("MlpPolicy", "none"),
        ("MlpPolicy", "naive"),
        ("EquiCnnPolicy", "naive"),
        ("EquiCnnPolicy", "symmetric"),
    ]
    for policy, distill in configs:
        model = _model(policy, distill=distill)
        assert isinstance(model.replay_buffer, TeacherReplayBuffer)
    default = SymVDSAC("EquiCnnPolicy", _env(), teacher=BiasedTeacher(), policy_kwargs=EQUI)
    assert isinstance(default.policy, EquiCnnPolicy)
    assert (default.distill, default.lambda_schedule, default.n_demo_episodes) == ("symmetric", "pd", 100)
    assert default.lambda_controller.target_reward is None and default.lambda_ == 1.0
    assert default.target_alpha == 1.05 and default.lambda_controller.ema_factor == DEFAULT_EMA_FACTOR


# ------------------------------------------------------------------------------------------------------ training
def _fill(buffers, n=64, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        obs, next_obs = rng.random((2, 1, 2, 16, 16), dtype=np.float32)
        args = (obs, next_obs, rng.uniform(-1, 1, (1, 5)), rng.random(1), rng.random(1) < 0.1, [{}])
        labels = rng.uniform(-1, 1, (1, 5))
        for buf in buffers:
            buf.add(*args, **({"teacher_action": labels} if isinstance(buf, TeacherReplayBuffer) else {}))


def assert_updates_match_sac(ours: SymVDSAC, sac: SAC, gradient_steps: int) -> None:
    """Fill both buffers with the same transitions, train both from the same RNG state, and require bit-identical
    policies (every parameter and buffer of the state dict)."""
    for model in (ours, sac):
        model.set_logger(configure(None, [""]))
    _fill([ours.replay_buffer, sac.replay_buffer])
    for model in (ours, sac):
        np.random.seed(0)
        th.manual_seed(0)
        model.train(gradient_steps=gradient_steps, batch_size=16)
    for (name, a), b in zip(ours.policy.state_dict().items(), sac.policy.state_dict().values()):
        th.testing.assert_close(a, b, rtol=0, atol=0, msg=name)


def test_without_distillation_the_update_is_sb3_sac():
    ours = SymVDSAC("MlpPolicy", _env(), teacher=BiasedTeacher(), distill="none", policy_kwargs=MLP, seed=3)
    sac = SAC("MlpPolicy", _env(), policy_kwargs=MLP, batch_size=16, seed=3)
    assert_updates_match_sac(ours, sac, gradient_steps=5)


def test_without_a_teacher_on_a_foreign_env_learn_is_sb3_sac(caplog):
    """No teacher on an env that is not a package task: one logged warning (no Python warning, so warning-strict
    code keeps running), then SAC's own buffer, collection and update, bit for bit (the default distill="symmetric"
    with a policy that has no symmetry group is no error)."""
    kwargs = dict(policy_kwargs=MLP, buffer_size=1_000, batch_size=16, learning_starts=20, seed=3)
    with warnings.catch_warnings(), caplog.at_level(logging.WARNING, logger="sb3_symvd"):
        warnings.simplefilter("error")
        ours = SymVDSAC("MlpPolicy", _env(), **kwargs).learn(60)  # each model seeds the global RNGs when built
    record = [r for r in caplog.records if "not one of this package's tasks" in r.getMessage()]
    assert len(record) == 1 and "plain SAC" in record[0].getMessage()
    assert ours.teacher is None and ours.distill == "symmetric"
    sac = SAC("MlpPolicy", _env(), **kwargs).learn(60)
    assert type(ours.replay_buffer) is type(sac.replay_buffer)
    for (name, a), b in zip(ours.policy.state_dict().items(), sac.policy.state_dict().values()):
        th.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    assert ours.logger.name_to_value["train/lambda"] == 0.0
    assert ours.num_timesteps == sac.num_timesteps == 60 and ours.teacher_reward is None


def test_train_step_distills_and_spares_the_critic_gradients():
    model = _model("EquiCnnPolicy", distill="symmetric", lambda_schedule="constant", lambda_init=0.7)
    model.set_logger(configure(None, [""]))
    _fill([model.replay_buffer])
    before = [p.detach().clone() for p in model.actor.parameters()]
    critic_grads = []  # one gradient per critic parameter and step: the critic loss's, none from the actor loss
    hooks = [p.register_hook(lambda g: critic_grads.append(1)) for p in model.critic.parameters()]
    model.train(gradient_steps=2, batch_size=16)
    for hook in hooks:
        hook.remove()
    assert len(critic_grads) == 2 * len(list(model.critic.parameters()))
    assert any(not th.equal(a, b) for a, b in zip(before, model.actor.parameters()))
    values = model.logger.name_to_value
    assert values["train/lambda"] == 0.7 and values["train/distill_loss"] > 0
    assert values["train/actor_loss"] == pytest.approx(
        values["train/sac_actor_loss"] + 0.7 * values["train/distill_loss"]
    )


def test_learn_logs_and_reports_the_teacher(tmp_path):
    model = _model(n_demo_episodes=3, tensorboard_log=str(tmp_path / "tb"), verbose=0)
    model.learn(40, log_interval=1, progress_bar=True)
    assert model.teacher_reward is not None and model.demos_collected
    assert model.lambda_controller.target_reward == pytest.approx(1.05 * model.teacher_reward)
    assert glob.glob(str(tmp_path / "tb" / "*" / "events.out.tfevents.*"))
    model.set_logger(configure(str(tmp_path / "csv"), ["csv"]))
    model.learn(30, log_interval=1, reset_num_timesteps=False)
    header = open(tmp_path / "csv" / "progress.csv").readline().strip().split(",")
    for key in ("train/lambda", "train/distill_loss", "train/actor_loss", "rollout/teacher_reward"):
        assert key in header
    assert model.num_timesteps == 70  # demonstrations do not count as student steps


def test_planner_teacher_spec_and_save_load(tmp_path):
    model = _model(teacher={"kind": "planner"}, n_demo_episodes=3)
    assert isinstance(model.teacher, PlannerTeacher)
    model.learn(20)
    assert model.teacher_reward == 1.0  # the toy env's exact expert
    model.save(tmp_path / "m")
    loaded = SymVDSAC.load(tmp_path / "m", env=_env())
    assert isinstance(loaded.teacher, PlannerTeacher) and loaded.teacher_reward == 1.0 and loaded.demos_collected
    loaded.learn(10)
    assert loaded.replay_buffer.is_demo.sum() == 0  # a fresh buffer: the demos are not collected twice


def test_interrupted_learn_leaves_a_loadable_checkpoint_with_its_buffer(tmp_path):
    class Interrupt(BaseCallback):
        def _on_step(self):
            if self.n_calls == 25:
                raise KeyboardInterrupt
            return True

    model = _model(n_demo_episodes=2)
    checkpoints = CheckpointCallback(save_freq=10, save_path=str(tmp_path), save_replay_buffer=True)
    with pytest.raises(KeyboardInterrupt):
        model.learn(100, callback=[checkpoints, Interrupt()])
    latest = os.path.join(tmp_path, "rl_model_20_steps.zip")
    loaded = SymVDSAC.load(latest, env=_env(), teacher=BiasedTeacher())
    loaded.load_replay_buffer(os.path.join(tmp_path, "rl_model_replay_buffer_20_steps.pkl"))
    buf = loaded.replay_buffer
    assert isinstance(buf, TeacherReplayBuffer) and buf.is_demo.sum() > 0
    assert np.isfinite(buf.teacher_actions[: buf.pos]).all()
    assert loaded.num_timesteps == 20 and loaded.lambda_controller.target_reward is not None
    loaded.learn(10, reset_num_timesteps=False)
    assert loaded.num_timesteps == 30


# -------------------------------------------------------------------------------------------------------- errors
class BadTeacher(Teacher):
    name = "bad"

    def __init__(self, kind, after=0):
        self.kind, self.after, self.calls = kind, after, 0

    def act(self, env, observations):
        self.calls += 1
        actions = np.zeros((env.num_envs, 5), dtype=np.float32)
        if self.calls <= self.after:
            return actions
        if self.kind == "shape":
            return actions[:, :3]
        actions[:, 1] = np.nan if self.kind == "nan" else 1.5
        return actions


@pytest.mark.parametrize(
    ("kind", "message"),
    [("shape", "shape \\(1, 3\\), expected \\(1, 5\\)"), ("nan", "non-finite"), ("range", "outside")],
)
def test_bad_teacher_actions_name_the_teacher_and_the_step(kind, message):
    with pytest.raises(ValueError, match=f"teacher BadTeacher\\('bad'\\) at demonstration step 0 .*{message}"):
        _model(teacher=BadTeacher(kind)).learn(10)
    later = _model(teacher=BadTeacher(kind, after=5), n_demo_episodes=0, target_reward=0.5)
    with pytest.raises(ValueError, match=f"at training step 5 .*{message}"):
        later.learn(20)


def test_configuration_errors():
    with pytest.raises(ValueError, match="symmetry_group"):
        _model("MlpPolicy", distill="symmetric")
    assert _model("MlpPolicy", distill="symmetric", distill_mask=[1, 0, 0, 1, 1])._mask.tolist() == [1, 0, 0, 1, 1]
    with pytest.raises(ValueError, match="distill mask"):
        _model("MlpPolicy", distill="symmetric", distill_mask=[1, 0, 1])
    for mode in ("naive", "orbit", "none"):
        with pytest.raises(ValueError, match=f"distill_mask selects .* distill='{mode}'"):
            _model("MlpPolicy", distill=mode, distill_mask=[1, 0, 0, 1, 1])
    with pytest.raises(ValueError, match="outside the episode-return range"):
        _model(target_reward=2.0)
    with pytest.raises(ValueError, match="distill must be one of"):
        _model(distill="symmetrical")
    with pytest.raises(ValueError, match="needs R_target"):
        _model(n_demo_episodes=0).learn(5)
    plain = _model(distill="none")  # the teacher only demonstrates: no labels on the student's own steps
    plain.learn(5)
    student_rows = plain.replay_buffer.is_demo[: plain.replay_buffer.pos] == 0
    assert (
        student_rows.sum() == 5
        and np.isnan(plain.replay_buffer.teacher_actions[: plain.replay_buffer.pos][student_rows]).all()
    )
    assert type(_model(replay_buffer_class=ReplayBuffer).replay_buffer) is TeacherReplayBuffer  # SB3's, labelled

    class UnlabelledBuffer(ReplayBuffer):
        pass

    with pytest.raises(ValueError, match="UnlabelledBuffer stores no teacher labels"):
        _model(replay_buffer_class=UnlabelledBuffer)


# ---------------------------------------------------------------------------------------------------------- learning
LEARNING_ENV = dict(block_distance=(0.3, 0.9), max_steps=10)
LEARNING_HPARAMS = dict(
    n_demo_episodes=20, batch_size=64, learning_rate=3e-4, gamma=0.95, ent_coef="auto_0.01", tau=0.01
)
LEARNING_CONFIGS = {
    "symvd": ("EquiCnnPolicy", "symmetric", dict(n_hidden=8)),
    "naive": ("MlpPolicy", "naive", dict(net_arch=[64, 64])),
}


def learn_and_evaluate(config: str, seed: int, steps: int = 1200) -> tuple[float, float]:
    """Train one paper configuration on the toy task with the biased teacher; (eval reward, teacher reward)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    th.set_num_threads(1)
    policy, distill, policy_kwargs = LEARNING_CONFIGS[config]
    env = make_vec_env(ToyReachGraspEnv, n_envs=1, seed=seed, env_kwargs=LEARNING_ENV)
    model = SymVDSAC(
        policy,
        env,
        teacher=BiasedTeacher(),
        distill=distill,
        policy_kwargs=policy_kwargs,
        seed=seed,
        **LEARNING_HPARAMS,
    )
    model.learn(steps)
    eval_env = make_vec_env(ToyReachGraspEnv, n_envs=1, seed=1000 + seed, env_kwargs=LEARNING_ENV)
    reward, _ = evaluate_policy(model, eval_env, n_eval_episodes=50, deterministic=True)
    return float(reward), float(model.teacher_reward)


@pytest.mark.slow
def test_symvd_beats_naive_distillation_of_a_symmetry_breaking_teacher():
    """SymVD (equivariant student, symmetric loss, PD lambda) vs naive distillation into a plain MLP student, with a
    teacher whose planar action carries a fixed world-direction bias (mean reward ~0.25), 1200 student steps."""
    seeds = (0, 1, 2)
    results = {name: [learn_and_evaluate(name, seed) for seed in seeds] for name in LEARNING_CONFIGS}
    for name, runs in results.items():
        print(f"{name}: eval rewards {[r for r, _ in runs]}, teacher {[t for _, t in runs]}")
    symvd = np.array([r for r, _ in results["symvd"]])
    naive = np.array([r for r, _ in results["naive"]])
    assert symvd.mean() > naive.mean()
    assert symvd.mean() > np.mean([t for _, t in results["symvd"]])  # the student surpasses its teacher


def test_policy_kwargs_passed_in_are_not_mutated():
    """SB3 writes ``use_sde`` into ``policy_kwargs``; a shared preset dict passed in must stay as it was."""
    preset = dict(net_arch=[8])
    SymVDSAC("MlpPolicy", _env(), policy_kwargs=preset, distill="none")
    assert preset == dict(net_arch=[8])


def test_sac_parameters_keep_sacs_positional_order_and_symvds_are_keyword_only():
    """``SymVDSAC(policy, env, 3e-4)`` binds ``learning_rate`` as ``SAC(policy, env, 3e-4)`` does."""
    sac_order = list(inspect.signature(SAC.__init__).parameters)
    ours = inspect.signature(SymVDSAC.__init__).parameters
    assert list(ours)[: len(sac_order)] == sac_order
    assert all(p.kind == p.KEYWORD_ONLY for p in list(ours.values())[len(sac_order) :])
    model = SymVDSAC("MlpPolicy", _env(), 1e-3, 500, teacher=BiasedTeacher(), distill="naive", policy_kwargs=MLP)
    assert model.learning_rate == 1e-3 and model.buffer_size == 500


def test_deprecated_eval_names_are_accepted_with_a_logging_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="sb3_symvd.symvd_sac.symvd_sac"):
        model = _model(lambda_update="eval", target_reward=0.5, eval_freq=7, n_eval_episodes=2)
    messages = [r.getMessage() for r in caplog.records if "deprecated" in r.getMessage()]
    assert len(messages) == 2 and "lambda_eval_freq=7" in messages[0] and "lambda_eval_episodes=2" in messages[1]
    assert (model.lambda_eval_freq, model.lambda_eval_episodes) == (7, 2)


def test_a_model_saved_under_the_old_eval_names_loads_and_uses_them(tmp_path):
    """``tests/data/symvd_sac_eval_freq_v0.zip`` was saved by the code before the rename (``eval_freq=7``,
    ``n_eval_episodes=3``, ``lambda_update="eval"``); loaded, its controller evaluates on that schedule."""
    old = os.path.join(os.path.dirname(__file__), "data", "symvd_sac_eval_freq_v0.zip")
    eval_env = _env(seed=3)
    model = SymVDSAC.load(old, env=_env(), teacher=BiasedTeacher(), lambda_eval_env=eval_env)
    assert (model.lambda_eval_freq, model.lambda_eval_episodes) == (7, 3)
    assert "eval_freq" not in model.__dict__ and "n_eval_episodes" not in model.__dict__
    model.learn(14)  # 14 callback calls -> evaluations at 7 and 14
    assert model.lambda_controller.n_updates == 2
    model.save(tmp_path / "new.zip")
    assert SymVDSAC.load(tmp_path / "new.zip", teacher=BiasedTeacher()).lambda_eval_freq == 7
