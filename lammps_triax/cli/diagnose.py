"""``lammps-triax diagnose`` and ``lammps-triax mechanisms``.

Placeholder on this branch: the argparse code still lives in :mod:`lammps_triax.discrepancy.pipeline`
(being split on another branch, which brings the real module here at merge)."""
from lammps_triax.discrepancy.pipeline import add_cli as register

__all__ = ["register"]
