"""YADE cross-check: the study's contact law in YADE terms, a YADE job script, and the harness.

* :mod:`lammps_triax.yade.mapping` (pure Python): contact law -> ``CohFrictMat`` arguments.
* ``yade_triax.py``: run as ``yade -n -x yade_triax.py job.json`` (system Python, not this
  environment); its pure helpers are importable here without YADE.
* :mod:`lammps_triax.yade.harness`: export a LAMMPS state after the preparation, shear it in
  both codes; :mod:`lammps_triax.yade.check`: that for every run of a program (``lammps-triax
  yade-check``), :mod:`lammps_triax.yade.packing_check` from a packing prepared in YADE;
  :mod:`lammps_triax.yade.compare`: the figures, their tolerances, the table and the overlays.
"""
