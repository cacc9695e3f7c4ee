"""The study's contact law expressed as YADE ``CohFrictMat`` arguments (pure Python, no yade import).

Target law (see :mod:`lammps_triax.model.contact`), per pair of spheres of radii r1, r2:

    kn    = 2 Ec r1 r2 / (r1 + r2)
    ks    = νc kn,                 |Fs| ≤ μ Fn
    kr    = β ks r1 r2             (N·m/rad)
    |Mr| ≤ η (r1 + r2)/2 · Fn
    no twisting moment             (LAMMPS ``twisting none``)

YADE side (version 2023.02a, Debian package ``yade 2023.02a-1``).  Source read: ``pkg/dem/
CohesiveFrictionalContactLaw.cpp`` of the 2022-23 trunk (mirror ``GuoJingjie/yade_code``, commit
2be5d13d); the installed 2023.02a has the same attribute set (no ``rollingAdhesion``, which the
2024 refactor added), and the numbers below are checked against the installed binary by
``tests/test_yade_mapping.py``.

``Ip2_CohFrictMat_CohFrictMat_CohFrictPhys::go`` (run once, when the interaction's phys is
created), with Ea, Eb = ``young``, Va, Vb = ``poisson``, Da, Db = ``ScGeom.radius1/2`` (the sphere
radii for sphere-sphere contacts)::

    Kn      = 2 Ea Da Eb Db / (Ea Da + Eb Db)
    Ks      = 2 Ea Da Va Eb Db Vb / (Ea Da Va + Eb Db Vb)      (0 if Va or Vb is 0)
    AlphaKr = 2 αa αb / (αa + αb)                               (0 if one alpha is 0; same for alphaKtw)
    kr      = Da Db Ks AlphaKr
    ktw     = Da Db Ks AlphaKtw
    tan φ   = tan(min(frictionAngle_a, frictionAngle_b))
    maxRollPl  = min(etaRoll_a Da, etaRoll_b Db)                (a length)
    maxTwistPl = min(etaTwist_a Da, etaTwist_b Db)

``Law2_ScGeom6D_CohFrictPhys_CohesionMoment::go``: Fn = kn·penetrationDepth, shear force
incremental (``ks·shearIncrement``) capped at Fn tan φ; with ``always_use_moment_law=True`` (moments
also on non-cohesive contacts, which all of ours are) and ``useIncrementalForm=True``::

    M_bend -= kr · (ω2 − ω1)_bending · dt ;   |M_bend| ≤ maxRollPl · |Fn|   (if maxRollPl ≥ 0)
    M_twist -= ktw · (ω2 − ω1)_twist · dt ;   |M_twist| ≤ maxTwistPl · |Fn| (if maxTwistPl ≥ 0)

So with one material for every grain (equal E, ν, α, η):

    young = Ec                       -> Kn = 2 Ec r1 r2/(r1 + r2)              exact
    poisson = νc                     -> Ks = νc Kn                             exact
    frictionAngle = atan μ           -> tan φ = μ                              exact (1 ulp)
    alphaKr = β                      -> kr = β Ks r1 r2                        exact (1 ulp)
    alphaKtw = 0, etaTwist = 0       -> ktw = 0, twist moment stays 0          exact
    etaRoll = η                      -> maxRollPl = η min(r1, r2)              NOT the target

The rolling cap cannot be exact through material parameters: for equal radii it needs
etaRoll_i r_i = η r_i, and then a pair r1 < r2 gets η r1 instead of η (r1 + r2)/2, whatever the
per-class materials.  YADE's cap is low by the factor ``2 min(r1, r2)/(r1 + r2) = 2/(1 + ρ)``,
ρ = r_max/r_min of the pair (relative error (ρ − 1)/(ρ + 1)): 8.1 % for ρ = 1.176 (neighbouring
classes of the study's 5-class grading, Cu = 1.5, d_max/d_min = Cu² binned), 20 % for ρ = 1.5,
31.3 % for ρ = 2.25^0.8 = 1.913 (smallest with largest class).  ``CohFrictPhys.maxRollPl`` is a
plain per-interaction attribute that Ip2 writes only when it creates the phys, so the YADE job
script overwrites it with η (r1 + r2)/2 (:func:`max_roll_pl_target`) after contact creation;
that is exact except during the first steps of a contact's life (see ``yade_triax.py``).

Walls (``Ig2_Box_Sphere_ScGeom6D``) set radius1 = radius2 = r (the sphere radius), so a wall
material of modulus Ew gives kn_wall = 2 Ec Ew r/(Ec + Ew): Ew = Ec gives Ec r (a sphere against
its own twin); the infinite-radius limit of the sphere law, 2 Ec r, needs Ew -> ∞.  That is
:func:`lammps_triax.model.contact.wall_normal_stiffness` (Ec, Ew, r), the LAMMPS side's wall law
(not imported here: this module stays standard-library only, ``yade_triax.py`` loads it by path).
"""
from __future__ import annotations

import math

#: keyword arguments of ``Law2_ScGeom6D_CohFrictPhys_CohesionMoment`` that the mapping relies on:
#: without ``always_use_moment_law`` non-cohesive contacts carry no moment at all, and the etaRoll
#: cap is only irreversible (plastic) in the incremental form.
LAW2_KWARGS = {"always_use_moment_law": True, "useIncrementalForm": True}


