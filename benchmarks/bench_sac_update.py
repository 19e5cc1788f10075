"""Time one full SAC update (entropy, critic, actor, target; ``model.train(gradient_steps=1, batch_size=64)``) for
EquiCnnPolicy, SB3's own CnnPolicy, the CPU presets and an e2cnn build of the same fields, interleaved in one process.

Prints a markdown table: median ms/update, parameter counts (actor + critic, target excluded), FLOPs per update
(``torch.utils.flop_counter``), achieved GFLOP/s against a matmul peak measured in the same run, and the median
latency of a single-observation eval-mode ``predict``.

    python benchmarks/bench_sac_update.py                 # the full table (a few minutes on 2 cores)
    python benchmarks/bench_sac_update.py --reps 3 --only equi-cpu-64 sb3-cnn-64

``equi-*`` and ``e2cnn-*`` variants run SB3's ``SAC.train``; ``symvdsac-*`` variants run ``SymVDSAC.train``
(``distill="none"``), which freezes the critic for the actor loss, so the actor step skips the critic weight gradients
and the backward pass through the critic encoder. e2cnn (``pip install -e .[bench]``) needs a bool instead of a uint8
mask in ``basisexpansion_singleblock.py`` on recent torch; the patch is applied here at run time. escnn (``escnn-*``,
the maintained successor) needs ``lie_learn``, whose compiled module requires numpy < 2, and optionally ``py3nj``
(a Fortran build): run those variants from a separate environment (``python -m venv --system-site-packages``, then
``pip install "numpy<2" escnn``); where escnn does not import they are skipped with the reason.
"""

from __future__ import annotations

import argparse
import ctypes
import inspect
import statistics
import textwrap
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger
from torch.utils.flop_counter import FlopCounterMode

from sb3_symvd.experiments.configs import cnn_policy_kwargs
from sb3_symvd.symvd_sac.policies import CPU_PRESET_POLICY_KWARGS, EquiCnnExtractor, EquiCnnPolicy, encoder_spec

BATCH = 64
BUFFER = 2 * BATCH


