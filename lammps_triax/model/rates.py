"""Shear rates and the inertial number: the one place for I = ε̇ d50 √(ρ/p′).

The inertial number compares the time a grain needs to fall into a gap under the confining
pressure, d √(ρ/p′), with the shear time 1/ε̇; I ≪ 1 is quasi-static.  A stage may give its
rate directly (``rate``) or as a target inertial number (``inertial_number``), from which
ε̇ = I / (d50 √(ρ/p′0)) at the stage's confining pressure.

Verified target: at ``VERIFIED_I`` the drained and undrained curves (q, p′, eps_v at 1, 2, 5,
10 %) and the cyclic test's N_liq and p′ after 5 cycles differ from those at a 4× slower rate
by less than the seed-to-seed scatter (analysis/rate_convergence.py, tables in ``VERIFIED_BY``);
run.json records the rate, I and whether I is within the verified range.
"""
from __future__ import annotations

import math

#: the largest inertial number checked against a 4× slower rate, and the stage kinds checked:
#: I = 1e-3 against 2.5e-4 (results/rate_convergence/I1e-3/: drained and undrained at μ_prep 0.105,
#: cyclic at μ_prep 0.3, q_amp 25 kPa; 3 seeds) and, before it, 5e-4 against 1.25e-4 (the tables
#: in ``VERIFIED_BY``); 1e-3 is also the quasi-static bound numerics.inertial_warn
VERIFIED_I = 1e-3
VERIFIED_KINDS = ("drained", "undrained", "cyclic")
_RC = "analysis/results/rate_convergence/"
_RC3 = _RC + "I1e-3/"
#: the study behind each checked kind; cyclic: μ_prep 0.3 at q_amp 25 kPa (p′ falls to 116-188 kPa
#: by cycle 5, N_liq 6/11/11 at both rates) and at 40 kPa (all liquefy in 1-4 cycles, N_liq
#: within 0.33); μ_prep 0.2 and 0.105 at 40 kPa barely degrade (p′ after 5 cycles 197/200 kPa)
VERIFIED_BY = {"drained": _RC3 + "rate_convergence.md, " + _RC + "rate_convergence.md",
               "undrained": _RC3 + "rate_convergence.md, " + _RC + "rate_convergence.md",
               "cyclic": _RC3 + "rate_convergence_cyclic_mu0.3_q25.md, " + _RC + "rate_convergence_cyclic_mu0.3_q25.md, "
               + _RC + "rate_convergence_cyclic.md"}


def inertial_number(rate: float, d50: float, density: float, p: float) -> float:
    """I = ε̇ d50 √(ρ / p′)  (ε̇ in 1/s, d50 in m, ρ in kg/m³, p′ in Pa)."""
    return rate * d50 * math.sqrt(density / p)


def rate_for_inertial_number(I: float, d50: float, density: float, p: float) -> float:
    """ε̇ = I / (d50 √(ρ / p′)), the inverse of :func:`inertial_number`."""
    return I / (d50 * math.sqrt(density / p))
