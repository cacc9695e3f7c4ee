"""The library of candidate mechanisms: model parameters or extensions that may explain a discrepancy.

Each :class:`Mechanism` has a name, a short physical meaning and one or more
:class:`Parameter` s with their baseline value, range and sweep step; it maps parameter
values onto a :class:`~lammps_triax.model.specs.RunSpec` (``dataclasses.replace`` on the
material).  Parameters live in *fit coordinates* u: the value itself, or its natural log
for scale parameters (``log=True``), so that a signature column is "features per unit u"
and the optimiser works on a well-scaled axis.

Two kinds of parameter:

* a *tuned* parameter already in the baseline (friction μ, rolling η and β, Ec): the
  baseline value is read from the baseline spec, the signature steps from it by ``step``;
* a *switch* of new physics (Hertz–Mindlin contact, DMT adhesion, viscous dashpots): the
  baseline has it off.  For γ and ζ the off value is 0, so "off" is a point on the axis.  The
  Hertz contact is not a point on any axis of the linear law, so its signature column is the
  change from the linear baseline to Hertz matched at the reference pressure
  (:class:`Context`), per one switch-on (Δθ ≈ 1 means "switch it on"); its calibration axis
  is then ln p_ref, the pressure at which the Hertz contact is as stiff as the linear one.

The ranking (:mod:`.ranking`) compares mechanisms through the signature of their *primary*
(first) parameter only, so that every candidate has one degree of freedom and none wins by
parameter count; the calibration may fit more (``Mechanism.fit``).

New physics needs the extensions of :class:`~lammps_triax.model.specs.Material` (``normal_model``,
``hertz_p_ref``, ``surface_energy``, ``contact_damping``, ``stiffness_exponent``, ``stiffness_exponent_slope``); their LAMMPS mapping and equations
are in :mod:`lammps_triax.model.contact`.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Optional

from lammps_triax.model.specs import Material, RunSpec


@dataclass(frozen=True)
class Context:
    """Study-wide settings a mechanism needs: the reference pressure (Pa) at which the Hertz
    contact is matched to the linear one when it is switched on (default: the thesis
    calibration pressure; the pipeline uses the geometric mean of the tests' p′0)."""

    p_ref: float = 200e3


@dataclass(frozen=True)
class Parameter:
    """One parameter of a mechanism.

    ``field`` is the :class:`Material` field it sets; ``lo``/``hi`` its allowed range (value
    units); ``step`` the signature step in fit coordinates; ``halfwidth`` the half width of
    the calibration interval around the ranking's estimate, in fit coordinates; ``off`` the
    value that switches new physics off (None for tuned parameters).
    """

    name: str
    field: str
    symbol: str
    unit: str
    lo: float
    hi: float
    step: float
    halfwidth: float
    log: bool = False
    off: Optional[float] = None
    plausible: Optional[tuple[float, float]] = None   # the physically plausible values (value units)
    source: str = ""                                   # where that range comes from

    def is_plausible(self, value: float) -> bool:
        """Whether ``value`` lies in the plausible range (True where none is given)."""
        return self.plausible is None or self.plausible[0] <= value <= self.plausible[1]

    def to_fit(self, value: float) -> float:
        return math.log(value) if self.log else float(value)

    def from_fit(self, u: float) -> float:
        return math.exp(u) if self.log else float(u)

    def clip(self, value: float) -> float:
        return min(max(value, self.lo), self.hi)

    def fit_bounds(self) -> tuple[float, float]:
        return self.to_fit(self.lo), self.to_fit(self.hi)


def _set_material(spec: RunSpec, **changes) -> RunSpec:
    return dataclasses.replace(spec, material=dataclasses.replace(spec.material, **changes))


@dataclass(frozen=True)
class Mechanism:
    """A candidate mechanism (module docstring).  ``switch`` gives the material fields that
    turn its physics on (a function of the spec and :class:`Context`), ``None`` for tuned
    parameters; ``runnable`` is False for mechanisms listed but too costly to simulate here."""

    name: str
    meaning: str
    parameters: tuple[Parameter, ...]
    new_physics: bool = False
    switch: Optional[Callable[[RunSpec, Context], dict]] = None
    runnable: bool = True
    note: str = ""
    fit: tuple[str, ...] = ()            # parameters the calibration fits (default: the primary one)
    #: the candidate whose signature runs are this one's reference (None: the baseline runs): a
    #: mechanism whose switch turns another one's physics on as well (cohesion's DMT contact needs
    #: the Hertz contact) has its signature taken over that physics, so that the two stay separable,
    #: and is ranked as its switch acts: that physics switched on plus its own change (ranking.py)
    signature_over: Optional[str] = None
    #: the parameters change the pressure dependence only (the modulus at the reference pressure
    #: kept): calibration tests at one p′0 see them only as a level factor, not as what they are
    pressure_only: bool = False

    @property
    def primary(self) -> Parameter:
        return self.parameters[0]

    @property
    def fitted(self) -> tuple[Parameter, ...]:
        names = self.fit or (self.primary.name,)
        return tuple(p for p in self.parameters if p.name in names)

    def param(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(f"{self.name} has no parameter {name!r} (has {', '.join(p.name for p in self.parameters)})")

    def is_on(self, spec: RunSpec) -> bool:
        """Whether the mechanism's physics is on in ``spec`` (always True for tuned parameters)."""
        if self.switch is None:
            return True
        if self.name == "hertz_mindlin":
            return spec.material.normal_model == "hertz"
        p = self.primary
        return getattr(spec.material, p.field) != p.off

    def values(self, spec: RunSpec) -> dict[str, float]:
        """Current parameter values in ``spec`` (value units)."""
        self._check_runnable()
        return {p.name: float(getattr(spec.material, p.field)) for p in self.parameters}

    def _check_runnable(self) -> None:
        if not self.runnable:
            raise NotImplementedError(f"mechanism {self.name} is listed but not simulated: {self.note}")

    def apply(self, spec: RunSpec, values: Mapping[str, float], ctx: Context = Context()) -> RunSpec:
        """``spec`` with the mechanism on and the given parameter values (others unchanged)."""
        self._check_runnable()
        changes: dict = {}
        if self.switch is not None and not self.is_on(spec):
            changes.update(self.switch(spec, ctx))
        for name, v in values.items():
            p = self.param(name)
            if not p.lo <= v <= p.hi:
                raise ValueError(f"{self.name}.{name} = {v:g} is outside its range [{p.lo:g}, {p.hi:g}] {p.unit}")
            changes[p.field] = float(v)
        return _set_material(spec, **changes)

    def primary_u(self, spec: RunSpec) -> float:
        """The primary parameter's fit coordinate in ``spec``: its value, or the switch's off value
        where the physics is off (what a probe steps from)."""
        p = self.primary
        return p.to_fit(getattr(spec.material, p.field)) if (p.off is None or self.is_on(spec)) else p.to_fit(p.off)

    def probe(self, spec: RunSpec, ctx: Context = Context()) -> tuple[RunSpec, float]:
        """The spec of the signature sweep and the step Δu of the primary parameter it makes.

        Tuned parameter: u_base + step.  Switch with an off value: off + step.  Hertz: the
        switch-on at p_ref = ctx.p_ref, Δu = 1 (one switch-on)."""
        p = self.primary
        if self.name == "hertz_mindlin" and not self.is_on(spec):
            return self.apply(spec, {p.name: p.clip(ctx.p_ref)}, ctx), 1.0
        u0 = self.primary_u(spec)
        v = p.clip(p.from_fit(u0 + p.step))
        return self.apply(spec, {p.name: v}, ctx), p.to_fit(v) - u0

    def start(self, spec: RunSpec, delta_u: float, ctx: Context = Context()) -> dict[str, float]:
        """Starting values of the calibration: the baseline moved by the ranking's Δu along the
        primary parameter (Hertz: the probe's p_ref, moved by nothing — Δu counts switch-ons)."""
        vals = {p.name: float(getattr(spec.material, p.field)) for p in self.fitted}
        p = self.primary
        if self.name == "hertz_mindlin" and not self.is_on(spec):
            vals[p.name] = p.clip(ctx.p_ref)
            return vals
        vals[p.name] = p.clip(p.from_fit(self.primary_u(spec) + delta_u))
        return vals

    def describe(self) -> dict:
        return {"name": self.name, "meaning": self.meaning, "new_physics": self.new_physics,
                "runnable": self.runnable, "note": self.note,
                "parameters": [dataclasses.asdict(p) for p in self.parameters]}


def _hertz_on(spec: RunSpec, ctx: Context) -> dict:
    # already Hertz (hertz_mindlin applied before cohesion): keep its p_ref, do not reset it to ctx's
    if spec.material.normal_model == "hertz":
        return {}
    return {"normal_model": "hertz", "hertz_p_ref": ctx.p_ref}


def _stiffness_ref(spec: RunSpec, ctx: Context) -> dict:
    # the modulus stays Ec at the study's reference pressure: the exponent changes the pressure
    # dependence only, so that its signature stays apart from contact_stiffness's
    return {"stiffness_p_ref": ctx.p_ref}


def apply_all(spec: RunSpec, mechs_values: Sequence[tuple[str, Mapping[str, float]]],
              ctx: Context = Context()) -> RunSpec:
    """``spec`` with several mechanisms on, applied in sequence: ``[(name, {parameter: value}), ...]``.

    Order does not matter for the given values: a switch never overrides a field an earlier
    mechanism set (cohesion's switch leaves hertz_mindlin's p_ref; hertz_mindlin's values are set
    on top of cohesion's Hertz), checked at the end."""
    for name, values in mechs_values:
        spec = get(name).apply(spec, values, ctx)
    for name, values in mechs_values:
        m = get(name)
        for pname, v in values.items():
            if getattr(spec.material, m.param(pname).field) != float(v):
                raise ValueError(f"{name}.{pname} = {v:g} was overridden by a later mechanism")
    return spec


def _baseline(name: str) -> float:
    return float(getattr(Material(), name))


MECHANISMS: dict[str, Mechanism] = {m.name: m for m in (
    Mechanism(
        "interparticle_friction",
        "Coulomb friction between grains (surface roughness, mineralogy): peak strength, dilatancy and "
        "critical-state friction angle all rise with μ; small-strain stiffness barely changes.",
        (Parameter("mu", "friction", "μ", "", 0.02, 1.5, step=0.1, halfwidth=0.25, plausible=(0.1, 0.7),
                   source="DEM calibrations of quartz sands use 0.3-0.6 (the study 0.34, Molina 2022 0.51); "
                          "measured grain-to-grain friction of quartz is lower"),)),
    Mechanism(
        "rolling_resistance",
        "Resistance of grains to rolling (β sets the rolling stiffness kr = β ks r1 r2, η caps the rolling moment "
        "at η r̄ Fn): the usual stand-in for grain angularity — more strength and dilatancy, mostly at larger "
        "strains.  β is the primary axis: at the baseline's β = 0.05 the rolling spring rarely reaches its cap, "
        "so η alone has no signature; the calibration fits β and η together.",
        (Parameter("beta", "beta", "β", "", 0.005, 2.0, step=math.log(4.0), halfwidth=2.5, log=True,
                   plausible=(0.005, 1.0),
                   source="rolling resistance as the stand-in for grain shape: β and η up to about 1 "
                          "(Rorato et al. 2021 relate them to sphericity)"),
         Parameter("eta", "eta", "η", "", 0.0, 2.0, step=0.25, halfwidth=0.75, plausible=(0.0, 1.0),
                   source="as β")),
        fit=("beta", "eta")),
    Mechanism(
        "contact_stiffness",
        "Contact modulus Ec (kn = 2 Ec R_eff): scales the elastic, small-strain stiffness at every pressure "
        "alike; little effect on strength.",
        (Parameter("Ec", "Ec", "Ec", "Pa", 1e7, 5e10, step=math.log(2.0), halfwidth=1.2, log=True, plausible=(1e8, 3e10),
                   source="linear-spring DEM moduli of sands, 10^8-10^10 Pa; quartz's Young's modulus (about "
                          "70-95 GPa) bounds a contact modulus from above"),)),
    Mechanism(
        "hertz_mindlin",
        "Non-linear Hertz normal and Mindlin tangential contact: contact stiffness grows with contact force, "
        "so the sample stiffness grows with pressure (E ∝ p′^n with larger n). Parameter: the pressure p_ref at "
        "which a contact is as stiff as the linear one.",
        (Parameter("p_ref", "hertz_p_ref", "p_ref", "Pa", 5e3, 2e7, step=math.log(2.0), halfwidth=1.5, log=True,
                   plausible=(1e4, 2e6), source="a reference pressure within the range of the tests' p′0 "
                                            "(10-2000 kPa) keeps the matched Hertz contact near the linear one"),),
        new_physics=True, switch=_hertz_on),
    Mechanism(
        "stiffness_exponent",
        "Rough contacts: the contact modulus follows the specimen's consolidation pressure, Ec (p′0/p_ref)^m, "
        "i.e. kn ∝ Fn^m at the mean contact force (model.contact): the pressure exponent n of the small-strain "
        "stiffness E ∝ p′^n rises beyond the linear contact's and Hertz's, with the stiffness at p_ref unchanged. "
        "A mean field: the modulus is set by p′0 and kept during shear.",
        (Parameter("m", "stiffness_exponent", "m", "", 0.0, 1.5, step=0.5, halfwidth=0.5, off=0.0,
                   plausible=(0.0, 1.0),
                   source="contact stiffness ∝ Fn^m: m = 1/3 for smooth Hertz spheres, m → 1 for rough surfaces "
                          "with exponentially distributed asperity heights (Greenwood & Williamson 1966, Proc. R. "
                          "Soc. A 295: 300-319); Yimsiri & Soga 2000, Géotechnique 50: 559-571"),),
        new_physics=True, switch=_stiffness_ref, pressure_only=True,
        note="the switch sets the reference pressure stiffness_p_ref to the study's (the geometric mean p′0)"),
    Mechanism(
        "packing_stiffness_exponent",
        "Contact recruitment: the pressure exponent of the stiffness follows the packing, m(I_D) = m + s (1 − I_D) "
        "(model.contact): loose specimens gain contacts as they are compressed and stiffen faster with pressure than "
        "dense ones, so n of E ∝ p′^n rises from dense to loose; the stiffness at p_ref is unchanged. A mean field of "
        "the relative density the test stands for.",
        (Parameter("s", "stiffness_exponent_slope", "s", "", 0.0, 1.5, step=0.5, halfwidth=0.5, off=0.0,
                   plausible=(0.0, 1.0),
                   source="recruitment raises the exponent of a packing beyond its contacts' (Goddard 1990, Proc. R. "
                          "Soc. A 430: 105-131: 1/3 to 1/2); the exponent is higher for softer, looser packings (Cho, "
                          "Dodds & Santamarina 2006, J. Geotech. Geoenviron. Eng. 132: 591-602); an m that rises by "
                          "more than the span of rough-contact exponents (0-1) from dense to loose is not plausible"),),
        new_physics=True, switch=_stiffness_ref, pressure_only=True,
        note="the switch sets stiffness_p_ref to the study's reference pressure, as stiffness_exponent's does; each "
             "test's run takes the exponent at its own I_D0 (design.spec_for_test)"),
    Mechanism(
        "viscous_damping",
        "Viscous dashpot in the normal contact (damping ratio ζ): dissipation that grows with the relative "
        "velocity of grains, i.e. a rate effect; at quasi-static rates it acts through collapse events.",
        (Parameter("zeta", "contact_damping", "ζ", "", 0.0, 1.0, step=0.3, halfwidth=0.35, off=0.0),),
        new_physics=True, switch=lambda spec, ctx: {}),
    Mechanism(
        "cohesion",
        "Adhesion between grains (DMT: Hertz contact plus a pull-off force 4πγR_eff; capillary bridges, fines, "
        "cementation): tensile strength, more strength and stiffness at low pressure than at high.",
        (Parameter("gamma", "surface_energy", "γ", "J/m2", 0.0, 500.0, step=20.0, halfwidth=40.0, off=0.0,
                   plausible=(0.0, 1.0), source="surface energy of clean quartz is of order 0.1-1 J/m2; a "
                                               "clean uniform sand shows no cohesion in a triaxial test"),),
        new_physics=True, switch=_hertz_on, signature_over="hertz_mindlin",
        note="switching it on also switches on the Hertz contact (DMT needs it), matched at the reference pressure; "
             "its signature is the change over the Hertz contact alone (the hertz_mindlin probe), ranked with "
             "the Hertz switch-on added"),
    Mechanism(
        "particle_shape",
        "Non-spherical grains (interlocking): rigid clumps of spheres with fix rigid/small.",
        (Parameter("clump_aspect", "", "AR", "", 1.0, 2.0, step=0.1, halfwidth=0.3),),
        new_physics=True, runnable=False,
        note="not simulated: clumps cost several times the spheres and a new sample generator; shape is "
             "modelled here through rolling_resistance, its usual surrogate"),
)}


def get(name: str) -> Mechanism:
    try:
        return MECHANISMS[name]
    except KeyError:
        raise KeyError(f"unknown mechanism {name!r}; known: {', '.join(MECHANISMS)}") from None


def runnable() -> list[str]:
    return [m.name for m in MECHANISMS.values() if m.runnable]


def library_table() -> str:
    """The library as a plain-text table (``lammps-triax mechanisms``)."""
    lines = []
    for m in MECHANISMS.values():
        tag = "new physics" if m.new_physics else "parameter"
        if not m.runnable:
            tag += ", not simulated"
        lines.append(f"{m.name}  [{tag}]")
        lines.append(f"    {m.meaning}")
        for p in m.parameters:
            base = ("not simulated" if not m.runnable else f"off = {p.off:g}" if p.off is not None else
                    "off (linear contact)" if m.switch is not None else f"baseline {_baseline(p.field):g}")
            where = f", material.{p.field}" if p.field else ""
            lines.append(f"    {p.symbol} ({p.name}{where}): {base}, range [{p.lo:g}, {p.hi:g}] {p.unit}"
                         + (" (log axis)" if p.log else "")
                         + (f"; plausible [{p.plausible[0]:g}, {p.plausible[1]:g}]: {p.source}" if p.plausible else ""))
        if m.note:
            lines.append(f"    note: {m.note}")
    return "\n".join(lines)
