"""Load the LAMMPS Python module with the MPI library it was linked against.

The PyPI ``lammps`` wheel's ``liblammps.so`` needs ``libmpi.so.12``.  The ``mpich`` wheel
installs that file in ``<prefix>/lib``, which is neither on the loader path nor in the
library's RPATH, so ``lammps.lammps()`` fails with ``OSError: libmpi.so.12``.  We find the
file through the ``mpich`` distribution's file list and load it with ``RTLD_GLOBAL``
before ``import lammps``; the dynamic loader then resolves the dependency to it.
"""
from __future__ import annotations

import ctypes
import importlib.metadata as md
import os
import shutil
import sys
from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=None)
def libmpi_path() -> Path | None:
    """Path of the mpich wheel's ``libmpi.so.12`` (None if mpich is not installed as a wheel)."""
    try:
        files = md.files("mpich") or []
    except md.PackageNotFoundError:
        return None
    for f in files:
        if f.name == "libmpi.so.12":
            p = Path(f.locate()).resolve()
            if p.exists():
                return p
    return None


@lru_cache(maxsize=None)
def preload_mpi() -> Path | None:
    p = libmpi_path()
    if p is not None:
        ctypes.CDLL(str(p), mode=ctypes.RTLD_GLOBAL)
    return p


def lammps_module():
    """Import and return the ``lammps`` Python module, preloading MPI first."""
    preload_mpi()
    import lammps  # noqa: WPS433 (import after preload on purpose)

    return lammps


def bin_dir() -> Path:
    """Folder holding the ``lmp`` and ``mpirun`` of this environment."""
    return Path(sys.prefix) / "bin"


def lmp_executable() -> str:
    exe = bin_dir() / "lmp"
    if exe.exists():
        return str(exe)
    found = shutil.which("lmp")
    if not found:
        raise FileNotFoundError("no 'lmp' executable found (pip install lammps provides one)")
    return found


def mpirun_executable() -> str:
    exe = bin_dir() / "mpirun"
    return str(exe) if exe.exists() else (shutil.which("mpirun") or "mpirun")


def mpi_env() -> dict[str, str]:
    """Environment for subprocesses (lmp, mpirun) with the mpich library on the loader path."""
    env = dict(os.environ)
    p = libmpi_path()
    if p is not None:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(filter(None, [str(p.parent), env.get("LD_LIBRARY_PATH", "")]))
    return env


def mpi_rank_size() -> tuple[int, int]:
    """(rank, size) from the MPI launcher's environment (mpich/hydra or OpenMPI); (0, 1) when serial."""
    for r, s in (("PMI_RANK", "PMI_SIZE"), ("OMPI_COMM_WORLD_RANK", "OMPI_COMM_WORLD_SIZE")):
        if r in os.environ:
            return int(os.environ[r]), int(os.environ.get(s, "1"))
    return 0, 1
