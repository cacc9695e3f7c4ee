"""``lammps-triax yade-check``: every run of a program in LAMMPS and YADE from the same state.

:mod:`lammps_triax.yade.harness` does one run (prepare in LAMMPS, export, shear in both codes, compare);
:mod:`lammps_triax.yade.packing_check` the reverse direction (the packing prepared in YADE).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

from lammps_triax.model.specs import RunSpec
from lammps_triax.yade import harness
from lammps_triax.yade.packing_check import with_yade_packing


def _with_eps_end(spec: RunSpec, eps_end: Optional[float]) -> RunSpec:
    if eps_end is None:
        return spec
    stages = tuple(dataclasses.replace(st, eps_a_end=eps_end) if st.kind in harness.SHEAR_KINDS else st
                   for st in spec.stages)
    return spec.replace(stages=stages)


def yade_check(program, out, only=None, remaps: tuple = (), eps_end: Optional[float] = None, yade: bool = True,
               progress: bool = True, from_yade_packing: bool = False) -> tuple[Path, Path, list[Path]]:
    """``lammps-triax yade-check``: every run of ``program`` in LAMMPS and YADE from the same state
    (``from_yade_packing``: each run starts from its cloud compressed in YADE, see packing_check)."""
    from lammps_triax.model.program import load_program
    prog = load_program(program)
    runs = [r for r in prog.runs if not only or r.name in only]
    if not runs:
        raise FileNotFoundError(f"no run named {', '.join(only or [])} in {program}")
    if any(r.sample.target_rd is not None or r.sample.target_e0 is not None for r in runs):
        from lammps_triax.workflows.preparation import resolve_targets
        runs = [resolve_targets(r, cache_dir=Path(out) / "_preparation", say=print) for r in runs]
    if yade and harness.yade_executable() is None:
        raise FileNotFoundError("yade is not installed (apt-get install -y yade); --no-yade runs LAMMPS only")
    base = Path(out) / prog.name
    results = []
    for spec in runs:
        spec = _with_eps_end(spec, eps_end)
        if not harness.shear_stages(spec):
            print(f"{spec.name}: no drained or undrained stage, skipped")
            continue
        if from_yade_packing:
            if progress:
                print(f"{spec.name}: compressing its cloud in YADE and exporting the packing ...", flush=True)
            spec = with_yade_packing(spec, base / spec.name / "yade_packing")
        if progress:
            print(f"{spec.name}: preparing in LAMMPS, then shearing in LAMMPS and YADE ...", flush=True)
        results += harness.check_run(spec, base / spec.name, remaps=remaps, yade=yade, progress=progress,
                                     cache_dir=Path(out) / "_preparation")
    return harness.compare_results(results, base)
