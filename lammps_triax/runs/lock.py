"""Locks on run folders: one process at a time writes into a run folder.

:class:`RunLock` is an ``flock`` on ``<folder>/.lock``, which holds the owner's pid for
messages.  The kernel drops the lock when its process dies, so a folder left by ``kill -9``
is free again at once and no stale-lock guessing is needed.  A second process that aims at a
locked folder is refused with :class:`RunFolderError`.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import platform
from pathlib import Path
from typing import Optional


class RunFolderError(RuntimeError):
    """The run folder cannot be used as asked (locked, complete, another spec, ...)."""


class RunLock:
    """Exclusive lock on a run folder: ``flock`` on ``.lock``, which holds the owner's pid for messages.

    The kernel drops the lock when the process dies, so a folder left by ``kill -9`` is free
    again at once and no stale-lock guessing is needed.
    """

    def __init__(self, folder: Path):
        self.path = Path(folder) / ".lock"
        self._fd: Optional[int] = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise RunFolderError(f"{self.path.parent} is in use by {self.holder() or 'another process'}: "
                                 "a second program may not write into the same run folder") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"process {os.getpid()} on {platform.node()}\n".encode())
        self._fd = fd

    def holder(self) -> str:
        with contextlib.suppress(OSError):
            return self.path.read_text().strip()
        return ""

    def is_locked(self) -> bool:
        """True if some process holds the lock now (without taking it)."""
        if self.held:
            return True
        if not self.path.exists():
            return False
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        finally:
            os.close(fd)  # closing drops a lock we may just have taken
        return False

    def release(self) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()
