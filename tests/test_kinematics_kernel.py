"""The compiled affine-kinematics kernel gives numpy's reference forces bit for bit.

The driver's callback uses :func:`lammps_triax.lammps.kinematics.compiled_kernel` (numba) where
numpy's :func:`affine_force` is the reference and the fallback; the deck computes the same
formula with LAMMPS atom-style variables, and tests/test_export.py checks driver against deck.
Here the kernel meets numpy on cases a run produces and on the edges of the sign test
(w = ±0, NaN forces), diagonal and tilted cells.
"""
from __future__ import annotations

import numpy as np
import pytest

from lammps_triax.lammps import kinematics as K


def _case(rng, n, tilt, edges=False):
    x = rng.uniform(-0.03, 0.03, (n, 3))
    v = rng.normal(0, 1e-3, (n, 3))
    f = rng.normal(0, 1e2, (n, 3))
    m = rng.uniform(1e-6, 1e-5, n)
    c = np.array([K._r15(a) for a in rng.uniform(-1e-3, 1e-3, 3)])
    G = rng.normal(0, 0.3, 3)
    A = rng.normal(0, 1e3, 3)
    Gxz, Axz = (float(rng.normal(0, 0.3)), float(rng.normal(0, 1e3))) if tilt else (0.0, 0.0)
    if edges:
        f[:5] = 0.0                  # w = 0 exactly: damping sign +1
        f[5:8] = -0.0                # w = −0: +1 as well (−0 ≥ 0)
        v[8:10] = 0.0
        f[10, 1] = np.nan            # a NaN force: the sign test takes −1 (as ternary(...>=0,1,-1))
        x[11] = c                    # d = 0
    return x, v, f, m, c, G, A, 0.2, K._r15(1.9e-6), Gxz, Axz


def _bits(a):
    return np.ascontiguousarray(a).view(np.int64)


def same_doubles(a, b) -> bool:
    """Equal bit for bit (so +0 ≠ −0), NaN where the other is NaN (its payload carries no meaning)."""
    nan = np.isnan(a)
    return bool(np.array_equal(nan, np.isnan(b)) and np.array_equal(_bits(a)[~nan], _bits(b)[~nan]))


@pytest.mark.parametrize("tilt", [False, True])
@pytest.mark.parametrize("edges", [False, True])
def test_compiled_kernel_equals_numpy_bit_for_bit(tilt, edges):
    kernel = K.compiled_kernel()
    assert kernel is not None, "numba is a dependency (pyproject): the driver would fall back to numpy"
    rng = np.random.default_rng(7 + 2 * tilt + edges)
    for n in (1, 3, 250, 1000):
        args = _case(rng, n, tilt, edges and n >= 12)
        ref = K.affine_force(*args)
        out = np.full((n, 3), 123.0)
        x, v, f, m, c, G, A, gamma, hdt, Gxz, Axz = args
        kernel(x, v, f, m, c, G, A, gamma, hdt, Gxz, Axz, out)
        assert same_doubles(out, ref), f"n = {n}: {np.argwhere(_bits(out) != _bits(ref))[:5]}"


def test_the_comparison_sees_a_rounding_change():
    """The check above can fail: a kernel that rounds differently (here: m (A d + G v) expanded
    into m A d + m G v) is caught on the same data."""
    rng = np.random.default_rng(3)
    x, v, f, m, c, G, A, gamma, hdt, _, _ = _case(rng, 250, False)
    f *= 1e-7                      # a settled packing: the field term is no longer lost in γ|f|
    ref = K.affine_force(x, v, f, m, c, G, A, gamma, hdt)
    m1 = m[:, None]
    d = x - c
    other = (m1 * (A * d) + m1 * (G * v)) - (gamma * f) * np.where(f * ((v - G * d) + (hdt * f) / m1) >= 0, 1.0, -1.0)
    assert np.allclose(other, ref, rtol=1e-9, atol=1e-12)
    assert not same_doubles(other, ref)
