"""Resumable checkpoints of one run: the model, its replay buffer (filled rows), the RNG and the recorder's state.

A checkpoint is a folder ``<run_dir>/checkpoint/`` holding ``model.zip`` (``SymVDSAC.save``: the weights, the
optimisers, the lambda controller, ``num_timesteps``), ``replay_buffer.pkl`` (``save_replay_buffer``) and
``state.pkl`` (the global RNG states of Python, NumPy and PyTorch, and what the run's recorder needs to go on:
the step, the CPU and training seconds so far). It is written whole into a temporary folder beside it and then
swapped in by renames, so a process killed at any moment leaves the previous checkpoint (or the new one) whole:
between the two renames the previous one is ``checkpoint.old/``, which :func:`latest_checkpoint` also accepts.

What a checkpoint does not hold: the envs' physics state. A resumed run starts fresh episodes (the episodes
running at the checkpoint end there as time-limit truncations in the buffer) on envs seeded anew from the
checkpoint's step, so a resumed run is the same run statistically, not bit for bit.
"""

from __future__ import annotations

import os
import pickle
import random
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

CHECKPOINT_DIR = "checkpoint"
_PREVIOUS_DIR = "checkpoint.old"
_STATE_FILE = "state.pkl"
MODEL_FILE = "model.zip"
BUFFER_FILE = "replay_buffer.pkl"


@dataclass(frozen=True)
class Checkpoint:
    """A complete checkpoint folder and its ``state.pkl`` contents (``step``: the env steps it was taken at)."""

    path: Path
    state: dict[str, Any]

    @property
    def step(self) -> int:
        return int(self.state["step"])

    @property
    def model_path(self) -> Path:
        return self.path / MODEL_FILE

    @property
    def buffer_path(self) -> Path:
        return self.path / BUFFER_FILE


def rng_state() -> dict[str, Any]:
    """The global generators a run draws from: Python's, NumPy's and PyTorch's (CPU)."""
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": th.get_rng_state()}


def restore_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])


def _fsync_tree(folder: Path) -> None:
    for path in folder.iterdir():
        with path.open("rb") as handle:
            os.fsync(handle.fileno())
    descriptor = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def save_checkpoint(model: Any, run_dir: Path, state: dict[str, Any]) -> Path:
    """Write ``model``, its replay buffer, the RNG states and ``state`` (must hold ``"step"``) as the run's
    checkpoint, replacing the previous one only once the new one is complete on disk."""
    if "step" not in state:
        raise ValueError(f"a checkpoint state needs its 'step', got keys {sorted(state)}")
    run_dir = Path(run_dir)
    staging = run_dir / f"{CHECKPOINT_DIR}.tmp-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        model.save(staging / MODEL_FILE)
        model.save_replay_buffer(staging / BUFFER_FILE)
        with (staging / _STATE_FILE).open("wb") as handle:
            pickle.dump({**state, "rng": rng_state()}, handle)
        _fsync_tree(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    current, previous = run_dir / CHECKPOINT_DIR, run_dir / _PREVIOUS_DIR
    shutil.rmtree(previous, ignore_errors=True)
    if current.exists():
        current.rename(previous)
    staging.rename(current)
    shutil.rmtree(previous, ignore_errors=True)
    return current


def latest_checkpoint(run_dir: Path) -> Checkpoint | None:
    """The run's complete checkpoint (``checkpoint/``, else ``checkpoint.old/`` left by a kill between the two
    renames of :func:`save_checkpoint`), or ``None``."""
    for name in (CHECKPOINT_DIR, _PREVIOUS_DIR):
        folder = Path(run_dir) / name
        files = [folder / MODEL_FILE, folder / BUFFER_FILE, folder / _STATE_FILE]
        if all(path.is_file() for path in files):
            with (folder / _STATE_FILE).open("rb") as handle:
                return Checkpoint(folder, pickle.load(handle))
    return None


def remove_checkpoints(run_dir: Path) -> None:
    """Delete the run's checkpoint folders (a finished run keeps only its final ``model.zip``)."""
    for folder in Path(run_dir).glob(f"{CHECKPOINT_DIR}*"):
        shutil.rmtree(folder, ignore_errors=True)
