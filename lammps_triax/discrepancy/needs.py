"""What a missed target would need: each candidate's measured effect on the target's feature,
turned into the change of its primary parameter that would close the gap, and held to the
parameter's plausible range (``diagnosis.json`` ``targets[i].needs``; report.md under the targets).

For a target on feature F (a test's feature, or n of E01 over a density group) that the model
misses by the gap g = F_lab − F_model, and a candidate c with signature step h_c (fit coordinates u,
:mod:`.mechanisms`)::

    e_c  = mean over paired signature seeds of F(sig-c) − F(ref)   (ref: Study._signature_reference)
    Δu_c = g h_c / e_c                                             (linear in u)
    θ_c  = from_fit(u_c + Δu_c)    (u_c: the model's value, or the switch's off value)

The effect is taken from the runs the ranking already has (the signature probes against the
baseline), so the estimate is linear at the baseline, not at the calibrated model.  Candidate c
*closes* the target where

* its effect is resolvable: |e_c| > 2 σ_e, σ_e = √2 σ_F / √k, σ_F the baseline's seed scatter of
  F (:func:`~.noise.seed_sigma`, with its floors; for n, the scatter of each seed's own n) and k
  the paired seeds;
* θ_c lies in the parameter's range and its plausible range (``Parameter.plausible``);
* |Δu_c| ≤ ``MAX_STEPS`` h_c: beyond that the linear estimate is not trusted.

The Hertz–Mindlin switch has no axis through the linear baseline (its step is one switch-on): it
closes where it is off in the model and one switch-on leaves the gap within the target's tolerance.
A candidate already on in the model whose signature is not along its own axis (Hertz on) is
listed with its effect but does not close.  A probe that takes a p′ feature across the
liquefaction floor (f p′0, :mod:`.noise`: liquefied on one side, not on the other) has no slope
to extrapolate: it is listed as a threshold between the model's value and one step on, which
may close the target, and not as closing it.  Where no candidate closes the target, the physics it
needs is not among the candidates, and the summary says so.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from lammps_triax.discrepancy.mechanisms import get
from lammps_triax.discrepancy.noise import is_effective_pressure, is_liquefied, seed_sigma

MAX_STEPS = 3.0
RESOLVED_Z = 2.0

#: a target's value from the runs of one purpose and seed (NaN where they are missing)
Value = Callable[[str, int], float]


def feature_value(study, test_id: str, feat: str) -> Value:
    def value(purpose: str, seed: int) -> float:
        if not study.table.has(purpose, test_id, seed):
            return float("nan")
        return float(study.table.features(purpose, test_id, seed).get(feat, np.nan))
    return value


def exponent_value(study, tests, exponent: Callable) -> Value:
    """n of E01 over ``tests`` from one seed's runs of each (``exponent``: targets._exponent)."""
    p0s = [t.p0_kPa for t in tests]

    def value(purpose: str, seed: int) -> float:
        return exponent(p0s, [feature_value(study, t.id, "E01_MPa")(purpose, seed) for t in tests])[0]
    return value


def _scatter(study, value: Value, feat: str, p0_kPa: float) -> float:
    """σ_F: the baseline's seed scatter of the target's value (module docstring)."""
    vals = [v for v in (value("base", s) for s in study.options.seeds) if np.isfinite(v)]
    if feat == "n(E01_MPa)":
        return float(np.std(vals, ddof=1)) if len(vals) > 1 else float("nan")
    return seed_sigma(feat, vals, p0_kPa, study.options.liquefied_fraction)


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def _crosses_floor(feat: str, ref: list, probe: list, p0_kPa: float, fraction: float) -> bool:
    """Whether the probe takes a p′ feature across the liquefaction floor (:func:`~.noise.is_liquefied`
    on one side, not on the other, in the seed means)."""
    if not (is_effective_pressure(feat) and ref and probe):
        return False
    return is_liquefied(feat, float(np.mean(ref)), p0_kPa, fraction) != is_liquefied(feat, float(np.mean(probe)), p0_kPa, fraction)


