"""lammps_triax: DEM triaxial tests of sand in LAMMPS.

Modules, by concern (imports go one way, top to bottom):

* what to simulate: :mod:`lammps_triax.specs`, :mod:`lammps_triax.psd`,
  :mod:`lammps_triax.contact`, :mod:`lammps_triax.program`
* how to run it: :mod:`lammps_triax.engine` (templates, driver, export)
* what it means: :mod:`lammps_triax.invariants`, :mod:`lammps_triax.analysis`, comparisons
"""
from ._mpi import preload_mpi as _preload_mpi

__version__ = "0.1.0"

_preload_mpi()
