"""From a :class:`~lammps_triax.model.specs.RunSpec` to the numbers a LAMMPS input needs.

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
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from lammps_triax._version import __version__
from lammps_triax.model.cloud import random_cloud
from lammps_triax.model.contact import (PairParams, WallParams, all_pairs, critical_time_step, extend_pairs, stiffness_factor,
                       wall_params)
from lammps_triax.model.packing import Packing, read_packing
from lammps_triax.model.psd import SizeClasses, size_classes
from lammps_triax.model.rates import VERIFIED_BY, VERIFIED_I, VERIFIED_KINDS, inertial_number
from lammps_triax.model.specs import RunSpec
from lammps_triax.model.validation import SpecError

DT_MAX_FACTOR = 0.5
#: the columns of history.csv, each with the LAMMPS print expression of its value (templates/macros.j2,
#: history_row, joins them with commas); None: the template fills it in (stage: the stage's label; du_kPa
#: and r_u: the pore-pressure columns of the constant-volume stages, "nan" elsewhere)
HISTORY_FIELDS = (("step", "$(step)"), ("time_s", "$(time:%.10g)"), ("stage", None),
                  ("eps_a", "$(v_eps_a:%.10g)"), ("eps_v", "$(v_eps_v:%.10g)"), ("e", "$(v_e:%.10g)"),
                  ("p_kPa", "$(v_p/1000:%.10g)"), ("q_kPa", "$(v_q/1000:%.10g)"), ("sxx_kPa", "$(v_sxx/1000:%.10g)"),
                  ("syy_kPa", "$(v_syy/1000:%.10g)"), ("szz_kPa", "$(v_szz/1000:%.10g)"), ("Z", "$(v_Z:%.8g)"),
                  ("Zm", "$(v_Zm:%.8g)"), ("I", "$(v_I:%.6g)"), ("ub", "$(v_ub:%.6g)"), ("du_kPa", None),
                  ("r_u", None), ("Z_inner", "$(v_Z_inner:%.8g)"), ("e_inner", "$(v_e_inner:%.10g)"))
HISTORY_COLUMNS = tuple(name for name, _ in HISTORY_FIELDS)


#: stage-end state recorded in run.json (LAMMPS equal-style variables of setup.lmp.j2)
STATE_VARS = ("eps_a", "eps_v", "e", "p", "q", "sxx", "syy", "szz", "Z", "Zm", "ub", "Z_inner", "e_inner")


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
    walls: Optional["WallPlan"] = None     # boundary = "walls" only
    packing: Optional[Packing] = None      # sample.packing only: box, per-sphere types and diameters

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
            "dump_every": s.output.dump_every or 0,   # 0: no dumps (the templates test every > 0)
            "guard_every": min(s.output.history_every, s.numerics.check_every),
            "thermo_every": s.numerics.check_every,
            "remap": s.numerics.remap,
            # remap = affine: the per-atom forces of templates/kinematics.j2 come from the Python
            # driver's callback (fix external); render_deck switches to atom-style variables
            "affine_forces": "callback",
            "columns": HISTORY_COLUMNS,
            "history_fields": HISTORY_FIELDS,
            "state_vars": STATE_VARS,
            "n": self.n,
            "restart_file": None,
            "neigh_style": s.numerics.neigh_style,
            "restart_each_stage": s.output.restart_each_stage,
            "walls": self.walls,
        }


@dataclass
class WallPlan:
    """The six walls as the templates see them (``ctx.walls``; see templates/boundary_walls.j2)."""

    params: list[WallParams]      # sphere–wall contact per atom type
    Ew: float                     # wall modulus (Pa)
    inner_cutoff: float           # m: distance from the walls left out of Z_inner / e_inner
    max_velocity: Optional[float]  # m/s cap on each wall's speed (None: strain-rate cap only)
    servo_every: int              # steps between updates of the wall speeds
    gain: Optional[float]         # 1/s: walls.gain (None: each stage's own gain)
    restart_margin: float = 0.5   # a restart's box is the walls' box widened by this × L on every side

    @staticmethod
    def walls_from_restart_box(lo, hi, margin: float = 0.5):
        """The walls' (lo, hi) from a restart's box: box = walls widened by margin·L per side."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        inset = margin * (hi - lo) / (1 + 2 * margin)
        return lo + inset, hi - inset

    @property
    def kn_max(self) -> float:
        return max(w.kn for w in self.params)


