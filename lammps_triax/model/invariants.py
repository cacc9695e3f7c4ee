"""Stress and strain measures, each defined once (compression positive, axial = z).

    p′ = (σ1 + σ2 + σ3)/3 = tr σ / 3
    q  = σ_axial − (σ_lat1 + σ_lat2)/2          (= σ1 − σ3 in axisymmetric compression)
    η  = q/p′,  φ = asin(3η/(6 + η))            (triaxial compression)
    eps_a = (H0 − H)/H0,  eps_v = (V0 − V)/V0   (engineering, from the start of the stage)
    e  = V/Vs − 1                               (void ratio, Vs = total particle volume)
    RD = (e_max − e)/(e_max − e_min)            (relative density against given limits)
    Δu = p′0 + q/3 − p′,  r_u = Δu/p′0          (undrained: pore pressure at constant cell pressure)

The LAMMPS templates evaluate the same expressions as equal-style variables
(``templates/setup.lmp.j2``); tests check that the two agree.
"""
from __future__ import annotations

import math

import numpy as np

from lammps_triax.model.validation import SpecError


def mean_stress(sxx, syy, szz):
    """p′ = (σxx + σyy + σzz)/3."""
    return (np.asarray(sxx) + np.asarray(syy) + np.asarray(szz)) / 3.0


def deviator_stress(sxx, syy, szz):
    """q = σzz − (σxx + σyy)/2 (axial direction z)."""
    return np.asarray(szz) - 0.5 * (np.asarray(sxx) + np.asarray(syy))


def invariants_from_tensor(sigma):
    """(p′, q_vm) of a full 3×3 stress tensor: q_vm = √(3/2 s:s), the von Mises deviator."""
    s = np.asarray(sigma, float)
    p = np.trace(s) / 3.0
    dev = s - p * np.eye(3)
    return p, float(np.sqrt(1.5 * np.sum(dev * dev)))


def friction_angle_deg(eta: float, mode: str = "compression") -> float:
    """Mobilised friction angle from the stress ratio η = q/p′.

    Triaxial compression: ``φ = asin(3η / (6 + η))``;
    triaxial extension (η < 0): ``φ = asin(3|η| / (6 − |η|))``.
    NaN where the sine would leave [−1, 1] (η > 3 in compression, |η| > 1.5 in extension).
    """
    if mode == "compression":
        s = 3.0 * eta / (6.0 + eta) if eta != -6.0 else float("nan")
    elif mode == "extension":
        s = 3.0 * abs(eta) / (6.0 - abs(eta)) if abs(eta) != 6.0 else float("nan")
    else:
        raise SpecError(f"mode must be 'compression' or 'extension', not {mode!r}")
    return math.degrees(math.asin(s)) if np.isfinite(s) and abs(s) <= 1.0 else float("nan")


def axial_strain(H0, H):
    """eps_a = (H0 − H)/H0."""
    return (H0 - np.asarray(H)) / H0


def volumetric_strain(V0, V):
    """eps_v = (V0 − V)/V0 (contraction positive)."""
    return (V0 - np.asarray(V)) / V0


def void_ratio(V, Vs):
    """e = V/Vs − 1."""
    return np.asarray(V) / Vs - 1.0


def relative_density(e, e_min, e_max):
    """RD = (e_max − e)/(e_max − e_min)."""
    return (e_max - np.asarray(e)) / (e_max - e_min)


def void_ratio_at_rd(rd, e_min, e_max):
    """e = e_max − RD (e_max − e_min)."""
    return e_max - rd * (e_max - e_min)


def excess_pore_pressure(p0, p, q):
    """Δu = p′0 + q/3 − p′ (constant total cell pressure)."""
    return p0 + np.asarray(q) / 3.0 - np.asarray(p)
