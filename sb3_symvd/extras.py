"""Optional dependencies, imported when a feature first uses them.

``pip install sb3-symvd`` installs what SymVDSAC, its policies, teachers and environments need. The VLA protocol
and dataset export (``[vla]``), the rl-zoo3 entry point (``[zoo]``) and the experiment runner's TensorBoard logs
and Ray backend (``[experiments]``) need extras. Without its extra, a feature raises :class:`MissingExtraError`
naming the ``pip install`` line that provides it, and importing the module that holds it still works:

* module level: ``name = OptionalModule(...)`` imports the package at the first attribute access
  (:func:`require` imports it at once, before slow work);
* in a function: :func:`import_optional`;
* a module that subclasses a class of the optional package cannot exist without it: its ``try:`` import block
  raises :func:`missing_extra` (so importing that one module fails, with the message).
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

#: The distribution name of this package on the package index (as in ``pip install sb3-symvd[vla]``).
DISTRIBUTION = "sb3-symvd"


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""


def install_hint(extra: str) -> str:
    """The shell command that installs ``extra``, e.g. ``pip install 'sb3-symvd[vla]'``."""
    return f"pip install '{DISTRIBUTION}[{extra}]'"


def import_optional(name: str, extra: str, feature: str) -> ModuleType:
    """``importlib.import_module(name)``, or :class:`MissingExtraError` when ``name`` is not installed.

    :param name: module to import, e.g. ``"pyarrow.parquet"``.
    :param extra: the extra of this package that installs it, e.g. ``"vla"``.
    :param feature: what needs it, for the message, e.g. ``"the LeRobot dataset export"``.
    """
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as error:
        # Only the optional module itself (or its top-level package) missing is a missing extra; a missing
        # dependency *of* an installed optional module is a broken install and keeps its own traceback.
        if error.name is None or not (name == error.name or name.startswith(error.name + ".")):
            raise
        raise missing_extra(error, extra, feature) from error


def missing_extra(error: ModuleNotFoundError, extra: str, feature: str) -> MissingExtraError:
    """The :class:`MissingExtraError` for ``error`` (raise it ``from error``), for ``try: import ...`` blocks."""
    package = (error.name or "?").partition(".")[0]  # the distribution installs the top-level package
    return MissingExtraError(
        f"{feature} needs the optional package {package!r}, which is not installed: {install_hint(extra)}"
    )


#: The attributes :class:`OptionalModule` sets itself (looked up before ``__init__`` ran, e.g. by ``copy``).
_OWN_ATTRIBUTES = frozenset({"_name", "_extra", "_feature", "_module"})


class OptionalModule:
    """Stand-in for an optional module at module level: imports it on first attribute access.

    ``json_numpy = OptionalModule("json_numpy", extra="vla", feature="the VLA HTTP protocol")`` makes
    ``json_numpy.dumps(...)`` work as with ``import json_numpy`` when the extra is installed, and raise
    :class:`MissingExtraError` otherwise, at the first use rather than at import.
    """

    def __init__(self, name: str, extra: str, feature: str):
        self._name, self._extra, self._feature = name, extra, feature
        self._module: ModuleType | None = None

    def __getattr__(self, attribute: str) -> Any:
        if attribute in _OWN_ATTRIBUTES:
            raise AttributeError(attribute)  # an instance without __init__ (copy, pickle): not a module attribute
        return getattr(self._load(), attribute)

    def _load(self) -> ModuleType:
        if self._module is None:
            self._module = import_optional(self._name, self._extra, self._feature)
        return self._module

    def __repr__(self) -> str:
        state = "imported" if self._module is not None else "not imported yet"
        return f"<optional module {self._name!r} from {install_hint(self._extra)} ({state})>"


def require(*modules: OptionalModule) -> None:
    """Import ``modules`` now: a feature calls this before its slow work, to fail before rather than after it."""
    for module in modules:
        module._load()