def wall_plan(spec: RunSpec, classes: SizeClasses) -> Optional[WallPlan]:
    if spec.sample.boundary != "walls":
        return None
    w, m = spec.sample.walls, spec.contact_material()
    for i, st in enumerate(spec.stages):
        if st.kind == "dss":
            raise SpecError(f"stages[{i}].kind = 'dss': simple shear tilts a periodic cell; use sample.boundary = "
                            "'periodic' (rigid walls run compress, equilibrate, drained, undrained and cyclic)")
    if len(classes.radii) > 30:  # one LAMMPS group per size class for the wall contacts; LAMMPS has 32 groups
        raise SpecError(f"grading.n_classes = {len(classes.radii)}: rigid walls allow at most 30 size classes")
    Ew = m.Ec if w.Ec is None else w.Ec
    return WallPlan(wall_params(list(classes.radii), m.Ec, Ew, m.nu_c, w.friction), Ew,
                    w.inner_cutoff * spec.grading.d50_dem, w.max_velocity, w.servo_every, w.gain)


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


def max_pressure(spec: RunSpec) -> float:
    """Largest confining pressure any stage asks for (Pa)."""
    ps = [spec.sample.p0] + [getattr(st, a) for st in spec.stages for a in ("p", "cell_pressure")
                             if getattr(st, a, None) is not None]
    return float(max(ps))


def time_step(spec: RunSpec, classes: SizeClasses) -> tuple[float, float]:
    m = spec.contact_material()
    r = classes.radii
    m_min = m.density * 4.0 / 3.0 * math.pi * float(r.min()) ** 3
    kn_max = 2.0 * m.Ec * float(r.max()) / 2.0  # 2 Ec R_eff with r1 = r2 = r_max
    kn_max *= stiffness_factor(m, max_pressure(spec))  # Hertz contacts stiffen with load (1 for the linear law)
    walls = wall_plan(spec, classes)
    if walls is not None:  # a wall stiffer than the grains (Ew > Ec) sets the step
        kn_max = max(kn_max, walls.kn_max)
    scale = critical_time_step(m_min, kn_max)
    if spec.numerics.dt is not None:
        if spec.numerics.dt > DT_MAX_FACTOR * scale:
            raise SpecError(f"numerics.dt = {spec.numerics.dt:.4g} s is above the stability limit: allowed dt ≤ "
                            f"{DT_MAX_FACTOR} √(m_min/kn_max) = {DT_MAX_FACTOR * scale:.4g} s")
        return spec.numerics.dt, scale
    return spec.numerics.dt_factor * scale, scale


def strain_stage_steps(st, dt: float) -> int:
    """Steps of a strain-controlled shear stage (drained, undrained): ε_a,end / (ε̇ Δt), rounded."""
    return int(round(st.eps_a_end / (st.rate * dt)))


def spec_time_step(spec: RunSpec) -> float:
    """Δt of the runs of ``spec`` (:func:`time_step` over the size classes :func:`build_plan`
    uses: its packing's where it has one, else the grading's)."""
    s, g = spec.sample, spec.grading
    if s.packing is not None:
        classes = read_packing(s.packing, periodic=s.boundary == "periodic").classes
    else:
        classes = size_classes(s.n, g.d50, g.Cu, g.scale, g.n_classes, g.basis)
    return time_step(spec, classes)[0]


