"""What the package's command lines share: ``--help`` with defaults and plain-text descriptions, one syntax for env
kwargs (rl-zoo3's ``--env-kwargs obs_size:64 max_episode_steps:20``), and tasks given as keys or env ids."""

from __future__ import annotations

import argparse
import ast
import json
import logging
from collections.abc import Sequence
from typing import Any

logger = logging.getLogger(__name__)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """``--help`` shows each flag's default (unless it is ``None`` or the help text names it already) and keeps the
    description's line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or "default" in text:
            return text
        return super()._get_help_string(action)


def plain(docstring: str | None) -> str:
    """A module docstring as ``--help`` text: the RST double backticks and ``:mod:``-style roles dropped."""
    text = (docstring or "").replace("``", "")
    for role in (":mod:", ":func:", ":class:", ":data:", ":meth:"):
        text = text.replace(role, "")
    return text.replace("`", "")


class EnvKwargs(argparse.Action):
    """``--env-kwargs key:value [key:value ...]``, rl-zoo3's syntax (values read as Python literals: ``obs_size:64``,
    ``init_sector:(0,1.57)``, ``render_mode:'rgb_array'``). The older JSON form (``'{"obs_size": 64}'``) is still
    accepted, with a deprecation warning (logging)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any):
        kwargs.setdefault("nargs", "+")
        kwargs.setdefault("default", {})
        kwargs.setdefault("metavar", "KEY:VALUE")
        super().__init__(option_strings, dest, **kwargs)

    def __call__(
        self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any, option_string: Any = None
    ) -> None:
        try:
            setattr(namespace, self.dest, parse_env_kwargs(values))
        except ValueError as error:
            parser.error(f"{option_string}: {error}")


def parse_env_kwargs(items: Sequence[str]) -> dict[str, Any]:
    """``["obs_size:64", "max_episode_steps:20"]`` -> ``{"obs_size": 64, "max_episode_steps": 20}``; a single JSON
    object (the older syntax) is accepted with a deprecation warning. Raises ``ValueError`` naming the bad item."""
    if len(items) == 1 and items[0].lstrip().startswith("{"):
        try:
            kwargs = json.loads(items[0])
        except json.JSONDecodeError as error:
            raise ValueError(f"not JSON ({error}): {items[0]!r}") from None
        logger.warning(
            "--env-kwargs as JSON is deprecated; write it as key:value pairs, as rl-zoo3 does: --env-kwargs %s",
            " ".join(f"{key}:{value!r}" for key, value in kwargs.items()),
        )
        return kwargs
    kwargs = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"expected key:value (e.g. obs_size:64), got {item!r}")
        try:
            kwargs[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            kwargs[key] = value  # a bare word: a string (render_mode:rgb_array)
    return kwargs


def task_key(name: str) -> str:
    """A package task given as key (``block_pulling``), name (``BlockPulling``) or env id
    (``symvd/BlockPulling-v0``) -> its key; ``argparse`` type (a one-line error listing the tasks)."""
    from sb3_symvd.envs import TASK_TABLE, env_id  # noqa: PLC0415 (keeps the envs out of --help)

    try:
        gym_id = env_id(name)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return next(task.key for task in TASK_TABLE.values() if task.id == gym_id)


def package_env_id(name: str) -> str:
    """A package task in any form :func:`task_key` takes -> its env id; any other name is passed on unchanged (a
    gymnasium id of another package)."""
    from sb3_symvd.envs import env_id  # noqa: PLC0415

    try:
        return env_id(name)
    except ValueError:
        return name
