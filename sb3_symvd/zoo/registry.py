"""Registration of the plugin's algorithms and samplers into rl-zoo3's registries.

rl-zoo3 picks the algorithm class from ``rl_zoo3.utils.ALGOS[--algo]``, the YAML file from the algorithm name, the
log folder ``logs/<algo>/`` from it too, and the Optuna sampler from ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``
(``HYPERPARAMS_CONVERTER`` to reload a trial with ``--trial-id``). So each paper configuration is its own algorithm
name, all mapped to :class:`~sb3_symvd.SymVDSAC`; the configuration itself (policy, ``distill``,
``lambda_schedule``, teacher) lives in ``zoo_configs/<algo>.yml``. Plain SAC keeps rl-zoo3's own ``sac``.
"""

from __future__ import annotations

import importlib

from rl_zoo3 import hyperparams_opt
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_symvd.symvd_sac import SymVDSAC
from sb3_symvd.zoo.sampler import PDSearchSpace, convert_pd_params

#: Paper configurations run by SymVDSAC: algorithm name -> (what it is, whether lambda is adaptive).
SYMVD_CONFIGURATIONS: dict[str, tuple[str, bool]] = {
    "symvd_sac": ("SymVD: EquiCnnPolicy + symmetric distillation + adaptive lambda", True),
    "naive_sac": ("NaiveDistill+NonEqui: CnnPolicy + naive distillation + adaptive lambda", True),
    "naive_equi_sac": ("NaiveDistill+Equi: EquiCnnPolicy + naive distillation + adaptive lambda", True),
    "naive_sac_const": ("ablation: CnnPolicy + naive distillation + constant lambda = 1", False),
    "equi_sac": ("NoDistill+Equi: EquiCnnPolicy, SAC loss only (teacher demos still pre-fill the buffer)", False),
}

#: Teacher algorithms of the package, registered when their modules exist: name -> (module, class name).
TEACHER_ALGORITHMS: dict[str, tuple[str, str]] = {
    "drqfd": ("sb3_symvd.drqfd", "DrQfD"),
    "td3bc": ("sb3_symvd.td3bc", "TD3BC"),
}


def _teacher_algorithms() -> dict[str, type[BaseAlgorithm]]:
    """The teacher algorithms importable right now (a missing module is skipped; a broken one raises)."""
    found = {}
    for name, (module_name, class_name) in TEACHER_ALGORITHMS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name == module_name:
                continue
            raise
        algo_class = getattr(module, class_name, None)
        if algo_class is not None:
            found[name] = algo_class
    return found


def register(search_space: PDSearchSpace | None = None) -> list[str]:
    """Add the plugin's algorithms to rl-zoo3's ``ALGOS`` and the PD sampler to its sampler registry.

    Idempotent. ``search_space`` replaces the default ranges of the K_P/K_D sampler.

    :return: the algorithm names registered.
    """
    sampler = search_space or PDSearchSpace()
    for name, (_, adaptive) in SYMVD_CONFIGURATIONS.items():
        ALGOS[name] = SymVDSAC
        if adaptive:
            hyperparams_opt.HYPERPARAMS_SAMPLER[name] = sampler
            hyperparams_opt.HYPERPARAMS_CONVERTER[name] = convert_pd_params
    teachers = _teacher_algorithms()
    ALGOS.update(teachers)
    return [*SYMVD_CONFIGURATIONS, *teachers]
