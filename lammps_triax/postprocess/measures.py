"""Micromechanical measures of one frame, each defined once (compression positive, axial = z).

Notation: contact c between particles 1 and 2 with force f^c on particle 1 (normal plus
tangential) and branch vector l^c = x1 − x2 (from 2 to 1, minimum image), n^c = l^c/|l^c|;
C contacts among N particles; c_i the number of contacts of particle i; N0, N1 the numbers of
particles with no and with one contact.
"""
from __future__ import annotations

import math

import numpy as np

from lammps_triax.model.invariants import deviator_stress, invariants_from_tensor


def love_weber_stress(forces, branches, volume: float) -> np.ndarray:
    """σ_ij = (1/V) Σ_c f_i^c l_j^c  (Love–Weber; Pa, compression positive).

    With f the force on particle 1 and l = x1 − x2 a repulsive contact adds a positive
    normal stress.  Its diagonal equals the LAMMPS pair virial ``compute pressure NULL virial``;
    LAMMPS' off-diagonal entries are the transposed ones (Σ l_i f_j).  Wall contacts enter
    with l = x_particle − x_contact point.
    """
    f = np.asarray(forces, float).reshape(-1, 3)
    l = np.asarray(branches, float).reshape(-1, 3)
    return np.einsum("ci,cj->ij", f, l) / volume


def contact_counts(id1, id2, ids) -> np.ndarray:
    """c_i: contacts of each particle (``ids`` sorted ascending; contacts listed once each)."""
    ids = np.asarray(ids)
    pos = np.searchsorted(ids, np.concatenate([np.asarray(id1), np.asarray(id2)]).astype(ids.dtype))
    return np.bincount(pos, minlength=len(ids))


def coordination_number(counts) -> float:
    """Z = 2C/N = Σ_i c_i / N  (study eq. 2.20)."""
    counts = np.asarray(counts)
    return float(counts.sum()) / len(counts) if len(counts) else math.nan


def mechanical_coordination_number(counts) -> float:
    """Zm = (2C − N1)/(N − N0 − N1)  (Thornton 2000; study eq. 2.21).

    Rattlers (particles with 0 or 1 contact) are removed once, with the contacts of the
    one-contact particles; 0 when no particle has two or more contacts.
    """
    counts = np.asarray(counts)
    n0, n1 = int(np.sum(counts == 0)), int(np.sum(counts == 1))
    active = len(counts) - n0 - n1
    return (float(counts.sum()) - n1) / active if active > 0 else 0.0


def inner_coordination_number(counts, inside) -> float:
    """Z_in = Σ_{i ∈ in} c_i / N_in: particles whose centre lies in the inner sub-volume (at
    least the margin from every face), all their contacts counted (YADE avgNumInteractions
    with a cutoff)."""
    inside = np.asarray(inside, bool)
    n = int(inside.sum())
    return float(np.asarray(counts)[inside].sum()) / n if n else math.nan


def fabric_tensor(branches) -> np.ndarray:
    """φ_ij = (1/C) Σ_c n_i^c n_j^c  (contact-normal fabric; tr φ = 1)."""
    l = np.asarray(branches, float).reshape(-1, 3)
    if not len(l):
        return np.full((3, 3), math.nan)
    n = l / np.linalg.norm(l, axis=1)[:, None]
    return np.einsum("ci,cj->ij", n, n) / len(n)


def fabric_anisotropy(phi) -> tuple[float, float]:
    """(a_d, a_z) of a fabric tensor: a_d = √(3/2 φ′:φ′), φ′ = φ − (tr φ/3) I, the deviatoric
    invariant (0 isotropic); a_z = φ_zz − (φ_xx + φ_yy)/2, signed, > 0 when contact normals
    gather along the axial direction.  The same operations as q of a stress tensor."""
    phi = np.asarray(phi, float)
    if not np.all(np.isfinite(phi)):
        return math.nan, math.nan
    _, a_d = invariants_from_tensor(phi)
    return float(a_d), float(deviator_stress(phi[0, 0], phi[1, 1], phi[2, 2]))


def strong_contact_fraction(fn) -> float:
    """χ_s = #{c : |f_n^c| > ⟨|f_n|⟩}/C: contacts carrying more than the mean normal force."""
    fn = np.asarray(fn, float)
    return float(np.mean(fn > fn.mean())) if len(fn) else math.nan
