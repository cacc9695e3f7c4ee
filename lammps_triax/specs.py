"""What to simulate: typed, validated specifications of one DEM triaxial run.

Units are SI throughout (Pa, m, s, kg); programs and outputs use the same.  Defaults are
the recalibrated thesis set: Ec = 200 MPa, νc = 0.3, μ = 0.34, β = 0.05, η = 0.25,
ρ = 2650 kg/m³, d50 = 0.14 mm × 70, Cu = 1.5, N = 1000, p′0 = 200 kPa.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal, Optional, Union

from .validation import SpecError, build, check_range, to_dict

#: the lab limits of Karlsruhe fine sand (DIN 18126), for reference only: DEM relative
#: density is measured against the DEM's own limit void ratios.
KFS_EMIN, KFS_EMAX = 0.677, 1.054


@dataclass(frozen=True)
class Material:
    """Sand grains and their contacts (see :mod:`lammps_triax.contact` for the mapping)."""

    Ec: float = 200e6          # contact modulus, Pa: kn = 2 Ec r1 r2/(r1 + r2)
    nu_c: float = 0.3          # ks/kn
    friction: float = 0.34     # interparticle friction μ during shear
    beta: float = 0.05         # rolling stiffness coefficient: kr = β ks r1 r2
    eta: float = 0.25          # rolling moment cap coefficient: |Mr| ≤ η (r1 + r2)/2 Fn
    density: float = 2650.0    # kg/m³
    damping: float = 0.2       # local (Cundall) damping coefficient, as YADE NewtonIntegrator.damping

    def validate(self, prefix: str = "material") -> None:
        check_range(f"{prefix}.Ec", self.Ec, 0, None, lo_open=True, unit=" Pa")
        check_range(f"{prefix}.nu_c", self.nu_c, 0, 10, lo_open=True)
        check_range(f"{prefix}.friction", self.friction, 0, 5)
        check_range(f"{prefix}.beta", self.beta, 0, 10)
        check_range(f"{prefix}.eta", self.eta, 0, 5)
        check_range(f"{prefix}.density", self.density, 0, None, lo_open=True, unit=" kg/m3")
        check_range(f"{prefix}.damping", self.damping, 0, 1, hi_open=True)


@dataclass(frozen=True)
class Grading:
    """Grain-size distribution of the sand, scaled for DEM (see :mod:`lammps_triax.psd`)."""

    d50: float = 0.14e-3       # m, of the real sand
    Cu: float = 1.5            # d60/d10
    scale: float = 70.0        # DEM particles are `scale` times larger
    n_classes: int = 5         # size classes = atom types
    basis: Literal["mass", "number"] = "mass"   # the curve is fraction passing by mass (sieve) or by number

    def validate(self, prefix: str = "grading") -> None:
        check_range(f"{prefix}.d50", self.d50, 0, None, lo_open=True, unit=" m")
        check_range(f"{prefix}.Cu", self.Cu, 1.0, 10.0)
        check_range(f"{prefix}.scale", self.scale, 0, None, lo_open=True)
        check_range(f"{prefix}.n_classes", self.n_classes, 1, 50)
        if self.Cu == 1.0 and self.n_classes != 1:
            object.__setattr__(self, "n_classes", 1)

    @property
    def d50_dem(self) -> float:
        return self.d50 * self.scale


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

    def validate(self, prefix: str = "sample") -> None:
        check_range(f"{prefix}.n", self.n, 50, 2_000_000)
        check_range(f"{prefix}.side", self.side, 0, None, lo_open=True, unit=" m")
        check_range(f"{prefix}.cloud_solid_fraction", self.cloud_solid_fraction, 0.01, 0.40)
        check_range(f"{prefix}.p0", self.p0, 0, None, lo_open=True, unit=" Pa")
        check_range(f"{prefix}.mu_prep", self.mu_prep, 0, 5)
        check_range(f"{prefix}.target_e0", self.target_e0, 0.2, 3.0)
        check_range(f"{prefix}.target_rd", self.target_rd, -0.5, 1.5)
        if self.target_e0 is not None and self.target_rd is not None:
            raise SpecError(f"{prefix}: give target_e0 or target_rd, not both")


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
        check_range(f"{prefix}.p", self.p, 0, None, lo_open=True, unit=" Pa")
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
    eps_a_end: float = 0.25
    cell_pressure: Optional[float] = None   # Pa; None: sample.p0
    gain: float = 100.0              # lateral servo gain (1/s): error ≈ lateral strain rate / gain
    max_rate: float = 1.0

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.rate", self.rate, 0, 10, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.eps_a_end", self.eps_a_end, 0, 0.6, lo_open=True)
        check_range(f"{prefix}.cell_pressure", self.cell_pressure, 0, None, lo_open=True, unit=" Pa")
        check_range(f"{prefix}.gain", self.gain, 0, None, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.max_rate", self.max_rate, 0, None, lo_open=True)


@dataclass(frozen=True)
class Undrained:
    """Undrained (constant-volume) triaxial compression: axial rate, lateral sides keep V constant."""

    kind: Literal["undrained"] = "undrained"
    rate: float = 0.08
    eps_a_end: float = 0.10

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.rate", self.rate, 0, 10, lo_open=True, unit=" 1/s")
        check_range(f"{prefix}.eps_a_end", self.eps_a_end, 0, 0.6, lo_open=True)


Stage = Union[Compress, Equilibrate, Drained, Undrained]
STAGE_TYPES: dict[str, type] = {c.__dataclass_fields__["kind"].default: c for c in (Compress, Equilibrate, Drained, Undrained)}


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
    remap: Literal["x", "v"] = "x"   # periodic-cell kinematics (see templates/boundary_periodic.j2)
    neigh_style: Literal["bin", "nsq"] = "nsq"   # nsq keeps contact ownership fixed (see engine.plan.atom_id)
    max_overlap: float = 0.15        # guard: largest overlap / smaller radius of its contact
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
    dump_every: int = 0              # steps between dumps (0: no dumps)
    restart_each_stage: bool = True

    def validate(self, prefix: str = "output") -> None:
        check_range(f"{prefix}.history_every", self.history_every, 1, None)
        check_range(f"{prefix}.dump_every", self.dump_every, 0, None)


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

    def validate(self, prefix: str = "") -> None:
        if not self.name or any(c in self.name for c in "/\\ \t"):
            raise SpecError(f"{prefix or 'run'}.name: {self.name!r} must be non-empty, without spaces or slashes")
        if not self.stages:
            raise SpecError(f"{prefix or 'run'}.stages: at least one stage is needed")
        if self.stages[0].kind != "compress":
            raise SpecError(f"{prefix or 'run'}.stages[0]: the first stage must be 'compress' (got '{self.stages[0].kind}')")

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
    return build(STAGE_TYPES[kind], d, key)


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
