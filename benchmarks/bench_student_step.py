"""Time the full student step: ``learn`` with one env step of collection, its teacher label and one SAC update
(batch 64), for SymVDSAC's CPU preset against SB3's ``SAC`` + ``CnnPolicy`` on the same ``symvd/`` task.

All variants are built in one process and timed in interleaved rounds (each round runs ``--steps`` student steps of
every variant at every thread count, in rotating order), so the ratios share the machine's load; each ratio is the
median over rounds of the per-round ratio to the SB3 twin of the same image size and thread count. The per-step time
is split into the update (``model.train``) and the rest (policy action, teacher label, env step, buffer writes).

The sweep throughput runs two processes in parallel, one torch thread each (how an experiment sweep uses the two
cores), and reports student steps per second of wall time for the whole machine.

    python benchmarks/bench_student_step.py                       # the README table, JSON to results/bench/
    python benchmarks/bench_student_step.py --sides 64 --rounds 3 --no-sweep
    python benchmarks/bench_student_step.py --profile symvdsac-fast-64   # op-level breakdown (1 thread)
    python benchmarks/bench_student_step.py --levers symvdsac-fast-64    # each fast path against its alternative
    OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_student_step.py --threads 2 ...  # sleeping OpenMP workers

Variants: ``symvdsac-fast-<side>`` (``CPU_PRESET_POLICY_KWARGS["fast"]``, planner teacher, symmetric distillation),
``symvdsac-fast-shared-<side>`` (the same with ``share_features_extractor=True``: one encoder trained by the actor
loss), ``symvdsac-fast-critic-<side>`` (``share_features_extractor="critic"``: one encoder trained by the critic
loss), ``sb3-cnn-<side>`` (SB3 ``SAC``, ``CnnPolicy``, float images, ``normalize_images=False``; no teacher).
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import os
import platform
import statistics
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
import torch.nn.functional as F
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.sac.policies import Actor

import sb3_symvd  # noqa: F401  (registers the symvd/ ids)
import sb3_symvd.common.equivariant as equivariant
from sb3_symvd import SymVDSAC
from sb3_symvd.common.equivariant import ExpandedFilter, _conv2d
from sb3_symvd.symvd_sac.policies import CPU_PRESET_POLICY_KWARGS, EquiCnnExtractor, EquiCritic

TASK = "symvd/BlockPulling-v0"
BATCH = 64
LEARNING_STARTS = BATCH  # student steps of collection before the first update (both algorithms)
#: The SymVDSAC variants and their ``share_features_extractor``.
SHARING: dict[str, bool | str] = {
    "symvdsac-fast": False,
    "symvdsac-fast-shared": True,
    "symvdsac-fast-critic": "critic",
}
RESULTS = Path(__file__).resolve().parent.parent / "results" / "bench"


def load() -> str:
    """The 1/5/15-minute load averages, as ``uptime`` prints them."""
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


# -------------------------------------------------------------------------------------------------------- variants
def make_model(name: str, seed: int = 0) -> BaseAlgorithm:
    """``<algo>-<side>``: a model on ``TASK`` at that image side, warmed up past ``learning_starts``."""
    algo, side = name.rsplit("-", 1)
    env = gym.make(TASK, obs_size=int(side), max_episode_steps=50)
    common = dict(batch_size=BATCH, buffer_size=10_000, learning_starts=LEARNING_STARTS, seed=seed, device="cpu")
    if algo == "sb3-cnn":
        model: BaseAlgorithm = SAC("CnnPolicy", env, policy_kwargs=dict(normalize_images=False), **common)
    elif algo in SHARING:
        policy_kwargs = dict(CPU_PRESET_POLICY_KWARGS["fast"], share_features_extractor=SHARING[algo])
        model = SymVDSAC(
            "EquiCnnPolicy", env, teacher="planner", n_demo_episodes=2, policy_kwargs=policy_kwargs, **common
        )
    else:
        raise ValueError(f"unknown variant {name!r}: expected sb3-cnn-<side> or one of {sorted(SHARING)} + -<side>")
    model.set_logger(Logger(None, []))
    model.learn(LEARNING_STARTS + 4)  # fill the buffer, then a few updates (first-call allocations)
    _time_updates(model)
    return model


def _time_updates(model: BaseAlgorithm) -> None:
    """Accumulate the wall time of ``model.train`` in ``model.update_seconds`` (an instance-level wrapper)."""
    train = type(model).train.__get__(model)
    model.update_seconds = 0.0  # type: ignore[attr-defined]

    def timed_train(*args: Any, **kwargs: Any) -> None:
        start = time.perf_counter()
        train(*args, **kwargs)
        model.update_seconds += time.perf_counter() - start  # type: ignore[attr-defined]

    model.train = timed_train  # type: ignore[method-assign]


def student_steps(model: BaseAlgorithm, steps: int) -> tuple[float, float, float]:
    """Wall seconds per student step, the update's wall seconds and the process CPU seconds per step (the robust
    figure on a loaded machine), over ``steps`` steps of ``learn``."""
    model.update_seconds = 0.0  # type: ignore[attr-defined]
    start, start_cpu = time.perf_counter(), time.process_time()
    model.learn(steps, reset_num_timesteps=False)
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    return wall / steps, model.update_seconds / steps, cpu / steps  # type: ignore[attr-defined]


def twin(name: str) -> str:
    return "sb3-cnn-" + name.rsplit("-", 1)[1]


# ------------------------------------------------------------------------------------------------------ interleaved
def interleaved(names: list[str], threads: list[int], rounds: int, steps: int) -> dict[str, Any]:
    """Per-round ms/step (total and update) of every variant at every thread count; ratios to the SB3 twin."""
    models = {name: make_model(name) for name in names}
    runs = [(name, n) for n in threads for name in names]
    per_round: dict[str, list[dict[str, float]]] = {f"{name}@{n}": [] for name, n in runs}
    for r in range(rounds):
        order = runs[r % len(runs) :] + runs[: r % len(runs)]
        for name, n in order:
            th.set_num_threads(n)
            step, update, cpu = student_steps(models[name], steps)
            per_round[f"{name}@{n}"].append({"step_ms": 1e3 * step, "update_ms": 1e3 * update, "cpu_ms": 1e3 * cpu})
        print(f"round {r + 1}/{rounds} done (load {load()})", flush=True)
    th.set_num_threads(1)
    latency = predict_latency(models)
    table = {}
    for name, n in runs:
        key = f"{name}@{n}"
        rows = per_round[key]
        entry: dict[str, Any] = {
            "variant": name,
            "threads": n,
            "step_ms": statistics.median(row["step_ms"] for row in rows),
            "update_ms": statistics.median(row["update_ms"] for row in rows),
            "cpu_ms": statistics.median(row["cpu_ms"] for row in rows),
            "rounds": rows,
            "predict_ms_1thread": latency[name]["wall_ms"],
            "predict": latency[name],
        }
        ref = f"{twin(name)}@{n}"
        if ref in per_round and ref != key:
            ratios = [a["step_ms"] / b["step_ms"] for a, b in zip(rows, per_round[ref])]
            entry["ratio_to_sb3"] = statistics.median(ratios)
            entry["ratio_range"] = [min(ratios), max(ratios)]
            entry["cpu_ratio_to_sb3"] = statistics.median(
                a["cpu_ms"] / b["cpu_ms"] for a, b in zip(rows, per_round[ref])
            )
        table[key] = entry
    return table


# ---------------------------------------------------------------------------------------------------------- predict
def predict_latency(models: dict[str, BaseAlgorithm], rounds: int = 10, reps: int = 50) -> dict[str, dict[str, Any]]:
    """Eval ``predict`` of one observation (deterministic, 1 thread), interleaved: each round times ``reps`` calls
    of every model in rotating order; per model the median over rounds of the per-round median wall and CPU ms per
    call, and the median (range) over rounds of its ratio to the SB3 twin's."""
    observations = {name: model.observation_space.sample() for name, model in models.items()}
    per_round: dict[str, list[tuple[float, float]]] = {name: [] for name in models}
    names = list(models)
    for name, model in models.items():
        model.predict(observations[name], deterministic=True)  # eval mode, first-call allocations
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            walls, cpus = [], []
            for _ in range(reps):
                start, start_cpu = time.perf_counter(), time.process_time()
                models[name].predict(observations[name], deterministic=True)
                walls.append(time.perf_counter() - start)
                cpus.append(time.process_time() - start_cpu)
            per_round[name].append((1e3 * statistics.median(walls), 1e3 * statistics.median(cpus)))
    table: dict[str, dict[str, Any]] = {}
    for name, rows in per_round.items():
        entry: dict[str, Any] = {
            "wall_ms": statistics.median(w for w, _ in rows),
            "cpu_ms": statistics.median(c for _, c in rows),
            "rounds": rounds,
            "reps": reps,
        }
        ref = twin(name)
        if ref in per_round and ref != name:
            ratios = [a[0] / b[0] for a, b in zip(rows, per_round[ref])]
            entry["ratio_to_sb3"], entry["ratio_range"] = statistics.median(ratios), [min(ratios), max(ratios)]
            entry["cpu_ratio_to_sb3"] = statistics.median(a[1] / b[1] for a, b in zip(rows, per_round[ref]))
        table[name] = entry
    return table


