"""Export teacher episodes as a LeRobot dataset (format v3.0) for VLA fine-tuning, and read such a dataset back.

Layout written under ``root`` (one chunk and one file, enough for tens of thousands of frames)::

    meta/info.json                          codebase_version "v3.0", fps, features, path templates, totals
    meta/stats.json                         min / max / mean / std / count per feature (images per channel in [0, 1])
    meta/tasks.parquet                      index = task (the instruction), column task_index
    meta/episodes/chunk-000/file-000.parquet  episode_index, tasks, length, data/chunk_index, data/file_index,
                                            dataset_from_index, dataset_to_index, meta/episodes/*, stats/*
    data/chunk-000/file-000.parquet         one row per frame

Frame features: ``observation.images.front`` (the env's 224x224 front view, PNG-encoded ``image`` feature: a
``{bytes, path}`` struct as Hugging Face ``datasets`` stores images), ``action`` (the 7-d VLA form
``[x, y, z, roll, pitch, yaw, gripper]`` of the executed action, through ``vla_mapping``), ``env_action`` (the 5-d
``[p, dx, dy, dz, dtheta]`` executed), ``next.reward``, ``next.done``, ``next.success``, and LeRobot's bookkeeping
``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index``. Each frame's image shows the state the
action was taken in. The OpenVLA-OFT recipe the paper used (LoRA rank 32, action chunk 4, L1 regression) trains on
``observation.images.front`` + the task string -> ``action``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from PIL import Image
from stable_baselines3.common.vec_env import VecEnv
from tqdm.auto import tqdm

from sb3_symvd.extras import OptionalModule, require
from sb3_symvd.teachers.base import Teacher
from sb3_symvd.teachers.vla_mapping import VLA_ACTION_NAMES, VLAActionMapping

# pyarrow writes and reads the parquet files (pandas' to_parquet uses it too); binding it here names the extra.
pa = OptionalModule("pyarrow", extra="vla", feature="the LeRobot dataset export")
pq = OptionalModule("pyarrow.parquet", extra="vla", feature="the LeRobot dataset export")

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
IMAGE_KEY = "observation.images.front"
ENV_ACTION_NAMES = ("p", "dx", "dy", "dz", "dtheta")


def _png(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def _stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot-style statistics of ``(n, ...)`` values over axis 0 (images: ``(n, 3, 1, 1)`` per channel)."""
    return {
        "min": values.min(axis=0).tolist(),
        "max": values.max(axis=0).tolist(),
        "mean": values.mean(axis=0).tolist(),
        "std": values.std(axis=0).tolist(),
        "count": [int(values.shape[0])],
    }


def _image_stats(images: np.ndarray) -> dict[str, list]:
    """Per-channel statistics of uint8 ``(n, H, W, 3)`` images scaled to [0, 1], shaped ``(3, 1, 1)`` like LeRobot."""
    pixels = images.reshape(-1, 3).astype(np.float64) / 255.0
    stats = _stats(pixels)
    out = {k: [[[v]] for v in stats[k]] for k in ("min", "max", "mean", "std")}
    out["count"] = [int(images.shape[0])]
    return out


def collect_episodes(
    teacher: Teacher, env: VecEnv, n_episodes: int, only_successes: bool = False, progress_bar: bool = False
) -> list[dict[str, Any]]:
    """Run ``teacher`` on a single-env ``VecEnv``; per episode the front views, actions, rewards and instruction."""
    if env.num_envs != 1:
        raise ValueError(f"export runs one env at a time, got a VecEnv of {env.num_envs}")
    episodes: list[dict[str, Any]] = []
    obs = env.reset()
    teacher.reset(np.arange(1))
    current: dict[str, list] = {"images": [], "actions": [], "rewards": [], "dones": [], "successes": []}
    with tqdm(total=n_episodes, desc="export episodes", unit="ep", disable=not progress_bar) as bar:
        while len(episodes) < n_episodes:
            current["images"].append(env.env_method("render_front_view")[0])
            instruction = env.get_attr("instruction")[0]
            action = teacher.act(env, obs)
            obs, rewards, dones, infos = env.step(action)
            current["actions"].append(np.asarray(action[0], dtype=np.float32))
            current["rewards"].append(float(rewards[0]))
            current["dones"].append(bool(dones[0]))
            current["successes"].append(bool(infos[0].get("is_success", False)))
            if dones[0]:
                teacher.reset(np.arange(1))
                if current["successes"][-1] or not only_successes:
                    episodes.append({**{k: np.asarray(v) for k, v in current.items()}, "instruction": instruction})
                    bar.update(1)
                current = {k: [] for k in current}
    return episodes


