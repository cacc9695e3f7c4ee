"""Imported once by each worker's fork server (isolation.PRELOAD), so that a job's forked process
starts with the run path imported: the package, numba's compiled kinematics kernel (loaded from
numba's disk cache, or compiled) and the ``lammps`` module.  No LAMMPS instance is created here:
MPI is initialised in the job's own process, after the fork."""
from lammps_triax.lammps import kinematics
from lammps_triax.lammps.mpi import lammps_module
from lammps_triax.workflows import executor, preparation, sweep  # noqa: F401 - the jobs' functions

lammps_module()
kinematics.compiled_kernel()
