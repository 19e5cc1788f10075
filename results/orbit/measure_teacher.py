"""The world-frame-bias teacher of the orbit experiment, measured: its reward and the learned teacher's over the same
100 seeded episodes, and on the states the biased teacher visits, how much of its bias the C4 orbit label keeps.

    OMP_NUM_THREADS=1 python results/orbit/measure_teacher.py --task block_reaching \
        --out results/orbit/world_bias_teacher_block_reaching.json

``residual_bias``: mean over visited states of ``|a_bar_biased(s) - a_bar_learned(s)|`` on ``(dx, dy)`` (zero where no
clip binds); ``clipped_fraction``: the share of states where some ``a_T(L_g s) + b`` leaves the action box.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_symvd.experiments import get_preset
from sb3_symvd.experiments.runs import env_id_for
from sb3_symvd.symmetry import SymmetryGroup
from sb3_symvd.teachers import WorldBiasTeacher, evaluate_teacher, make_seeded_vec_env, make_teacher


class OrbitProbe(WorldBiasTeacher):
    """The biased teacher, recording the orbit labels of the biased and the unbiased teacher at each state it visits."""

    group = SymmetryGroup(4)

    def act(self, env, observations):
        orbit = self.group.orbit_observations(th.as_tensor(observations)).numpy()
        base = self.teacher.act_on_observations(orbit.reshape(-1, *orbit.shape[2:]))
        shifted = base.astype(np.float64)
        shifted[:, list(self.layout.planar)] += self.bias
        self.clipped.extend(
            ((shifted < self.low) | (shifted > self.high))
            .reshape(self.group.order, len(observations), -1)
            .any(axis=(0, 2))
        )
        unbiased = self.group.orbit_average(base.reshape(self.group.order, len(observations), -1))
        biased = self.group.orbit_average(self.transform(base).reshape(self.group.order, len(observations), -1))
        planar = list(self.layout.planar)
        self.residual.extend(np.linalg.norm(biased[:, planar] - unbiased[:, planar], axis=1))
        return super().act(env, observations)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="block_reaching")
    parser.add_argument("--preset", default="cpu_lightweight_world_bias")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--bias", type=float, nargs=2, default=None, help="(b_x, b_y) instead of the preset's")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    th.set_num_threads(1)
    preset = get_preset(args.preset)
    spec = preset.teacher_for(args.task)
    if args.bias is not None:
        spec["bias"] = list(args.bias)
    biased = make_teacher(spec)
    probe = OrbitProbe(biased.teacher, biased.bias, biased.layout, biased.low, biased.high)
    probe.clipped, probe.residual = [], []
    record = {"task": args.task, "preset": args.preset, "spec": spec, "episodes": args.episodes, "seed": args.seed}
    for name, teacher in (("learned", biased.teacher), ("world_bias", probe)):
        env = make_seeded_vec_env(env_id_for(args.task), 1, args.seed, preset.env_kwargs)
        started = time.process_time()
        record[name] = {
            **evaluate_teacher(teacher, env, args.episodes).summary(),
            "cpu_s": round(time.process_time() - started, 1),
        }
        env.close()
    record["world_bias"]["clipped_fraction"] = float(np.mean(probe.clipped))
    record["world_bias"]["residual_bias"] = float(np.mean(probe.residual))
    record["world_bias"]["bias_norm"] = float(np.linalg.norm(probe.bias))
    Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
