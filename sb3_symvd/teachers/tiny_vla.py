"""``TinyVLA``: a VLA-shaped policy at CPU scale (front-view RGB + instruction -> 7-d action as 256-bin tokens).

Shaped like OpenVLA, small enough to train and serve on one CPU core, and built from nothing (no external weights):

* vision: the front view (uint8 ``(H, W, 3)``, the env's 224x224) resized to ``image_size`` x ``image_size`` (64 by
  default) and encoded by stride-2 convolutions (four by default) into one feature vector;
* language: the instruction lower-cased and split into words by :class:`InstructionTokenizer`, whose vocabulary is
  the package's seven instructions; the tokens go through a learned embedding and one Transformer encoder layer,
  mean-pooled over the non-padding tokens;
* action head: OpenVLA's discretisation: each of the 7 action dimensions ``[x, y, z, roll, pitch, yaw, gripper]`` is
  normalised to [-1, 1] with the training set's per-dimension min / max (the ``unnorm_key`` statistics) and cut
  into ``n_bins`` = 256 uniform bins; the model predicts one token (bin) per dimension from the fused image and
  instruction features, and the action is the bins' centres un-normalised (:class:`ActionTokenizer`).

``TinyVLA.predict(image, instruction, unnorm_key)`` has the backend signature of ``VLATeacher``, so the model serves
in-process (``VLATeacher(model)``) or behind ``/act`` (``python -m sb3_symvd.teachers serve --tiny-vla PATH``) and
its 7-d answer reaches the env through ``VLAActionMapping`` either way.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from PIL import Image
from torch import nn

from sb3_symvd.teachers.vla import BadRequest
from sb3_symvd.teachers.vla_mapping import VLA_ACTION_DIM

#: The dataset name under which a model keeps its action statistics when none is given (OpenVLA's ``unnorm_key``).
DEFAULT_UNNORM_KEY = "symvd"
_PAD, _UNKNOWN = "<pad>", "<unk>"


def package_instructions() -> list[str]:
    """The instruction of every task of the package, in task-table order (imports the env modules)."""
    import importlib

    from sb3_symvd.envs import TASK_TABLE

    instructions = []
    for task in TASK_TABLE.values():
        module, name = task.entry_point.split(":")
        instructions.append(getattr(importlib.import_module(module), name).instruction)
    return instructions


class InstructionTokenizer:
    """Word-level tokenizer: lower-case words of a fixed vocabulary; id 0 pads, id 1 is any unknown word.

    :param vocabulary: the known words (their ids follow the two special tokens, in this order).
    :param max_length: tokens per instruction (longer ones are cut, shorter ones padded).
    """

    def __init__(self, vocabulary: Sequence[str], max_length: int = 16):
        self.vocabulary = [_PAD, _UNKNOWN, *vocabulary]
        self.max_length = max_length
        self._ids = {word: i for i, word in enumerate(self.vocabulary)}

    @staticmethod
    def words(text: str) -> list[str]:
        return re.findall(r"[a-z]+", text.lower())

    @classmethod
    def vocabulary_of(cls, instructions: Iterable[str]) -> list[str]:
        """Every word of ``instructions``, sorted."""
        return sorted({word for text in instructions for word in cls.words(text)})

    def __len__(self) -> int:
        return len(self.vocabulary)

    def encode(self, texts: Sequence[str]) -> th.Tensor:
        """Token ids, int64 ``(len(texts), max_length)``."""
        ids = th.zeros(len(texts), self.max_length, dtype=th.int64)
        for row, text in enumerate(texts):
            # an instruction without words is one unknown token: an all-padding row has nothing to attend to
            tokens = [self._ids.get(word, 1) for word in self.words(text)][: self.max_length] or [1]
            ids[row, : len(tokens)] = th.as_tensor(tokens, dtype=th.int64)
        return ids


class ActionTokenizer:
    """OpenVLA's action discretisation: per dimension, [low, high] -> [-1, 1] -> one of ``n_bins`` uniform bins.

    :param low: per-dimension minimum of the training actions, ``(7,)``.
    :param high: per-dimension maximum, ``(7,)``; a constant dimension (roll and pitch: always 0) decodes to ``low``.
    """

    def __init__(self, low: Sequence[float], high: Sequence[float], n_bins: int = 256):
        self.low, self.high = np.asarray(low, dtype=np.float32), np.asarray(high, dtype=np.float32)
        if self.low.shape != (VLA_ACTION_DIM,) or self.high.shape != (VLA_ACTION_DIM,):
            raise ValueError(f"low and high must have shape ({VLA_ACTION_DIM},), got {self.low.shape}")
        self.n_bins = n_bins
        edges = np.linspace(-1.0, 1.0, n_bins + 1, dtype=np.float32)
        self.centres = (edges[:-1] + edges[1:]) / 2

    def _span(self) -> np.ndarray:
        return np.maximum(self.high - self.low, np.float32(1e-8))

    def encode(self, actions: np.ndarray) -> np.ndarray:
        """``(..., 7)`` actions -> bin ids ``(..., 7)`` int64 (actions outside [low, high] take the end bins)."""
        normalised = 2.0 * (np.asarray(actions, dtype=np.float32) - self.low) / self._span() - 1.0
        bins = np.floor((normalised + 1.0) / 2.0 * self.n_bins).astype(np.int64)
        return np.clip(bins, 0, self.n_bins - 1)

    def decode(self, bins: np.ndarray) -> np.ndarray:
        """Bin ids ``(..., 7)`` -> the bins' centre actions, float32 ``(..., 7)``."""
        normalised = self.centres[np.asarray(bins, dtype=np.int64)]
        actions = (normalised + 1.0) / 2.0 * self._span() + self.low
        return np.where(self.high > self.low, actions, self.low).astype(np.float32)


