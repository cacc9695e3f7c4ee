"""YADE cross-check: the study's contact law expressed in YADE terms, and a YADE job script.

* :mod:`lammps_triax.yade.mapping` (pure Python): contact law -> ``CohFrictMat`` arguments.
* ``yade_triax.py``: run as ``yade -n -x yade_triax.py job.json`` (system Python, not this
  environment); its pure helpers are importable here without YADE.
"""
