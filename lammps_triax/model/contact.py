"""Contact-parameter mapping: the study's (YADE-style) contact law to LAMMPS ``pair granular``.

The contact law (per pair of spheres of radii r1, r2; R_eff = r1 r2/(r1 + r2)):

    normal stiffness      kn = 2 Ec r1 r2 / (r1 + r2) = 2 Ec R_eff
    tangential stiffness  ks = νc kn,              Coulomb cap  |Fs| ≤ μ Fn
    rolling stiffness     kr = β ks r1 r2          (moment per unit relative rotation, N·m/rad)
    rolling moment cap    |Mr| ≤ η r̄ Fn,  r̄ = (r1 + r2)/2

LAMMPS ``rolling sds`` integrates a rolling displacement ξ = ∫ R_eff (Ω1 − Ω2) × n dt, forms
a pseudo-force k_roll ξ capped at μ_roll Fn, and applies the torque R_eff n × F_roll.  The
moment is then k_roll R_eff² θ and its cap μ_roll R_eff Fn, so

    k_roll  = kr / R_eff²
    μ_roll  = η r̄ / R_eff

``hooke`` kn is a constant per type pair, which is exact here because every size class is
one atom type and every pair i ≤ j gets its own ``pair_coeff`` (LAMMPS mixing of
radius-dependent kn is off by up to 4 %).  No viscous contact damping (as in YADE's
CohFrictPhys): energy goes through Coulomb sliding and the local (Cundall) damping.

Model extensions (``Material.normal_model``, ``surface_energy``, ``contact_damping``; all off
in the baseline, whose ``pair_coeff`` lines are then unchanged):

* **Hertz–Mindlin** (``normal_model = "hertz"``): ``hertz/material E 0 ν`` normal force
  Fn = 4/3 E* √R_eff δ^{3/2} (E* = E / (2 (1 − ν²)) for two grains of one material, ν =
  :data:`HERTZ_POISSON`) and ``tangential mindlin k_t`` with tangential stiffness k_t a,
  a = √(R_eff δ).  The convention that maps it onto the linear model: at the reference
  pressure p_ref (``hertz_p_ref``) a d50 contact carrying the mean contact force

      f_ref = π d50² p_ref / (Z_ref φ_ref)      (p = Z φ ⟨f⟩ / (π d²); Z_ref = 5, φ_ref = 0.6)

  has the Hertz *tangent* stiffness dFn/dδ = 2 E* a equal to the linear kn = 2 Ec R_eff,
  R_eff = d50/4.  With δ = (3 f / (4 E* √R))^{2/3} that gives

      E* = [Ec R_eff / (R_eff^{1/3} (3 f_ref / 4)^{1/3})]^{3/2}.

  Contact forces scale with d², so the match holds for every size class; below p_ref the
  Hertz contact is softer, above it stiffer, roughly as (p/p_ref)^{1/3}.  The tangential
  stiffness keeps the linear ratio to the normal tangent stiffness, k_t a = νc 2 E* a, so
  k_t = 2 νc E*; the rolling spring stays the linear one (kr from Ec).
* **DMT adhesion** (``surface_energy`` γ > 0, Hertz only): ``dmt E 0 ν γ``,
  Fn = 4/3 E* √R δ^{3/2} − 4π γ R_eff while in contact (the Coulomb cap then acts on
  Fn + 8π γ R_eff, as LAMMPS does for DMT).
* **Viscous contact damping** (``contact_damping`` ζ > 0): ``damping mass_velocity`` with
  η_n0 = 2 ζ √(kn / m_eff) per type pair, i.e. a normal dashpot η_n = 2 ζ √(m_eff kn) of
  damping ratio ζ (kn the linear stiffness, for Hertz the matched one at p_ref),
  m_eff = m1 m2 / (m1 + m2); no tangential dashpot.
* **Rough contacts: a modulus that follows the confining pressure** (``stiffness_exponent`` m > 0):
  a specimen consolidated to p′0 runs with

      Ec(p′0) = Ec (p′0 / p_ref)^m        (p_ref = ``stiffness_p_ref``)

  in every stiffness above (kn, ks, kr, walls, the Hertz match, the time step).  The mean contact
  force grows as p′0 at a given fabric, so this is the contact law kn ∝ Fn^m taken at the mean
  force: m = 1/3 is the smooth Hertz sphere, m → 1 the rough surface whose asperity heights are
  exponentially distributed (Greenwood & Williamson 1966, Proc. R. Soc. A 295: 300-319: real
  contact area and stiffness proportional to the load); rough-surface micromechanics give a
  small-strain exponent between 1/3 and 1/2 and above (Yimsiri & Soga 2000, Géotechnique 50:
  559-571).  It is a mean field: the stiffness is set by p′0 and stays while p′ changes in
  shear, unlike Hertz's per-contact stiffening.  m = 0 (the default) leaves the material as it
  is, bit for bit.
* **An exponent that follows the packing: contact recruitment** (``stiffness_exponent_slope``
  s > 0): a specimen of relative density I_D runs with the exponent

      m(I_D) = m + s (1 − I_D),   clipped to [0, 1.5]

  so m is the exponent of the densest packing (I_D = 1) and s what the loosest (I_D = 0) adds.
  A loose packing has room to gain contacts as it is compressed, a dense one has them already:
  recruitment raises the pressure exponent of the packing's stiffness beyond its contacts'
  (Goddard 1990, Proc. R. Soc. A 430: 105-131: Hertz's 1/3 → 1/2), and across sands the
  exponent is the higher the softer the packing (Cho, Dodds & Santamarina 2006, J. Geotech.
  Geoenviron. Eng. 132: 591-602, β = 0.36 − α/700).  I_D is the state the specimen stands for
  (a lab test's I_D0; a program's ``sample.target_rd``), fixed before it is prepared: a mean
  field, like m.  s = 0 (the default) leaves the material as it is, bit for bit.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PairParams:
    """Coefficients of one ``pair_coeff i j`` line (SI units)."""

    i: int
    j: int
    kn: float
    kt: float
    mu: float
    kroll: float
    muroll: float
    cutoff: float
    # model extensions (see the module docstring); the defaults are the baseline law
    normal: str = "hooke"          # "hooke", "hertz/material" or "dmt"
    E: float = 0.0                 # Young's modulus of hertz/material and dmt (Pa)
    poisson: float = 0.0
    gamma: float = 0.0             # DMT surface energy (J/m²)
    kt_mindlin: float = 0.0        # mindlin k_t (Pa): tangential stiffness k_t a
    damp_n: float = 0.0            # normal damping coefficient η_n0 of the damping model
    damping_model: str = "velocity"


def effective_radius(r1: float, r2: float) -> float:
    """R_eff = r1 r2 / (r1 + r2)."""
    return r1 * r2 / (r1 + r2)


def normal_stiffness(Ec: float, r1: float, r2: float) -> float:
    """kn = 2 Ec r1 r2 / (r1 + r2)."""
    return 2.0 * Ec * effective_radius(r1, r2)


def rolling_stiffness(beta: float, ks: float, r1: float, r2: float) -> float:
    """kr = β ks r1 r2 (N·m/rad)."""
    return beta * ks * r1 * r2


def rolling_moment_cap_coefficient(eta: float, r1: float, r2: float) -> float:
    """Moment cap per unit normal force: η (r1 + r2)/2 (m)."""
    return eta * 0.5 * (r1 + r2)


def pair_params(i: int, j: int, r1: float, r2: float, Ec: float, nu_c: float, mu: float,
                beta: float, eta: float, cutoff: float) -> PairParams:
    """LAMMPS ``pair granular`` coefficients for the pair of types (i, j) with radii r1, r2."""
    reff = effective_radius(r1, r2)
    kn = normal_stiffness(Ec, r1, r2)
    ks = nu_c * kn
    kr = rolling_stiffness(beta, ks, r1, r2)
    return PairParams(i=i, j=j, kn=kn, kt=ks, mu=mu, kroll=kr / reff**2,
                      muroll=rolling_moment_cap_coefficient(eta, r1, r2) / reff,
                      cutoff=cutoff)


def all_pairs(radii, Ec: float, nu_c: float, mu: float, beta: float, eta: float) -> list[PairParams]:
    """Coefficients for every type pair i ≤ j (types numbered from 1 in the order of ``radii``).

    The neighbour cutoff of every pair is the largest diameter, so no contact of any pair
    can be missed (it must be re-issued after ``read_restart``, which loses it).
    """
    cutoff = 2.0 * max(radii)
    out = []
    for a, ra in enumerate(radii, start=1):
        for b, rb in enumerate(radii, start=1):
            if b >= a:
                out.append(pair_params(a, b, ra, rb, Ec, nu_c, mu, beta, eta, cutoff))
    return out


def critical_time_step(m_min: float, kn_max: float) -> float:
    """Δt_c = √(m_min / kn_max): the period scale of the stiffest contact on the lightest particle."""
    return (m_min / kn_max) ** 0.5


@dataclass(frozen=True)
class WallParams:
    """Coefficients of the sphere–wall contact of one atom type (``fix wall/gran/region``)."""

    type: int
    kn: float
    kt: float
    mu: float


def wall_normal_stiffness(Ec: float, Ew: float, r: float) -> float:
    """kn_wall = 2 Ec Ew r/(Ec + Ew): the sphere law with both radii r (YADE's Ig2_Box_Sphere);
    Ew = Ec gives Ec r, a rigid wall (Ew → ∞) 2 Ec r."""
    return 2.0 * Ec * Ew * r / (Ec + Ew)


def wall_params(radii, Ec: float, Ew: float, nu_c: float, mu_wall: float) -> list[WallParams]:
    """Sphere–wall coefficients per atom type (types from 1 in the order of ``radii``):
    kn_wall as above, ks_wall = νc kn_wall, Coulomb friction μ_wall, no rolling resistance."""
    out = []
    for t, r in enumerate(radii, start=1):
        kn = wall_normal_stiffness(Ec, Ew, r)
        out.append(WallParams(type=t, kn=kn, kt=nu_c * kn, mu=mu_wall))
    return out


# ----------------------------------------------------------------------------- extensions
#: Poisson ratio of the grain material in ``hertz/material`` (only E* = E/(2(1 − ν²)) matters)
HERTZ_POISSON = 0.3
#: coordination number and solid fraction of the typical packing in f_ref = π d² p / (Z φ)
Z_REF, PHI_REF = 5.0, 0.6
#: strongest contacts carry about this many times the mean force (time step of Hertz contacts)
FORCE_PEAK_FACTOR = 4.0


def mean_contact_force(p: float, d: float, Z: float = Z_REF, phi: float = PHI_REF) -> float:
    """Mean normal contact force of a packing at mean stress p: f = π d² p / (Z φ)."""
    return math.pi * d * d * p / (Z * phi)


def hertz_modulus(Ec: float, d50: float, p_ref: float) -> float:
    """E* of the Hertz contact whose tangent stiffness matches kn = 2 Ec R_eff at p_ref (module docstring):
    E* = [Ec R^{2/3} / (3 f_ref / 4)^{1/3}]^{3/2}, R = d50/4, f_ref = :func:`mean_contact_force` (p_ref, d50)."""
    R = d50 / 4.0
    f = mean_contact_force(p_ref, d50)
    return (Ec * R ** (2.0 / 3.0) / (0.75 * f) ** (1.0 / 3.0)) ** 1.5


def hertz_force(E_star: float, R: float, delta: float) -> float:
    """Fn = 4/3 E* √R δ^{3/2}."""
    return 4.0 / 3.0 * E_star * math.sqrt(R) * delta ** 1.5


def hertz_tangent_stiffness(E_star: float, R: float, f: float) -> float:
    """dFn/dδ = 2 E* √(R δ) at the overlap δ that carries the force f."""
    delta = (0.75 * f / (E_star * math.sqrt(R))) ** (2.0 / 3.0)
    return 2.0 * E_star * math.sqrt(R * delta)


def dmt_pulloff(gamma: float, R: float) -> float:
    """DMT pull-off force 4π γ R_eff."""
    return 4.0 * math.pi * gamma * R


def damping_coefficient(zeta: float, kn: float, m1: float, m2: float) -> float:
    """η_n0 of ``damping mass_velocity`` for damping ratio ζ: η_n0 = 2 ζ √(kn / m_eff)."""
    m_eff = m1 * m2 / (m1 + m2)
    return 2.0 * zeta * math.sqrt(kn / m_eff)


def contact_modulus(material, p0: float) -> float:
    """Ec(p′0) = Ec (p′0 / p_ref)^m of the rough-contact extension (module docstring); Ec where m = 0."""
    m = material.stiffness_exponent
    if m == 0:
        return material.Ec
    return material.Ec * (p0 / material.stiffness_p_ref) ** m


def exponent_at_density(material, rd: float) -> float:
    """m(I_D) = m + s (1 − I_D), clipped to [0, 1.5] (module docstring: contact recruitment)."""
    if not math.isfinite(rd):
        raise ValueError(f"stiffness_exponent_slope needs the specimen's relative density (got {rd})")
    return min(max(material.stiffness_exponent + material.stiffness_exponent_slope * (1.0 - rd), 0.0), 1.5)


def at_density(material, rd: float):
    """The material with its exponent at relative density I_D = ``rd`` (:func:`exponent_at_density`)
    and the slope spent; the material itself (the same object) where the slope is 0."""
    if material.stiffness_exponent_slope == 0:
        return material
    return dataclasses.replace(material, stiffness_exponent=exponent_at_density(material, rd),
                               stiffness_exponent_slope=0.0)


def at_pressure(material, p0: float):
    """The material with its contact modulus at p′0 (:func:`contact_modulus`) and the exponent
    spent; the material itself (the same object) where the exponent is 0."""
    if material.stiffness_exponent == 0:
        return material
    return dataclasses.replace(material, Ec=contact_modulus(material, p0), stiffness_exponent=0.0)


def is_baseline(material) -> bool:
    """True when no extension is switched on (the pair_coeff lines are the linear ones)."""
    return material.normal_model == "hooke" and material.surface_energy == 0 and material.contact_damping == 0


def extend_pairs(pairs: list[PairParams], radii, material, d50: float) -> list[PairParams]:
    """The pairs of :func:`all_pairs` with the material's extensions switched on (unchanged if none)."""
    if is_baseline(material):
        return pairs
    r = {k: float(x) for k, x in enumerate(radii, start=1)}
    mass = {k: material.density * 4.0 / 3.0 * math.pi * x ** 3 for k, x in r.items()}
    out = []
    for pp in pairs:
        ch: dict = {}
        if material.contact_damping > 0:
            ch.update(damping_model="mass_velocity",
                      damp_n=damping_coefficient(material.contact_damping, pp.kn, mass[pp.i], mass[pp.j]))
        if material.normal_model == "hertz":
            e_star = hertz_modulus(material.Ec, d50, material.hertz_p_ref)
            ch.update(normal="dmt" if material.surface_energy > 0 else "hertz/material",
                      E=2.0 * (1.0 - HERTZ_POISSON ** 2) * e_star, poisson=HERTZ_POISSON,
                      gamma=material.surface_energy, kt_mindlin=2.0 * material.nu_c * e_star)
        out.append(dataclasses.replace(pp, **ch))
    return out


def stiffness_factor(material, p_max: float) -> float:
    """Largest contact stiffness over the linear kn (for the time step): 1 for the linear law; for Hertz
    (FORCE_PEAK_FACTOR p_max / p_ref)^{1/3} (tangent stiffness grows as f^{1/3}), at least 1."""
    if material.normal_model != "hertz":
        return 1.0
    return max(1.0, (FORCE_PEAK_FACTOR * p_max / material.hertz_p_ref) ** (1.0 / 3.0))

