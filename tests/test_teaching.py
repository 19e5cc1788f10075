"""The shared teaching core: task default teachers, one warning on foreign envs, n-step labels, cut episodes."""

import logging
import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from toy_env import BiasedTeacher, ToyReachGraspEnv

from sb3_symvd import SymVDSAC
from sb3_symvd.common.buffers import TeacherLabelled, TeacherNStepReplayBuffer
from sb3_symvd.drqfd import DrQfD
from sb3_symvd.envs import TASK_TABLE, UNCALIBRATED_TEACHER, find_task
from sb3_symvd.experiments.configs import PAPER_TEACHER_REWARD, TASK_DEFAULT_TEACHERS, TASKS
from sb3_symvd.teachers import ImperfectTeacher

MLP = dict(net_arch=[16])
#: The smallest package envs: 16x16 heightmaps and 2-step episodes keep 100 demonstration episodes cheap.
TINY_TASK = dict(obs_size=16, max_episode_steps=2)


def _toy(n_envs=1, seed=0):
    return make_vec_env(ToyReachGraspEnv, n_envs=n_envs, seed=seed)


# ---------------------------------------------------------------------------------------------------- task table
def test_one_task_table_feeds_the_experiment_tables():
    assert TASKS == {task.key: task.id for task in TASK_TABLE.values()} and len(TASKS) == 7
    assert PAPER_TEACHER_REWARD["block_pulling"] == 0.287 and PAPER_TEACHER_REWARD["block_in_bowl"] == 0.514
    calibrated = {task.key for task in TASK_TABLE.values() if task.calibrated_teacher is not None}
    assert calibrated == {"block_reaching", "block_pulling"} and set(TASK_DEFAULT_TEACHERS) == set(TASKS)
    for task in TASK_TABLE.values():
        expected = task.calibrated_teacher if task.key in calibrated else UNCALIBRATED_TEACHER
        assert task.default_teacher == expected and task.default_teacher is not task.calibrated_teacher
        assert TASK_DEFAULT_TEACHERS[task.key] == expected


def test_the_task_of_an_env_is_found_by_its_id_or_its_class():
    from sb3_symvd.envs.block_reaching import BlockReachingEnv

    by_id = make_vec_env("symvd/BlockPulling-v0", env_kwargs=TINY_TASK)
    by_class = make_vec_env(BlockReachingEnv, env_kwargs=dict(obs_size=16))
    assert find_task(by_id).name == "BlockPulling" and find_task(by_class).name == "BlockReaching"
    assert find_task(gym.make("symvd/DrawerOpening-v0", obs_size=16)).name == "DrawerOpening"
    assert find_task(_toy()) is None and find_task(gym.make("Pendulum-v1")) is None


# ------------------------------------------------------------------------------------------ default teachers
def _learn_with_task_default(task_name: str) -> SymVDSAC:
    env = gym.make(TASK_TABLE[task_name].id, **TINY_TASK)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a package task: no "no teacher" warning
        model = SymVDSAC("EquiCnnPolicy", env)
        model.learn(1)
    return model


def _check_task_default(model: SymVDSAC, task_name: str) -> None:
    task = TASK_TABLE[task_name]
    assert model.teacher_source == "task" and model.teacher_spec == task.default_teacher
    assert isinstance(model.teacher, ImperfectTeacher) and model.distill == "symmetric"
    buffer = model.replay_buffer
    assert isinstance(buffer, TeacherLabelled) and model.demos_collected and model.teacher_reward is not None
    assert buffer.is_demo[: buffer.pos].sum() == 200  # 100 demonstration episodes of 2 steps
    assert np.isfinite(buffer.teacher_actions[: buffer.pos]).all()  # symmetric distillation labels every row
    assert model.logger.name_to_value["train/lambda"] == model.lambda_ == 1.0
    assert model.logger.name_to_value["teacher/spec"] == model.teacher_description  # no dump yet: still recorded
    assert model.teacher_description.endswith("(task default)")


def test_without_a_teacher_a_package_task_uses_its_default_teacher_and_saves_its_spec(tmp_path, capsys):
    model = _learn_with_task_default("BlockReaching")
    _check_task_default(model, "BlockReaching")
    assert model.teacher.bias_scale == TASK_TABLE["BlockReaching"].calibrated_teacher["bias_scale"]
    model.save(tmp_path / "model")
    loaded = SymVDSAC.load(tmp_path / "model", env=gym.make("symvd/BlockReaching-v0", **TINY_TASK), verbose=1)
    assert isinstance(loaded.teacher, ImperfectTeacher) and loaded.teacher_spec == model.teacher_spec
    assert loaded.teacher_source == "task" and loaded.teacher_reward == model.teacher_reward
    verbose = SymVDSAC("EquiCnnPolicy", gym.make("symvd/BlockReaching-v0", **TINY_TASK), verbose=1)
    assert "using BlockReaching's default teacher (calibrated teacher)" in capsys.readouterr().out
    assert verbose.teacher_spec == model.teacher_spec


def test_a_cnn_policy_student_on_a_package_task_takes_the_task_groups_mask():
    """``SymVDSAC("CnnPolicy", env)`` (configuration (2) with the default ``distill="symmetric"``): the policy has
    no group, so the mask comes from C4 acting on the env's declared action layout."""
    model = SymVDSAC("CnnPolicy", gym.make("symvd/BlockReaching-v0", obs_size=64, max_episode_steps=2))
    assert model._mask.tolist() == [1.0, 0.0, 0.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="declares no `action_layout`"):
        SymVDSAC("MlpPolicy", ToyReachGraspEnv(), teacher=BiasedTeacher(), distill="symmetric")


