"""The rl-zoo3 hyperparameter files shipped with the package: ``sb3_symvd/zoo_configs/`` (package data).

``<algo>.yml`` holds the paper's sizes, ``<preset>/<algo>.yml`` another preset (``cpu/``); one entry per task id.
They are read with :mod:`importlib.resources`, so they are found after any kind of install. In a checkout,
``zoo_configs/`` at the top of the repository is a link to the same folder. A file of your own goes to rl-zoo3's
``-conf FILE``.
"""

from __future__ import annotations

import atexit
from contextlib import ExitStack
from importlib.resources import as_file, files
from importlib.resources.abc import Traversable
from pathlib import Path

from sb3_symvd.zoo.errors import ZooConfigError

#: Preset name -> its folder under ``zoo_configs/`` (the paper preset is the top level).
PRESET_FOLDERS: dict[str, str] = {"paper": ".", "cpu": "cpu"}
PRESETS: tuple[str, ...] = tuple(PRESET_FOLDERS)

# rl-zoo3 opens ``-conf`` by file name: a resource inside a zipped install is extracted once, kept until exit.
_extracted = ExitStack()
atexit.register(_extracted.close)


def shipped_configs() -> Traversable:
    """The ``zoo_configs/`` folder of the installed package."""
    return files("sb3_symvd") / "zoo_configs"


def config_resource(algo: str, preset: str) -> Traversable:
    """``zoo_configs/<algo>.yml`` for the paper preset, ``zoo_configs/<preset>/<algo>.yml`` otherwise."""
    if preset not in PRESET_FOLDERS:
        raise ZooConfigError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    folder = shipped_configs()
    return folder / f"{algo}.yml" if preset == "paper" else folder / PRESET_FOLDERS[preset] / f"{algo}.yml"


def default_config(algo: str, preset: str) -> Path:
    """The file-system path of the shipped hyperparameter file of ``algo`` under ``preset`` (for ``-conf``)."""
    resource = config_resource(algo, preset)
    if not resource.is_file():
        raise ZooConfigError(
            f"no shipped hyperparameter file {resource} for algo {algo!r} and preset {preset!r}; pass -conf FILE"
        )
    return _extracted.enter_context(as_file(resource))
