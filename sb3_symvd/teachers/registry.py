"""``make_teacher``: build a teacher from a spec (a dict, a kind name, or a JSON string), e.g. from zoo YAML.

Specs (``kind`` plus that kind's keyword arguments)::

    "planner"                                                   # PlannerTeacher
    {"kind": "imperfect_planner", "epsilon": 0.3, "noise_std": 0.0, "bias": [0.5, 0.0],
     "bias_mode": "world", "seed": 0}                           # ImperfectTeacher over the planner
    {"kind": "policy", "path": "teacher.zip", "algo": "sac"}    # PolicyTeacher (algo optional)
    {"kind": "world_bias", "teacher": {...any spec...}, "bias": [0.5, 0.0]}   # WorldBiasTeacher over that teacher
    {"kind": "vla_http", "url": "http://127.0.0.1:8000", "unnorm_key": None, "chunk_size": 4,
     "timeout": 10.0, "retries": 2, "mapping": {...VLAActionMapping fields...}}
    {"kind": "vla_local", "model_path": "/weights/openvla-7b", "device": "cuda:0", "chunk_size": 1}

Unknown kinds and unknown arguments raise ``ValueError`` naming the valid ones, before anything is loaded.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Mapping
from typing import Any

from sb3_symvd.teachers.base import PlannerTeacher, Teacher
from sb3_symvd.teachers.imperfect import ImperfectTeacher
from sb3_symvd.teachers.policy import PolicyTeacher, algorithm_class, saved_model_path
from sb3_symvd.teachers.vla import OpenVLAInProcess, VLAClient, VLATeacher
from sb3_symvd.teachers.vla_mapping import VLAActionMapping
from sb3_symvd.teachers.world_bias import WorldBiasTeacher


def _policy(path: str, algo: str | None = None, deterministic: bool = True, device: str = "auto") -> Teacher:
    return PolicyTeacher(path, algo=algo, deterministic=deterministic, device=device)


def _vla_teacher_kwargs(mapping: Mapping[str, Any] | None, **kwargs: Any) -> dict[str, Any]:
    return {"mapping": VLAActionMapping(**(mapping or {})), **kwargs}


def _vla_http(
    url: str,
    unnorm_key: str | None = None,
    chunk_size: int = 1,
    timeout: float = 10.0,
    retries: int = 2,
    instruction: str | None = None,
    send_observation: bool = False,
    mapping: Mapping[str, Any] | None = None,
) -> Teacher:
    client = VLAClient(url, timeout=timeout, retries=retries)
    return VLATeacher(
        client,
        **_vla_teacher_kwargs(
            mapping,
            chunk_size=chunk_size,
            unnorm_key=unnorm_key,
            instruction=instruction,
            send_observation=send_observation,
        ),
    )


def _vla_local(
    model_path: str,
    device: str = "cuda:0",
    dtype: str = "bfloat16",
    unnorm_key: str | None = None,
    chunk_size: int = 1,
    instruction: str | None = None,
    mapping: Mapping[str, Any] | None = None,
) -> Teacher:
    backend = OpenVLAInProcess(model_path, device=device, dtype=dtype)
    return VLATeacher(
        backend, **_vla_teacher_kwargs(mapping, chunk_size=chunk_size, unnorm_key=unnorm_key, instruction=instruction)
    )


def _world_bias(
    teacher: Teacher | str | Mapping[str, Any],
    bias: list[float],
    layout: Mapping[str, Any] | None = None,
    low: float = -1.0,
    high: float = 1.0,
) -> Teacher:
    return WorldBiasTeacher(make_teacher(teacher), bias, layout=layout, low=low, high=high)


#: kind -> builder taking the spec's keyword arguments.
TEACHER_KINDS: dict[str, Callable[..., Teacher]] = {
    "planner": PlannerTeacher,
    "imperfect_planner": ImperfectTeacher,
    "policy": _policy,
    "vla_http": _vla_http,
    "vla_local": _vla_local,
    "world_bias": _world_bias,
}


def parse_teacher_spec(spec: str | Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """``(kind, kwargs)`` of a spec, validated against the kind's arguments (nothing is built or loaded)."""
    if isinstance(spec, str):
        text = spec.strip()
        spec = json.loads(text) if text.startswith("{") else {"kind": text}
    if not isinstance(spec, Mapping):
        raise TypeError(f"teacher spec must be a dict, a kind name or a JSON string, got {type(spec).__name__}")
    kwargs = dict(spec)
    kind = kwargs.pop("kind", None)
    if kind not in TEACHER_KINDS:
        raise ValueError(f"unknown teacher kind {kind!r} in spec {dict(spec)}; valid kinds: {sorted(TEACHER_KINDS)}")
    parameters = inspect.signature(TEACHER_KINDS[kind]).parameters
    accepted = [name for name in parameters if name not in ("self", "base")]
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ValueError(f"teacher kind {kind!r} does not take {unknown}; it takes {accepted}")
    missing = [n for n, p in parameters.items() if p.default is inspect.Parameter.empty and n not in kwargs]
    if missing:
        raise ValueError(f"teacher kind {kind!r} needs {missing}")
    return kind, kwargs


def check_teacher_spec(spec: str | Mapping[str, Any]) -> None:
    """:func:`parse_teacher_spec`, plus what can be checked without building the teacher: a ``policy``'s saved
    model exists and its ``algo`` is known (also inside ``world_bias``). Raises ``ValueError``, ``TypeError`` or
    ``FileNotFoundError``."""
    kind, kwargs = parse_teacher_spec(spec)
    if kind == "policy":
        saved_model_path(kwargs["path"])
        if kwargs.get("algo") is not None:
            algorithm_class(kwargs["algo"])
    elif kind == "world_bias" and not isinstance(kwargs["teacher"], Teacher):
        check_teacher_spec(kwargs["teacher"])


def make_teacher(spec: Teacher | str | Mapping[str, Any], env: Any = None) -> Teacher:
    """Build the teacher of ``spec`` (a ``Teacher`` instance is returned unchanged).

    :param env: the environment the teacher will label (reserved for kinds that need it; unused by the built-ins).
    """
    if isinstance(spec, Teacher):
        return spec
    kind, kwargs = parse_teacher_spec(spec)
    return TEACHER_KINDS[kind](**kwargs)