def print_predict(table: dict[str, dict[str, Any]]) -> None:
    print("| variant | predict ms (wall) | predict CPU ms | x SB3 (wall, range over rounds) | x SB3 (CPU) |")
    print("|---|---|---|---|---|")
    for name, entry in table.items():
        ratio, cpu_ratio = "1", "1"
        if "ratio_to_sb3" in entry:
            ratio = f"{entry['ratio_to_sb3']:.2f} ({entry['ratio_range'][0]:.2f}-{entry['ratio_range'][1]:.2f})"
            cpu_ratio = f"{entry['cpu_ratio_to_sb3']:.2f}"
        print(f"| {name} | {entry['wall_ms']:.2f} | {entry['cpu_ms']:.2f} | {ratio} | {cpu_ratio} |")


# ------------------------------------------------------------------------------------------------------------ sweep
def _sweep_worker(name: str, seed: int, steps: int, barrier: Any, queue: Any) -> None:
    th.set_num_threads(1)
    model = make_model(name, seed=seed)
    barrier.wait()
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    queue.put(time.perf_counter() - start)


def sweep(name: str, steps: int, n_procs: int = 2) -> dict[str, Any]:
    """Two runs of ``name`` in parallel (one torch thread each): student steps/s of the machine, after a barrier."""
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(n_procs), ctx.Queue()
    procs = [ctx.Process(target=_sweep_worker, args=(name, seed, steps, barrier, queue)) for seed in range(n_procs)]
    for proc in procs:
        proc.start()
    walls = [queue.get() for _ in procs]
    for proc in procs:
        proc.join()
    return {
        "variant": name,
        "processes": n_procs,
        "steps_per_process": steps,
        "wall_s": walls,
        "steps_per_s": n_procs * steps / max(walls),
    }


