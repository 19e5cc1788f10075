"""Typed validation of keyword arguments against a constructor's signature (SymVDSAC, DrQ-fD, TD3+BC, presets).

:func:`check_hyperparams` runs before any env, buffer or demonstration is built, so that a bad value costs nothing:

* a key the constructor does not take -> ``ValueError`` in one line, with the close matches (``difflib``);
* a value of the wrong type -> ``ValueError`` naming the key, the value and the expected type;
* a numeric string such as ``"3e-5"`` where a number is expected (a scalar ``int`` / ``float``, also SB3's
  ``float | Schedule``; not inside a list or tuple, nor ``train_freq``'s ``int | tuple``, which SB3 refuses as a
  string) -> the number. PyYAML follows YAML 1.1, whose float pattern needs a dot (``3.0e-5``), so ``kp: 3e-5`` in
  a zoo YAML file arrives as the *string* ``"3e-5"``; a one-time note says so.

Then the values: every number of a parameter named in :data:`VALUE_RANGES` must be finite and lie in its range
(``gamma`` in ``[0, 1]``, ``buffer_size >= 1``, ...), and the pairs of :data:`ORDERED_PAIRS` must be ordered
(``batch_size <= buffer_size``, ``lambda_init <= lambda_max``; a missing one is taken from the signature's default)
-> ``ValueError`` naming the parameter, its value and its range (:func:`check_value_ranges`).

The expected types are the constructor's own type hints (``float | Schedule``, ``int | tuple[int, str]``, ...);
for a constructor that passes ``**kwargs`` on (``DrQfD``, ``TD3BC``) the parents' signatures along the MRO count too.
"""

from __future__ import annotations

import collections.abc
import difflib
import functools
import inspect
import math
import numbers
import os
import re
import types
import typing
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: What Python's ``float()`` reads as a finite number and YAML 1.1 may leave a string (``3e-5``, ``1e5``, ``+2``).
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")

_yaml_note_given = False


class _Mismatch(Exception):
    """``value`` does not fit the type hint (internal: turned into a ``ValueError`` naming the key)."""


