"""``python -m sb3_symvd.zoo train|optimize|enjoy [plugin flags] [rl-zoo3 flags]``.

Registers the plugin's algorithms and samplers into rl-zoo3 (:func:`sb3_symvd.zoo.register`), then hands over to
rl-zoo3's own ``train()`` / ``enjoy()``: every rl-zoo3 flag works as documented there. rl-zoo3's ``--gym-packages``
is imported after the ``--algo`` choices are fixed, too late to register an algorithm, hence this entry point.

Added on top of rl-zoo3:

* ``--preset paper|cpu`` (train/optimize): without ``-conf``, the hyperparameters of a plugin algorithm (and of
  ``sac``) come from ``zoo_configs/<algo>.yml`` (paper sizes) or ``zoo_configs/cpu/<algo>.yml`` (CPU preset).
* ``--search-space NAME=LOW,HIGH ...`` and ``--kp-sign both|paper|reference`` (optimize): the K_P/K_D search space.
* ``optimize`` is ``train -optimize``; ``enjoy`` reads ``-f logs`` unless ``-f`` is given (rl-zoo3's default folder
  is its pretrained-agents folder, with a download from the Hugging Face hub as fallback).
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import importlib.util
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import partial
from types import SimpleNamespace
from typing import Any

from sb3_symvd.common.cli import HelpFormatter, package_env_id
from sb3_symvd.extras import MissingExtraError, install_hint
from sb3_symvd.zoo.config_files import PRESETS, default_config
from sb3_symvd.zoo.errors import ZooConfigError, ZooRunError
from sb3_symvd.zoo.registry import ZOO_ALGO_CONFIGURATIONS, register
from sb3_symvd.zoo.sampler import parse_search_space

COMMANDS = ("train", "optimize", "enjoy")


def plugin_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_symvd.zoo {train,optimize,enjoy}",
        description="Plugin flags; all other flags are rl-zoo3's (listed below).",
        add_help=False,
        allow_abbrev=False,
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--preset", choices=PRESETS, default=None, help="zoo_configs preset (default: paper)")
    parser.add_argument(
        "--search-space",
        nargs="+",
        metavar="NAME=LOW,HIGH",
        help="K_P/K_D search ranges, NAME in kp (|K_P|), kd, lambda_max, ema_factor",
    )
    parser.add_argument(
        "--kp-sign", choices=("both", "paper", "reference"), default="both", help="sign convention(s) of K_P searched"
    )
    return parser


def _flag_value(args: Sequence[str], *names: str) -> str | None:
    """The value of the last ``--name value`` / ``--name=value`` among ``args``, or None."""
    value = None
    for i, arg in enumerate(args):
        name, sep, inline = arg.partition("=")
        if name in names:
            value = inline if sep else (args[i + 1] if i + 1 < len(args) else None)
    return value


def _with_env_id(args: list[str]) -> list[str]:
    """``--env block_reaching`` (a task key, as the other command lines take) -> rl-zoo3's ``--env`` env id."""
    out = list(args)
    for i, arg in enumerate(out):
        name, sep, value = arg.partition("=")
        if name == "--env" and sep:
            out[i] = f"--env={package_env_id(value)}"
        elif name == "--env" and i + 1 < len(out):
            out[i + 1] = package_env_id(out[i + 1])
    return out


@contextmanager
def _handover(args: list[str]) -> Iterator[None]:
    """rl-zoo3 parses ``sys.argv`` and builds its ``ExperimentManager``: give it ours for the duration of the call."""
    import rl_zoo3.train

    from sb3_symvd.zoo.experiment import ZooExperimentManager

    saved_argv, saved_manager = sys.argv, rl_zoo3.train.ExperimentManager
    sys.argv = ["sb3_symvd.zoo", *args]
    rl_zoo3.train.ExperimentManager = ZooExperimentManager
    try:
        yield
    finally:
        sys.argv, rl_zoo3.train.ExperimentManager = saved_argv, saved_manager


@contextmanager
def _loading_without_buffer(algo: str | None) -> Iterator[None]:
    """rl-zoo3's ``enjoy`` loads SB3's off-policy algorithms with a one-row buffer, but only those it lists by name:
    load every algorithm through ``load_for_inference`` (the plugin's too) for the duration of the call."""
    from rl_zoo3.utils import ALGOS

    from sb3_symvd.teachers.policy import load_for_inference

    algo_class = ALGOS.get(algo) if algo else None
    if algo_class is None:
        yield
        return
    ALGOS[algo] = SimpleNamespace(load=partial(load_for_inference, algo_class))
    try:
        yield
    finally:
        ALGOS[algo] = algo_class