def build_plan(spec: RunSpec) -> RunPlan:
    """Derive everything a run needs; raises SpecError on anything that cannot run."""
    spec.check()  # specs built in Python get the same checks as programs
    g, s, mat, num = spec.grading, spec.sample, spec.contact_material(), spec.numerics
    if s.target_e0 is not None or s.target_rd is not None:
        if s.mu_prep is not None:
            raise SpecError("sample: give mu_prep or a target density (target_e0/target_rd), not both")
        raise SpecError("sample.target_e0/target_rd must be resolved to mu_prep by the calibration "
                        "(lammps_triax.workflows.preparation.resolve_targets) before planning")
    msgs: list[str] = []
    packing = read_packing(s.packing, periodic=s.boundary == "periodic") if s.packing is not None else None
    if packing is None:
        classes = size_classes(s.n, g.d50, g.Cu, g.scale, g.n_classes, g.basis)
        side = cloud_side(spec, classes)
    else:
        classes, side = packing.classes, float(np.prod(packing.L)) ** (1 / 3)
        d50 = classes.d50_by_mass()
        if abs(d50 / g.d50_dem - 1) > 0.05:
            msgs.append(f"sample.packing: its d50 by mass is {d50:.4g} m, grading.d50 × scale = {g.d50_dem:.4g} m "
                        "(used for the inertial number and the walls' inner cutoff): set grading.d50 to match")
    dt, scale = time_step(spec, classes)
    pairs = all_pairs(list(classes.radii), mat.Ec, mat.nu_c, mat.friction, mat.beta, mat.eta)
    pairs = extend_pairs(pairs, list(classes.radii), mat, g.d50_dem)  # Hertz, DMT, dashpots if switched on
    positions = (packing.x if packing is not None else
                 random_cloud(classes.per_particle_diameters(), side, s.seed, periodic=s.boundary == "periodic"))
    stages = [_stage_plan(i, st, spec, dt, msgs) for i, st in enumerate(spec.stages, start=1)]
    _check_shear_friction(spec, msgs)
    walls = wall_plan(spec, classes)
    if walls is not None:  # the wall servo's gain and speed cap, as run (and logged in run.json)
        for sp in stages:
            if "gain" in sp.params:
                sp.params["gain"] = s.walls.gain or sp.params["gain"]
                sp.params["max_velocity"] = walls.max_velocity
    for w in msgs:
        warnings.warn(w, stacklevel=2)
    return RunPlan(spec, classes, side, positions, dt, scale, pairs, stages, msgs, walls, packing)


def _check_shear_friction(spec: RunSpec, msgs: list[str]) -> None:
    """Only an equilibrate stage switches μ_prep to material.friction: a shear stage before any
    equilibrate stage shears at the preparation friction (a frictionless dense sample has about a
    tenth of the strength), which is easy to miss in a program."""
    mu = prep_friction(spec)
    for i, st in enumerate(spec.stages, start=1):
        if st.kind == "equilibrate":
            mu = spec.material.friction
        elif st.kind != "compress" and mu != spec.material.friction:
            msgs.append(f"stages[{i - 1}] ({st.kind}) shears at the preparation friction μ_prep = {mu:g}, not "
                        f"material.friction = {spec.material.friction:g}: put an 'equilibrate' stage before it "
                        "to switch")
            return


def _check_rate(key: str, rate: float, p: float, spec: RunSpec, msgs: list[str]) -> float:
    """Refuse (inertial_max) or warn about (inertial_warn) the stage's nominal I at p′; returns I."""
    I = inertial_number(rate, spec.grading.d50_dem, spec.material.density, p)
    if I > spec.numerics.inertial_max:
        raise SpecError(f"{key} = {rate} 1/s gives inertial number I = {I:.3g} at p′ = {p / 1e3:.0f} kPa, above "
                        f"numerics.inertial_max = {spec.numerics.inertial_max}: allowed rate ≤ "
                        f"{rate * spec.numerics.inertial_max / I:.4g} 1/s")
    if I > spec.numerics.inertial_warn * (1 + 1e-9):   # a rate set from I = inertial_warn rounds to it
        msgs.append(f"{key}: inertial number I = {I:.3g} > {spec.numerics.inertial_warn} (not quasi-static)")
    return I


