"""Grain-size distribution: the scaled grading curve discretised into size classes.

The grading is log-uniform between d_min and d_max (a straight line on the usual
semi-log grading chart), fixed by the median d50 and the uniformity coefficient
Cu = d60/d10 of the sand, then multiplied by the DEM scale factor:

    F(d) = ln(d/d_min) / ln(d_max/d_min),  so  d_p = d_min (d_max/d_min)^p
    Cu = d60/d10 = (d_max/d_min)^0.5       =>  d_max/d_min = Cu^2
    d50 = d_min Cu                          =>  d_min = d50/Cu, d_max = d50 Cu

The curve is split into ``n_classes`` bins of equal log width; each bin becomes one atom
type with one diameter (the bin's geometric centre), so that per-type-pair contact
stiffness is exact.  With ``basis = "mass"`` F is the fraction passing *by mass* (as a
sieve curve is) and a class of mass fraction m_k holds a number fraction
n_k ∝ m_k / d_k^3; with ``basis = "number"`` F is the fraction by number, n_k = F-bin width.
Particle counts per class are rounded by largest remainder so they sum to N exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SizeClasses:
    """Discretised grading: one entry per atom type (type = index + 1)."""

    diameters: np.ndarray  # m, ascending
    counts: np.ndarray  # particles per class, sums to N

    @property
    def n(self) -> int:
        return int(self.counts.sum())

    @property
    def radii(self) -> np.ndarray:
        return 0.5 * self.diameters

    def solid_volume(self) -> float:
        """Total particle volume Vs = Σ n_k π d_k³ / 6."""
        return float(np.sum(self.counts * np.pi * self.diameters**3 / 6.0))

    def d50_by_mass(self) -> float:
        """Median diameter of the discretised sample, by mass (interpolated in log d)."""
        m = self.counts * self.diameters**3
        cdf = (np.cumsum(m) - 0.5 * m) / m.sum()  # mass-centre of each class
        return float(np.exp(np.interp(0.5, cdf, np.log(self.diameters))))

    def per_particle_diameters(self) -> np.ndarray:
        return np.repeat(self.diameters, self.counts)

    def per_particle_types(self) -> np.ndarray:
        return np.repeat(np.arange(1, len(self.diameters) + 1), self.counts)


def grading_bounds(d50: float, cu: float) -> tuple[float, float]:
    """(d_min, d_max) of the log-uniform grading with median d50 and Cu = d60/d10."""
    return d50 / cu, d50 * cu


def size_classes(n: int, d50: float, cu: float, scale: float = 1.0, n_classes: int = 5,
                 basis: str = "mass") -> SizeClasses:
    """Discretise the scaled grading curve into ``n_classes`` classes holding ``n`` particles."""
    if basis not in ("mass", "number"):
        raise ValueError(f"grading.basis must be 'mass' or 'number', got {basis!r}")
    dmin, dmax = grading_bounds(d50 * scale, cu)
    if cu == 1.0 or n_classes == 1:
        return SizeClasses(np.array([d50 * scale]), np.array([n]))
    edges = np.exp(np.linspace(np.log(dmin), np.log(dmax), n_classes + 1))
    centres = np.sqrt(edges[:-1] * edges[1:])
    frac = np.full(n_classes, 1.0 / n_classes)  # equal log width => equal fraction of F
    if basis == "mass":
        frac = frac / centres**3
    frac = frac / frac.sum()
    raw = frac * n
    counts = np.floor(raw).astype(int)
    for k in np.argsort(-(raw - counts))[: n - counts.sum()]:
        counts[k] += 1
    return SizeClasses(centres, counts)