def export_lerobot(
    teacher: Teacher,
    env: VecEnv,
    root: str | Path,
    n_episodes: int = 100,
    fps: int = 10,
    mapping: VLAActionMapping | None = None,
    only_successes: bool = False,
    robot_type: str = "panda",
    progress_bar: bool = False,
) -> dict[str, Any]:
    """Collect ``n_episodes`` teacher episodes on ``env`` and write them under ``root``; return ``info.json``."""
    root = Path(root)
    if (root / "meta" / "info.json").exists():
        raise FileExistsError(f"{root} already holds a dataset; choose a new directory")
    require(pa, pq)
    mapping = mapping or VLAActionMapping()
    episodes = collect_episodes(teacher, env, n_episodes, only_successes, progress_bar)
    tasks = sorted({e["instruction"] for e in episodes})
    task_index = {task: i for i, task in enumerate(tasks)}

    rows: dict[str, list] = {k: [] for k in ("timestamp", "frame_index", "episode_index", "index", "task_index")}
    columns: dict[str, list] = {IMAGE_KEY: [], "action": [], "env_action": [], "next.reward": [], "next.done": []}
    columns["next.success"] = []
    episode_rows, index = [], 0
    for episode_index, episode in enumerate(episodes):
        length = len(episode["actions"])
        vla_actions = mapping.to_vla(episode["actions"])
        for t in range(length):
            columns[IMAGE_KEY].append({"bytes": _png(episode["images"][t]), "path": None})
            columns["action"].append(vla_actions[t].tolist())
            columns["env_action"].append(episode["actions"][t].tolist())
            columns["next.reward"].append([episode["rewards"][t]])
            columns["next.done"].append([bool(episode["dones"][t])])
            columns["next.success"].append([bool(episode["successes"][t])])
            rows["timestamp"].append(t / fps)
            rows["frame_index"].append(t)
            rows["episode_index"].append(episode_index)
            rows["index"].append(index + t)
            rows["task_index"].append(task_index[episode["instruction"]])
        episode_stats = {
            "action": _stats(vla_actions),
            "env_action": _stats(episode["actions"]),
            IMAGE_KEY: _image_stats(episode["images"]),
        }
        record = {
            "episode_index": episode_index,
            "tasks": [episode["instruction"]],
            "length": length,
            "data/chunk_index": 0,
            "data/file_index": 0,
            "dataset_from_index": index,
            "dataset_to_index": index + length,
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
        }
        for feature, stats in episode_stats.items():
            for name, value in stats.items():
                record[f"stats/{feature}/{name}"] = json.dumps(value)
        episode_rows.append(record)
        index += length

    image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    table = pa.table(
        {
            IMAGE_KEY: pa.array(columns[IMAGE_KEY], type=image_type),
            "action": pa.array(columns["action"], type=pa.list_(pa.float32())),
            "env_action": pa.array(columns["env_action"], type=pa.list_(pa.float32())),
            "next.reward": pa.array(columns["next.reward"], type=pa.list_(pa.float32())),
            "next.done": pa.array(columns["next.done"], type=pa.list_(pa.bool_())),
            "next.success": pa.array(columns["next.success"], type=pa.list_(pa.bool_())),
            "timestamp": pa.array(rows["timestamp"], type=pa.float32()),
            **{k: pa.array(rows[k], type=pa.int64()) for k in ("frame_index", "episode_index", "index", "task_index")},
        }
    )
    for relative in (DATA_PATH, EPISODES_PATH):
        (root / relative.format(chunk_index=0, file_index=0)).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, root / DATA_PATH.format(chunk_index=0, file_index=0))
    pd.DataFrame(episode_rows).to_parquet(root / EPISODES_PATH.format(chunk_index=0, file_index=0), index=False)
    pd.DataFrame({"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task")).to_parquet(
        root / "meta" / "tasks.parquet"
    )

    all_images = np.concatenate([e["images"] for e in episodes])
    all_actions = np.concatenate([e["actions"] for e in episodes])
    stats = {
        IMAGE_KEY: _image_stats(all_images),
        "action": _stats(mapping.to_vla(all_actions)),
        "env_action": _stats(all_actions),
        "next.reward": _stats(np.asarray(columns["next.reward"], dtype=np.float64)),
    }
    height, width = all_images.shape[1:3]
    scalar = {"shape": [1], "names": None}
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(episodes),
        "total_frames": index,
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 500,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": {
            IMAGE_KEY: {"dtype": "image", "shape": [height, width, 3], "names": ["height", "width", "channel"]},
            "action": {"dtype": "float32", "shape": [7], "names": list(VLA_ACTION_NAMES)},
            "env_action": {"dtype": "float32", "shape": [5], "names": list(ENV_ACTION_NAMES)},
            "next.reward": {"dtype": "float32", **scalar},
            "next.done": {"dtype": "bool", **scalar},
            "next.success": {"dtype": "bool", **scalar},
            "timestamp": {"dtype": "float32", **scalar},
            **{k: {"dtype": "int64", **scalar} for k in ("frame_index", "episode_index", "index", "task_index")},
        },
        "vla_action_mapping": mapping.to_dict(),
        "teacher": repr(teacher),
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=2))
    return info


def _read_parquet(path: Path) -> pd.DataFrame:
    """One parquet file as a DataFrame (with the index pandas stored in it), as ``pd.read_parquet`` would."""
    return pq.read_table(path).to_pandas()


def read_lerobot(root: str | Path, decode_images: bool = True) -> dict[str, Any]:
    """Read a dataset written by ``export_lerobot`` (or any single-file LeRobot v3.0 image dataset).

    :return: ``info``, ``stats``, ``tasks`` (task -> index), ``episodes`` and ``frames`` (pandas DataFrames; with
        ``decode_images`` the image column holds uint8 ``(H, W, 3)`` arrays).
    """
    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise ValueError(f"{root}: codebase_version {info.get('codebase_version')!r}, expected {CODEBASE_VERSION!r}")
    tasks = _read_parquet(root / "meta" / "tasks.parquet")
    episodes = pd.concat(
        [_read_parquet(path) for path in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))]
    )
    frames = pd.concat([_read_parquet(path) for path in sorted((root / "data").glob("chunk-*/file-*.parquet"))])
    if decode_images:
        for key, feature in info["features"].items():
            if feature["dtype"] == "image":
                frames[key] = [np.asarray(Image.open(io.BytesIO(cell["bytes"]))) for cell in frames[key]]
    return {
        "info": info,
        "stats": json.loads((root / "meta" / "stats.json").read_text()),
        "tasks": dict(zip(tasks.index, tasks["task_index"])),
        "episodes": episodes.reset_index(drop=True),
        "frames": frames.reset_index(drop=True),
    }
