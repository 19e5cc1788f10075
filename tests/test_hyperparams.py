"""Typed validation of keyword arguments (sb3_symvd.common.hyperparams) against the real constructors."""

from __future__ import annotations

import re
import warnings

import pytest
import yaml
from toy_env import ToyReachGraspEnv

from sb3_symvd import SymVDSAC
from sb3_symvd.common import hyperparams
from sb3_symvd.common.hyperparams import check_hyperparams, check_value_ranges, coerce, constructor_hints
from sb3_symvd.drqfd import DrQfD
from sb3_symvd.experiments.configs import Preset
from sb3_symvd.td3bc import TD3BC


@pytest.fixture
def fresh_note(monkeypatch):
    """The YAML note is given once per process: reset it for the test."""
    monkeypatch.setattr(hyperparams, "_yaml_note_given", False)


def test_yaml_1_1_numbers_arrive_as_strings_and_are_converted_with_one_note(fresh_note):
    entry = yaml.safe_load("kp: 3e-5\nbuffer_size: 1e5\nkd: 1.0e-4\nent_coef: auto")
    assert entry["kp"] == "3e-5" and entry["buffer_size"] == "1e5"  # the pitfall itself
    with pytest.warns(UserWarning, match=r"YAML 1\.1.*3e-5"):
        checked = check_hyperparams(SymVDSAC, entry)
    assert checked == {"kp": 3e-5, "buffer_size": 100_000, "kd": 1e-4, "ent_coef": "auto"}
    assert isinstance(checked["buffer_size"], int)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the second conversion is silent
        assert check_hyperparams(SymVDSAC, {"lambda_max": "2"}) == {"lambda_max": 2.0}


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("n_demo_episodes", "twenty", r"n_demo_episodes='twenty' \(str\): expected int"),
        ("n_demo_episodes", 2.5, r"n_demo_episodes=2\.5 \(float\): expected int"),
        ("kp", "fast", r"kp='fast' \(str\): expected float"),
        ("use_sde", "yes", r"use_sde='yes' \(str\): expected bool"),
        ("gamma", [0.99], r"gamma=\[0\.99\] \(list\): expected float"),
        ("train_freq", [1, "step", 3], r"expected int \| tuple\[int, str\]"),
        ("distill_mask", [1, "x"], r"distill_mask=\[1, 'x'\] \(list\): expected list\[float\] \| None"),
        ("policy_kwargs", "net_arch=[64]", r"expected dict\[str, any\] \| None"),
        ("buffer_size", True, r"expected int"),
        ("train_freq", "4", r"train_freq='4' \(str\): expected int \| tuple"),  # SB3 refuses it too
        ("train_freq", ("1", "episode"), r"expected int \| tuple\[int, str\]"),
    ],
)
def test_wrong_types_name_key_value_and_expected_type(key, value, message):
    with pytest.raises(ValueError, match=message):
        check_hyperparams(SymVDSAC, {key: value})


def test_unknown_keys_list_close_matches_in_one_line():
    with pytest.raises(ValueError, match=r"^SymVDSAC has no parameter 'lamda_max': did you mean 'lambda_max'") as err:
        check_hyperparams(SymVDSAC, {"lamda_max": 2.0})
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=r"has no parameter 'zzz': it takes .*batch_size"):
        check_hyperparams(SymVDSAC, {"zzz": 1})


def test_constructors_passing_kwargs_on_are_checked_along_the_mro():
    assert {"bc_coef", "image_pad", "buffer_size", "ent_coef"} <= set(constructor_hints(DrQfD))
    assert {"alpha", "policy_delay", "target_policy_noise"} <= set(constructor_hints(TD3BC))
    assert check_hyperparams(TD3BC, {"alpha": "2.5", "policy_delay": 2.0}) == {"alpha": 2.5, "policy_delay": 2}
    with pytest.raises(ValueError, match="did you mean 'bc_coef'"):
        check_hyperparams(DrQfD, {"bc_coeff": 1.0})


