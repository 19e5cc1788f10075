"""Fine-tune a :class:`~sb3_symvd.teachers.tiny_vla.TinyVLA` by behaviour cloning on LeRobot exports, the way a VLA
user fine-tunes OpenVLA: the datasets of ``python -m sb3_symvd.teachers export`` read back with
:func:`~sb3_symvd.teachers.export.read_lerobot`, front view + task string -> the 7-d ``action`` column, one model
for every task in them (cross-entropy on the action tokens, random-shift augmentation of the image).

Stopping, per task, as the learned teachers: every ``eval_every`` updates the greedy model is screened on each task
not settled yet over ``n_screen_episodes`` seeded episodes (from ``seed + 10_000``); a screen within
``screen_margin`` of the threshold is confirmed over ``n_final_episodes`` (from ``seed + 20_000``), and a
confirmation that reaches ``threshold`` settles the task: the model as it is then is that task's teacher,
``<out>/<task>/tiny_vla.pt`` with its sidecar ``tiny_vla.teacher.json``. Training ends when every task is settled or
after ``max_updates``; then each unsettled task gets the last model, measured over ``n_final_episodes``
(``reached_threshold`` false in its sidecar). ``<out>/train_state.pt`` holds the whole training state (weights,
optimizer, random generators, evaluations) after each evaluation round: rerunning the command resumes there, with
the same data, model and optimisation settings (the budget and the evaluation schedule may change).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from tqdm.auto import tqdm

from sb3_symvd.common.atomic import atomic_path
from sb3_symvd.envs import TASK_TABLE
from sb3_symvd.teachers.evaluation import EvaluationResult, evaluate_teacher, make_seeded_vec_env
from sb3_symvd.teachers.export import IMAGE_KEY, read_lerobot
from sb3_symvd.teachers.tiny_vla import DEFAULT_UNNORM_KEY, TinyVLA, package_instructions, preprocess_images
from sb3_symvd.teachers.train import _task
from sb3_symvd.teachers.vla import VLATeacher
from sb3_symvd.teachers.vla_mapping import VLAActionMapping

#: The checkpoint and sidecar names of each settled task under ``<out>/<task>/``, and the resumable state.
CHECKPOINT_NAME, SIDECAR_NAME, STATE_NAME = "tiny_vla.pt", "tiny_vla.teacher.json", "train_state.pt"


@dataclass
class Demonstrations:
    """Frames of one or more LeRobot exports: images uint8 ``(n, 3, S, S)``, instructions, actions ``(n, 7)``."""

    images: th.Tensor
    instructions: list[str]
    actions: np.ndarray
    action_stats: dict[str, list[float]]
    mapping: dict[str, Any]
    sources: list[dict[str, Any]] = field(default_factory=list)


def load_demonstrations(roots: list[str | Path], image_size: int) -> Demonstrations:
    """Read every dataset of ``roots`` (``read_lerobot``); their action statistics are merged (min of the mins, max
    of the maxes), and all must have been exported with the same ``VLAActionMapping``."""
    if not roots:
        raise ValueError("datasets must name at least one LeRobot export")
    images, instructions, actions, lows, highs, sources, mappings = [], [], [], [], [], [], []
    for root in roots:
        dataset = read_lerobot(root)
        frames, task_of = dataset["frames"], {index: task for task, index in dataset["tasks"].items()}
        images.append(preprocess_images(list(frames[IMAGE_KEY]), image_size))
        instructions += [task_of[index] for index in frames["task_index"]]
        actions.append(np.stack(frames["action"].to_numpy()).astype(np.float32))
        lows.append(dataset["stats"]["action"]["min"])
        highs.append(dataset["stats"]["action"]["max"])
        mappings.append(dataset["info"].get("vla_action_mapping", VLAActionMapping().to_dict()))
        reward = float(np.concatenate(frames["next.reward"].to_numpy()).sum())
        sources.append(
            {
                "root": str(root),
                "tasks": sorted(dataset["tasks"]),
                "total_episodes": dataset["info"]["total_episodes"],
                "total_frames": dataset["info"]["total_frames"],
                "demo_reward": reward / max(dataset["info"]["total_episodes"], 1),
            }
        )
    if any(mapping != mappings[0] for mapping in mappings):
        raise ValueError(f"datasets {roots} were exported with different VLA action mappings: {mappings}")
    stats = {"min": np.min(lows, axis=0).tolist(), "max": np.max(highs, axis=0).tolist()}
    return Demonstrations(th.cat(images), instructions, np.concatenate(actions), stats, mappings[0], sources)


def tasks_of(instructions: list[str]) -> list[str]:
    """The task keys (``block_pulling``) whose instruction is among ``instructions``, in task-table order."""
    present = set(instructions)
    return [task.key for task, text in zip(TASK_TABLE.values(), package_instructions()) if text in present]


def random_shift(images: th.Tensor, pad: int, generator: th.Generator) -> th.Tensor:
    """DrQ's augmentation: pad ``(n, C, S, S)`` by ``pad`` edge pixels and crop back at a random offset per image."""
    n, _, size, _ = images.shape
    padded = F.pad(images.float(), (pad, pad, pad, pad), mode="replicate")
    offsets = th.randint(0, 2 * pad + 1, (n, 2), generator=generator)
    return th.stack([padded[i, :, y : y + size, x : x + size] for i, (y, x) in enumerate(offsets.tolist())])


