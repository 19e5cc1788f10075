"""One syntax across the command lines: env kwargs as rl-zoo3's ``key:value`` pairs (the older JSON accepted with a
deprecation warning), tasks as keys or env ids everywhere, and the console scripts beside ``python -m``."""

import argparse
import configparser
import importlib
import logging
from pathlib import Path

import pytest

from sb3_symvd.common.cli import parse_env_kwargs, task_key
from sb3_symvd.demo import build_parser as demo_parser
from sb3_symvd.experiments.cli import build_parser as experiments_parser
from sb3_symvd.teachers.__main__ import build_parser as teachers_parser
from sb3_symvd.zoo.cli import _with_env_id

REPO = Path(__file__).resolve().parents[1]


def test_env_kwargs_are_key_value_pairs_with_python_literals():
    kwargs = parse_env_kwargs(["obs_size:64", "init_sector:(0, 1.5)", "render_mode:rgb_array", "dtheta_scale:0.5"])
    assert kwargs == {"obs_size": 64, "init_sector": (0, 1.5), "render_mode": "rgb_array", "dtheta_scale": 0.5}
    with pytest.raises(ValueError, match=r"expected key:value \(e.g. obs_size:64\), got 'obs_size=64'"):
        parse_env_kwargs(["obs_size=64"])


def test_the_older_json_env_kwargs_still_work_with_a_deprecation_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="sb3_symvd.common.cli"):
        assert parse_env_kwargs(['{"obs_size": 64, "max_episode_steps": 20}']) == {
            "obs_size": 64,
            "max_episode_steps": 20,
        }
    assert "deprecated" in caplog.text and "--env-kwargs obs_size:64 max_episode_steps:20" in caplog.text


@pytest.mark.parametrize("name", ["block_pulling", "BlockPulling", "symvd/BlockPulling-v0"])
def test_a_task_is_named_by_key_or_env_id(name):
    assert task_key(name) == "block_pulling"


def test_an_unknown_task_is_one_line_naming_the_tasks():
    with pytest.raises(argparse.ArgumentTypeError, match="unknown task 'block_juggling'; valid tasks: BlockInBowl"):
        task_key("block_juggling")


def test_every_command_line_takes_keys_ids_and_key_value_env_kwargs():
    teachers = teachers_parser().parse_args(
        ["calibrate", "--env", "block_reaching", "--env-kwargs", "obs_size:32", "max_episode_steps:5"]
    )
    assert teachers.env == "symvd/BlockReaching-v0" and teachers.env_kwargs == {"obs_size": 32, "max_episode_steps": 5}
    assert teachers_parser().parse_args(["calibrate", "--env", "Pendulum-v1"]).env == "Pendulum-v1"  # not ours
    sweep = experiments_parser().parse_args(["run", "--tasks", "symvd/BlockReaching-v0", "block_pulling"])
    assert sweep.tasks == ["block_reaching", "block_pulling"]
    assert experiments_parser().parse_args(["run", "--tasks", "all"]).tasks == ["all"]
    assert demo_parser().parse_args(["--task", "symvd/DrawerOpening-v0"]).task == "drawer_opening"
    zoo = ["--algo", "symvd_sac", "--env", "block_reaching", "--env-kwargs", "obs_size:64"]
    assert _with_env_id(zoo) == [
        "--algo",
        "symvd_sac",
        "--env",
        "symvd/BlockReaching-v0",
        "--env-kwargs",
        "obs_size:64",
    ]
    assert _with_env_id(["--env=object_picking"]) == ["--env=symvd/ObjectPicking-v0"]


def test_console_scripts_point_at_the_command_lines():
    config = configparser.ConfigParser()
    config.read(REPO / "setup.cfg")
    scripts = dict(
        line.split(" = ") for line in config["options.entry_points"]["console_scripts"].splitlines() if line.strip()
    )
    assert set(scripts) == {"symvd-zoo", "symvd-experiments", "symvd-teachers", "symvd-demo"}
    for target in scripts.values():
        module, _, function = target.partition(":")
        assert callable(getattr(importlib.import_module(module), function)), target
