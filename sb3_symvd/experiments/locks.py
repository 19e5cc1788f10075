"""Which live process owns a run folder (or an Optuna trial), and what happens to the work of a dead one.

An owner is ``{"host", "pid", "started"}``: ``started`` is the process start time (``/proc/<pid>/stat``, Linux), so
that a reused pid is not mistaken for the owner. An owner on this host is alive when its pid runs with that start
time; an owner on another host cannot be checked from here and counts as alive.

:class:`RunLock` is a lock file created atomically (``O_CREAT | O_EXCL``) holding the owner as JSON; a lock whose
owner is dead is taken over.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from pathlib import Path
from typing import Any


def _start_time(pid: int) -> str | None:
    """The start time of process ``pid`` in clock ticks since boot (Linux ``/proc``); ``None`` elsewhere."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22; the command name in (...) may hold spaces


def this_process() -> dict[str, Any]:
    """The owner record of the calling process."""
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "started": _start_time(pid)}


def is_alive(owner: dict[str, Any]) -> bool:
    """Whether the process of ``owner`` (a :func:`this_process` record) still runs; other hosts count as alive."""
    if owner.get("host") != socket.gethostname():
        return True
    pid = int(owner.get("pid", -1))
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it exists, run by another user
    if _is_zombie(pid):
        return False
    started = owner.get("started")
    return started is None or _start_time(pid) in (None, started)


def _is_zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return False


#: Seconds an empty lock file counts as being written; older, its writer died between creating and filling it.
_WRITE_GRACE_S = 10.0


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return 0.0


class RunLocked(RuntimeError):
    """The folder is owned by another live process."""

    def __init__(self, path: Path, owner: dict[str, Any]):
        self.path, self.owner = path, owner
        super().__init__(f"{path.parent} is being written by pid {owner.get('pid')} on {owner.get('host')}")


class RunLock:
    """The lock file ``path`` owned by this process while held (``with RunLock(path): ...``).

    :raises RunLocked: on :meth:`acquire`, when a live process holds it.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.held = False

    def owner(self) -> dict[str, Any] | None:
        """The current holder's record, or ``None`` when the file is missing or unreadable (being written)."""
        try:
            return json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError):
            return None

    def acquire(self) -> RunLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self.owner()
                if owner is None and time.time() - _mtime(self.path) < _WRITE_GRACE_S:
                    raise RunLocked(self.path, {}) from None  # just created, its record not written yet
                if owner is not None and is_alive(owner):
                    raise RunLocked(self.path, owner) from None
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()  # a dead owner's lock: take it over
                continue
            with os.fdopen(fd, "w") as handle:
                json.dump(this_process(), handle)
            self.held = True
            return self
        raise RunLocked(self.path, self.owner() or {})

    def release(self) -> None:
        if self.held:
            owner = self.owner()
            if owner is not None and owner.get("pid") == os.getpid():
                self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def holder(path: str | Path) -> dict[str, Any] | None:
    """The live owner of the lock file ``path``, or ``None`` when it is free (missing, or its owner is dead)."""
    owner = RunLock(path).owner()
    return owner if owner is not None and is_alive(owner) else None
