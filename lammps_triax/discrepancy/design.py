"""The design of a diagnosis: which measured tests are simulated how (:class:`PlannedTest`), the
calibration / held-out split, the run of a test with a model (:func:`spec_for_test`), the
groups of tests the trends and the noise pool over, and the simulator the study calls."""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from lammps_triax.discrepancy.measured import nominal_p0_kPa, target_rd
from lammps_triax.model.contact import at_density
from lammps_triax.model.specs import Compress, Drained, Equilibrate, RunSpec, Undrained
from lammps_triax.model.validation import SpecError

#: the simulator of a study: (specs, folder of the run folders, parallel jobs) -> one result per spec,
#: in order, each with ``ok``, ``folder``, ``status``, ``error`` and ``history`` (a
#: :class:`lammps_triax.workflows.sweep.SweepResult`); a complete run's folder holds run.json
Simulate = Callable[[Sequence[RunSpec], Path, int], Sequence]
#: the p′0 (kPa) whose drained tests calibrate by default
CALIBRATION_P0_KPA = 200.0


def sweep_simulate(specs: Sequence[RunSpec], out, jobs: int = 2) -> list:
    """The default simulator: LAMMPS through :func:`lammps_triax.workflows.sweep.run_specs` (runs
    reused from ``out`` when the same spec is asked again)."""
    from lammps_triax.workflows.sweep import run_specs
    return run_specs(specs, out, jobs=jobs)


@dataclass
class PlannedTest:
    """One measured test and how it is simulated."""

    id: str
    kind: str
    p0_kPa: float
    e0: float
    rd: float
    eps_end: float
    mu_prep: float = float("nan")
    mu_by_seed: dict = field(default_factory=dict)   # per-specimen μ_prep (density = 'per_specimen')
    e_target: float = float("nan")                   # void ratio at p′0 the matching aims at
    matched_inside: bool = True
    role: str = "held-out"               # or "calibration"
    lab: object = None                   # the LabTest (not serialised)

    def record(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k != "lab"}
        return d


def plan_tests(tests: Sequence, max_strain: float, calibrate: Optional[Sequence[str]] = None) -> list[PlannedTest]:
    """The planned tests of the measured ones (sheared to their strain, at most ``max_strain``),
    each with its role: ``calibrate`` (default :func:`default_calibration`) or held-out."""
    plans = []
    for lt in tests:
        if lt.kind not in ("drained", "undrained"):
            raise SpecError(f"{lt.id}: only triaxial drained/undrained tests can be diagnosed, not {lt.kind}")
        eps_lab = float(np.nanmax(lt.curve["eps_a"]))
        if eps_lab <= 0:
            raise SpecError(f"{lt.id}: only triaxial compression is supported (max eps_a = {eps_lab:g})")
        plans.append(PlannedTest(lt.id, lt.kind, nominal_p0_kPa(lt), float(lt.e0), target_rd(lt),
                                 round(min(eps_lab, max_strain), 4), lab=lt))
    cal = default_calibration(plans) if calibrate is None else list(calibrate)
    unknown = set(cal) - {t.id for t in plans}
    if unknown:
        raise SpecError(f"calibration tests {sorted(unknown)} are not among the tests")
    for t in plans:
        t.role = "calibration" if t.id in cal else "held-out"
    return plans


def default_calibration(plans: Sequence[PlannedTest]) -> list[str]:
    """The drained tests (all tests if none is drained) at the p′0 nearest 200 kPa."""
    dr = [t for t in plans if t.kind == "drained"] or list(plans)
    best = min(abs(t.p0_kPa - CALIBRATION_P0_KPA) for t in dr)
    return [t.id for t in dr if abs(t.p0_kPa - CALIBRATION_P0_KPA) == best]


def calibration_cautions(plans: Sequence[PlannedTest], mechanisms: Sequence[str], p_ref_Pa: float) -> list[str]:
    """What the calibration subset of ``plans`` cannot fit, one line each: a candidate whose
    parameters change the pressure dependence only (``Mechanism.pressure_only``; e.g. the
    rough-contact exponent m, modulus Ec (p′0/p_ref)^m) fitted on tests that are all at one p′0
    sees them only through p′0/p_ref there, as one stiffness factor (for m: (p′0/p_ref)^m): the
    pressure dependence is fitted by nothing."""
    from lammps_triax.discrepancy.mechanisms import get
    p0s = sorted({t.p0_kPa for t in plans if t.role == "calibration"})
    if len(p0s) != 1:
        return []
    out = []
    for name in mechanisms:
        m = get(name)
        if m.pressure_only:
            sym = ", ".join(q.symbol for q in m.fitted)
            out.append(f"{name}: every calibration test is at p′0 = {p0s[0]:g} kPa, where {sym} acts only through "
                       f"p′0/p_ref = {p0s[0] / (p_ref_Pa / 1e3):.3g} (p_ref {p_ref_Pa / 1e3:.4g} kPa), as one factor "
                       "on the stiffness: what it does to the pressure dependence is not identified by the calibration "
                       "(give calibration tests at two pressures or more)")
    return out


