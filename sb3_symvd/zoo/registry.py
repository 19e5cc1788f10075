"""Registration of the plugin's algorithms and samplers into rl-zoo3's registries.

rl-zoo3 picks the algorithm class from ``rl_zoo3.utils.ALGOS[--algo]``, the YAML file from the algorithm name, the
log folder ``logs/<algo>/`` from it too, and the Optuna sampler from ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``
(``HYPERPARAMS_CONVERTER`` to reload a trial with ``--trial-id``). So each paper configuration is its own algorithm
name (:data:`ZOO_ALGO_CONFIGURATIONS`), all mapped to :class:`~sb3_symvd.SymVDSAC`; the configuration itself
(policy, ``distill``, ``lambda_schedule``, teacher) lives in ``zoo_configs/<algo>.yml``. The paper's NoDistill+NonEqui
baseline is ``nodistill_sac`` (SymVDSAC with ``distill="none"``: SAC on a replay buffer pre-filled with the teacher's
demonstrations, as every configuration of the paper); ``sac`` stays rl-zoo3's own SB3 SAC from an empty buffer. The
PD sampler is registered for the configurations whose lambda is adaptive.
"""

from __future__ import annotations

import importlib

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_symvd.experiments.configs import CONFIGURATIONS, Configuration
from sb3_symvd.extras import import_optional
from sb3_symvd.symvd_sac import SymVDSAC
from sb3_symvd.zoo.sampler import PDSearchSpace, convert_pd_params

#: What needs rl-zoo3 (the ``zoo`` extra), as the missing-extra message names it.
RL_ZOO3_FEATURE = "the rl-zoo3 entry point (python -m sb3_symvd.zoo)"

#: zoo algorithm name -> configuration name in :data:`sb3_symvd.experiments.configs.CONFIGURATIONS`.
#: ``sac`` is rl-zoo3's own SB3 SAC (with rl-zoo3's SAC sampler, no demonstrations); the others run SymVDSAC.
ZOO_ALGO_CONFIGURATIONS: dict[str, str] = {
    "sac": "sac",
    "nodistill_sac": "sac",
    "naive_sac": "naive",
    "symvd_sac": "symvd",
    "naive_equi_sac": "naive_equi",
    "naive_sac_const": "naive_constant",
}


def symvd_configurations() -> dict[str, Configuration]:
    """The zoo algorithms that SymVDSAC runs, with their configuration."""
    return {name: CONFIGURATIONS[config] for name, config in ZOO_ALGO_CONFIGURATIONS.items() if name != "sac"}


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
    :raises MissingExtraError: rl-zoo3 is not installed (the ``zoo`` extra).
    """
    hyperparams_opt = import_optional("rl_zoo3.hyperparams_opt", extra="zoo", feature=RL_ZOO3_FEATURE)
    algos = import_optional("rl_zoo3.utils", extra="zoo", feature=RL_ZOO3_FEATURE).ALGOS
    sampler = search_space or PDSearchSpace()
    symvd = symvd_configurations()
    for name, configuration in symvd.items():
        algos[name] = SymVDSAC
        if configuration.lambda_schedule == "pd" and configuration.distill != "none":
            hyperparams_opt.HYPERPARAMS_SAMPLER[name] = sampler
            hyperparams_opt.HYPERPARAMS_CONVERTER[name] = convert_pd_params
    teachers = _teacher_algorithms()
    algos.update(teachers)
    return [*symvd, *teachers]
