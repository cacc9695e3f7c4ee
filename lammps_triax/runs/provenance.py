"""Provenance of a run: what produced it (versions, git state) and who ran it (worker).

run.json records :func:`versions` (``versions``) and :func:`worker_record` (``worker``).  The
executor passes a job's Dask worker and task key to the run's process in the environment
variable :data:`ENV_WORKER`.
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata as md
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Optional

from lammps_triax._version import __version__

#: environment variable in which the executor hands a job its Dask worker (address, name) and task key
ENV_WORKER = "LAMMPS_TRIAX_WORKER"

PACKAGES = ("lammps", "mpich", "numpy", "pandas", "scipy", "jinja2", "MDAnalysis", "matplotlib", "tqdm")


def _git(root: Path, *args: str) -> Optional[str]:
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def _checkout() -> Optional[Path]:
    """The source checkout the package runs from, or None for an installed wheel (whose site-packages
    may lie inside some other git repository, whose hash is not ours)."""
    root = Path(__file__).resolve().parents[2]
    return root if (root / "pyproject.toml").is_file() and (root / "templates").is_dir() else None


def git_hash() -> Optional[str]:
    """HEAD of the lammps_triax checkout, with ``-dirty`` when tracked files were changed."""
    root = _checkout()
    head = _git(root, "rev-parse", "HEAD") if root else None
    if head is None:
        return None
    dirty = (_git(root, "status", "--porcelain", "--untracked-files=no") or "").strip()
    return head.strip() + ("-dirty" if dirty else "")


def git_diff_sha1() -> Optional[str]:
    """SHA-1 of ``git diff HEAD`` (tracked changes), so that two dirty runs can be told apart."""
    root = _checkout()
    diff = _git(root, "diff", "HEAD") if root else None
    return hashlib.sha1(diff.encode()).hexdigest() if diff else None


def versions(lmp=None) -> dict:
    """What produced a run: lammps_triax (version, git hash), Python packages, LAMMPS version and packages."""
    pk = {}
    for name in PACKAGES:
        with contextlib.suppress(md.PackageNotFoundError):
            pk[name] = md.version(name)
    out = {"lammps_triax": __version__, "lammps_triax_git": git_hash(), "lammps_triax_diff_sha1": git_diff_sha1(),
           "python": platform.python_version(), "packages": pk, "host": platform.node(),
           "machine": platform.machine()}
    if lmp is not None:
        out["lammps_version"] = lmp.version()
        out["lammps_packages"] = list(lmp.installed_packages)
    return out


def worker_record() -> dict:
    """Who runs this attempt (run.json ``worker``): host and process, and, when the executor
    started it, the Dask worker's address and name and the task key (:data:`ENV_WORKER`)."""
    out = {"host": platform.node(), "pid": os.getpid()}
    with contextlib.suppress(ValueError, TypeError):
        out.update(json.loads(os.environ.get(ENV_WORKER) or "{}"))
    return out