def constructor_hints(target: Callable[..., Any]) -> dict[str, Any]:
    """``{parameter name: type hint}`` of ``target`` (a class: its ``__init__``, following ``**kwargs`` up the MRO;
    a :func:`typed_init` constructor is read through to the function it wraps).

    ``Any`` stands for a missing or unresolvable hint; ``self``, ``*args`` and ``**kwargs`` are not listed.
    """
    functions = [target]
    if isinstance(target, type):
        functions = [cls.__dict__["__init__"] for cls in target.__mro__ if "__init__" in cls.__dict__]
    hints: dict[str, Any] = {}
    for function in functions:
        function = inspect.unwrap(function)
        resolved = _resolved_hints(function)
        parameters = inspect.signature(function).parameters.values()
        named = [p for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"]
        for parameter in named:
            hints.setdefault(parameter.name, resolved.get(parameter.name, Any))
        if not any(p.kind == p.VAR_KEYWORD for p in parameters):
            break  # this constructor takes nothing further up the MRO
    return hints


def _resolved_hints(function: Callable[..., Any]) -> dict[str, Any]:
    """``typing.get_type_hints`` of ``function``; one by one where a name is unresolvable (SB3's ``GymEnv`` refers
    to ``VecEnv`` only by name), an unresolvable hint being left out."""
    try:
        return typing.get_type_hints(function)
    except (NameError, TypeError, AttributeError):
        pass
    resolved = {}
    for name, annotation in getattr(function, "__annotations__", {}).items():
        try:
            resolved[name] = eval(annotation, function.__globals__) if isinstance(annotation, str) else annotation  # noqa: S307
        except Exception:  # noqa: BLE001 - a hint we cannot evaluate is not checked
            continue
    return resolved


def type_name(hint: Any) -> str:
    """A short readable name of a type hint (``float | Callable``, ``list[float]``, ``int``)."""
    if hint is Any:
        return "any"
    if hint is type(None):
        return "None"
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " | ".join(type_name(a) for a in args)
    if origin is not None:
        name = getattr(origin, "__name__", str(origin))
        return f"{name}[{', '.join(type_name(a) for a in args)}]" if args else name
    return getattr(hint, "__name__", str(hint))


def _number(value: str, key: str, kind: type) -> float | int:
    """``value`` (a numeric string) as ``kind``, with the one-time note about YAML 1.1."""
    global _yaml_note_given
    if not _NUMBER.fullmatch(value.strip()):
        raise _Mismatch
    number = float(value)
    if kind is int:
        if not number.is_integer():
            raise _Mismatch
        number = int(number)
    if not _yaml_note_given:
        _yaml_note_given = True
        warnings.warn(
            f"{key}={value!r}: a number given as a string, read as {number!r}. PyYAML follows YAML 1.1, which reads "
            "3e-5 as the string '3e-5' (write 3.0e-5 to get a float); numeric strings are converted.",
            UserWarning,
            stacklevel=4,
        )
    return number


def coerce(value: Any, hint: Any, key: str = "value") -> Any:
    """``value`` checked against ``hint`` (numeric strings converted); raises ``ValueError`` if it does not fit."""
    try:
        return _coerce(value, hint, key)
    except _Mismatch:
        raise ValueError(f"{key}={value!r} ({type(value).__name__}): expected {type_name(hint)}") from None


def _coerce(value: Any, hint: Any, key: str, strings: bool = True) -> Any:
    """``coerce``; ``strings``: numeric strings may become numbers (only a scalar number, not inside a container)."""
    if hint is Any or isinstance(hint, typing.TypeVar):
        return value
    if hint is type(None):
        if value is None:
            return None
        raise _Mismatch
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        # exact fits first, so that "auto" stays a string for `ent_coef: str | float`
        for arg in args:
            try:
                return _coerce(value, arg, key, strings=False)
            except _Mismatch:
                pass
        if strings and _is_scalar_number(hint):  # not e.g. `train_freq: int | tuple`, where SB3 refuses "4"
            for arg in args:
                try:
                    return _coerce(value, arg, key)
                except _Mismatch:
                    pass
        raise _Mismatch
    if hint is typing.Literal or origin is typing.Literal:
        if value in args:
            return value
        raise _Mismatch
    if hint is float:
        if isinstance(value, bool | np.bool_):
            raise _Mismatch
        if isinstance(value, numbers.Real):  # numpy scalars included
            return float(value)
        if isinstance(value, str) and strings:
            return _number(value, key, float)
        raise _Mismatch
    if hint is int:
        if isinstance(value, bool | np.bool_):
            raise _Mismatch
        if isinstance(value, numbers.Integral):
            return int(value)
        if isinstance(value, numbers.Real) and float(value).is_integer():
            return int(value)
        if isinstance(value, str) and strings:
            return _number(value, key, int)
        raise _Mismatch
    if hint is bool:
        if isinstance(value, bool | np.bool_):
            return bool(value)
        raise _Mismatch
    if hint is str:
        if isinstance(value, str | os.PathLike):  # SB3's ``str`` paths (tensorboard_log) take a Path as well
            return value
        raise _Mismatch
    if origin in (list, collections.abc.Sequence) or hint is list:
        if not isinstance(value, list | tuple):
            raise _Mismatch
        item = args[0] if args else Any
        return [_coerce(v, item, f"{key}[{i}]", strings=False) for i, v in enumerate(value)]
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _Mismatch
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]", strings=False) for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise _Mismatch
        pairs = enumerate(zip(value, args, strict=False))
        items = tuple(_coerce(v, a, f"{key}[{i}]", strings=False) for i, (v, a) in pairs)
        return value if isinstance(value, tuple) and items == value else items  # a namedtuple stays one
    if origin in (dict, collections.abc.Mapping) or hint is dict:
        if not isinstance(value, Mapping):
            raise _Mismatch
        return value
    if origin is type or hint is type:
        if isinstance(value, type) and (not args or not isinstance(args[0], type) or issubclass(value, args[0])):
            return value
        raise _Mismatch
    if origin is collections.abc.Callable or hint is collections.abc.Callable:
        if callable(value):
            return value
        raise _Mismatch
    if isinstance(hint, type):
        if isinstance(value, hint):
            return value
        raise _Mismatch
    return value  # a hint this checker does not model (a Protocol, a forward reference): not checked


