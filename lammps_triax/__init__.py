"""lammps_triax: DEM triaxial tests of sand in LAMMPS.

Modules, by concern (imports go one way, top to bottom):

* what to simulate: :mod:`lammps_triax.model` (typed specs, programs, contact law, grain sizes,
  invariants) and :mod:`lammps_triax.lab` (the measured database)
* how to run it: :mod:`lammps_triax.lammps` (plan, templates, driver: the only package that imports
  ``lammps``), :mod:`lammps_triax.postprocess` (histories and dumps),
  :mod:`lammps_triax.runs` (run folders, records, resume, export) and
  :mod:`lammps_triax.workflows` (executor, sweeps, preparation, batches)
* what it means: :mod:`lammps_triax.discrepancy`, :mod:`lammps_triax.report`, :mod:`lammps_triax.yade`
* the command line: :mod:`lammps_triax.cli`
"""
from lammps_triax.lammps.mpi import preload_mpi as _preload_mpi

from lammps_triax._version import __version__  # noqa: F401

_preload_mpi()
