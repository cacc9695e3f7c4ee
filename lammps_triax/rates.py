"""Shear rates and the inertial number: the one place for I = ε̇ d50 √(ρ/p′).

The inertial number compares the time a grain needs to fall into a gap under the confining
pressure, d √(ρ/p′), with the shear time 1/ε̇; I ≪ 1 is quasi-static.  A stage may give its
rate directly (``rate``) or as a target inertial number (``inertial_number``), from which
ε̇ = I / (d50 √(ρ/p′0)) at the stage's confining pressure.

Verified target: at ``VERIFIED_I`` the drained and undrained curves (q, p′, eps_v at 1, 2, 5,
10 %) differ from those at a 4× slower rate by less than the seed-to-seed scatter
(analysis/rate_convergence.py, table in ``VERIFIED_BY``); run.json records the rate, I and
whether I is within the verified range.
"""
from __future__ import annotations

import math

#: the largest inertial number checked against a 4× slower rate, and the stage kinds checked
VERIFIED_I = 5e-4
VERIFIED_KINDS = ("drained", "undrained")
VERIFIED_BY = "analysis/results/rate_convergence/rate_convergence.md"


def inertial_number(rate: float, d50: float, density: float, p: float) -> float:
    """I = ε̇ d50 √(ρ / p′)  (ε̇ in 1/s, d50 in m, ρ in kg/m³, p′ in Pa)."""
    return rate * d50 * math.sqrt(density / p)


def rate_for_inertial_number(I: float, d50: float, density: float, p: float) -> float:
    """ε̇ = I / (d50 √(ρ / p′)), the inverse of :func:`inertial_number`."""
    return I / (d50 * math.sqrt(density / p))
