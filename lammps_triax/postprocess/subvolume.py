"""Solid volume of spheres inside a box, exactly: the void ratio of an inner sub-volume.

Next to rigid walls a packing is looser (the wall effect, 1–2 d50 thick), so the void ratio
of an inner box that stays clear of the walls, e_inner = V_box/Vs_box − 1, is reported beside
the whole-sample value (as YADE's ``voxelPorosity`` on a sub-volume does with voxels).

Exact volume of the sphere (c, r) inside the box [lo, hi]:

    V = ∫ A(z) dz,  z from max(lo_z, c_z − r) to min(hi_z, c_z + r),
    A(z) = area of the disk (c_x, c_y; ρ = √(r² − (z − c_z)²)) inside the rectangle,

with A(z) in closed form by inclusion–exclusion over the rectangle's corners,
A = Q(x1, y1) − Q(x0, y1) − Q(x1, y0) + Q(x0, y0), Q(a, b) the area of the disk with
X ≤ a and Y ≤ b (relative to its centre), an integral of h(x) = √(ρ² − x²) whose antiderivative
is H(x) = (x h + ρ² asin(x/ρ))/2.  A(z) is smooth between the heights where ρ(z) equals the
distance to a rectangle edge or corner and has square-root ends there, so each piece is
integrated with tanh–sinh quadrature (exact to about 1e-12 relative).

The LAMMPS templates use the product of the one-axis slab fractions instead
(:func:`slab_product_volume`; exact for spheres cut by the planes of one axis only), because
the exact volume has no compact atom-style formula; this module gives the exact value and
the size of that approximation.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np


def sphere_volume(r):
    """(4/3) π r³."""
    return 4.0 / 3.0 * np.pi * np.asarray(r, float) ** 3


def _H(x, rho):
    """Antiderivative of h(x) = √(ρ² − x²): (x h + ρ² asin(x/ρ))/2, for |x| ≤ ρ."""
    x = np.clip(x, -rho, rho)
    h = np.sqrt(np.maximum(rho * rho - x * x, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(rho > 0, np.arcsin(np.clip(x / np.where(rho > 0, rho, 1.0), -1.0, 1.0)), 0.0)
    return 0.5 * (x * h + rho * rho * s)


def _quadrant_area(a, b, rho):
    """Q(a, b): area of the disk of radius ρ (centre 0) with X ≤ a and Y ≤ b."""
    a, b, rho = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float), np.asarray(rho, float))
    a = np.minimum(a, rho)
    xb = np.sqrt(np.maximum(rho * rho - b * b, 0.0))     # |x| < xb: the chord is cut by Y = b
    def seg(x1, x2, kind):
        """∫ over [x1, min(x2, a)] of 2h ('full'), b + h ('cut') or 0."""
        x2 = np.minimum(x2, a)
        ok = x2 > x1
        dH = _H(x2, rho) - _H(x1, rho)
        val = 2.0 * dH if kind == "full" else b * (x2 - x1) + dH
        return np.where(ok, val, 0.0)
    full = 2.0 * (_H(a, rho) - _H(-rho, rho))                          # b ≥ ρ: every chord whole
    inner = seg(-xb, xb, "cut")                                        # |b| < ρ, |x| < xb
    outer = seg(-rho, -xb, "full") + seg(xb, rho, "full")              # b ≥ 0, |x| ≥ xb: whole chords
    part = np.where(b >= 0, inner + outer, inner)                      # b < 0, |x| ≥ xb: nothing
    out = np.where(b >= rho, full, np.where(b <= -rho, 0.0, part))
    return np.where(a <= -rho, 0.0, out)


def disk_rectangle_area(cx, cy, rho, x0, x1, y0, y1):
    """Area of the disk (cx, cy; ρ) inside [x0, x1] × [y0, y1] (inclusion–exclusion of quadrants)."""
    X0, X1, Y0, Y1 = x0 - cx, x1 - cx, y0 - cy, y1 - cy
    return (_quadrant_area(X1, Y1, rho) - _quadrant_area(X0, Y1, rho)
            - _quadrant_area(X1, Y0, rho) + _quadrant_area(X0, Y0, rho))


@lru_cache(maxsize=None)
def _tanh_sinh(level: int = 6):
    """Nodes and weights of tanh–sinh quadrature on [−1, 1] (step 2^-level·4, |kh| ≤ 3.5)."""
    h = 4.0 / 2 ** level
    k = np.arange(-int(3.5 / h), int(3.5 / h) + 1)
    t = k * h
    u = 0.5 * np.pi * np.sinh(t)
    x = np.tanh(u)
    w = 0.5 * np.pi * h * np.cosh(t) / np.cosh(u) ** 2
    keep = np.abs(x) < 1.0
    return x[keep], w[keep]


def sphere_box_volume_one(c, r: float, lo, hi) -> float:
    """Exact volume of one sphere (centre c, radius r) inside the box [lo, hi]."""
    c, lo, hi = (np.asarray(v, float) for v in (c, lo, hi))
    if np.all(c - r >= lo) and np.all(c + r <= hi):
        return float(sphere_volume(r))
    if np.any(c + r <= lo) or np.any(c - r >= hi):
        return 0.0
    za, zb = max(lo[2], c[2] - r), min(hi[2], c[2] + r)
    if zb <= za:
        return 0.0
    # heights where ρ(z) equals the distance to an edge line or a corner: A(z) has kinks there
    dx = np.array([lo[0] - c[0], hi[0] - c[0]])
    dy = np.array([lo[1] - c[1], hi[1] - c[1]])
    d = np.concatenate([np.abs(dx), np.abs(dy), np.hypot.outer(dx, dy).ravel(), [0.0]])
    d = d[d < r]
    dz = np.sqrt(r * r - d * d)
    cuts = np.unique(np.concatenate([[za, zb], c[2] - dz, c[2] + dz]))
    cuts = cuts[(cuts >= za) & (cuts <= zb)]
    x, w = _tanh_sinh()
    total = 0.0
    for z0, z1 in zip(cuts[:-1], cuts[1:]):
        if z1 - z0 <= 0:
            continue
        z = 0.5 * (z0 + z1) + 0.5 * (z1 - z0) * x
        rho = np.sqrt(np.maximum(r * r - (z - c[2]) ** 2, 0.0))
        A = disk_rectangle_area(c[0], c[1], rho, lo[0], hi[0], lo[1], hi[1])
        total += 0.5 * (z1 - z0) * float(np.dot(w, A))
    return total


def sphere_box_volume(centres, radii, lo, hi) -> np.ndarray:
    """Exact volume of each sphere inside the box [lo, hi] (m³ per sphere)."""
    c = np.atleast_2d(np.asarray(centres, float))
    r = np.broadcast_to(np.asarray(radii, float), (len(c),))
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    inside = np.all(c - r[:, None] >= lo, axis=1) & np.all(c + r[:, None] <= hi, axis=1)
    outside = np.any(c + r[:, None] <= lo, axis=1) | np.any(c - r[:, None] >= hi, axis=1)
    out = np.where(inside, sphere_volume(r), 0.0)
    for i in np.flatnonzero(~inside & ~outside):
        out[i] = sphere_box_volume_one(c[i], float(r[i]), lo, hi)
    return out


def slab_fraction(t):
    """Fraction of a sphere on the far side of a plane at signed distance t·r behind its centre,
    g(t) = (2 + 3t − t³)/4 for |t| ≤ 1 (0 below, 1 above): one minus a cap of height r(1 − t)."""
    t = np.clip(np.asarray(t, float), -1.0, 1.0)
    return (2.0 + 3.0 * t - t ** 3) / 4.0


def slab_product_volume(centres, radii, lo, hi) -> np.ndarray:
    """The LAMMPS templates' approximation: (4/3)π r³ fx fy fz, f = g(t_lo) + g(t_hi) − 1 per axis.

    Exact when the sphere crosses the planes of one axis only (or sits symmetrically on an
    edge or corner); otherwise it misses the correlation between the axes.
    """
    c = np.atleast_2d(np.asarray(centres, float))
    r = np.asarray(radii, float).reshape(-1, 1)
    f = slab_fraction((c - lo) / r) + slab_fraction((hi - c) / r) - 1.0
    return sphere_volume(r[:, 0]) * np.prod(f, axis=1)


def inner_box(lo, hi, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """The box [lo, hi] shrunk by ``cutoff`` on every side."""
    lo, hi = np.asarray(lo, float) + cutoff, np.asarray(hi, float) - cutoff
    if np.any(hi <= lo):
        raise ValueError(f"cutoff {cutoff:g} m leaves no inner box in [{lo - cutoff}, {hi + cutoff}]")
    return lo, hi


def void_ratio_in_box(centres, radii, lo, hi, exact: bool = True) -> float:
    """e = V_box / Vs_box − 1, Vs_box the spheres' volume inside the box (exact or the slab product)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    vs = (sphere_box_volume if exact else slab_product_volume)(centres, radii, lo, hi).sum()
    return float(np.prod(hi - lo) / vs - 1.0)