def _save_atomically(payload: Any, path: Path) -> None:
    with atomic_path(path) as partial:
        th.save(payload, partial)


def train_tiny_vla(
    datasets: list[str | Path],
    out: str | Path,
    tasks: list[str] | None = None,
    threshold: float = 0.4,
    max_updates: int = 20_000,
    eval_every: int = 1_000,
    n_screen_episodes: int = 10,
    screen_margin: float = 0.1,
    n_final_episodes: int = 100,
    batch_size: int = 64,
    learning_rate: float = 3e-4,
    augment_pad: int = 2,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    model_kwargs: dict[str, Any] | None = None,
    progress_bar: bool = False,
    verbose: int = 0,
) -> dict[str, dict[str, Any]]:
    """Train one :class:`TinyVLA` on ``datasets`` and keep each task's teacher (see the module docstring).

    :param tasks: task names (any form ``sb3_symvd.envs.env_id`` accepts) evaluated for stopping; default: every
        task whose instruction is in the datasets.
    :param env_kwargs: of the evaluation envs (the students' envs: the teacher is measured where it will label).
    :param model_kwargs: of :class:`TinyVLA` (``image_size``, ``channels``, ``hidden``, ...).
    :return: task key -> its sidecar record (also in ``<out>/<task>/tiny_vla.teacher.json``).
    """
    if eval_every < 1 or max_updates < eval_every:
        raise ValueError(f"need 1 <= eval_every <= max_updates, got eval_every={eval_every}, max={max_updates}")
    out, env_kwargs, model_kwargs = Path(out), dict(env_kwargs or {}), dict(model_kwargs or {})
    cpu_start, wall_start = time.process_time(), time.perf_counter()
    demos = load_demonstrations(list(datasets), model_kwargs.get("image_size", 64))
    keys = [_task(name).key for name in tasks] if tasks else tasks_of(demos.instructions)
    if not keys:
        raise ValueError(f"no task of the package has its instruction in {datasets}; pass tasks")
    # what shapes the training path (a resumed run must have the same) and the evaluation schedule (it may change:
    # evaluations draw no training randomness, so a longer budget or a sparser screen goes on along the same path)
    training = {
        "datasets": [str(d) for d in datasets],
        "batch_size": batch_size,
        "learning_rate": learning_rate,
        "augment_pad": augment_pad,
        "seed": seed,
        "model_kwargs": model_kwargs,
    }
    schedule = {
        "tasks": keys,
        "threshold": threshold,
        "max_updates": max_updates,
        "eval_every": eval_every,
        "n_screen_episodes": n_screen_episodes,
        "screen_margin": screen_margin,
        "n_final_episodes": n_final_episodes,
        "env_kwargs": env_kwargs,
    }
    th.manual_seed(seed)
    model = TinyVLA.for_dataset({DEFAULT_UNNORM_KEY: demos.action_stats}, **model_kwargs).train()
    optimizer = th.optim.Adam(model.parameters(), lr=learning_rate)
    generator = th.Generator().manual_seed(seed)
    #: evaluations: task -> [TaskEvaluation as a dict]; settled: task -> its sidecar record
    state: dict[str, Any] = {"updates": 0, "evaluations": {k: [] for k in keys}, "settled": {}, "cpu_s": 0.0}
    state_path = out / STATE_NAME
    if state_path.exists():
        saved = th.load(state_path, map_location="cpu", weights_only=True)
        if saved["training"] != json.loads(json.dumps(training)):
            raise ValueError(
                f"{state_path} holds a run with other training settings ({saved['training']}): use another out folder"
            )
        model.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        generator.set_state(saved["generator"])
        th.set_rng_state(saved["torch_rng"])  # the Transformer layer's dropout
        state = saved["state"]
        for key in keys:
            state["evaluations"].setdefault(key, [])
        if verbose:
            print(f"resuming {state_path} at {state['updates']} updates (settled: {sorted(state['settled'])})")
    out.mkdir(parents=True, exist_ok=True)
    tokens = model.tokenizer.encode(demos.instructions)
    targets = th.as_tensor(model.action_tokenizer(DEFAULT_UNNORM_KEY).encode(demos.actions))
    mapping = VLAActionMapping(**demos.mapping)

    def measure(task: str, first_seed: int, n_episodes: int) -> EvaluationResult:
        env = make_seeded_vec_env(_task(task).id, 1, first_seed, env_kwargs)
        try:
            return evaluate_teacher(VLATeacher(model.eval(), mapping=mapping), env, n_episodes)
        finally:
            env.close()
            model.train()

    def settle(task: str, result: EvaluationResult) -> None:
        path = model.save(out / task / CHECKPOINT_NAME)
        record = {
            "model": "tiny_vla",
            "task": task,
            "env_id": _task(task).id,
            "env_kwargs": env_kwargs,
            "threshold": threshold,
            "reached_threshold": result.mean_reward >= threshold,
            "updates": state["updates"],
            "teacher_reward": result.mean_reward,
            "teacher_reward_std_error": result.std_error,
            "success_rate": result.success_rate,
            "n_final_episodes": len(result.episode_rewards),
            "episode_seeds_from": seed + 20_000,
            "evaluations": state["evaluations"][task],
            "datasets": demos.sources,
            "n_frames": len(demos.instructions),
            "vla_action_mapping": demos.mapping,
            "model_config": {k: v for k, v in model.config.items() if k != "vocabulary"},
            "settings": {**training, **schedule},
            "train_cpu_s": state["cpu_s"] + time.process_time() - cpu_start,
            "model_path": str(path),
        }
        (out / task / SIDECAR_NAME).write_text(json.dumps(record, indent=2) + "\n")
        state["settled"][task] = record

    n_frames = len(demos.instructions)
    with tqdm(
        total=max_updates, initial=state["updates"], desc="train TinyVLA", unit="upd", disable=not progress_bar
    ) as bar:
        while state["updates"] < max_updates and len(state["settled"]) < len(keys):
            losses, n_updates = [], min(eval_every, max_updates - state["updates"])
            for _ in range(n_updates):
                batch = th.randint(0, n_frames, (batch_size,), generator=generator)
                images = (
                    random_shift(demos.images[batch], augment_pad, generator) if augment_pad else demos.images[batch]
                )
                logits = model(images, tokens[batch])
                loss = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), targets[batch].reshape(-1))
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                losses.append(loss.item())
                bar.update(1)
            state["updates"] += n_updates
            for task in [k for k in keys if k not in state["settled"]]:
                screen = measure(task, seed + 10_000, n_screen_episodes).mean_reward
                evaluation = {"updates": state["updates"], "screen_reward": screen, "confirmed_reward": None}
                state["evaluations"][task].append(evaluation)
                if screen >= threshold - screen_margin:
                    confirmation = measure(task, seed + 20_000, n_final_episodes)
                    evaluation["confirmed_reward"] = confirmation.mean_reward
                    if confirmation.mean_reward >= threshold:
                        settle(task, confirmation)
                if verbose:
                    print(
                        f"{state['updates']} updates, loss {np.mean(losses):.3f}: {task} screen {screen:.3f}, "
                        f"confirmed {evaluation['confirmed_reward']}",
                        flush=True,
                    )
            bar.set_postfix(loss=f"{np.mean(losses):.3f}", settled=len(state["settled"]))
            state["cpu_s"] += time.process_time() - cpu_start
            cpu_start = time.process_time()
            _save_atomically(
                {
                    "training": training,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "generator": generator.get_state(),
                    "torch_rng": th.get_rng_state(),
                    "state": state,
                },
                state_path,
            )
    for task in [k for k in keys if k not in state["settled"]]:
        settle(task, measure(task, seed + 20_000, n_final_episodes))
    if verbose:
        print(f"wall {time.perf_counter() - wall_start:.0f} s")
    return dict(state["settled"])
