"""Safe file writing: every output is written to a temporary file and renamed into place.

A reader (or a resumed run after ``kill -9``) sees either the old file or the complete new
one, never a half-written file: the data go to ``.<name>.<random>.tmp`` in the same folder,
are flushed to disk (``fsync``), and ``os.replace`` swaps them in, which is atomic on POSIX
file systems.  A failed write leaves the old file untouched and removes the temporary.

Use :func:`atomic_write_text` / :func:`atomic_write_bytes` / :func:`atomic_write_json` for
data in memory and :func:`atomic_output` for writers that want a path (``savefig``,
``DataFrame.to_csv``)::

    with atomic_output(folder / "q_eps.png") as tmp:
        fig.savefig(tmp)

Append-only logs written by LAMMPS itself (``history.csv`` via ``fix print``, dumps, the
log) cannot be written this way; the run record (``run.json``, atomic) says which of their
parts belong to completed stages, and a resumed run truncates them accordingly.
"""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _tmp_in(path: Path, suffix: str = ".tmp") -> tuple[int, str]:
    """A temporary file next to ``path`` with the permissions a plain ``open`` would give it
    (``mkstemp`` makes it owner-only, which would hide results from a group sharing a cluster folder)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem if suffix != '.tmp' else path.name}.", suffix=suffix)
    os.fchmod(fd, 0o666 & ~_umask())
    return fd, tmp


def _fsync_dir(folder: Path) -> None:
    """Make the rename itself durable (best effort: not every file system allows it)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path, data: bytes) -> None:
    path = Path(path)
    fd, tmp = _tmp_in(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_output(path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it into place if the block succeeds.

    The temporary keeps ``path``'s suffix so that writers choosing a format by the file name
    (matplotlib, pandas) pick the right one.
    """
    path = Path(path)
    fd, tmp = _tmp_in(path, suffix=f".tmp{path.suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _default(o):
    import numpy as np
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_write_json(path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=_default, allow_nan=True) + "\n")


def read_json(path) -> Any:
    with open(path) as f:
        return json.load(f)