def check_env_id(zoo_args: Sequence[str]) -> None:
    """``--env`` must be a registered Gymnasium id (rl-zoo3 would raise a traceback later); with
    ``--gym-packages`` the id may be registered by those packages, and rl-zoo3 checks it after importing them."""
    import gymnasium as gym

    env_id = _flag_value(zoo_args, "--env")
    if env_id is None or env_id in gym.registry or _flag_value(zoo_args, "--gym-packages") is not None:
        return
    close = difflib.get_close_matches(env_id, list(gym.registry), n=3)
    hint = f"did you mean {' or '.join(map(repr, close))}?" if close else "register it, or pass --gym-packages"
    raise ZooConfigError(f"--env {env_id!r} is not a registered Gymnasium env id: {hint}")


@contextmanager
def _model_path_errors_as_config_errors() -> Iterator[None]:
    """rl-zoo3's ``enjoy`` raises (a traceback, exit 1) when ``-f`` holds no run or no model: a one-line error."""
    import rl_zoo3.enjoy

    find = rl_zoo3.enjoy.get_model_path

    def checked(*args: Any, **kwargs: Any) -> tuple[str, str, str]:
        try:
            return find(*args, **kwargs)
        except (AssertionError, ValueError) as error:
            raise ZooConfigError(f"enjoy: {error} (train one first, or pass -f/--exp-id of a run)") from None

    rl_zoo3.enjoy.get_model_path = checked
    try:
        yield
    finally:
        rl_zoo3.enjoy.get_model_path = find


def run(argv: Sequence[str] | None = None) -> int:
    """The command line (``python -m sb3_symvd.zoo``, ``symvd-zoo``): :func:`main` with its errors as one line on
    stderr and the exit status of :mod:`sb3_symvd.zoo.__main__`."""
    try:
        main(argv)
    except (ZooConfigError, MissingExtraError) as error:
        print(f"sb3_symvd.zoo: error: {error}", file=sys.stderr)
        return 2
    except ZooRunError as error:
        print(f"sb3_symvd.zoo: failed: {error}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> None:
    """Run ``train``, ``optimize`` or ``enjoy`` with ``argv`` (default: ``sys.argv[1:]``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        raise ZooConfigError(f"usage: python -m sb3_symvd.zoo {{{','.join(COMMANDS)}}} [flags]; got {argv[:1]}")
    command, rest = argv[0], argv[1:]
    parser = plugin_parser()
    if "-h" in rest or "--help" in rest:
        parser.print_help()
        print()
        if importlib.util.find_spec("rl_zoo3") is None:  # our flags are all a bare install can list
            print(f"rl-zoo3's own flags (and any run) need rl-zoo3: {install_hint('zoo')}")
            return
    ours, zoo_args = parser.parse_known_args(rest)
    try:
        search_space = parse_search_space(ours.search_space, ours.kp_sign)
    except ValueError as error:
        raise ZooConfigError(str(error)) from None
    register(search_space)
    importlib.import_module("sb3_symvd.envs")  # registers the symvd/ env ids before rl-zoo3 checks --env
    check_env_id(zoo_args)
    zoo_args = _with_env_id(zoo_args)

    if command == "enjoy":
        from rl_zoo3.enjoy import enjoy

        if _flag_value(zoo_args, "-f", "--folder") is None:
            zoo_args += ["-f", "logs"]
        algo = _flag_value(zoo_args, "--algo")
        with _handover(zoo_args), _loading_without_buffer(algo), _model_path_errors_as_config_errors():
            enjoy()
        return

    if command == "optimize" and not {"-optimize", "--optimize-hyperparameters"} & set(zoo_args):
        zoo_args.insert(0, "-optimize")
    has_conf = _flag_value(zoo_args, "-conf", "--conf-file") is not None
    if has_conf and ours.preset is not None:
        raise ZooConfigError("--preset chooses a file of zoo_configs/ and -conf names one: give only one of them")
    algo = _flag_value(zoo_args, "--algo")
    if not has_conf and algo in ZOO_ALGO_CONFIGURATIONS:
        zoo_args += ["-conf", str(default_config(algo, ours.preset or "paper"))]
    from rl_zoo3.train import train

    with _handover(zoo_args):
        train()