class RandomImageEnv(gym.Env):
    """Spaces only (the replay buffer is filled directly): ``(2, side, side)`` float32 images, 5-d actions."""

    def __init__(self, side: int):
        self.observation_space = spaces.Box(0.0, 1.0, (2, side, side), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (5,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


# ------------------------------------------------------------------------------------------------------- allocator
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_MMAP_MAX = -1, -3, -4


def set_allocator(tuned: bool) -> None:
    """glibc ``mallopt``: ``tuned`` keeps freed memory (no mmap, no trim) so updates do not page-fault;
    otherwise the glibc defaults (128 KiB thresholds, mmap allowed)."""
    libc = ctypes.CDLL("libc.so.6")
    if tuned:
        libc.mallopt(_M_MMAP_MAX, 0)
        libc.mallopt(_M_TRIM_THRESHOLD, 2**30)
    else:
        libc.mallopt(_M_MMAP_MAX, 65536)
        libc.mallopt(_M_TRIM_THRESHOLD, 128 * 1024)
        libc.mallopt(_M_MMAP_THRESHOLD, 128 * 1024)


# ----------------------------------------------------------------------------------------------------------- e2cnn
def import_patched_e2cnn():
    """Import e2cnn and replace its uint8 masks by bool masks (torch >= 2 refuses uint8 indexing)."""
    from e2cnn.nn.modules.r2_conv import basisexpansion_singleblock as module

    cls = module.SingleBlockBasisExpansion
    if not getattr(cls, "_sb3_symvd_patched", False):
        source = textwrap.dedent(inspect.getsource(cls.__init__))
        source = source.replace("mask = mask.astype(np.uint8)", "mask = mask.astype(bool)")
        source = source.replace("full_mask[mask] = norms.to(torch.uint8)", "full_mask[mask] = norms")
        namespace: dict[str, Any] = {}
        exec(compile(source, module.__file__, "exec"), module.__dict__, namespace)  # noqa: S102
        cls.__init__ = namespace["__init__"]
        cls._sb3_symvd_patched = True
    import e2cnn

    return e2cnn


def import_escnn():
    """Import escnn (the maintained successor of e2cnn; needs numpy < 2 for its ``lie_learn`` dependency)."""
    import escnn

    return escnn


class E2cnnExtractor(EquiCnnExtractor):
    """The same regular fields as :class:`EquiCnnExtractor`, built from e2cnn ``R2Conv`` / ``PointwiseMaxPool``."""

    def __init__(
        self,
        observation_space: spaces.Box,
        n_hidden: int = 64,
        encoder: str = "reference",
        channels_last: bool = False,
        group: str = "C4",
    ):
        if group != "C4":
            raise ValueError(f"the e2cnn/escnn comparison encoders are built for C4 only, got group={group!r}")
        super().__init__(observation_space, n_hidden, encoder, channels_last)
        self.library = self.import_library()
        enn, gspace = self.library.nn, self.gspace()
        in_type = enn.FieldType(gspace, observation_space.shape[0] * [gspace.trivial_repr])
        self.in_type = in_type
        layers = []
        for fields, kernel, stride, padding, pool in encoder_spec(encoder, observation_space.shape[1], n_hidden):
            out_type = enn.FieldType(gspace, fields * [gspace.regular_repr])
            layers += [enn.R2Conv(in_type, out_type, kernel, padding=padding, stride=stride), enn.ReLU(out_type, True)]
            if pool:
                layers.append(self.max_pool(out_type))
            in_type = out_type
        self.cnn = enn.SequentialModule(*layers)

    @staticmethod
    def import_library():
        return import_patched_e2cnn()

    def gspace(self):
        return self.library.gspaces.Rot2dOnR2(4)

    def max_pool(self, field_type):
        return self.library.nn.PointwiseMaxPool(field_type, 2)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        if self.channels_last:
            observations = observations.contiguous(memory_format=th.channels_last)
        return self.cnn(self.library.nn.GeometricTensor(observations, self.in_type)).tensor.flatten(1)


class EscnnExtractor(E2cnnExtractor):
    """:class:`E2cnnExtractor` built from escnn (``rot2dOnR2``, ``PointwiseMaxPool2D``)."""

    @staticmethod
    def import_library():
        return import_escnn()

    def gspace(self):
        return self.library.gspaces.rot2dOnR2(4)

    def max_pool(self, field_type):
        return self.library.nn.PointwiseMaxPool2D(field_type, 2)


# -------------------------------------------------------------------------------------------------------- variants
def make_model(algo: type[SAC], policy: Any, side: int, device: str = "cpu", **kwargs: Any) -> SAC:
    model = algo(policy, RandomImageEnv(side), buffer_size=BUFFER, learning_starts=0, device=device, seed=0, **kwargs)
    model.set_logger(Logger(None, []))
    rng = np.random.default_rng(0)
    for _ in range(BUFFER):
        obs = rng.random((1, 2, side, side), dtype=np.float32)
        action = rng.uniform(-1, 1, (1, 5)).astype(np.float32)
        model.replay_buffer.add(obs, obs, action, rng.random(1), np.zeros(1), [{}])
    return model


def variant_factories(device: str = "cpu") -> dict[str, Callable[[], SAC]]:
    """Name -> model factory (models on ``device``). ``-nocl``: contiguous (NCHW) memory instead of the channels-last
    default."""
    paper = dict(n_hidden=64, encoder="reference")
    cpu, fast = CPU_PRESET_POLICY_KWARGS["cpu"], CPU_PRESET_POLICY_KWARGS["fast"]
    e2cnn = dict(paper, features_extractor_class=E2cnnExtractor, channels_last=False)
    escnn = dict(paper, features_extractor_class=EscnnExtractor, channels_last=False)

    def equi(side: int, algo: type[SAC] = SAC, **policy_kwargs: Any) -> Callable[[], SAC]:
        extra = dict(distill="none") if algo is not SAC else {}
        return lambda: make_model(algo, EquiCnnPolicy, side, device, policy_kwargs=policy_kwargs, **extra)

    def plain(side: int, channels_last: bool = True) -> Callable[[], SAC]:
        """The experiments' non-equivariant twin of the ``fast`` encoder (``cnn_policy_kwargs``)."""
        kwargs = cnn_policy_kwargs(fast["n_hidden"], fast["encoder"])
        kwargs["features_extractor_kwargs"] = {**kwargs["features_extractor_kwargs"], "channels_last": channels_last}
        return lambda: make_model(SAC, "CnnPolicy", side, device, policy_kwargs=dict(kwargs, normalize_images=False))

    factories = {
        "sb3-cnn-128": lambda: make_model(SAC, "CnnPolicy", 128, device, policy_kwargs=dict(normalize_images=False)),
        "equi-n64-128": equi(128, **paper),
        "equi-n64-128-nocl": equi(128, **paper, channels_last=False),
        "equi-n64-128-shared": equi(128, **paper, share_features_extractor=True),
        "e2cnn-n64-128": equi(128, **e2cnn),
        "e2cnn-n64-128-cl": equi(128, **dict(e2cnn, channels_last=True)),
        "escnn-n64-128": equi(128, **escnn),
        "escnn-n64-128-cl": equi(128, **dict(escnn, channels_last=True)),
        "sb3-cnn-64": lambda: make_model(SAC, "CnnPolicy", 64, device, policy_kwargs=dict(normalize_images=False)),
        "equi-cpu-64": equi(64, **cpu),
        "equi-cpu-64-nocl": equi(64, **cpu, channels_last=False),
        "equi-fast-64": equi(64, **fast),
        "equi-fast-128": equi(128, **fast),
        "plain-fast-64": plain(64),
        "plain-fast-64-nocl": plain(64, channels_last=False),
    }
    try:
        from sb3_symvd import SymVDSAC
    except ImportError:
        return factories
    factories.update(
        {
            "symvdsac-n64-128": equi(128, SymVDSAC, **paper),
            "symvdsac-e2cnn-n64-128": equi(128, SymVDSAC, **e2cnn),
            "symvdsac-e2cnn-n64-128-cl": equi(128, SymVDSAC, **dict(e2cnn, channels_last=True)),
            "symvdsac-escnn-n64-128": equi(128, SymVDSAC, **escnn),
            "symvdsac-cpu-64": equi(64, SymVDSAC, **cpu),
            "symvdsac-fast-64": equi(64, SymVDSAC, **fast),
        }
    )
    return factories


#: e2cnn runs the same convolutions as the plain-torch build of the same fields (the FLOP counter cannot trace it).
FLOP_TWINS = {
    "e2cnn-n64-128": "equi-n64-128",
    "e2cnn-n64-128-cl": "equi-n64-128",
    "symvdsac-e2cnn-n64-128": "symvdsac-n64-128",
    "symvdsac-e2cnn-n64-128-cl": "symvdsac-n64-128",
    "escnn-n64-128": "equi-n64-128",
    "escnn-n64-128-cl": "equi-n64-128",
    "symvdsac-escnn-n64-128": "symvdsac-n64-128",
}


# --------------------------------------------------------------------------------------------------- measurements
def matmul_gflops(size: int = 2048, reps: int = 5) -> float:
    a, b = th.randn(size, size), th.randn(size, size)
    a @ b
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * size**3 / min(times) / 1e9


def update_seconds(model: SAC) -> tuple[float, float]:
    """Wall-clock and process CPU seconds of one update (CPU time is the robust one on a loaded machine)."""
    start, start_cpu = time.perf_counter(), time.process_time()
    model.train(gradient_steps=1, batch_size=BATCH)
    return time.perf_counter() - start, time.process_time() - start_cpu


def update_flops(model: SAC) -> float:
    """FLOPs of one update, or NaN where the counter cannot trace the model (its module hooks fail on e2cnn)."""
    try:
        with FlopCounterMode(display=False) as counter:
            model.train(gradient_steps=1, batch_size=BATCH)
    except AssertionError:
        return float("nan")
    return counter.get_total_flops()


def predict_ms(model: SAC, reps: int = 30) -> float:
    obs = model.observation_space.sample()
    model.policy.set_training_mode(False)
    model.predict(obs, deterministic=True)
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        model.predict(obs, deterministic=True)
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def n_params(model: SAC) -> int:
    unique = {id(p): p for module in (model.actor, model.critic) for p in module.parameters()}
    return sum(p.numel() for p in unique.values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=3, help="timed updates per variant (interleaved rounds)")
    parser.add_argument("--only", nargs="*", help="variant names to run (default: all)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument(
        "--malloc-compare",
        nargs="*",
        default=["equi-n64-128", "equi-cpu-64"],
        help="also time these with the glibc allocator defaults (the rest runs with the tuned allocator)",
    )
    parser.add_argument(
        "--ratio-to",
        metavar="VARIANT",
        help="also print each variant's per-round time over this one's (median and range over rounds, wall and CPU)",
    )
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    set_allocator(tuned=True)
    factories = variant_factories()
    names = args.only or list(factories)
    models: dict[str, SAC] = {}
    for name in names:
        try:
            models[name] = factories[name]()
        except Exception as error:  # e2cnn missing, SymVDSAC's train() needing a teacher, ...
            print(f"skipped {name}: {type(error).__name__}: {error}")
    runs = [(name, True) for name in models] + [(n, False) for n in args.malloc_compare if n in models]
    for name, model in models.items():  # warm-up (first-call allocations, e2cnn basis caches)
        try:
            update_seconds(model)
        except Exception as error:
            print(f"skipped {name}: train() failed: {type(error).__name__}: {error}")
            runs = [run for run in runs if run[0] != name]
    peaks = [matmul_gflops()]
    times: dict[tuple[str, bool], list[tuple[float, float]]] = {run: [] for run in runs}
    for _ in range(args.reps):
        for name, tuned in runs:
            set_allocator(tuned)
            times[(name, tuned)].append(update_seconds(models[name]))
        set_allocator(True)
        peaks.append(matmul_gflops())
    peak = statistics.median(peaks)
    print(
        f"\ntorch {th.__version__}, {th.get_num_threads()} threads, batch {BATCH}, {args.reps} interleaved rounds; "
        f"matmul peak (2048^2 fp32, median of rounds) {peak:.0f} GFLOP/s\n"
    )
    print(
        "| variant | allocator | ms/update (median) | min | CPU ms/update | params | GFLOP/update | GFLOP/s "
        "| % of matmul peak | predict ms (1 obs, eval) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    flops = {name: update_flops(model) / 1e9 for name, model in models.items()}
    for name, twin in FLOP_TWINS.items():
        if name in flops and np.isnan(flops[name]) and twin in flops:
            flops[name] = flops[twin]
    for name, tuned in runs:
        model = models[name]
        walls, cpus = zip(*times[(name, tuned)])
        med, best, cpu = statistics.median(walls), min(walls), statistics.median(cpus)
        latency = predict_ms(model) if tuned else float("nan")
        print(
            f"| {name} | {'tuned' if tuned else 'glibc default'} | {1e3 * med:.0f} | {1e3 * best:.0f} | "
            f"{1e3 * cpu:.0f} | "
            f"{n_params(model):,} | {flops[name]:.1f} | {flops[name] / med:.0f} | "
            f"{100 * flops[name] / med / peak:.0f}% | {latency:.2f} |"
        )
    if args.ratio_to in models:
        print_ratios(times, (args.ratio_to, True))


def print_ratios(times: dict[tuple[str, bool], list[tuple[float, float]]], reference: tuple[str, bool]) -> None:
    """Per-round ``time(reference) / time(variant)`` (how many times faster the reference is), median and range."""
    print(f"\n| variant | {reference[0]} is faster by (wall: median, range) | (CPU: median, range) |\n|---|---|---|")
    for run, rows in times.items():
        if run == reference:
            continue
        line = f"| {run[0]}{'' if run[1] else ' (glibc default)'} |"
        for k in (0, 1):  # 0: wall, 1: CPU
            ratios = [variant[k] / ref[k] for variant, ref in zip(rows, times[reference])]
            line += f" {statistics.median(ratios):.2f}x ({min(ratios):.2f}-{max(ratios):.2f}) |"
        print(line)


if __name__ == "__main__":
    main()
