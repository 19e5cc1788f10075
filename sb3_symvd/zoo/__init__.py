"""rl-zoo3 integration: the paper's configurations as zoo algorithms, K_P/K_D tuning with Optuna.

``python -m sb3_symvd.zoo train|optimize|enjoy`` (:mod:`sb3_symvd.zoo.cli`); :func:`register` for scripts that
call rl-zoo3 themselves.
"""

from sb3_symvd.zoo.errors import ZooConfigError
from sb3_symvd.zoo.registry import ZOO_ALGO_CONFIGURATIONS, register
from sb3_symvd.zoo.sampler import PDSearchSpace, parse_search_space

__all__ = ["ZOO_ALGO_CONFIGURATIONS", "PDSearchSpace", "ZooConfigError", "parse_search_space", "register"]
