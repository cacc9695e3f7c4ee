"""From a :class:`~lammps_triax.specs.RunSpec` to the numbers a LAMMPS input needs.

Everything derived lives here, once: size classes, the particle cloud, the time step, the
per-type-pair contact coefficients, and per-stage step budgets.  The templates receive
these values and contain no physics of their own beyond the LAMMPS commands.

Time step: Δt = dt_factor · √(m_min / kn_max), the lightest particle on the stiffest
contact (kn_max = 2 Ec R_eff of the two largest spheres).  A user Δt above
``DT_MAX_FACTOR`` times that scale is refused as unstable (2× blew up in tests, 1× survived).

Inertial number: I = ε̇ d50 √(ρ / p′) with the DEM d50; a stage whose nominal I at p′0
exceeds ``numerics.inertial_max`` is refused, above ``inertial_warn`` it warns.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .. import __version__
from ..cloud import random_cloud
from ..contact import PairParams, all_pairs, critical_time_step
from ..psd import SizeClasses, size_classes
from ..specs import RunSpec
from ..validation import SpecError

DT_MAX_FACTOR = 0.5
HISTORY_COLUMNS = ("step", "time_s", "stage", "eps_a", "eps_v", "e", "p_kPa", "q_kPa", "sxx_kPa", "syy_kPa",
                   "szz_kPa", "Z", "Zm", "I", "ub", "du_kPa", "r_u")


def inertial_number(rate: float, d50: float, density: float, p: float) -> float:
    """I = ε̇ d50 √(ρ / p′)."""
    return rate * d50 * math.sqrt(density / p)


@dataclass
class StagePlan:
    """One stage as the templates see it (``stage.*`` in the Jinja context)."""

    index: int
    kind: str
    label: str
    template: str
    budget: int            # steps: exact length of strain-controlled stages, the cap for servo stages
    chunk: int             # steps between checks
    rate: float            # nominal strain rate (1/s), for I
    params: dict = field(default_factory=dict)

    def __getattr__(self, name):  # stage.p, stage.gain, ... in templates
        try:
            return self.__dict__["params"][name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass
class RunPlan:
    spec: RunSpec
    classes: SizeClasses
    side: float
    positions: np.ndarray
    dt: float
    dt_scale: float
    pairs: list[PairParams]
    stages: list[StagePlan]
    warnings: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return self.classes.n

    @property
    def d50(self) -> float:
        return self.spec.grading.d50_dem

    def context(self, data_file: str = "cloud.data") -> dict[str, Any]:
        s = self.spec
        return {
            "version": __version__,
            "name": s.name,
            "boundary": s.sample.boundary,
            "data_file": data_file,
            "pairs": self.pairs,
            "friction_prep": prep_friction(s),
            "dt": self.dt,
            "skin": s.numerics.skin_factor * float(self.classes.diameters.max()),
            "damping": s.material.damping,
            "density": s.material.density,
            "d50": self.d50,
            "solid_volume": self.classes.solid_volume(),
            "history_every": s.output.history_every,
            "dump_every": s.output.dump_every,
            "guard_every": min(s.output.history_every, s.numerics.check_every),
            "thermo_every": s.numerics.check_every,
            "remap": s.numerics.remap,
            "columns": HISTORY_COLUMNS,
            "n": self.n,
            "restart_file": None,
            "neigh_style": s.numerics.neigh_style,
            "restart_each_stage": s.output.restart_each_stage,
        }


def prep_friction(spec: RunSpec) -> float:
    mu = spec.sample.mu_prep
    return spec.material.friction if mu is None else mu


def cloud_side(spec: RunSpec, classes: SizeClasses) -> float:
    s = spec.sample
    dmax = float(classes.diameters.max())
    side = s.side if s.side is not None else (classes.solid_volume() / s.cloud_solid_fraction) ** (1 / 3)
    phi = classes.solid_volume() / side**3
    if phi > 0.40:
        raise SpecError(f"sample.n = {s.n} is too large for the box: the cloud solid fraction would be {phi:.3f} "
                        f"(allowed ≤ 0.40 for random insertion); use side ≥ "
                        f"{(classes.solid_volume() / 0.35) ** (1 / 3):.4g} m or fewer particles")
    if side < 4 * dmax or phi < 0.01:
        raise SpecError(f"sample.n = {s.n} is too small for the box: side {side:.4g} m holds solid fraction {phi:.4f} "
                        f"(allowed ≥ 0.01) and must be ≥ 4 d_max = {4 * dmax:.4g} m")
    return side


def time_step(spec: RunSpec, classes: SizeClasses) -> tuple[float, float]:
    m = spec.material
    r = classes.radii
    m_min = m.density * 4.0 / 3.0 * math.pi * float(r.min()) ** 3
    kn_max = 2.0 * m.Ec * float(r.max()) / 2.0  # 2 Ec R_eff with r1 = r2 = r_max
    scale = critical_time_step(m_min, kn_max)
    if spec.numerics.dt is not None:
        if spec.numerics.dt > DT_MAX_FACTOR * scale:
            raise SpecError(f"numerics.dt = {spec.numerics.dt:.4g} s is above the stability limit: allowed dt ≤ "
                            f"{DT_MAX_FACTOR} √(m_min/kn_max) = {DT_MAX_FACTOR * scale:.4g} s")
        return spec.numerics.dt, scale
    return spec.numerics.dt_factor * scale, scale


def build_plan(spec: RunSpec) -> RunPlan:
    """Derive everything a run needs; raises SpecError on anything that cannot run."""
    g, s, mat, num = spec.grading, spec.sample, spec.material, spec.numerics
    if s.target_e0 is not None or s.target_rd is not None:
        if s.mu_prep is not None:
            raise SpecError("sample: give mu_prep or a target density (target_e0/target_rd), not both")
        raise SpecError("sample.target_e0/target_rd must be resolved to mu_prep by the calibration "
                        "(lammps_triax.preparation.resolve_targets) before planning")
    classes = size_classes(s.n, g.d50, g.Cu, g.scale, g.n_classes, g.basis)
    side = cloud_side(spec, classes)
    dt, scale = time_step(spec, classes)
    pairs = all_pairs(list(classes.radii), mat.Ec, mat.nu_c, mat.friction, mat.beta, mat.eta)
    positions = random_cloud(classes.per_particle_diameters(), side, s.seed, periodic=s.boundary == "periodic")
    msgs: list[str] = []
    stages = [_stage_plan(i, st, spec, dt, msgs) for i, st in enumerate(spec.stages, start=1)]
    for w in msgs:
        warnings.warn(w, stacklevel=2)
    return RunPlan(spec, classes, side, positions, dt, scale, pairs, stages, msgs)


def _check_rate(key: str, rate: float, p: float, spec: RunSpec, msgs: list[str]) -> None:
    I = inertial_number(rate, spec.grading.d50_dem, spec.material.density, p)
    if I > spec.numerics.inertial_max:
        raise SpecError(f"{key} = {rate} 1/s gives inertial number I = {I:.3g} at p′ = {p / 1e3:.0f} kPa, above "
                        f"numerics.inertial_max = {spec.numerics.inertial_max}: allowed rate ≤ "
                        f"{rate * spec.numerics.inertial_max / I:.4g} 1/s")
    if I > spec.numerics.inertial_warn:
        msgs.append(f"{key}: inertial number I = {I:.3g} > {spec.numerics.inertial_warn} (not quasi-static)")


def _stage_plan(i: int, st, spec: RunSpec, dt: float, msgs: list[str]) -> StagePlan:
    chunk = spec.numerics.check_every
    key = f"stages[{i - 1}]"
    p0 = spec.sample.p0
    if st.kind in ("compress", "equilibrate"):
        params = dict(p=st.p or p0, tol=st.tol, unbalanced=st.unbalanced, gain=st.gain, max_rate=st.max_rate,
                      friction=spec.material.friction if st.kind == "equilibrate" else None)
        return StagePlan(i, st.kind, st.kind, "stages/compress.lmp.j2", st.max_steps, chunk, st.max_rate, params)
    if st.kind in ("drained", "undrained"):
        _check_rate(f"{key}.rate", st.rate, p0, spec, msgs)
        budget = int(round(st.eps_a_end / (st.rate * dt)))
        params = dict(eps_a_end=st.eps_a_end)
        if st.kind == "drained":
            params.update(p=st.cell_pressure or p0, gain=st.gain, max_rate=st.max_rate)
        return StagePlan(i, st.kind, st.kind, f"stages/{st.kind}.lmp.j2", budget, chunk, st.rate, params)
    raise SpecError(f"{key}.kind: no plan for stage kind '{st.kind}'")


def atom_id(k: int) -> int:
    """LAMMPS atom ID of the k-th particle (k from 1): even IDs only.

    This LAMMPS build negates the rolling (sds) spring of a contact whenever the pair
    changes owner in the neighbour list (the history transfer treats it like the
    tangential spring; fixed upstream in 2026).  A negated spring flips the rolling
    moment and pumps energy into the packing.  With ``neighbor nsq``, no atom sorting and
    serial runs, a pair is owned by its lower local index when both atoms are local and
    by a tag-parity rule when one is a periodic image; with all IDs even that rule also
    picks the lower ID, so a pair never changes owner.  See tests/test_rolling_history.py.
    """
    return 2 * k


def write_cloud_data(path, plan: RunPlan) -> None:
    """LAMMPS data file of the initial cloud (atom_style sphere: id type diameter density x y z)."""
    L = float(plan.side)
    d = plan.classes.per_particle_diameters()
    t = plan.classes.per_particle_types()
    rho = plan.spec.material.density
    lines = [f"lammps_triax cloud: {plan.spec.name}, seed {plan.spec.sample.seed}", "",
             f"{plan.n} atoms", f"{len(plan.classes.diameters)} atom types", "",
             f"0 {L!r} xlo xhi", f"0 {L!r} ylo yhi", f"0 {L!r} zlo zhi", "", "Atoms # sphere", ""]
    for k, (x, y, z) in enumerate(plan.positions.tolist(), start=1):
        lines.append(f"{atom_id(k)} {t[k - 1]} {float(d[k - 1])!r} {rho!r} {x!r} {y!r} {z!r}")
    from ..io import atomic_write_text
    atomic_write_text(path, "\n".join(lines) + "\n")
