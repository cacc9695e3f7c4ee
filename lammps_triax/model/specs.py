"""What to simulate: typed, validated specifications of one DEM triaxial run.

Units are SI throughout (Pa, m, s, kg); programs and outputs use the same.  Defaults are
the recalibrated thesis set: Ec = 200 MPa, νc = 0.3, μ = 0.34, β = 0.05, η = 0.25,
ρ = 2650 kg/m³, d50 = 0.14 mm × 70, Cu = 1.5, N = 1000, p′0 = 200 kPa.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal, Optional, Union

from lammps_triax.model.rates import VERIFIED_I, VERIFIED_KINDS, inertial_number, rate_for_inertial_number
from lammps_triax.model.validation import SpecError, build, check_range, to_dict

#: stresses a spec may ask for (Pa): below 1 kPa is almost surely a value meant in kPa
P_MIN, P_MAX = 1e3, 1e9
#: what the range messages add, since the likeliest mistake is a unit
UNIT_HINTS = {"Pa": "in Pa: 200 MPa is 200e6", "kPa": "in Pa: 200 kPa is 200e3", "m": "in m: 0.14 mm is 0.14e-3",
              "kg/m3": "in kg/m3: quartz is 2650"}


@dataclass(frozen=True)
class Material:
    """Sand grains and their contacts (see :mod:`lammps_triax.model.contact` for the mapping)."""

    Ec: float = 200e6          # contact modulus, Pa: kn = 2 Ec r1 r2/(r1 + r2)
    nu_c: float = 0.3          # ks/kn
    friction: float = 0.34     # interparticle friction μ during shear
    beta: float = 0.05         # rolling stiffness coefficient: kr = β ks r1 r2
    eta: float = 0.25          # rolling moment cap coefficient: |Mr| ≤ η (r1 + r2)/2 Fn
    density: float = 2650.0    # kg/m³
    damping: float = 0.2       # local (Cundall) damping coefficient, as YADE NewtonIntegrator.damping
    # model extensions (lammps_triax.model.contact; all off in the thesis baseline)
    normal_model: Literal["hooke", "hertz"] = "hooke"   # hertz: Hertz normal + Mindlin tangential contact
    hertz_p_ref: float = 200e3     # Pa: pressure at which the Hertz contact is as stiff as the linear one
    surface_energy: float = 0.0    # J/m²: DMT adhesion, pull-off force 4π γ R_eff (needs normal_model 'hertz')
    contact_damping: float = 0.0   # viscous damping ratio ζ of the normal contact: η_n = 2 ζ √(m_eff kn)
    # (omitted from the spec's dict at their defaults: the keys and records of every earlier run stay as they were)
    stiffness_exponent: float = field(default=0.0, metadata={"omit_if_default": True})  # m: a specimen at p′0 runs with Ec (p′0/stiffness_p_ref)^m (rough contacts; contact.contact_modulus)
    stiffness_p_ref: float = field(default=200e3, metadata={"omit_if_default": True})   # Pa: the p′0 at which the contact modulus is Ec
    stiffness_exponent_slope: float = field(default=0.0, metadata={"omit_if_default": True})  # s: a specimen of relative density I_D runs with m + s (1 − I_D) (contact recruitment; contact.exponent_at_density)

    def validate(self, prefix: str = "material") -> None:
        check_range(f"{prefix}.Ec", self.Ec, 1e5, 1e12, unit=" Pa", hint=UNIT_HINTS["Pa"])
        check_range(f"{prefix}.nu_c", self.nu_c, 0, 10, lo_open=True)
        check_range(f"{prefix}.friction", self.friction, 0, 5)
        check_range(f"{prefix}.beta", self.beta, 0, 10)
        check_range(f"{prefix}.eta", self.eta, 0, 5)
        check_range(f"{prefix}.density", self.density, 100.0, 30000.0, unit=" kg/m3", hint=UNIT_HINTS["kg/m3"])
        check_range(f"{prefix}.damping", self.damping, 0, 1, hi_open=True)
        check_range(f"{prefix}.hertz_p_ref", self.hertz_p_ref, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
        check_range(f"{prefix}.surface_energy", self.surface_energy, 0, 1e4, unit=" J/m2")
        check_range(f"{prefix}.contact_damping", self.contact_damping, 0, 2)
        check_range(f"{prefix}.stiffness_exponent", self.stiffness_exponent, 0, 1.5)
        check_range(f"{prefix}.stiffness_p_ref", self.stiffness_p_ref, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
        check_range(f"{prefix}.stiffness_exponent_slope", self.stiffness_exponent_slope, 0, 1.5)
        if self.surface_energy > 0 and self.normal_model != "hertz":
            raise SpecError(f"{prefix}.surface_energy = {self.surface_energy} needs normal_model = 'hertz' "
                            "(adhesion is the DMT model, Hertz contact plus a pull-off force)")


@dataclass(frozen=True)
class Grading:
    """Grain-size distribution of the sand, scaled for DEM (see :mod:`lammps_triax.model.psd`)."""

    d50: float = 0.14e-3       # m, of the real sand
    Cu: float = 1.5            # d60/d10
    scale: float = 70.0        # DEM particles are `scale` times larger
    n_classes: int = 5         # size classes = atom types
    basis: Literal["mass", "number"] = "mass"   # the curve is fraction passing by mass (sieve) or by number

    def validate(self, prefix: str = "grading") -> None:
        check_range(f"{prefix}.d50", self.d50, 1e-6, 0.05, unit=" m", hint=UNIT_HINTS["m"])
        check_range(f"{prefix}.Cu", self.Cu, 1.0, 10.0)
        check_range(f"{prefix}.scale", self.scale, 0, None, lo_open=True)
        check_range(f"{prefix}.n_classes", self.n_classes, 1, 50)
        if self.Cu == 1.0 and self.n_classes != 1:
            object.__setattr__(self, "n_classes", 1)

    @property
    def d50_dem(self) -> float:
        return self.d50 * self.scale


@dataclass(frozen=True)
class Walls:
    """Six rigid planar walls (``sample.boundary = "walls"``; see templates/boundary_walls.j2).

    Sphere–wall contact as in the study's YADE walls (both radii of the contact are the
    sphere's): kn_wall = 2 Ec Ew r/(Ec + Ew) (Ew = Ec gives Ec r), ks_wall = νc kn_wall,
    Coulomb friction ``friction``, no rolling resistance.  Stress-controlled walls move at
    v = ½ L k (σ − σt)/σt (both walls of a side, so the side's strain rate is k (σ − σt)/σt),
    capped by the stage's strain-rate cap and by ``max_velocity``.
    """

    Ec: Optional[float] = None            # wall modulus Ew (Pa); None: material.Ec (the study's walls)
    friction: float = 0.0                 # sphere–wall friction coefficient (study: frictionless)
    gain: Optional[float] = None          # servo gain k (1/s) of every stress-controlled wall; None: the stage's gain
    max_velocity: Optional[float] = None  # cap on each wall's speed (m/s); None: only the stage's strain-rate cap
    servo_every: int = 2                  # steps between updates of the wall speeds (the walls move every step;
    #                                       a 10-step hold made gain 100 oscillate on 200 spheres, 5 did not)
    inner_cutoff: float = 2.0             # in d50: spheres closer to a wall are left out of Z_inner, the
    #                                       inner box for e_inner is the walls' box shrunk by this distance

    def validate(self, prefix: str = "sample.walls") -> None:
        check_range(f"{prefix}.Ec", self.Ec, 1e5, 1e15, unit=" Pa", hint=UNIT_HINTS["Pa"])
        check_range(f"{prefix}.friction", self.friction, 0, 5)
        check_range(f"{prefix}.gain", self.gain, 0, None, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.max_velocity", self.max_velocity, 0, None, lo_open=True, unit=" m/s")
        check_range(f"{prefix}.inner_cutoff", self.inner_cutoff, 0, 20)
        check_range(f"{prefix}.servo_every", self.servo_every, 1, 1000)


@dataclass(frozen=True)
class Sample:
    """The specimen: particles, cell, seed and the state to prepare it to."""

    n: int = 1000
    boundary: Literal["periodic", "walls"] = "periodic"
    seed: int = 1
    side: Optional[float] = None          # cube side of the initial cloud (m); None: from cloud_solid_fraction
    cloud_solid_fraction: float = 0.30    # used when side is None
    p0: float = 200e3                     # target isotropic p′ (Pa)
    mu_prep: Optional[float] = None       # friction during isotropic compression (None: material.friction)
    target_e0: Optional[float] = None     # target void ratio after compression (needs calibration)
    target_rd: Optional[float] = None     # target relative density against the DEM limits (needs limits)
    walls: Walls = field(default_factory=Walls)   # wall settings, used when boundary = "walls"
    # start from this packing file instead of a random cloud (lammps_triax.model.packing: CSV or LAMMPS data);
    # n is taken from it. Left out of to_dict() when unset, so records without it are unchanged
    packing: Optional[str] = field(default=None, metadata={"omit_if_default": True})

    def __post_init__(self):
        if self.packing is not None:   # n from the file as soon as the sample exists
            self._take_packing("sample")

    def validate(self, prefix: str = "sample") -> None:
        if self.packing is not None:
            self._take_packing(prefix)
        check_range(f"{prefix}.n", self.n, 50, 2_000_000)
        check_range(f"{prefix}.side", self.side, 0, None, lo_open=True, unit=" m")
        check_range(f"{prefix}.cloud_solid_fraction", self.cloud_solid_fraction, 0.01, 0.40)
        check_range(f"{prefix}.p0", self.p0, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
        check_range(f"{prefix}.mu_prep", self.mu_prep, 0, 5)
        check_range(f"{prefix}.target_e0", self.target_e0, 0.2, 3.0)
        check_range(f"{prefix}.target_rd", self.target_rd, -0.5, 1.5)
        if self.target_e0 is not None and self.target_rd is not None:
            raise SpecError(f"{prefix}: give target_e0 or target_rd, not both")
        self.walls.validate(f"{prefix}.walls")

    def _take_packing(self, prefix: str) -> None:
        """n from the packing file (a different n given with it is an error); no density target."""
        from lammps_triax.model.packing import read_packing
        if self.target_e0 is not None or self.target_rd is not None:
            raise SpecError(f"{prefix}.packing: the packing sets the density; leave out target_e0/target_rd")
        pk = read_packing(self.packing, periodic=self.boundary == "periodic")
        if self.n not in (Sample.n, pk.n):
            raise SpecError(f"{prefix}.n = {self.n}, but {prefix}.packing holds {pk.n} spheres: leave n out "
                            "(it is taken from the file)")
        object.__setattr__(self, "n", pk.n)


@dataclass(frozen=True)
class Compress:
    """Isotropic compression to p′0 (or `p` if given) with friction μ_prep, by a stress servo on the cell."""

    kind: Literal["compress"] = "compress"
    p: Optional[float] = None        # Pa; None: sample.p0
    tol: float = 0.01                # all three normal stresses within ±tol of target
    unbalanced: float = 0.01         # mean resultant / mean contact force below this
    gain: float = 2.0                # servo gain k (1/s): strain rate = k (σ − σt)/σt
    max_rate: float = 1.0            # servo strain-rate cap (1/s)
    max_steps: int = 2_000_000       # step budget: failing to settle within it is an error

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.p", self.p, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
        check_range(f"{prefix}.tol", self.tol, 0, 0.5, lo_open=True)
        check_range(f"{prefix}.unbalanced", self.unbalanced, 0, 1, lo_open=True)
        check_range(f"{prefix}.gain", self.gain, 0, None, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.max_rate", self.max_rate, 0, None, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.max_steps", self.max_steps, 1, None)


@dataclass(frozen=True)
class Equilibrate(Compress):
    """Set the shearing friction (material.friction) and settle again at the same stress."""

    kind: Literal["equilibrate"] = "equilibrate"


@dataclass(frozen=True)
class Drained:
    """Drained triaxial compression: axial strain rate, both lateral stresses held at the cell pressure."""

    kind: Literal["drained"] = "drained"
    rate: float = 0.08               # axial strain rate (1/s), engineering: eps_a = rate·t
    inertial_number: Optional[float] = None  # target I = ε̇ d50 √(ρ/p′0); when set, the rate follows from it (lammps_triax.model.rates)
    eps_a_end: float = 0.25
    cell_pressure: Optional[float] = None   # Pa; None: sample.p0
    gain: float = 100.0              # lateral servo gain (1/s): error ≈ lateral strain rate / gain
    max_rate: float = 1.0

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.rate", self.rate, 0, 10, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.inertial_number", self.inertial_number, 0, 1e-2, lo_open=True)
        check_range(f"{prefix}.eps_a_end", self.eps_a_end, 0, 0.6, lo_open=True)
        check_range(f"{prefix}.cell_pressure", self.cell_pressure, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
        check_range(f"{prefix}.gain", self.gain, 0, None, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.max_rate", self.max_rate, 0, None, lo_open=True)


#: how the two lateral sides of a constant-volume triaxial cell share the volume change:
#: "equal_strain" scales x and y by the same factor √(H0/H) (the study's PeriTriaxController
#: goals ε/2, ε/2, −ε; exact volume; works with every numerics.remap); "equal_stress" lets
#: fix deform/pressure 'vol/balance/p' split it so that σxx = σyy (the lab's equal cell
#: pressure on both sides; remap x only, see templates/boundary_periodic.j2).
#: Default "equal_strain": it is the study's (and YADE's) method, so the thesis comparison and the
#: YADE cross-check see the same kinematics, and it does not depend on the one-step stress
#: extrapolation of vol/balance/p, which kicks a loose packing: 250 spheres, rows with p′ > 100 kPa,
#: unbalanced force > 0.01 on 8 of 44 rows of a cyclic run (max 0.17), none of 292 with equal
#: strains (max 0.002). Its cost: σxx ≠ σyy by the fabric of a small cell (250 spheres: 1–5 % on
#: average, up to 8 %; vol/balance/p: ≤ 1.3 % on quasi-static rows; tests/test_undrained.py).
Lateral = Literal["equal_strain", "equal_stress"]


@dataclass(frozen=True)
class Undrained:
    """Undrained (constant-volume) triaxial compression: axial rate, lateral sides keep V constant."""

    kind: Literal["undrained"] = "undrained"
    rate: float = 0.08
    inertial_number: Optional[float] = None  # target I = ε̇ d50 √(ρ/p′0); when set, the rate follows from it (lammps_triax.model.rates)
    eps_a_end: float = 0.10
    lateral: Lateral = "equal_strain"

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.rate", self.rate, 0, 10, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.inertial_number", self.inertial_number, 0, 1e-2, lo_open=True)
        check_range(f"{prefix}.eps_a_end", self.eps_a_end, 0, 0.6, lo_open=True)


#: liquefaction criteria of the cyclic stages (each with the stage's threshold):
#: "p_drop"  1 − p′/p′0 ≥ ru_liq (initial liquefaction, p′ ≤ 0.05 p′0 at 0.95; the usual DEM measure)
#: "r_u"     Δu/p′0 ≥ ru_liq with Δu = p′0 + q/3 − p′ (what a lab pore-pressure transducer shows)
#: "eps_da"  double-amplitude axial strain ≥ eps_da_liq (peak-to-peak between reversals)
#: DSS: "r_u" is (σ′v0 − σ′v)/σ′v0 and the strain criterion is "gamma_da"
LiquefactionCriterion = Literal["p_drop", "r_u", "eps_da", "gamma_da"]


def _check_stop_on(key: str, stop_on: tuple, allowed: tuple) -> None:
    bad = [c for c in stop_on if c not in allowed]
    if bad or not stop_on:
        raise SpecError(f"{key}: {list(stop_on)!r} must be a non-empty list of {', '.join(map(repr, allowed))}")


@dataclass(frozen=True)
class Cyclic:
    """Undrained cyclic triaxial (constant volume): the axial strain rate reverses each time |q| reaches q_amp.

    Compression first.  The stage stops at the first criterion in ``stop_on`` (liquefaction) or
    after ``max_cycles`` cycles (two reversals each); a leg that strains ``leg_max_strain`` without
    |q| reaching q_amp fails the stage (the reversal budget).
    """

    kind: Literal["cyclic"] = "cyclic"
    q_amp: float = 60e3              # Pa, deviator amplitude
    rate: float = 0.001              # |axial strain rate| (1/s), the study's value
    inertial_number: Optional[float] = None  # target I = ε̇ d50 √(ρ/p′0); when set, the rate follows from it (lammps_triax.model.rates)
    max_cycles: int = 100
    ru_liq: float = 0.95             # threshold of "p_drop" and "r_u"
    eps_da_liq: float = 0.05         # threshold of "eps_da"
    stop_on: tuple[LiquefactionCriterion, ...] = ("p_drop", "eps_da")
    halt_every: int = 10             # steps between reversal/liquefaction checks (fix halt)
    leg_max_strain: float = 0.10     # reversal budget: axial strain of one leg
    lateral: Lateral = "equal_strain"

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.q_amp", self.q_amp, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
        check_range(f"{prefix}.rate", self.rate, 0, 10, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.inertial_number", self.inertial_number, 0, 1e-2, lo_open=True)
        check_range(f"{prefix}.max_cycles", self.max_cycles, 1, 100_000)
        check_range(f"{prefix}.ru_liq", self.ru_liq, 0, 1, lo_open=True)
        check_range(f"{prefix}.eps_da_liq", self.eps_da_liq, 0, 0.5, lo_open=True)
        check_range(f"{prefix}.halt_every", self.halt_every, 1, 1_000_000)
        check_range(f"{prefix}.leg_max_strain", self.leg_max_strain, 0, 0.6, lo_open=True)
        _check_stop_on(f"{prefix}.stop_on", self.stop_on, ("p_drop", "r_u", "eps_da"))
        if "eps_da" in self.stop_on and self.leg_max_strain <= self.eps_da_liq:
            raise SpecError(f"{prefix}.leg_max_strain = {self.leg_max_strain} must exceed eps_da_liq = "
                            f"{self.eps_da_liq}, else a liquefying leg fails on its budget before the criterion")


@dataclass(frozen=True)
class DSS:
    """Cyclic simple shear in a triclinic periodic cell: tilt xz at a shear strain rate, reversed at |τ| = τ_amp.

    ``vertical = "height"``: the cell does not change size (constant volume, the undrained DSS);
    r_u = (σ′v0 − σ′v)/σ′v0.  ``vertical = "stress"``: σzz is held by a servo (drained), r_u = 0.
    """

    kind: Literal["dss"] = "dss"
    tau_amp: float = 20e3            # Pa, shear stress amplitude
    rate: float = 0.001              # |shear strain rate| dγ/dt (1/s), γ = Δxz / H
    vertical: Literal["height", "stress"] = "height"
    sigma_v: Optional[float] = None  # Pa, consolidation stress (relaxation, and held for "stress"); None: sample.p0
    gain: float = 100.0              # vertical servo gain (1/s) for vertical = "stress"
    max_rate: float = 1.0
    max_cycles: int = 100
    ru_liq: float = 0.95
    gamma_da_liq: float = 0.075      # double-amplitude shear strain (3.75 % single amplitude)
    stop_on: tuple[LiquefactionCriterion, ...] = ("r_u", "gamma_da")
    halt_every: int = 10
    leg_max_strain: float = 0.20     # reversal budget: shear strain of one leg
    relax_steps: int = 10_000        # first bring the cell's shear stresses to 0 (drained, at sigma_v or p0)
    relax_gain: float = 20.0         # that servo's gain (1/s)

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.relax_steps", self.relax_steps, 0, 10_000_000)
        check_range(f"{prefix}.relax_gain", self.relax_gain, 0, None, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.tau_amp", self.tau_amp, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
        check_range(f"{prefix}.rate", self.rate, 0, 10, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.sigma_v", self.sigma_v, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
        check_range(f"{prefix}.gain", self.gain, 0, None, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.max_rate", self.max_rate, 0, None, lo_open=True)
        check_range(f"{prefix}.max_cycles", self.max_cycles, 1, 100_000)
        check_range(f"{prefix}.ru_liq", self.ru_liq, 0, 1, lo_open=True)
        check_range(f"{prefix}.gamma_da_liq", self.gamma_da_liq, 0, 1, lo_open=True)
        check_range(f"{prefix}.halt_every", self.halt_every, 1, 1_000_000)
        check_range(f"{prefix}.leg_max_strain", self.leg_max_strain, 0, 1, lo_open=True)
        _check_stop_on(f"{prefix}.stop_on", self.stop_on, ("r_u", "gamma_da"))
        if self.vertical == "stress" and "r_u" in self.stop_on:
            raise SpecError(f"{prefix}.stop_on: 'r_u' needs vertical = 'height' (a drained DSS holds σ′v, r_u = 0); "
                            "use stop_on = ['gamma_da']")
        if "gamma_da" in self.stop_on and self.leg_max_strain <= self.gamma_da_liq:
            raise SpecError(f"{prefix}.leg_max_strain = {self.leg_max_strain} must exceed gamma_da_liq = "
                            f"{self.gamma_da_liq}")


Stage = Union[Compress, Equilibrate, Drained, Undrained, Cyclic, DSS]
STAGE_TYPES: dict[str, type] = {c.__dataclass_fields__["kind"].default: c
                                for c in (Compress, Equilibrate, Drained, Undrained, Cyclic, DSS)}


def register_stage(cls) -> type:
    """Add a stage dataclass (with a ``kind`` literal default) to the program vocabulary."""
    STAGE_TYPES[cls.__dataclass_fields__["kind"].default] = cls
    return cls


@dataclass(frozen=True)
class Numerics:
    dt_factor: float = 0.2           # Δt = dt_factor · √(m_min/kn_max)
    dt: Optional[float] = None       # explicit Δt (s), checked against the stability limit
    check_every: int = 1000          # steps per chunk: stage-end checks and servo updates
    skin_factor: float = 0.1         # neighbour skin = skin_factor · d_max
    inertial_warn: float = 1e-3      # warn when I = ε̇ d50 √(ρ/p′) exceeds this
    inertial_max: float = 1e-2       # refuse a stage whose nominal I exceeds this
    # periodic-cell kinematics: "affine" = YADE's (particles carry the cell's velocity field, local
    # damping on the fluctuation; lammps_triax.lammps.kinematics), "x"/"v" = fix deform remap x/v
    remap: Literal["x", "v", "affine"] = "affine"
    neigh_style: Literal["bin", "nsq"] = "nsq"   # nsq keeps contact ownership fixed (see engine.plan.atom_id)
    # guard: largest overlap / smaller radius of its contact.  0.3, not 0.15: dense undrained tests
    # that dilate past p′ ≈ 1.3 MPa pass 0.15 with quasi-static packings (0.155 and 0.228 at p′ 1.5
    # and 2.1 MPa, unbalanced-force ratio < 0.5 %: analysis/results/overlap_guard/; a KFS diagnosis
    # lost its dense undrained test to 0.15); the thesis programs set 0.3 for the same reason
    max_overlap: float = 0.3
    ke_jump: float = 1e3             # guard: kinetic energy may not grow by more than this factor per chunk

    def validate(self, prefix: str = "numerics") -> None:
        check_range(f"{prefix}.dt_factor", self.dt_factor, 0, 1.0, lo_open=True)
        check_range(f"{prefix}.dt", self.dt, 0, None, lo_open=True, unit=" s")
        check_range(f"{prefix}.check_every", self.check_every, 1, 10_000_000)
        check_range(f"{prefix}.skin_factor", self.skin_factor, 0.01, 2.0)
        check_range(f"{prefix}.inertial_warn", self.inertial_warn, 0, 1, lo_open=True)
        check_range(f"{prefix}.inertial_max", self.inertial_max, 0, 1, lo_open=True)
        check_range(f"{prefix}.max_overlap", self.max_overlap, 0, 1, lo_open=True)
        check_range(f"{prefix}.ke_jump", self.ke_jump, 1, None, lo_open=True)


@dataclass(frozen=True)
class Output:
    history_every: int = 1000        # steps between history rows
    dump_every: Optional[int] = None  # steps between dumps (None, i.e. key left out: no dumps)
    restart_each_stage: bool = True

    def validate(self, prefix: str = "output") -> None:
        check_range(f"{prefix}.history_every", self.history_every, 1, None)
        check_range(f"{prefix}.dump_every", self.dump_every, 1, None,
                    hint="steps between dumps; leave the key out for no dumps")


def default_stages() -> tuple:
    return (Compress(), Equilibrate(), Drained())


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs; built from a program's run table."""

    name: str = "run"
    material: Material = field(default_factory=Material)
    grading: Grading = field(default_factory=Grading)
    sample: Sample = field(default_factory=Sample)
    stages: tuple = field(default_factory=default_stages)
    numerics: Numerics = field(default_factory=Numerics)
    output: Output = field(default_factory=Output)
    compare_with: Optional[str] = None      # lab test id this run is compared with (e.g. "TMD8")
    notes: str = ""

    def __post_init__(self):
        # a stage with a target inertial number gets its rate here, once, so that every consumer
        # (plan, templates, YADE harness, discrepancy pipeline) reads one resolved `rate`
        object.__setattr__(self, "stages", tuple(self._resolve_rate(st) for st in self.stages))
        # an exponent that follows the packing is taken at the relative density the specimen
        # stands for, once: the specs derived from this one (density calibration, stand-ins) drop
        # target_rd and keep the exponent it gave (contact.at_density)
        if self.material.stiffness_exponent_slope != 0 and self.sample.target_rd is not None:
            from lammps_triax.model.contact import at_density
            object.__setattr__(self, "material", at_density(self.material, self.sample.target_rd))

    def with_inertial_number(self, I: float) -> "RunSpec":
        """The same run with every drained, undrained and cyclic stage at target inertial number I."""
        return dataclasses.replace(self, stages=tuple(
            dataclasses.replace(st, inertial_number=I) if hasattr(st, "inertial_number") else st for st in self.stages))

    def with_verified_rates(self) -> "RunSpec":
        """Every shear stage of a checked kind (rates.VERIFIED_KINDS) at the checked inertial
        number rates.VERIFIED_I, where that is faster than its own rate (a faster rate a stage
        already has is kept, and so is every stage of a kind not checked)."""
        def fast(st):
            if st.kind not in VERIFIED_KINDS or not hasattr(st, "inertial_number"):
                return st
            if inertial_number(st.rate, self.grading.d50_dem, self.material.density, self.stage_pressure(st)) >= VERIFIED_I:
                return st
            return dataclasses.replace(st, inertial_number=VERIFIED_I)
        return dataclasses.replace(self, stages=tuple(fast(st) for st in self.stages))

    def contact_material(self) -> "Material":
        """The material whose contact law this specimen runs with: ``material`` itself, or with
        the rough-contact extension its modulus at the sample's p′0 (contact.at_pressure; an
        exponent that follows the packing was taken at target_rd when the spec was made)."""
        from lammps_triax.model.contact import at_pressure
        self._check_exponent_resolved()
        return at_pressure(self.material, self.sample.p0)

    def _check_exponent_resolved(self) -> None:
        if self.material.stiffness_exponent_slope != 0:
            raise SpecError(f"material.stiffness_exponent_slope = {self.material.stiffness_exponent_slope:g}: the "
                            "exponent follows the relative density the specimen stands for, so the run needs "
                            "sample.target_rd (a discrepancy study takes each test's I_D0)")

    def stage_pressure(self, st) -> float:
        """The confining pressure p′ (Pa) a shear stage's inertial number refers to: a drained
        stage's cell pressure if it has one, else the sample's p′0."""
        return getattr(st, "cell_pressure", None) or self.sample.p0

    def _resolve_rate(self, st):
        I = getattr(st, "inertial_number", None)
        if I is None or not I > 0:
            return st
        rate = rate_for_inertial_number(I, self.grading.d50_dem, self.material.density, self.stage_pressure(st))
        return st if st.rate == rate else dataclasses.replace(st, rate=rate)

    def validate(self, prefix: str = "") -> None:
        if not self.name or any(c in self.name for c in "/\\ \t"):
            raise SpecError(f"{prefix or 'run'}.name: {self.name!r} must be non-empty, without spaces or slashes")
        if not self.stages:
            raise SpecError(f"{prefix or 'run'}.stages: at least one stage is needed")
        if self.stages[0].kind != "compress":
            raise SpecError(f"{prefix or 'run'}.stages[0]: the first stage must be 'compress' (got '{self.stages[0].kind}')")
        self._check_exponent_resolved()

    def check(self) -> None:
        """Validate every part as loading a program does (for specs built in Python); raises SpecError."""
        for name in ("material", "grading", "sample", "numerics", "output"):
            getattr(self, name).validate(name)
        for i, st in enumerate(self.stages):
            if hasattr(st, "validate"):
                st.validate(f"stages[{i}]")
        self.validate()

    def to_dict(self) -> dict:
        return to_dict(self)

    def replace(self, **changes) -> "RunSpec":
        return dataclasses.replace(self, **changes)


def build_stage(d: dict, key: str):
    if not isinstance(d, dict) or "kind" not in d:
        raise SpecError(f"{key}: each stage needs a 'kind' (one of {', '.join(STAGE_TYPES)})")
    kind = d["kind"]
    if kind not in STAGE_TYPES:
        import difflib
        close = difflib.get_close_matches(str(kind), list(STAGE_TYPES), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise SpecError(f"{key}.kind: unknown stage '{kind}'{hint}; known: {', '.join(STAGE_TYPES)}")
    if d.get("inertial_number") is not None:
        # the rate follows from I (RunSpec resolves it); a spec written by to_dict() carries that
        # derived rate, so it is dropped here (programs giving both are refused in program.py)
        d = {k: v for k, v in d.items() if k != "rate"}
    return build(STAGE_TYPES[kind], d, key)


def check_rate_or_inertial_number(stage: dict, key: str) -> None:
    """A stage table of a program gives its shear rate one way only."""
    if isinstance(stage, dict) and "rate" in stage and stage.get("inertial_number") is not None:
        raise SpecError(f"{key}: give 'rate' or 'inertial_number', not both (the rate follows from the inertial "
                        "number: rate = I / (d50 sqrt(rho/p'0)))")


#: the stage kinds that prepare a packing (before any shear)
PREPARATION_KINDS = ("compress", "equilibrate")


def preparation_stages(stages) -> tuple:
    """The leading stages that prepare the packing (kinds :data:`PREPARATION_KINDS`): of a spec's
    ``stages`` or a plan's (anything with a ``kind``)."""
    out = []
    for st in stages:
        if st.kind not in PREPARATION_KINDS:
            break
        out.append(st)
    return tuple(out)


def run_spec_from_dict(d: dict, prefix: str = "") -> RunSpec:
    """Build a RunSpec from a nested dict (one run of a program, defaults already merged)."""
    d = dict(d)
    stages = d.pop("stages", None)
    spec = build(RunSpec, d, prefix)
    if stages is not None:
        if not isinstance(stages, list):
            raise SpecError(f"{prefix + '.' if prefix else ''}stages: expected a list of stage tables")
        built = tuple(build_stage(s, f"{prefix + '.' if prefix else ''}stages[{i}]") for i, s in enumerate(stages))
        spec = dataclasses.replace(spec, stages=built)
        spec.validate(prefix)
    return spec