def rate_record(st, I: float) -> dict:
    """What run.json says about a shear stage's rate: where it came from, its I, and the check."""
    return {"rate_from": "inertial_number" if getattr(st, "inertial_number", None) else "rate",
            "inertial_number": I, "rate_verified": st.kind in VERIFIED_KINDS and I <= VERIFIED_I * (1 + 1e-9),
            "rate_check": (f"{st.kind} stages at I <= {VERIFIED_I:g} are within 4x-slower rates by less than the "
                           f"seed scatter ({VERIFIED_BY[st.kind]})" if st.kind in VERIFIED_KINDS else
                           f"{st.kind} stages: no rate check (checked: {', '.join(VERIFIED_KINDS)})")}


#: critical-state friction angle of the study's calibrated material: drained compression at
#: p′0 = 200 kPa ends at q = 500 kPa, so M = q/(p′0 + q/3) = 1.364 and sin φ = 3M/(6 + M)
PHI_CS_DEG = 33.8


def _check_amplitude(key: str, amp: float, p0: float, kind: str, msgs: list[str]) -> None:
    """Warn when a cyclic amplitude exceeds the sample's monotonic strength at p′0 (estimate).

    Triaxial: the extension legs are the weaker, q_max = M_e p′0 with M_e = 6 sin φ/(3 + sin φ);
    simple shear: τ_max = sin φ σ′v0 (σ′v0 = p′0 after isotropic compression).  Above it a leg
    may never reach the amplitude and the stage fails on its reversal budget.  φ = PHI_CS_DEG.
    """
    sphi = math.sin(math.radians(PHI_CS_DEG))
    limit, what = ((6 * sphi / (3 + sphi)) * p0, "M_e p′0 in triaxial extension") if kind == "cyclic" else \
        (sphi * p0, "sin φ σ′v0 in simple shear")
    if amp > limit:
        msgs.append(f"{key}: amplitude {amp / 1e3:.4g} kPa is above the sample's monotonic strength {what} = "
                    f"{limit / 1e3:.4g} kPa (estimate, critical-state φ = {PHI_CS_DEG}°): a leg may never reach it "
                    "and the stage would fail on its reversal budget; check with a monotonic run")


def _stage_plan(i: int, st, spec: RunSpec, dt: float, msgs: list[str]) -> StagePlan:
    chunk = spec.numerics.check_every
    key = f"stages[{i - 1}]"
    p0 = spec.sample.p0
    if st.kind in ("compress", "equilibrate"):
        params = dict(p=st.p or p0, tol=st.tol, unbalanced=st.unbalanced, gain=st.gain, max_rate=st.max_rate,
                      friction=spec.material.friction if st.kind == "equilibrate" else None)
        return StagePlan(i, st.kind, st.kind, "stages/compress.lmp.j2", st.max_steps, chunk, st.max_rate, params)
    if st.kind in ("drained", "undrained"):
        I = _check_rate(f"{key}.rate", st.rate, spec.stage_pressure(st), spec, msgs)
        budget = strain_stage_steps(st, dt)
        params = dict(eps_a_end=st.eps_a_end, rate_record=rate_record(st, I))
        if st.kind == "drained":
            params.update(p=st.cell_pressure or p0, gain=st.gain, max_rate=st.max_rate)
        else:
            params.update(lateral=_lateral(key, st.lateral, spec))
        return StagePlan(i, st.kind, st.kind, f"stages/{st.kind}.lmp.j2", budget, chunk, st.rate, params)
    if st.kind in ("cyclic", "dss"):
        return _cyclic_stage_plan(i, st, spec, dt, msgs)
    raise SpecError(f"{key}.kind: no plan for stage kind '{st.kind}'")


def _lateral(key: str, lateral: str, spec: RunSpec) -> str:
    """Constant-volume lateral control; 'equal_stress' (fix deform/pressure vol/balance/p) needs remap x."""
    # (rigid walls have no remap: their lateral walls balance the stresses themselves)
    if lateral == "equal_stress" and spec.sample.boundary == "periodic" and spec.numerics.remap != "x":
        raise SpecError(f"{key}.lateral = 'equal_stress' needs numerics.remap = 'x': fix deform/pressure in this "
                        "LAMMPS build stores the rate of its 'volume' sides as a strain rate where remap v needs a "
                        "length rate (wrong velocities at the periodic boundary); use lateral = 'equal_strain'")
    return lateral


