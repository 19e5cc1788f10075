"""Measure C8's equivariance error under 45 degree turns of smooth images, for 10 initialisations (the bounds that
``tests/test_groups.py`` pins), next to the C4 network's error under the same turns (C4 is not built for them).

Run from the repository root: ``python results/groups/c8_equivariance.py`` -> ``results/groups/c8_equivariance.json``.
Relative errors ``||f(L_g s) - rho(g) f(s)|| / ||f(s)||`` on :func:`tests.test_groups.smooth_images` (4 images of
2x32x32, blobs of 2.5 px within 0.3 side of the centre), the test's tiny policy (strided encoder, 8 fields).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root, for tests.test_groups

from sb3_symvd.common.equivariant import GroupConv, LiftingConv  # noqa: E402
from sb3_symvd.symmetry import GroupElement  # noqa: E402
from sb3_symvd.symvd_sac.policies import EquiCnnPolicy  # noqa: E402
from tests.test_groups import (  # noqa: E402
    ACTIONS,
    C8,
    IMAGE,
    TINY,
    c8_errors,
    relative_error,
    smooth_images,
)

SEEDS = range(10)
EIGHTH_TURN = GroupElement(1)


def layer_errors(seed: int, obs: th.Tensor) -> dict[str, float]:
    th.manual_seed(seed)
    lift, conv = LiftingConv(2, 4, 3, 1, 1, group=C8), GroupConv(4, 4, 3, 1, 1, group=C8)
    with th.no_grad():
        lifted = lift(obs)
        lifted_turned = C8.transform_regular(lifted, EIGHTH_TURN)
        return dict(
            lifting=relative_error(lift(C8.transform_image(obs, EIGHTH_TURN)), lifted_turned),
            group_conv=relative_error(conv(lifted_turned), C8.transform_regular(conv(lifted), EIGHTH_TURN)),
        )


def smooth_filter_errors(seed: int, obs: th.Tensor, kernel_size: int) -> dict[str, float]:
    """The lifting convolution's error with random filters against smooth ones (a Gaussian times its x coordinate,
    random amplitudes): how much of C8's error is the bilinear turn of unsmooth small filters."""
    th.manual_seed(seed)
    lift = LiftingConv(2, 4, kernel_size, 1, kernel_size // 2, group=C8)
    centred = th.arange(kernel_size) - (kernel_size - 1) / 2
    rows, cols = th.meshgrid(centred, centred, indexing="ij")
    smooth = rows * th.exp(-(rows**2 + cols**2) / (kernel_size / 3) ** 2) * th.randn(4, 2, 1, 1)
    errors = {}
    with th.no_grad():
        for name, weight in (("random", lift.weight.clone()), ("smooth", smooth)):
            lift.weight.copy_(weight)
            expected = C8.transform_regular(lift(obs), EIGHTH_TURN)
            errors[f"{kernel_size}x{kernel_size} {name}"] = relative_error(
                lift(C8.transform_image(obs, EIGHTH_TURN)), expected
            )
    return errors


def policy_errors(seed: int, group: str, obs: th.Tensor) -> dict[str, float]:
    th.manual_seed(seed)
    return c8_errors(EquiCnnPolicy(IMAGE, ACTIONS, lambda _: 1e-3, **TINY, group=group), obs, EIGHTH_TURN)


def summary(rows: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    return {
        key: dict(median=float(np.median([r[key] for r in rows])), max=float(max(r[key] for r in rows)))
        for key in rows[0]
    }


def main() -> None:
    obs = smooth_images()
    results = {
        "what": "relative equivariance error under a 45 degree turn, smooth 2x32x32 images, 10 initialisations",
        "C8 layers": summary([layer_errors(seed, obs) for seed in SEEDS]),
        "C8 lifting conv, random vs smooth filters": summary(
            [{k: v for size in (3, 5, 7) for k, v in smooth_filter_errors(seed, obs, size).items()} for seed in SEEDS]
        ),
        "C8 policy": summary([policy_errors(seed, "C8", obs) for seed in SEEDS]),
        # C4's planar log-stds swap under quarter turns only; under 45 degrees no invariant reference exists for them
        "C4 policy": {
            k: v for k, v in summary([policy_errors(seed, "C4", obs) for seed in SEEDS]).items() if k != "log_std"
        },
    }
    path = Path(__file__).with_suffix(".json")
    path.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