def preprocess_images(images: np.ndarray | Sequence[np.ndarray], size: int) -> th.Tensor:
    """uint8 ``(H, W, 3)`` images -> uint8 ``(n, 3, size, size)`` (PIL bilinear resize: the same in training and
    serving)."""
    resized = [
        np.asarray(Image.fromarray(np.asarray(image, dtype=np.uint8)).resize((size, size), Image.Resampling.BILINEAR))
        for image in images
    ]
    return th.as_tensor(np.stack(resized)).permute(0, 3, 1, 2).contiguous()


class TinyVLA(nn.Module):
    """The model (see the module docstring). Build it with :meth:`for_dataset`; save / load with :meth:`save` and
    :meth:`load`.

    :param vocabulary: the words of the :class:`InstructionTokenizer`.
    :param action_stats: ``unnorm_key -> {"min": [7 floats], "max": [7 floats]}``.
    :param image_size: side of the resized front view.
    :param channels: output channels of the four convolutions.
    :param text_dim: width of the token embedding and the Transformer layer.
    :param hidden: width of the fused features.
    :param n_bins: action bins per dimension.
    """

    def __init__(
        self,
        vocabulary: Sequence[str],
        action_stats: dict[str, dict[str, list[float]]],
        image_size: int = 64,
        channels: Sequence[int] = (16, 32, 32, 64),
        text_dim: int = 32,
        hidden: int = 256,
        n_bins: int = 256,
        max_tokens: int = 16,
    ):
        super().__init__()
        factor = 2 ** len(channels)
        if image_size < factor or image_size % factor:
            raise ValueError(
                f"image_size must be a multiple of {factor} ({len(channels)} stride-2 convolutions), got {image_size}"
            )
        if not action_stats:
            raise ValueError("action_stats must hold at least one unnorm_key's statistics")
        self.config: dict[str, Any] = {
            "vocabulary": list(vocabulary),
            "action_stats": {k: {"min": list(v["min"]), "max": list(v["max"])} for k, v in action_stats.items()},
            "image_size": image_size,
            "channels": list(channels),
            "text_dim": text_dim,
            "hidden": hidden,
            "n_bins": n_bins,
            "max_tokens": max_tokens,
        }
        self.tokenizer = InstructionTokenizer(vocabulary, max_tokens)
        self.action_tokenizers = {
            key: ActionTokenizer(stats["min"], stats["max"], n_bins) for key, stats in action_stats.items()
        }
        layers: list[nn.Module] = []
        in_channels = 3
        for out_channels in channels:
            layers += [nn.Conv2d(in_channels, out_channels, 3, stride=2, padding=1), nn.ReLU()]
            in_channels = out_channels
        self.vision = nn.Sequential(*layers, nn.Flatten())
        vision_dim = in_channels * (image_size // factor) ** 2
        self.embedding = nn.Embedding(len(self.tokenizer), text_dim, padding_idx=0)
        self.position = nn.Parameter(th.zeros(max_tokens, text_dim))
        self.text = nn.TransformerEncoderLayer(text_dim, nhead=2, dim_feedforward=2 * text_dim, batch_first=True)
        self.fuse = nn.Sequential(nn.Linear(vision_dim + text_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        self.action_head = nn.Linear(hidden, VLA_ACTION_DIM * n_bins)

    @classmethod
    def for_dataset(cls, action_stats: dict[str, dict[str, list[float]]], **kwargs: Any) -> TinyVLA:
        """A fresh model over the package's instructions with the given action statistics."""
        return cls(InstructionTokenizer.vocabulary_of(package_instructions()), action_stats, **kwargs)

    def encode_text(self, tokens: th.Tensor) -> th.Tensor:
        """Token ids ``(n, L)`` -> features ``(n, text_dim)`` (mean over the non-padding tokens)."""
        padding = tokens == 0
        features = self.text(self.embedding(tokens) + self.position, src_key_padding_mask=padding)
        keep = (~padding).unsqueeze(-1).float()
        return (features * keep).sum(1) / keep.sum(1).clamp(min=1.0)

    def forward(self, images: th.Tensor, tokens: th.Tensor) -> th.Tensor:
        """uint8 images ``(n, 3, S, S)`` and token ids ``(n, L)`` -> action-token logits ``(n, 7, n_bins)``."""
        features = th.cat([self.vision(images.float() / 255.0), self.encode_text(tokens)], dim=1)
        return self.action_head(th.relu(self.fuse(features))).view(-1, VLA_ACTION_DIM, self.config["n_bins"])

    def action_tokenizer(self, unnorm_key: str | None) -> ActionTokenizer:
        """The action statistics of ``unnorm_key`` (``None``: the only ones, when there is one set)."""
        if unnorm_key is None and len(self.action_tokenizers) == 1:
            return next(iter(self.action_tokenizers.values()))
        if unnorm_key not in self.action_tokenizers:
            raise BadRequest(f"unnorm_key must be one of {sorted(self.action_tokenizers)}, got {unnorm_key!r}")
        return self.action_tokenizers[unnorm_key]

    @th.no_grad()
    def predict(
        self, image: np.ndarray, instruction: str, unnorm_key: str | None = None, observation: Any = None
    ) -> np.ndarray:
        """The greedy action for one front view (uint8 ``(H, W, 3)``) and instruction: float32 ``(1, 7)``."""
        decoder = self.action_tokenizer(unnorm_key)
        was_training = self.training
        self.eval()
        logits = self(preprocess_images([image], self.config["image_size"]), self.tokenizer.encode([instruction]))
        self.train(was_training)
        return decoder.decode(logits.argmax(-1).numpy())

    def save(self, path: str | Path) -> Path:
        """Write the configuration and the weights to ``path`` (a ``torch.save`` file of plain types and tensors)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        th.save({"config": self.config, "state_dict": self.state_dict()}, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> TinyVLA:
        """The model saved at ``path`` (in eval mode)."""
        if not Path(path).is_file():
            raise FileNotFoundError(f"no TinyVLA checkpoint at {path}")
        saved = th.load(path, map_location="cpu", weights_only=True)
        model = cls(**saved["config"])
        model.load_state_dict(saved["state_dict"])
        return model.eval()
