"""Locks: one exclusive ``flock`` primitive (:class:`FileLock`) and the run folder's lock on it.

:class:`FileLock` is an ``flock`` on one file, which holds the owner's pid and host for
messages.  The kernel drops it when its process dies, so a lock left by ``kill -9`` is free
again at once and no stale-lock guessing is needed.  It serves both users:

* :class:`RunLock`: ``<folder>/.lock`` of a run folder, taken without waiting: a second
  process that aims at a folder in use is refused with :class:`RunFolderError`;
* the preparation cache (:mod:`lammps_triax.workflows.preparation`): ``with
  FileLock(path).held_for_block():`` waits for another holder (one process compresses, another
  that needs the same series waits and then reads it).
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import platform
from pathlib import Path
from typing import Iterator, Optional

from lammps_triax.model.record import RunFolderError  # noqa: F401 - the run folder's errors live with the record


class RunFolderBusy(RunFolderError):
    """Another live process holds the run folder's lock (it is computing that run now)."""


class FileLock:
    """Exclusive ``flock`` on ``path`` (created if missing), holding ``process <pid> on <host>``
    while it is held."""

    def __init__(self, path):
        self.path = Path(path)
        self._fd: Optional[int] = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self, wait: bool = True) -> bool:
        """Take the lock (waiting for its holder if ``wait``); False if another process holds it
        and ``wait`` is False."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except OSError:
            os.close(fd)
            if wait:
                raise
            return False
        os.ftruncate(fd, 0)
        os.write(fd, f"process {os.getpid()} on {platform.node()}\n".encode())
        self._fd = fd
        return True

    def holder(self) -> str:
        """Who holds the lock ("" if nobody said)."""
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

    @contextlib.contextmanager
    def held_for_block(self) -> Iterator["FileLock"]:
        """Hold the lock for a ``with`` block, waiting for another holder first."""
        self.acquire(wait=True)
        try:
            yield self
        finally:
            self.release()


class RunLock(FileLock):
    """Exclusive lock on a run folder: :class:`FileLock` on ``<folder>/.lock``, taken without
    waiting (:meth:`acquire` raises :class:`RunFolderError` when another process holds it)."""

    def __init__(self, folder: Path):
        super().__init__(Path(folder) / ".lock")

    def acquire(self, wait: bool = False) -> bool:
        if not super().acquire(wait=wait):
            raise RunFolderBusy(f"{self.path.parent} is in use by {self.holder() or 'another process'}: "
                                 "a second program may not write into the same run folder")
        return True

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()
