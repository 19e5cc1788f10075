"""Atomic file writes: a save that fails part-way (``EFBIG``, ``ENOSPC``, a kill) leaves the previous file intact.

The new content goes to a temporary file in the target's own folder (so that the rename stays on one file system),
is flushed to disk (``fsync``) and then renamed onto the target with ``os.replace``, which POSIX and Windows make
atomic: a reader sees the old file or the new one, never a mix. On any exception the temporary file is removed
and the target is untouched.

:class:`AtomicSaveMixin` routes SB3's ``save`` / ``save_replay_buffer`` through it (put it before the SB3 class).
"""

from __future__ import annotations

import io
import os
import pathlib
import secrets
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import IO, Any


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[pathlib.Path]:
    """Yield a fresh temporary path beside ``path`` for the caller to write; on a clean exit it is fsynced and
    renamed onto ``path`` (the folder is created if missing), on an exception it is removed."""
    target = pathlib.Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    # a name, not a file: the caller creates it with its usual permissions (mkstemp's would be 0600)
    partial = target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        yield partial
        with open(partial, "rb+") as written:
            os.fsync(written.fileno())
        os.replace(partial, target)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    _fsync_folder(target.parent)


@contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", **open_kwargs: Any) -> Iterator[IO[Any]]:
    """``open(path, mode)`` for writing (``"w"`` or ``"wb"``), made atomic with :func:`atomic_path`."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as partial, open(partial, mode, **open_kwargs) as file:
        yield file


def _fsync_folder(folder: pathlib.Path) -> None:
    """Make the rename itself durable (POSIX); folders cannot be opened on Windows."""
    if os.name != "posix":
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sb3_save_path(path: str | os.PathLike[str], suffix: str) -> pathlib.Path:
    """The file SB3 writes for ``path``: ``suffix`` added when the name has none (``model`` -> ``model.zip``)."""
    path = pathlib.Path(path)
    return path.with_name(f"{path.name}.{suffix}") if path.suffix == "" else path


class AtomicSaveMixin:
    """SB3's ``save`` and ``save_replay_buffer``, written atomically when given a path (a file object is written
    as SB3 writes it). Like SB3: a missing suffix becomes ``.zip`` / ``.pkl`` and missing folders are created."""

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        if not isinstance(path, str | os.PathLike):
            return super().save(path, exclude, include)  # type: ignore[misc]
        with atomic_write(sb3_save_path(path, "zip"), "wb") as file:
            super().save(file, exclude, include)  # type: ignore[misc]

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        if not isinstance(path, str | os.PathLike):
            return super().save_replay_buffer(path)  # type: ignore[misc]
        with atomic_write(sb3_save_path(path, "pkl"), "wb") as file:
            super().save_replay_buffer(file)  # type: ignore[misc]