def _is_scalar_number(hint: Any) -> bool:
    """A union of ``int`` / ``float`` with ``None`` or a callable (SB3's ``float | Schedule``)."""
    members = [a for a in typing.get_args(hint) if a is not type(None)]
    numbers_in = [a for a in members if a in (int, float)]
    others = [a for a in members if a not in (int, float)]
    return bool(numbers_in) and all(typing.get_origin(a) is collections.abc.Callable for a in others)


def unknown_key_error(key: str, known: collections.abc.Iterable[str], what: str) -> ValueError:
    """The one-line error for a key ``what`` does not take, with the close matches."""
    known = sorted(known)
    close = difflib.get_close_matches(key, known, n=3, cutoff=0.6)
    hint = f"did you mean {' or '.join(map(repr, close))}?" if close else f"it takes {', '.join(known)}"
    return ValueError(f"{what} has no parameter {key!r}: {hint}")


@dataclass(frozen=True)
class Range:
    """A closed or half-open interval of finite numbers; ``None`` leaves that side open."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False

    def __contains__(self, value: float) -> bool:
        above = self.low is None or (value > self.low if self.low_open else value >= self.low)
        return math.isfinite(value) and above and (self.high is None or value <= self.high)

    def describe(self, key: str) -> str:
        """``"0 < tau <= 1"``, ``"buffer_size >= 1"``, ``"kp finite"``."""
        below = "<" if self.low_open else "<="
        if self.low is not None and self.high is not None:
            return f"{self.low:g} {below} {key} <= {self.high:g}"
        if self.low is not None:
            return f"{key} {below.replace('<', '>')} {self.low:g}"
        return f"{key} finite" if self.high is None else f"{key} <= {self.high:g}"


_COUNT, _COUNT0, _POSITIVE, _NONNEG, _FINITE = Range(1), Range(0), Range(0, low_open=True), Range(0), Range()

#: Parameter name -> the range of its numbers (in a list, tuple or dict: of each number in it; strings such as
#: ``ent_coef="auto"``, ``None`` and schedules are not checked). SB3's meanings; the SymVD ones from the paper.
VALUE_RANGES: dict[str, Range] = {
    # SB3's off-policy algorithms (SAC, TD3)
    "learning_rate": _POSITIVE,
    "buffer_size": _COUNT,
    "learning_starts": _COUNT0,
    "batch_size": _COUNT,
    "tau": Range(0, 1, low_open=True),
    "gamma": Range(0, 1),
    "train_freq": _COUNT,
    "gradient_steps": Range(-1),  # -1: as many as env steps
    "n_steps": _COUNT,
    "ent_coef": _NONNEG,
    "target_update_interval": _COUNT,
    "target_entropy": _FINITE,
    "sde_sample_freq": Range(-1),
    "stats_window_size": _COUNT,
    "policy_delay": _COUNT,
    "target_policy_noise": _NONNEG,
    "target_noise_clip": _NONNEG,
    # SymVDSAC: distillation weight and its PD controller (eq. adaptive), demonstrations, the controller's evaluations
    "lambda_init": _NONNEG,
    "lambda_max": _NONNEG,
    "kp": _FINITE,  # either sign (see lambda_controller)
    "kd": _NONNEG,
    "target_reward": _FINITE,
    "target_alpha": _POSITIVE,
    "ema_factor": Range(0, 1, low_open=True),
    "kd_deadband": _NONNEG,
    "lambda_window": _COUNT,
    "eval_freq": _COUNT,
    "lambda_eval_freq": _COUNT,
    "n_eval_episodes": _COUNT,
    "lambda_eval_episodes": _COUNT,
    "n_demo_episodes": _COUNT0,
    # run lengths and sizes (presets, the teacher trainer)
    "total_timesteps": _COUNT,
    "task_timesteps": _COUNT,
    "n_envs": _COUNT,
    "n_final_eval_episodes": _COUNT,
    "checkpoint_freq": _COUNT0,
}
#: ``(smaller, larger)`` parameter pairs that must be ordered.
ORDERED_PAIRS: tuple[tuple[str, str], ...] = (("batch_size", "buffer_size"), ("lambda_init", "lambda_max"))


def check_value_ranges(values: Mapping[str, Any], what: str, defaults: Mapping[str, Any] | None = None) -> None:
    """Raise ``ValueError`` (``"<what>: gamma=2.0 is out of range: expected 0 <= gamma <= 1"``) for a number of
    ``values`` outside its :data:`VALUE_RANGES` range or a pair of :data:`ORDERED_PAIRS` out of order (a member
    missing from ``values`` is taken from ``defaults``). Call it with ``locals()`` at the top of a constructor."""
    for key, value in values.items():
        bounds = VALUE_RANGES.get(key)
        if bounds is not None and any(number not in bounds for number in _numbers(value)):
            raise ValueError(f"{what}: {key}={value!r} is out of range: expected {bounds.describe(key)}")
    given = {**(defaults or {}), **values}
    for low, high in ORDERED_PAIRS:
        small, large = given.get(low), given.get(high)
        if _is_number(small) and _is_number(large) and small > large:
            raise ValueError(f"{what}: {low}={small!r} > {high}={large!r}: expected {low} <= {high}")


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _numbers(value: Any) -> list[float]:
    """The numbers in ``value``: itself, or those of a list, tuple or dict (one level)."""
    items = value.values() if isinstance(value, Mapping) else value if isinstance(value, list | tuple) else [value]
    return [float(item) for item in items if _is_number(item)]


def constructor_defaults(target: Callable[..., Any]) -> dict[str, Any]:
    """``{parameter name: default}`` of ``target``'s signature (a class: its ``__init__``, unwrapped)."""
    function = target.__init__ if isinstance(target, type) else target
    parameters = inspect.signature(inspect.unwrap(function)).parameters.values()
    return {p.name: p.default for p in parameters if p.default is not p.empty}


