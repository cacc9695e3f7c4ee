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
"""
from __future__ import annotations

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