def yade_material_params(Ec: float, nu_c: float, mu: float, beta: float, eta: float,
                         rho: float) -> dict:
    """``CohFrictMat(**params)`` arguments for the grains.

    Ec: contact modulus (Pa), kn = 2 Ec r1 r2/(r1 + r2); nu_c: ks/kn; mu: sliding friction
    coefficient; beta: rolling stiffness factor, kr = β ks r1 r2; eta: rolling cap factor,
    |Mr| ≤ η (r1 + r2)/2 Fn (YADE's own cap from these parameters is η min(r1, r2) Fn; see the
    module docstring); rho: grain density (kg/m³).
    """
    if Ec <= 0 or rho <= 0:
        raise ValueError("Ec and rho must be positive")
    if nu_c <= 0:
        raise ValueError("nu_c must be positive (YADE sets ks = 0 if poisson is 0)")
    if mu < 0 or beta < 0 or eta < 0:
        raise ValueError("mu, beta and eta must be non-negative")
    return {
        "young": float(Ec),
        "poisson": float(nu_c),
        "frictionAngle": math.atan(mu),
        "density": float(rho),
        "alphaKr": float(beta),
        "etaRoll": float(eta),
        # twisting off: AlphaKtw = 0 -> ktw = 0, and a zero cap as a second lock.
        "alphaKtw": 0.0,
        "etaTwist": 0.0,
        "momentRotationLaw": True,
        # no cohesion: Ip2 never calls setCohesion, normal/shear adhesion stay 0 (pure friction).
        "isCohesive": False,
    }


def yade_wall_params(Ec: float, nu_c: float, rho: float, mu_wall: float = 0.0,
                     young_wall: float | None = None) -> dict:
    """``CohFrictMat`` arguments for rigid walls (boxes): no moment, friction ``mu_wall``.

    kn_wall = 2 Ec Ew r/(Ec + Ew) with Ew = ``young_wall`` (default Ec -> kn_wall = Ec r);
    ks_wall = νc kn_wall.  ``momentRotationLaw=False`` on the wall switches moments off at wall
    contacts (the contact needs it true on both sides).
    """
    Ew = float(Ec if young_wall is None else young_wall)
    return {
        "young": Ew,
        "poisson": float(nu_c),
        "frictionAngle": math.atan(mu_wall),
        "density": float(rho),
        "alphaKr": 0.0,
        "alphaKtw": 0.0,
        "etaRoll": -1.0,
        "etaTwist": -1.0,
        "momentRotationLaw": False,
        "isCohesive": False,
    }


def _harmonic(a: float, b: float) -> float:
    """YADE's pair average 2ab/(a+b), 0 when either is 0 (as Ip2 does for the alphas)."""
    return 2.0 * a * b / (a + b) if (a and b) else 0.0


def yade_phys(mat1: dict, r1: float, mat2: dict, r2: float) -> dict:
    """Replicates Ip2_CohFrictMat_CohFrictMat_CohFrictPhys::go for a sphere-sphere contact.

    Returns kn, ks, kr, ktw, tan_phi, max_roll_pl, max_twist_pl as YADE would set them on
    ``CohFrictPhys`` (before :func:`max_roll_pl_target` overrides ``maxRollPl``).
    """
    Ea, Eb = mat1["young"], mat2["young"]
    Va, Vb = mat1["poisson"], mat2["poisson"]
    kn = 2.0 * Ea * r1 * Eb * r2 / (Ea * r1 + Eb * r2)
    ks = (2.0 * Ea * r1 * Va * Eb * r2 * Vb / (Ea * r1 * Va + Eb * r2 * Vb)) if (Va and Vb) else 0.0
    return {
        "kn": kn,
        "ks": ks,
        "kr": r1 * r2 * ks * _harmonic(mat1["alphaKr"], mat2["alphaKr"]),
        "ktw": r1 * r2 * ks * _harmonic(mat1["alphaKtw"], mat2["alphaKtw"]),
        "tan_phi": math.tan(min(mat1["frictionAngle"], mat2["frictionAngle"])),
        "max_roll_pl": min(mat1["etaRoll"] * r1, mat2["etaRoll"] * r2),
        "max_twist_pl": min(mat1["etaTwist"] * r1, mat2["etaTwist"] * r2),
    }


def target_law(Ec: float, nu_c: float, mu: float, beta: float, eta: float,
               r1: float, r2: float) -> dict:
    """The study's contact law for one pair, in the same keys as :func:`yade_phys`."""
    kn = 2.0 * Ec * r1 * r2 / (r1 + r2)
    ks = nu_c * kn
    return {"kn": kn, "ks": ks, "kr": beta * ks * r1 * r2, "ktw": 0.0, "tan_phi": mu,
            "max_roll_pl": max_roll_pl_target(eta, r1, r2)}


def max_roll_pl_target(eta: float, r1: float, r2: float) -> float:
    """Value to write into ``CohFrictPhys.maxRollPl`` for the target cap η (r1 + r2)/2 · Fn."""
    return eta * 0.5 * (r1 + r2)


def native_roll_cap_ratio(r1: float, r2: float) -> float:
    """YADE's native cap (etaRoll = η) over the target cap: 2 min(r1, r2)/(r1 + r2) ≤ 1."""
    return 2.0 * min(r1, r2) / (r1 + r2)


def native_roll_cap_error(size_ratio: float) -> float:
    """Relative shortfall of YADE's native cap for a pair with r_max/r_min = ``size_ratio``:
    (ρ − 1)/(ρ + 1)."""
    if size_ratio < 1:
        raise ValueError("size_ratio is r_max/r_min >= 1")
    return (size_ratio - 1.0) / (size_ratio + 1.0)