@pytest.mark.slow
@pytest.mark.parametrize("task_name", [name for name in TASK_TABLE if name != "BlockReaching"])
def test_the_design_card_usage_runs_on_every_task(task_name):
    """``SymVDSAC("EquiCnnPolicy", env).learn()`` with no teacher argument, on the other six tasks."""
    _check_task_default(_learn_with_task_default(task_name), task_name)


def test_a_learned_teacher_algorithm_on_a_foreign_env_without_demonstrator_warns_once_and_skips_demos(caplog):
    with caplog.at_level(logging.WARNING, logger="sb3_symvd"):
        model = DrQfD("DrQCnnPolicy", _toy(), demo_teacher=None, batch_size=16, policy_kwargs=MLP)
        model.learn(10)
    record = [r for r in caplog.records if "not one of this package's tasks" in r.getMessage()]
    assert len(record) == 1 and "plain SAC" in record[0].getMessage()
    assert model.teacher is None and model.teacher_reward is None
    assert model.replay_buffer.is_demo.sum() == 0


# -------------------------------------------------------------------------------------------------- n-step
def test_n_step_returns_keep_each_label_on_its_own_state():
    model = SymVDSAC(
        "MlpPolicy", _toy(2), teacher=BiasedTeacher(), distill="naive", n_steps=3, n_demo_episodes=4,
        policy_kwargs=MLP, batch_size=16, seed=0,
    )  # fmt: skip
    buffer = model.replay_buffer
    assert isinstance(buffer, TeacherNStepReplayBuffer) and (buffer.n_steps, buffer.gamma) == (3, model.gamma)
    model.learn(10)
    rows = np.arange(buffer.pos)
    samples = buffer._get_samples(np.repeat(rows, 2))  # both envs' rows (env indices are drawn at random)
    demo = samples.is_demo[:, 0] == 1
    assert demo.sum() > 0 and (~demo).sum() > 0
    # a demonstration row's action is the teacher's action at its own s_t, whatever the n-step window adds
    np.testing.assert_array_equal(samples.teacher_actions[demo].numpy(), samples.actions[demo].numpy())
    assert (samples.discounts < model.gamma).any()  # some windows are longer than one step


# ------------------------------------------------------------------------------------------------ cut episodes
def test_a_second_learn_with_reset_keeps_the_cut_episode_non_terminal_with_optimize_memory_usage():
    """``learn(reset_num_timesteps=True)`` resets the env mid-episode; SB3 then marks the last row of every env as
    terminal (``dones[pos - 1] = True``, for memory-optimised buffers). The row keeps its true next observation and
    must stay a non-terminal (bootstrapped) transition."""
    model = SymVDSAC(
        "MlpPolicy", _toy(), teacher=BiasedTeacher(), distill="naive", optimize_memory_usage=True,
        n_demo_episodes=1, policy_kwargs=MLP, batch_size=16, seed=0,
    )  # fmt: skip
    model.learn(3)
    buffer = model.replay_buffer
    cut, true_next_obs = buffer.pos - 1, model._last_obs.copy()
    assert not buffer.dones[cut, 0]  # 3 random steps never grasp the block: the episode is still running
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3's "last trajectory will be truncated" warning does not apply
        model.learn(3, reset_num_timesteps=True)
    assert buffer.dones[cut, 0]  # what SB3's truncation patch wrote ...
    sample = buffer._get_samples(np.array([cut]))
    assert sample.dones.item() == 0.0  # ... does not make the cut row terminal
    np.testing.assert_array_equal(sample.next_observations[0].numpy(), true_next_obs[0])
    assert not np.array_equal(true_next_obs[0], buffer.observations[cut + 1, 0])  # row + 1 is a fresh episode


class TransposedTeacher(BiasedTeacher):
    """Answers ``(d, n_envs)`` instead of ``(n_envs, d)``: the same number of values, in the wrong layout."""

    def act(self, env, observations):
        return super().act(env, observations).T


class SingleActionTeacher(BiasedTeacher):
    """Answers one ``(d,)`` action, as a single-env teacher may."""

    def act(self, env, observations):
        return super().act(env, observations)[0]


@pytest.mark.parametrize("n_envs", [2, 3])
def test_a_teacher_answer_of_the_wrong_shape_is_an_error_not_reshaped(n_envs):
    model = SymVDSAC("MlpPolicy", _toy(n_envs), teacher=TransposedTeacher(), distill="naive", n_demo_episodes=2)
    expected = rf"teacher .*TransposedTeacher.* at demonstration step 0 returned actions of shape \(5, {n_envs}\), "
    with pytest.raises(ValueError, match=expected + rf"expected \({n_envs}, 5\)$"):
        model.learn(2)
    assert model.replay_buffer.size() == 0  # no scrambled label was stored


def test_a_single_env_teacher_may_answer_one_action_but_not_for_two_envs():
    model = SymVDSAC("MlpPolicy", _toy(1), teacher=SingleActionTeacher(), distill="naive", n_demo_episodes=1)
    model.learn(2)
    assert model.demos_collected
    model = SymVDSAC("MlpPolicy", _toy(2), teacher=SingleActionTeacher(), distill="naive", n_demo_episodes=1)
    with pytest.raises(ValueError, match=r"returned actions of shape \(5,\), expected \(2, 5\)$"):
        model.learn(2)