# ---------------------------------------------------------------------------------------------------------- profile
def profile(name: str, steps: int) -> None:
    """torch.profiler op table (self CPU time) of ``steps`` student steps at 1 thread, and the update's share."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    th.set_num_threads(1)
    model = make_model(name)
    step, update, _ = student_steps(model, steps)
    print(f"{name}: {1e3 * step:.1f} ms/step, update {1e3 * update:.1f} ms ({100 * update / step:.0f}%), load {load()}")
    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        student_steps(model, steps)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=30))


# ----------------------------------------------------------------------------------------------------------- levers
def _cpu_ms(fn: Callable[[], object], reps: int) -> float:
    """Median process CPU ms of ``fn`` over ``reps`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(reps):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return 1e3 * statistics.median(times)


def _set_channels_last(model: BaseAlgorithm, enabled: bool) -> None:
    for module in model.policy.modules():
        if isinstance(module, EquiCnnExtractor):
            module.channels_last = enabled


def _predict_one(model: BaseAlgorithm, obs: Any, reps: int = 20) -> Callable[[], object]:
    def run() -> None:
        for _ in range(reps):
            model.predict(obs, deterministic=True)

    return run


def _with(patch: Callable[[bool], None], fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` with ``patch(True)`` applied, undone after."""

    def run() -> object:
        patch(True)
        try:
            return fn()
        finally:
            patch(False)

    return run


def _clear_filter_caches(model: BaseAlgorithm) -> None:
    for module in model.policy.modules():
        if isinstance(module, ExpandedFilter):
            module._cache = None


def _patches(model: BaseAlgorithm) -> dict[str, Callable[[bool], None]]:
    """``patch(enabled)`` on the code as committed: the alternatives of two kept levers (SB3's deterministic forward,
    the feature memo on every encoder) and three tried and dropped levers."""
    actor = model.actor
    expand, conv2d, weight_full = ExpandedFilter.expand, equivariant._conv2d, ExpandedFilter.weight_full

    def sb3_actor_forward(on: bool) -> None:
        if on:
            actor.forward = functools.partial(Actor.forward, actor)  # type: ignore[method-assign]
        else:
            actor.__dict__.pop("forward", None)

    def memo_everywhere(on: bool) -> None:
        for net in (model.actor, model.critic, model.critic_target):
            net.reuse_features = on

    def expand_channels_last(self: ExpandedFilter) -> th.Tensor:
        if self._index is None or self._index.dim() != 4:
            return expand(self)
        index = self.__dict__.setdefault("_index_cl", self._index.permute(0, 2, 3, 1).contiguous())
        flat = th.cat([p.reshape(-1) for p in self._filter_params()])
        if self._signed:
            flat = th.cat([flat, -flat, flat.new_zeros(1)])
        return flat.index_select(0, index.view(-1)).view(index.shape).permute(0, 3, 1, 2)

    def conv2d_channels_last(x: th.Tensor, weight: th.Tensor, bias: th.Tensor, stride: int, padding: int) -> th.Tensor:
        if not x.is_contiguous(memory_format=th.channels_last):
            return conv2d(x, weight.contiguous(), bias, stride, padding)
        if padding == 0 and x.shape[-2:] == weight.shape[-2:]:  # flatten both in (k, k, C) order: views
            x_flat, w_flat = x.permute(0, 2, 3, 1).flatten(1), weight.permute(0, 2, 3, 1).flatten(1)
            return F.linear(x_flat, w_flat, bias)[..., None, None]
        return conv2d(x, weight, bias, stride, padding)

    def channels_last_filters(on: bool) -> None:
        ExpandedFilter.expand = expand_channels_last if on else expand  # type: ignore[method-assign]
        equivariant._conv2d = conv2d_channels_last if on else conv2d
        _clear_filter_caches(model)

    def target_pass_without_graph(on: bool) -> None:
        def forward(self: EquiCritic, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
            with th.set_grad_enabled(th.is_grad_enabled() and not self.share_features_extractor):
                features = self.extract_features(obs, self.features_extractor)
            return tuple(q_net(th.cat([features, actions], dim=1)) for q_net in self.q_networks)

        EquiCritic.forward = forward if on else ContinuousCritic.forward  # type: ignore[method-assign]

    def version_precheck(on: bool) -> None:
        def checked(self: ExpandedFilter) -> th.Tensor:
            versions = [p._version for p in self._filter_params()]
            if self.__dict__.get("_versions") != versions:
                self._cache = None  # a tracked in-place write: a miss without comparing values
            self._versions = versions
            return weight_full(self)

        ExpandedFilter.weight_full = checked if on else weight_full  # type: ignore[method-assign]

    return {
        "sb3_actor_forward": sb3_actor_forward,
        "memo_everywhere": memo_everywhere,
        "channels_last_filters": channels_last_filters,
        "target_pass_without_graph": target_pass_without_graph,
        "version_precheck": version_precheck,
    }


def lever_pairs(model: BaseAlgorithm) -> dict[str, tuple[Callable[[], object], Callable[[], object]]]:
    """``lever: (the alternative, the path this package takes)`` on ``model`` (a SymVDSAC variant)."""
    layers = [
        m
        for net in (model.actor, model.critic)
        for m in net.modules()
        if isinstance(m, ExpandedFilter) and m._index is not None
    ]
    flats = [(th.cat([p.reshape(-1) for p in m._filter_params()]), m) for m in layers]

    def take_all() -> list[th.Tensor]:  # the previous expansion: one take (+ the signed source)
        return [(th.cat([f, -f, f.new_zeros(1)]) if m._signed else f).take(m._index) for f, m in flats]

    def backward(expand: Callable[[], list[th.Tensor]]) -> Callable[[], object]:
        return lambda: th.autograd.backward([w.sum() for w in expand()])

    batch = model.replay_buffer.sample(BATCH)
    encoder = model.actor.features_extractor.cnn
    convs = [i for i, m in enumerate(encoder) if isinstance(m, ExpandedFilter)]
    with th.no_grad():
        last_input = encoder[: convs[-1]](batch.observations.contiguous(memory_format=th.channels_last))
    last = encoder[convs[-1]]
    x = last_input.detach().requires_grad_(True)

    def last_layer(linear: bool) -> Callable[[], object]:
        def run() -> None:
            bias = last.bias.repeat_interleave(last.group.order)
            if linear:
                y = _conv2d(x, last.expand(), bias, last.stride, last.padding)
            else:
                y = F.conv2d(x, last.expand(), bias, stride=last.stride, padding=last.padding)
            y.sum().backward()

        return run

    one_obs = batch.observations[:1]

    def one_obs_encoder(channels_last: bool) -> Callable[[], object]:
        def run() -> None:
            with th.no_grad():
                obs = one_obs.contiguous(memory_format=th.channels_last) if channels_last else one_obs
                encoder(obs)

        return run

    def update(channels_last: bool) -> Callable[[], object]:
        def run() -> None:
            _set_channels_last(model, channels_last)
            try:
                model.train(1, BATCH)
            finally:
                _set_channels_last(model, True)

        return run

    patches = _patches(model)
    one = model.observation_space.sample()
    predict = _predict_one(model, one)
    train = update(True)
    return {
        "eval predict, one observation (x20): SB3's Actor.forward (log-std head, distribution) vs tanh(mu(s))": (
            _with(patches["sb3_actor_forward"], predict),
            predict,
        ),
        f"SAC update, batch {BATCH}: feature memo (parameter snapshots) on separate encoders vs shared ones only": (
            _with(patches["memo_everywhere"], train),
            train,
        ),
        "tried, dropped: SAC update: contiguous filters vs channels-last filters": (
            train,
            _with(patches["channels_last_filters"], train),
        ),
        "tried, dropped: eval predict: contiguous filters vs channels-last filters and input": (
            predict,
            _with(patches["channels_last_filters"], _channels_last_input(model, predict)),
        ),
        "tried, dropped: SAC update: SB3's target pass (records a graph) vs without gradient": (
            train,
            _with(patches["target_pass_without_graph"], train),
        ),
        "tried, dropped: SAC update: value compare only vs a version-counter pre-check": (
            train,
            _with(patches["version_precheck"], train),
        ),
        "filter expansion of the actor + critic layers, forward: take vs index_select": (
            take_all,
            lambda: [m.expand() for m in layers],
        ),
        "the same, forward + backward": (backward(take_all), backward(lambda: [m.expand() for m in layers])),
        f"last encoder layer ({tuple(x.shape[1:])} -> 1x1), forward + backward, batch {BATCH}: conv2d vs linear": (
            last_layer(False),
            last_layer(True),
        ),
        "encoder forward of one observation (predict): channels-last vs contiguous": (
            one_obs_encoder(True),
            one_obs_encoder(False),
        ),
        f"SAC update (train, batch {BATCH}): contiguous vs channels-last": (update(False), update(True)),
    }


def _channels_last_input(model: BaseAlgorithm, fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` with every observation of the encoders run channels-last (also a single one)."""
    import sb3_symvd.common.torch_layers as torch_layers

    def run() -> object:
        threshold, torch_layers.CHANNELS_LAST_MIN_PIXELS = torch_layers.CHANNELS_LAST_MIN_PIXELS, 0
        try:
            return fn()
        finally:
            torch_layers.CHANNELS_LAST_MIN_PIXELS = threshold

    return run