def test_unions_keep_exact_matches_first_and_none_where_allowed():
    assert check_hyperparams(SymVDSAC, {"ent_coef": "auto_0.1", "target_reward": None, "seed": None}) == {
        "ent_coef": "auto_0.1",
        "target_reward": None,
        "seed": None,
    }
    assert check_hyperparams(SymVDSAC, {"train_freq": [4, "episode"]}) == {"train_freq": (4, "episode")}
    assert coerce("0.5", float | None, "x") == 0.5
    with pytest.raises(ValueError, match="expected int"):
        check_hyperparams(SymVDSAC, {"lambda_eval_episodes": None})


def test_dataclass_presets_are_checked_too():
    assert check_hyperparams(Preset, {"total_timesteps": 2000.0, "eval_freq": "500"}) == {
        "total_timesteps": 2000,
        "eval_freq": 500,
    }
    with pytest.raises(ValueError, match=r"total_timesteps='lots'"):
        check_hyperparams(Preset, {"total_timesteps": "lots"})


def test_typed_init_checks_keywords_before_the_constructor_body_runs():
    from sb3_symvd.common.hyperparams import typed_init

    built = []

    class Base:
        def __init__(self, env: str, rate: float = 1.0, steps: int = 1):
            built.append((env, rate, steps))

    class Child(Base):
        @typed_init
        def __init__(self, env: str, gain: float = 0.0, **kwargs):
            super().__init__(env, **kwargs)
            self.gain = gain

    child = Child("env", gain="3e-5", rate="2", steps=4.0)
    assert child.gain == 3e-5 and built == [("env", 2.0, 4)]
    with pytest.raises(ValueError, match=r"Child: steps='many' \(str\): expected int"):
        Child("env", steps="many")
    with pytest.raises(ValueError, match="did you mean 'rate'"):
        Child("env", rat=1.0)
    assert len(built) == 1, "the constructor body ran despite a bad argument"
    assert "gain" in constructor_hints(Child) and "steps" in constructor_hints(Child)


class CountingEnv(ToyReachGraspEnv):
    built = 0

    def __init__(self, **kwargs):
        type(self).built += 1
        super().__init__(size=32, **kwargs)


@pytest.mark.parametrize(
    ("algo_class", "bad"), [(SymVDSAC, {"kp": "fast"}), (DrQfD, {"bc_coeff": 1}), (TD3BC, {"alpha": []})]
)
def test_the_algorithms_check_their_keywords_before_building_the_env(algo_class, bad):
    import gymnasium as gym

    if "test_hyperparams/Counting-v0" not in gym.registry:
        gym.register("test_hyperparams/Counting-v0", entry_point=CountingEnv)
    CountingEnv.built = 0
    with pytest.raises(ValueError, match=algo_class.__name__):
        algo_class("CnnPolicy" if algo_class is SymVDSAC else "DrQCnnPolicy", "test_hyperparams/Counting-v0", **bad)
    assert CountingEnv.built == 0
    model = SymVDSAC(
        "EquiCnnPolicy", "test_hyperparams/Counting-v0", kp="3e-5", buffer_size=10, batch_size=8, distill="none"
    )
    assert model.lambda_controller.kp == 3e-5 and CountingEnv.built >= 1  # converted, then built


def test_numpy_scalars_paths_and_namedtuples_are_accepted_as_sb3_takes_them(tmp_path):
    import numpy as np
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

    numpy_values = {"seed": np.int64(3), "gamma": np.float32(0.5), "use_sde": np.bool_(False)}
    checked = check_hyperparams(SymVDSAC, {**numpy_values, "tensorboard_log": tmp_path})
    assert checked == {"seed": 3, "gamma": 0.5, "use_sde": False, "tensorboard_log": tmp_path}
    assert type(checked["seed"]) is int
    freq = TrainFreq(4, TrainFrequencyUnit.STEP)
    assert coerce(freq, tuple[int, TrainFrequencyUnit]) is freq


