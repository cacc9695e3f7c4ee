"""The reverse direction of the cross-check: a packing prepared in YADE, sheared in both codes.

:func:`yade_packing` places the run's cloud (its size classes and random positions, as LAMMPS would
start) in YADE, compresses it isotropically to p′0 there (``yade_triax.py`` stage ``isotropic``,
friction μ_prep, the same time step and damping), and YADE writes the packing in the CSV layout of
:mod:`lammps_triax.model.packing`.  :func:`with_yade_packing` returns the run with
``sample.packing`` set to that file; ``lammps-triax yade-check PROGRAM --from-yade-packing`` then
prepares it in LAMMPS from the packing (contact history zero) and shears that one state in LAMMPS
and YADE, with the comparison table of :mod:`lammps_triax.yade.compare`.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from lammps_triax.model.specs import RunSpec
from lammps_triax.yade import harness

PACKING_FILE = "packing.csv"


def cloud_state(spec: RunSpec) -> harness.PackingState:
    """The run's initial cloud at rest, as a state for YADE (no contacts)."""
    from lammps_triax.lammps.plan import build_plan
    plan = build_plan(spec)
    L = np.full(3, float(plan.side))
    n = plan.n
    z3 = np.zeros((n, 3))
    walls = ((0.0, 0.0, 0.0), tuple(float(v) for v in L)) if spec.sample.boundary == "walls" else None
    return harness.PackingState(cell=L, x=plan.positions, radius=0.5 * plan.classes.per_particle_diameters(), v=z3,
                                omega=z3.copy(), pairs=np.zeros((0, 2), int), ft=np.zeros((0, 3)),
                                mr=np.zeros((0, 3)), stress=np.zeros(3), walls=walls)


def yade_packing(spec: RunSpec, folder: Path, timeout: float = harness.YADE_TIMEOUT_S) -> Path:
    """Compress the run's cloud in YADE to p′0 (friction μ_prep) and export it; returns the CSV."""
    from lammps_triax.lammps.plan import build_plan, prep_friction
    from lammps_triax.lammps.render import _g
    folder = Path(folder)
    state = cloud_state(spec)
    plan = build_plan(spec)
    comp = spec.stages[0]
    job = {"name": f"{spec.name}:yade-packing", "spheres_csv": "spheres.csv",
           "material": {**harness.material_dict(spec), "mu": prep_friction(spec)}, "damping": spec.material.damping,
           "dt": float(_g(plan.dt)), "d50": plan.d50, "out_csv": "history.csv", "packing_csv": PACKING_FILE,
           "stage": {"kind": "isotropic", "p0_Pa": spec.sample.p0, "tol": getattr(comp, "tol", 0.01),
                     "unbalanced": getattr(comp, "unbalanced", 0.01), "output_every": 1000,
                     "max_strain_rate": getattr(comp, "max_rate", 1.0),   # the compress stage's servo cap
                     "max_steps": getattr(comp, "max_steps", 2_000_000)}, **harness.boundary_job(state, spec)}
    harness.run_yade(state, job, folder, timeout=timeout)
    return folder / PACKING_FILE


def with_yade_packing(spec: RunSpec, folder: Path, timeout: float = harness.YADE_TIMEOUT_S) -> RunSpec:
    """The run, started from its YADE-prepared packing (``sample.packing``)."""
    path = yade_packing(spec, folder, timeout)
    sample = dataclasses.replace(spec.sample, packing=str(path.resolve()))
    return spec.replace(sample=sample, notes="; ".join(x for x in (spec.notes, f"packing prepared in YADE: {path}") if x))