def check_hyperparams(target: Callable[..., Any], kwargs: Mapping[str, Any], what: str | None = None) -> dict[str, Any]:
    """``kwargs`` checked against ``target``'s signature and type hints; numeric strings become numbers.

    :param target: a class (its constructor is checked) or a function.
    :param kwargs: the keyword arguments to check (e.g. a zoo YAML entry after rl-zoo3's preprocessing).
    :param what: how errors name ``target`` (default: its ``__name__``).
    :return: a new dict with the converted values.
    :raises ValueError: for an unknown key (with close matches), a value of the wrong type or out of its range.
    """
    what = what or getattr(target, "__name__", str(target))
    hints = constructor_hints(target)
    checked = {}
    for key, value in kwargs.items():
        if key not in hints:
            raise unknown_key_error(key, hints, what)
        try:
            checked[key] = coerce(value, hints[key], key)
        except ValueError as error:
            raise ValueError(f"{what}: {error}") from None
    check_value_ranges(checked, what, constructor_defaults(target))
    return checked


def typed_init(init: Callable[..., None]) -> Callable[..., None]:
    """Decorate a constructor so that its keyword arguments pass :func:`check_hyperparams` first.

    The check runs before the constructor's body, hence before any env, buffer or demonstration is built; the
    constructor receives the converted values. Positional arguments (SB3's ``policy``, ``env``) are not checked.
    For a constructor that passes ``**kwargs`` on, the parents' parameters along the MRO are checked too.
    """

    @functools.wraps(init)
    def checked_init(self: Any, *args: Any, **kwargs: Any) -> None:
        owner = next(c for c in type(self).__mro__ if c.__dict__.get("__init__") is checked_init)
        init(self, *args, **check_hyperparams(owner, kwargs))

    return checked_init