def _candidate(study, name: str, value: Value, sigma_f: float, gap: float, tolerance: float, model,
               target_feature: str = "", p0_kPa: float = float("nan")) -> dict:
    m = get(name)
    p = m.primary
    ref = study._signature_reference(name)
    pairs = [(value(ref, s), value(f"sig-{name}", s)) for s in study.options.signature_seeds]
    pairs = [(r, v) for r, v in pairs if np.isfinite(r) and np.isfinite(v)]
    diffs = [v - r for r, v in pairs]
    out = {"mechanism": name, "parameter": p.name, "symbol": p.symbol, "unit": p.unit, "reference": ref}
    if not diffs:
        return {**out, "effect": None, "closes": False, "reason": "no paired signature runs"}
    h = study.sig_steps[name]
    e = float(np.mean(diffs))
    noise = math.sqrt(2.0 / len(diffs)) * sigma_f if np.isfinite(sigma_f) else float("nan")
    out.update(effect=e, effect_noise=noise, step=h, resolvable=bool(np.isfinite(noise) and abs(e) > RESOLVED_Z * noise))
    if not out["resolvable"]:
        return {**out, "closes": False, "reason": f"no resolvable effect ({_fmt(e)} ± {_fmt(noise)} per probe)"}
    du = gap * h / e
    out["delta_u"] = du
    u0 = m.primary_u(model)
    if _crosses_floor(target_feature, [r for r, _ in pairs], [v for _, v in pairs], p0_kPa,
                      study.options.liquefied_fraction):
        if name == "hertz_mindlin":
            where = "switched on, it crosses the liquefaction threshold"
        else:
            lo, hi = p.from_fit(u0), p.from_fit(u0 + h)
            where = (f"crosses the liquefaction threshold between {p.symbol} {_fmt(lo)} and {_fmt(hi)}: a value in "
                     f"between may close it" + ("" if p.is_plausible(hi) else
                                                f", though its plausible range ends at {p.plausible[1]:g}"))
        return {**out, "closes": False, "threshold": True, "reason": where + " (a threshold, not a slope)"}
    if name == "hertz_mindlin":
        if m.is_on(model):
            return {**out, "closes": False, "reason": "on in the model: its signature is the switch-on, not its p_ref axis"}
        left = gap - e                             # the gap after one switch-on (the probe is one)
        ok = abs(left) <= tolerance
        return {**out, "switch_ons": du, "closes": ok,
                "reason": f"switched on: gap {gap:+.3g} → {left:+.3g}" + ("" if ok else f", beyond ± {tolerance:g}")}
    now = p.from_fit(u0)
    needed = p.from_fit(u0 + du)
    out.update(model_value=now, needed_value=needed, steps=du / h)
    why = []
    if not p.lo <= needed <= p.hi:
        why.append(f"beyond its range [{p.lo:g}, {p.hi:g}]")
    elif not p.is_plausible(needed):
        why.append(f"outside its plausible {p.plausible[0]:g}–{p.plausible[1]:g}")
    if abs(du) > MAX_STEPS * abs(h):
        why.append(f"{abs(du / h):.1f} signature steps away (linear estimate not trusted beyond {MAX_STEPS:g})")
    move = f"{p.symbol} {_fmt(now)} → {_fmt(needed)}{(' ' + p.unit) if p.unit else ''}"
    return {**out, "closes": not why, "reason": move + (": " + "; ".join(why) if why else "")}


def target_needs(study, target: dict, value: Value, p0_kPa: float, model) -> dict:
    """The ``needs`` of one missed target (module docstring): the gap, every candidate with a
    signature, those that close it, and one summary line."""
    gap = float(target["lab"]) - float(target["after"])
    sigma_f = _scatter(study, value, target["feature"], p0_kPa)
    cands = [_candidate(study, n, value, sigma_f, gap, float(target["tolerance"]), model, target["feature"], p0_kPa)
             for n in study.sig_steps]
    closes = [c for c in cands if c["closes"]]
    across = [c for c in cands if c.get("threshold")]
    if closes:
        summary = "would be closed by " + " or ".join(f"{c['mechanism']} ({c['reason']})" for c in closes)
    elif across:
        summary = "no candidate closes it by a linear change; " + "; ".join(f"{c['mechanism']} {c['reason']}" for c in across)
    else:
        near = [c for c in cands if c.get("resolvable")]
        summary = ("no candidate closes it within its plausible range: the physics it needs is not among the "
                   "candidates" + (" (" + "; ".join(f"{c['mechanism']}: {c['reason']}" for c in near) + ")" if near else
                                   "; none has a resolvable effect on it"))
    return {"gap": gap, "scatter": sigma_f, "linearised_at": "baseline (signature probes)",
            "candidates": cands, "closes": [c["mechanism"] for c in closes], "summary": summary}