def levers(name: str, rounds: int, reps: int = 10) -> None:
    """CPU ms of each lever's alternative and of the path taken, 1 thread, interleaved rounds; ratio per round."""
    th.set_num_threads(1)
    model = make_model(name)
    model.policy.set_training_mode(True)
    pairs = lever_pairs(model)
    times: dict[str, tuple[list[float], list[float]]] = {lever: ([], []) for lever in pairs}
    for r in range(rounds):
        for lever, (alternative, taken) in pairs.items():
            order = (0, 1) if r % 2 == 0 else (1, 0)
            for k in order:
                times[lever][k].append(_cpu_ms((alternative, taken)[k], reps))
    print(f"{name}, 1 thread, {rounds} interleaved rounds x {reps} calls, CPU ms (median); load {load()}\n")
    print("| lever: alternative vs the path taken | alternative ms | taken ms | taken / alternative (median, range) |")
    print("|---|---|---|---|")
    for lever, (alt, taken) in times.items():
        ratios = [b / a for a, b in zip(alt, taken)]
        print(
            f"| {lever} | {statistics.median(alt):.2f} | {statistics.median(taken):.2f} | "
            f"{statistics.median(ratios):.2f} ({min(ratios):.2f}-{max(ratios):.2f}) |"
        )


# ------------------------------------------------------------------------------------------------------------ output
def markdown(table: dict[str, Any], sweeps: list[dict[str, Any]]) -> str:
    lines = [
        "| variant | threads | ms/step (median) | update ms | rest ms | x SB3 CnnPolicy (median, range) "
        "| CPU ms/step | x SB3 (CPU) | predict ms (1 obs, 1 thread) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for entry in table.values():
        ratio, cpu_ratio = "1", "1"
        if "ratio_to_sb3" in entry:
            ratio = f"{entry['ratio_to_sb3']:.2f} ({entry['ratio_range'][0]:.2f}-{entry['ratio_range'][1]:.2f})"
            cpu_ratio = f"{entry['cpu_ratio_to_sb3']:.2f}"
        lines.append(
            f"| {entry['variant']} | {entry['threads']} | {entry['step_ms']:.0f} | {entry['update_ms']:.0f} | "
            f"{entry['step_ms'] - entry['update_ms']:.0f} | {ratio} | {entry['cpu_ms']:.0f} | {cpu_ratio} | "
            f"{entry['predict_ms_1thread']:.2f} |"
        )
    if sweeps:
        lines += ["", "| sweep: variant x processes (1 thread each) | student steps/s (machine) |", "|---|---|"]
        lines += [f"| {s['variant']} x {s['processes']} | {s['steps_per_s']:.1f} |" for s in sweeps]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sides", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--variants", nargs="+", default=["symvdsac-fast", "sb3-cnn"], help="without the -<side>")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=10, help="student steps per variant per round")
    parser.add_argument("--sweep-steps", type=int, default=100, help="student steps per process in the sweep")
    parser.add_argument("--no-sweep", action="store_true")
    parser.add_argument("--profile", metavar="VARIANT", help="print the op-level profile of one variant and exit")
    parser.add_argument("--levers", metavar="VARIANT", help="time each fast path against its alternative and exit")
    parser.add_argument("--predict", action="store_true", help="only the interleaved predict latency (1 thread)")
    parser.add_argument("--json", type=Path, default=RESULTS / "student_step.json")
    args = parser.parse_args()
    if args.profile:
        profile(args.profile, args.steps)
        return
    if args.levers:
        levers(args.levers, args.rounds)
        return
    started, load_before = datetime.now(UTC).isoformat(timespec="seconds"), load()
    names = [f"{v}-{side}" for side in args.sides for v in args.variants]
    if args.predict:
        th.set_num_threads(1)
        table = predict_latency({name: make_model(name) for name in names}, rounds=args.rounds)
        print(
            f"\neval predict of one observation, 1 thread, {args.rounds} interleaved rounds x 50 calls; load before "
            f"{load_before}, after {load()}\n"
        )
        print_predict(table)
        args.json.write_text(
            json.dumps(
                {
                    "started": started,
                    "load_before": load_before,
                    "load_after": load(),
                    "torch": th.__version__,
                    "predict": table,
                },
                indent=1,
            )
            + "\n"
        )
        print(f"\nwrote {args.json}")
        return
    table = interleaved(names, args.threads, args.rounds, args.steps)
    sweeps: list[dict[str, Any]] = []
    if not args.no_sweep:
        sweep_names = [n for n in names if n.endswith("-64")] or names[:1]
        for name in sweep_names:
            sweeps.append(sweep(name, args.sweep_steps))
            print(f"sweep {name}: {sweeps[-1]['steps_per_s']:.1f} steps/s (load {load()})", flush=True)
    result = {
        "started": started,
        "load_before": load_before,
        "load_after": load(),
        "cpus": os.cpu_count(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),  # PASSIVE: idle OpenMP workers sleep instead of spin
        "torch": th.__version__,
        "python": platform.python_version(),
        "task": TASK,
        "batch": BATCH,
        "rounds": args.rounds,
        "steps_per_round": args.steps,
        "results": table,
        "sweep": sweeps,
    }
    print(
        f"\n{TASK}, batch {BATCH}, {args.rounds} interleaved rounds x {args.steps} steps; load before "
        f"{load_before}, after {result['load_after']}; OMP_WAIT_POLICY={result['omp_wait_policy']}\n"
    )
    print(markdown(table, sweeps))
    print()
    print_predict({entry["variant"]: entry["predict"] for entry in table.values() if entry["threads"] == 1})
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