def _cyclic_stage_plan(i: int, st, spec: RunSpec, dt: float, msgs: list[str]) -> StagePlan:
    """Cyclic triaxial or simple shear: reversal budget, stop criteria and the per-stage files.

    A leg may last ``leg_steps = leg_max_strain / (rate Δt)`` steps; the stage budget,
    (2 max_cycles + 1) leg_steps, is only a cap (the leg budget or the criteria end it first).
    """
    key = f"stages[{i - 1}]"
    p0 = spec.sample.p0
    I = _check_rate(f"{key}.rate", st.rate, p0, spec, msgs)
    leg_steps = int(math.ceil(st.leg_max_strain / (st.rate * dt)))
    params = dict(halt_every=st.halt_every, leg_steps=leg_steps, max_cycles=st.max_cycles, ru_liq=st.ru_liq,
                  stop_on=tuple(st.stop_on), reversal_file=f"stage{i}_reversals.csv", leg_max_strain=st.leg_max_strain,
                  rate_record=rate_record(st, I))
    _check_amplitude(f"{key}.{'q_amp' if st.kind == 'cyclic' else 'tau_amp'}",
                     st.q_amp if st.kind == "cyclic" else st.tau_amp, p0, st.kind, msgs)
    if st.kind == "cyclic":
        params.update(amp=st.q_amp, eps_da_liq=st.eps_da_liq, lateral=_lateral(key, st.lateral, spec))
    else:
        if spec.sample.boundary != "periodic":
            raise SpecError(f"{key}.kind = 'dss' needs sample.boundary = 'periodic' (a triclinic periodic cell)")
        if st.vertical == "stress" and spec.numerics.remap == "v":
            raise SpecError(f"{key}.vertical = 'stress' needs numerics.remap = 'x' or 'affine' (fix deform/pressure "
                            "stores the rate of a pressure-controlled side as a strain rate, wrong for remap v)")
        sv = st.sigma_v or p0   # the consolidation stress: the shear-stress relaxation and the drained servo
        params.update(amp=st.tau_amp, gamma_da_liq=st.gamma_da_liq, vertical=st.vertical, sigma_v=sv,
                      gain=st.gain, max_rate=st.max_rate, shear_file=f"stage{i}_shear.csv",
                      relax_steps=st.relax_steps, relax_gain=st.relax_gain, relax_p=sv)
    budget = (2 * st.max_cycles + 1) * leg_steps
    return StagePlan(i, st.kind, st.kind, f"stages/{st.kind}.lmp.j2", budget, spec.numerics.check_every, st.rate,
                     params)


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
    from lammps_triax.io import atomic_write_text
    atomic_write_text(path, cloud_data_text(plan))


def cloud_data_text(plan: RunPlan) -> str:
    """The text of :func:`write_cloud_data` (its first line names the run)."""
    pk = plan.packing
    L = (float(plan.side),) * 3 if pk is None else tuple(float(v) for v in pk.L)
    d = plan.classes.per_particle_diameters() if pk is None else pk.diameters
    t = plan.classes.per_particle_types() if pk is None else pk.types
    rho = plan.spec.material.density
    title = (f"lammps_triax cloud: {plan.spec.name}, seed {plan.spec.sample.seed}" if pk is None else
             f"lammps_triax packing: {plan.spec.name}, from {Path(pk.source).name}")
    lines = [title, "", f"{plan.n} atoms", f"{len(plan.classes.diameters)} atom types", "",
             f"0 {L[0]!r} xlo xhi", f"0 {L[1]!r} ylo yhi", f"0 {L[2]!r} zlo zhi", "", "Atoms # sphere", ""]
    for k, (x, y, z) in enumerate(plan.positions.tolist(), start=1):
        lines.append(f"{atom_id(k)} {t[k - 1]} {float(d[k - 1])!r} {rho!r} {x!r} {y!r} {z!r}")
    return "\n".join(lines) + "\n"