def inner_void_ratio_of_restart(restart, cutoff: float, margin: float = 0.5) -> dict:
    """Exact e_inner (and e between the walls) of a walls run's stage restart file.

    The restart's box is the walls' box widened by ``margin``·L on every side (templates/
    boundary_walls.j2, before_restart); ``cutoff`` (m) is the distance the inner box keeps
    from the walls (plan.walls.inner_cutoff).  Returns the walls, e_inner exact and by the
    templates' slab product, and e.
    """
    from pathlib import Path
    from lammps_triax.lammps.mpi import lammps_module
    from lammps_triax.lammps.plan import WallPlan
    lmp = lammps_module().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    try:
        lmp.command(f"read_restart {Path(restart)}")
        b = lmp.extract_box()
        n = lmp.extract_setting("nlocal")
        x = np.array(lmp.numpy.extract_atom("x")[:n], copy=True)
        r = np.array(lmp.numpy.extract_atom("radius")[:n], copy=True)
    finally:
        lmp.close()
    lo, hi = WallPlan.walls_from_restart_box(b[0], b[1], margin)
    ilo, ihi = inner_box(lo, hi, cutoff)
    return {"walls_lo": lo, "walls_hi": hi, "e_inner": void_ratio_in_box(x, r, ilo, ihi),
            "e_inner_slab_product": void_ratio_in_box(x, r, ilo, ihi, exact=False),
            "e": float(np.prod(hi - lo) / sphere_volume(r).sum() - 1.0)}