# ------------------------------------------------------------------------------------------------------ value ranges
@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"buffer_size": 0}, "buffer_size=0 is out of range: expected buffer_size >= 1"),
        ({"batch_size": -1}, "batch_size=-1 is out of range: expected batch_size >= 1"),
        (
            {"batch_size": 128, "buffer_size": 100},
            "batch_size=128 > buffer_size=100: expected batch_size <= buffer_size",
        ),
        ({"batch_size": 200_000}, "batch_size=200000 > buffer_size=100000"),  # against the default buffer_size
        ({"eval_freq": 0}, "eval_freq=0 is out of range: expected eval_freq >= 1"),
        ({"gamma": 2.0}, "gamma=2.0 is out of range: expected 0 <= gamma <= 1"),
        ({"tau": 0.0}, "tau=0.0 is out of range: expected 0 < tau <= 1"),
        ({"kp": float("nan")}, "kp=nan is out of range: expected kp finite"),
        ({"kd": float("inf")}, "kd=inf is out of range: expected kd >= 0"),
        ({"lambda_max": -1}, "lambda_max=-1.0 is out of range: expected lambda_max >= 0"),
        ({"lambda_init": 3.0}, "lambda_init=3.0 > lambda_max=2.2: expected lambda_init <= lambda_max"),
        ({"ema_factor": 0.0}, "ema_factor=0.0 is out of range: expected 0 < ema_factor <= 1"),
        ({"train_freq": (0, "step")}, "train_freq=(0, 'step') is out of range: expected train_freq >= 1"),
        ({"learning_rate": -3e-4}, "learning_rate=-0.0003 is out of range: expected learning_rate > 0"),
        ({"target_reward": float("inf")}, "target_reward=inf is out of range: expected target_reward finite"),
    ],
)
def test_values_out_of_range_are_refused_in_one_line_before_the_env_is_built(bad, message):
    import gymnasium as gym

    if "test_hyperparams/Counting-v0" not in gym.registry:
        gym.register("test_hyperparams/Counting-v0", entry_point=CountingEnv)
    CountingEnv.built = 0
    with pytest.raises(ValueError, match=re.escape(f"SymVDSAC: {message}")) as error:
        SymVDSAC("CnnPolicy", "test_hyperparams/Counting-v0", **bad)
    assert "\n" not in str(error.value)
    assert CountingEnv.built == 0
    with pytest.raises(ValueError, match=re.escape(message)):
        check_hyperparams(SymVDSAC, bad)  # the zoo's and the sweep CLI's early check


def test_values_in_range_and_non_numbers_pass_the_range_check():
    fine = {"gamma": 1.0, "tau": 1.0, "gradient_steps": -1, "ent_coef": "auto_0.1", "learning_rate": lambda _: 1e-4}
    assert check_hyperparams(SymVDSAC, {**fine, "kp": -0.5, "train_freq": (4, "step"), "lambda_init": 0.0}).keys() >= {
        "gamma",
        "kp",
    }
    check_value_ranges({"lambda_eval_freq": 1, "target_reward": None, "policy_kwargs": {"n_hidden": 0}}, "x")
    with pytest.raises(ValueError, match=r"^x: lambda_eval_freq=0 is out of range: expected lambda_eval_freq >= 1$"):
        check_value_ranges({"lambda_eval_freq": 0}, "x")


def test_a_preset_refuses_a_run_length_of_zero_or_less():
    with pytest.raises(ValueError, match=r"preset: total_timesteps=-5 is out of range: expected total_timesteps >= 1"):
        Preset(total_timesteps=-5)
    with pytest.raises(ValueError, match=r"task_timesteps=\{'block_reaching': 0\} is out of range"):
        Preset(total_timesteps=10).with_overrides({"task_timesteps": {"block_reaching": 0}})


def test_learn_with_a_negative_length_raises_and_stores_nothing():
    from stable_baselines3.common.env_util import make_vec_env
    from toy_env import BiasedTeacher

    env = make_vec_env(ToyReachGraspEnv, n_envs=1, seed=0)
    model = SymVDSAC("MlpPolicy", env, teacher=BiasedTeacher(), distill="naive", n_demo_episodes=3, batch_size=8)
    with pytest.raises(ValueError, match=r"learn: total_timesteps must be >= 0, got -5"):
        model.learn(-5)
    assert model.replay_buffer.size() == 0 and not model.demos_collected
    model.learn(4)
    buffer = model.replay_buffer
    assert buffer.is_demo[: buffer.pos].sum() == model._demo_steps  # every demonstration row is kept