def prep_stages(base: RunSpec) -> tuple:
    """New preparation stages for a measured test: the compression and re-equilibration of ``base``
    (defaults where it has none) at the sample's p0 (``p`` unset); model.specs.preparation_stages
    gives a spec's own."""
    comp = next((s for s in base.stages if s.kind == "compress"), Compress())
    equi = next((s for s in base.stages if s.kind == "equilibrate"), Equilibrate())
    return dataclasses.replace(comp, p=None), dataclasses.replace(equi, p=None)


def shear_rate(base: RunSpec, kind: str, rate: Optional[float]) -> float:
    """The strain rate of the shear of ``kind``: ``rate``, else the program's, else 0.08 /s."""
    if rate is not None:
        return rate
    st = next((s for s in base.stages if s.kind == kind), None) or \
        next((s for s in base.stages if s.kind in ("drained", "undrained")), None)
    return st.rate if st is not None else 0.08


def spec_for_test(base: RunSpec, t: PlannedTest, seed: int, rate: float, tag: str = "base",
                  inertial_number: Optional[float] = None) -> RunSpec:
    """The simulation of test t with the model of ``base``: prepared at p′0 with the matched
    μ_prep, then sheared drained or undrained to t.eps_end at ``rate``, or, where
    ``inertial_number`` is given, at the rate of that inertial number at the test's p′0
    (:func:`~lammps_triax.model.rates.rate_for_inertial_number`: the same I at every pressure).
    A stiffness exponent that follows the packing is taken at the test's relative density
    (:func:`~lammps_triax.model.contact.at_density`), so the run's spec carries the exponent it runs with."""
    comp, equi = prep_stages(base)
    shear_base = next((s for s in base.stages if s.kind == t.kind), None)
    I = inertial_number
    if t.kind == "drained":
        shear = dataclasses.replace(shear_base, rate=rate, inertial_number=I, eps_a_end=t.eps_end, cell_pressure=None) \
            if shear_base is not None else Drained(rate=rate, inertial_number=I, eps_a_end=t.eps_end)
    else:
        shear = dataclasses.replace(shear_base, rate=rate, inertial_number=I, eps_a_end=t.eps_end) \
            if shear_base is not None else Undrained(rate=rate, inertial_number=I, eps_a_end=t.eps_end)
    return dataclasses.replace(
        base, name=f"{t.id}_{tag}_s{seed}", stages=(comp, equi, shear), compare_with=t.id,
        material=at_density(base.material, t.rd),     # an exponent that follows the packing: at the test's I_D0
        sample=dataclasses.replace(base.sample, p0=t.p0_kPa * 1e3, mu_prep=t.mu_by_seed.get(seed, t.mu_prep), seed=seed,
                                   target_e0=None, target_rd=None))


def density_groups(tests: Sequence[PlannedTest], gap: float = 0.12) -> list[list[PlannedTest]]:
    """Tests split into groups of similar relative density (a new group after a gap in RD)."""
    ts = sorted(tests, key=lambda t: t.rd)
    groups: list[list[PlannedTest]] = []
    for t in ts:
        if groups and t.rd - groups[-1][-1].rd <= gap:
            groups[-1].append(t)
        else:
            groups.append([t])
    return groups


def pressure_groups(tests: Sequence[PlannedTest]) -> list[list[PlannedTest]]:
    """Tests grouped by p′0 (to 10 kPa)."""
    out: dict[float, list] = {}
    for t in tests:
        out.setdefault(round(t.p0_kPa, -1), []).append(t)
    return list(out.values())


def baseline_spec(program) -> tuple[RunSpec, Optional[list[int]]]:
    """The base run of a program (its first run) and the program's seeds, if it lists any."""
    if isinstance(program, RunSpec):
        return program, None
    from lammps_triax.model.program import load_program
    prog = load_program(program)
    seeds = prog.raw.get("seeds")
    return prog.runs[0], (list(seeds) if seeds else None)
