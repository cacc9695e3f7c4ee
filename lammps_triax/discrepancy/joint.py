"""Calibration of a set of mechanisms, and of every set on the forward selection's path.

**Joint calibration** (:func:`calibrate`).  The mechanisms A = (m1, m2, ...) are switched on in
sequence (:func:`~.mechanisms.apply_all`) and their fitted parameters stacked into one vector
u = (u_m1 | u_m2 | ...) (fit coordinates), fitted on the calibration tests T_c by

    û = argmin_u f(u),   f(u) = (1/|T_c|) Σ_{t ∈ T_c} e_t(u),

e_t the curve error of the seed-mean curve (:func:`~.curves.model_error`, calibration seeds).
The start is each mechanism's ``start()`` moved by the linear estimate Δθ_m of the combination
(the ranking's for a single mechanism, the selection's :class:`~.selection.Combination` for a
set), clipped to ±4 signature steps; the bounds are each parameter's start ± halfwidth (a tuned
parameter's baseline kept inside), within its range.  One parameter: bounded Brent
(``minimize_scalar``, ``maxiter`` evaluations); more: Nelder–Mead (``maxiter`` evaluations per
parameter, since the simplex alone takes k + 1); ``gp``: the surrogate of :mod:`.gp_calibration`
on the stacked vector.  Never worse than the start: when no evaluation beats the baseline's f,
the baseline is kept.  Every parameter outside its plausible range is flagged.  For one
mechanism this is the calibration the study always did (same tags, bounds and evaluations).

**The forward path** (:func:`calibrate_path`).  The selection adds mechanisms one at a time;
each nested set {m1}, {m1, m2}, ... on that path is calibrated and measured on the held-out
tests, the last (the selected set) being the study's model.  The other combinations the
selection tried are reported with their χ² and EBIC only: calibrating every tried combination
costs a full calibration (``maxiter`` batches of runs) each, M − j of them at step j, for sets
the criterion already rejected.
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from typing import Optional

import numpy as np

from lammps_triax.discrepancy.gain import HeldOutTest, held_out_gain
from lammps_triax.discrepancy.gp_calibration import ON_BOUND, calibrate as gp_calibrate
from lammps_triax.discrepancy.mechanisms import Parameter, apply_all, get
from lammps_triax.model.specs import RunSpec
from lammps_triax.model.validation import SpecError

NOT_ON_PATH = "not calibrated: not on the forward path"


def _params(names: Sequence[str]) -> list[tuple[str, Parameter]]:
    """(mechanism, parameter) of every fitted parameter of the set, in order; names unique."""
    out = [(n, p) for n in names for p in get(n).fitted]
    seen = [p.name for _, p in out]
    if len(set(seen)) != len(seen):
        raise SpecError(f"mechanisms {', '.join(names)} share a parameter name ({seen}): cannot fit them jointly")
    return out


def values_by_mechanism(names: Sequence[str], values: Mapping[str, float]) -> list[tuple[str, dict]]:
    """The flat {parameter: value} of a set split per mechanism, for :func:`~.mechanisms.apply_all`."""
    return [(n, {p.name: values[p.name] for p in get(n).fitted if p.name in values}) for n in names]


def spec_of(study, names: Sequence[str], values: Mapping[str, float]) -> RunSpec:
    return apply_all(study.base, values_by_mechanism(names, values), study.ctx)


def calibrated_spec(study, cal: dict) -> RunSpec:
    """The model of a calibration: its mechanisms at the fitted values, or the baseline where the
    calibration found nothing better."""
    return study.base if cal.get("kept_baseline") else spec_of(study, cal["mechanisms"], cal["fitted"])


def calibrate(study, names: Sequence[str], delta_u: Optional[Mapping[str, float]] = None, prefix: str = "cal") -> dict:
    """Fit the set ``names`` jointly (module docstring).  ``delta_u``: the linear estimate of each
    mechanism's primary parameter (default: the ranking's); ``prefix``: the run purposes of the
    evaluations (``prefix0``, ``prefix1``, ...)."""
    from scipy import optimize
    t0 = time.perf_counter()
    o = study.options
    names = tuple(names)
    if not names:
        raise SpecError("no mechanism to calibrate")
    cal = [t for t in study.tests if t.role == "calibration"]
    rk = study.ranking
    pairs = _params(names)
    params = [p for _, p in pairs]
    start: dict[str, float] = {}
    lo_hi = []
    for n in names:
        mech = get(n)
        if delta_u is not None:
            du = float(delta_u.get(n, 0.0))
        else:
            du = float(rk.delta_theta[n][0]) if rk and n in rk.delta_theta else 0.0
        step = abs(study.sig_steps.get(n, 1.0))
        du = float(np.clip(du, -4 * step, 4 * step))
        st = mech.start(study.base, du, study.ctx)
        start.update(st)
        base_vals = mech.values(study.base)
        for p in mech.fitted:
            c = p.to_fit(st[p.name])
            a, b = c - p.halfwidth, c + p.halfwidth
            if p.off is None and not (mech.switch is not None and not mech.is_on(study.base)):
                u0 = p.to_fit(base_vals[p.name])        # a tuned parameter: the baseline stays inside
                a, b = min(a, u0), max(b, u0)
            blo, bhi = p.fit_bounds()
            lo_hi.append((max(a, blo), min(b, bhi)))
    evals: list[dict] = []

    def batch(points) -> list[float]:
        """Evaluate several points at once (their runs in one batch of the executor)."""
        todo = []
        for u in points:
            u = np.atleast_1d(u)
            vals = {p.name: p.clip(p.from_fit(float(x))) for p, x in zip(params, u)}
            tag = f"{prefix}{len(evals) + len(todo)}"
            todo.append((vals, tag, spec_of(study, names, vals)))
        study.simulate([r for vals, tag, spec in todo for r in study.requests(spec, tag, cal, o.calibration_seeds)])
        out = []
        for vals, tag, _ in todo:
            per = {t.id: study.error(tag, t, o.calibration_seeds)[0] for t in cal}
            obj = float(np.mean(list(per.values())))
            obj = obj if np.isfinite(obj) else float("inf")
            evals.append({"index": len(evals), "values": vals, "objective": obj, "tag": tag, "per_test": per})
            study.log(f"  calibration {len(evals)}: {', '.join(f'{k} = {v:.4g}' for k, v in vals.items())} "
                      f"-> error {obj:.4f}")
            out.append(obj)
        return out

    def objective(u) -> float:
        return batch([u])[0]

    x0 = [min(max(p.to_fit(start[p.name]), a), b) for p, (a, b) in zip(params, lo_hi)]
    surrogate = None
    if o.calibration == "gp":
        surrogate = gp_calibrate(batch, lo_hi, x0, budget=o.calibration_budget or None)
        method = f"gp_calibration.calibrate ({surrogate.method}, {surrogate.n_evaluations} evaluations)"
    elif len(params) == 1:
        (a, b), = lo_hi
        optimize.minimize_scalar(objective, bounds=(a, b), method="bounded",
                                 options={"xatol": 0.05 * params[0].halfwidth, "maxiter": o.maxiter})
        method = "scipy.optimize.minimize_scalar(method='bounded')"
    else:
        optimize.minimize(objective, x0, method="Nelder-Mead", bounds=lo_hi,
                          options={"maxfev": o.maxiter * len(params), "xatol": 0.02, "fatol": 1e-3})
        method = "scipy.optimize.minimize(method='Nelder-Mead')"
    best = min(evals, key=lambda e: e["objective"])
    if surrogate is not None:       # the surrogate's noise-aware choice among the evaluated points
        best = next(e for e in evals if np.allclose([p.to_fit(e["values"][p.name]) for p in params], surrogate.x))
    base_err = {t.id: study.error("base", t, o.calibration_seeds)[0] for t in cal}
    before = float(np.mean(list(base_err.values())))
    # never worse than the start on its own objective: then the baseline stands (and the
    # held-out step measures the baseline, gain 0)
    kept_baseline = not best["objective"] <= before
    res = {
        "mechanism": names[0] if len(names) == 1 else " + ".join(names), "mechanisms": list(names),
        "method": method, "parameters": [p.name for p in params],
        "bounds_fit_coordinates": lo_hi, "start": start, "fitted": best["values"], "best_tag": best["tag"],
        "objective_before": before, "objective_after": before if kept_baseline else best["objective"],
        "kept_baseline": kept_baseline,
        "outside_plausible": {p.name: {"value": best["values"][p.name], "plausible": list(p.plausible),
                                       "source": p.source}
                              for p in params if not p.is_plausible(best["values"][p.name])},
        "surrogate": None if surrogate is None else {
            "predicted": surrogate.predicted, "noise_sd": surrogate.noise_sd,
            "interval": {p.name: [p.from_fit(a), p.from_fit(b)] for p, (a, b) in zip(params, surrogate.interval)},
            "on_bound": {p.name: ob for p, ob in zip(params, surrogate.on_bound)},
            "fell_back_to_start": surrogate.fell_back_to_start, "notes": surrogate.notes},
        "calibration_tests": [t.id for t in cal], "seeds": list(o.calibration_seeds), "evaluations": evals}
    res["spec_material"] = dataclasses.asdict(calibrated_spec(study, res).material)
    study._timed("calibrate", t0)
    return res


def parameter_of(names: Sequence[str], pname: str) -> Parameter:
    """The fitted parameter ``pname`` of one of the mechanisms ``names``."""
    return next(p for _, p in _params(names) if p.name == pname)


# ============================================================================ the forward path
def forward_path(study) -> list[tuple[tuple[str, ...], Optional[Mapping[str, float]]]]:
    """The nested sets of the forward selection, with each one's linear estimates Δu per
    mechanism (None for the first: the ranking's, as a single calibration always used)."""
    w = study.ranking.winner
    path: list = [((w,), None)]
    sel = study.selection
    if sel is None:
        return path
    for s in sel.steps:
        if s.added is None:
            break
        combo = next(c for c in s.tried if c.mechanisms[-1] == s.added)
        path.append((combo.mechanisms, {m: float(v[0]) for m, v in combo.delta_theta.items()}))
    return path


def calibrate_path(study) -> list[dict]:
    """Calibrate every set on the forward path ({winner} first, with the purposes ``cal0``...,
    then ``joint1-cal0``...); the last, the selected set, becomes ``study.calibration``.
    ``study.path``: one entry per set, {mechanisms, calibration, and after :func:`hold_out_path`
    held_out_purpose, held_out_error, held_out_error_se}."""
    study.path = [{"mechanisms": list(names), "calibration": calibrate(study, names, du, "cal" if j == 0 else f"joint{j}-cal")}
                  for j, (names, du) in enumerate(forward_path(study))]
    study.calibration = study.path[-1]["calibration"]
    return study.path


def held_out_error(study, purpose: str) -> tuple[float, float]:
    """Mean curve error of the runs ``purpose`` over the held-out tests, and its se
    (√(Σ_t se_t²) / n, se_t the jackknife se of test t's seed-mean error)."""
    held = [t for t in study.tests if t.role == "held-out"]
    errs = [study.error(purpose, t) for t in held]
    return (float(np.mean([e for e, _ in errs])),
            math.sqrt(float(np.nansum([s ** 2 for _, s in errs]))) / len(errs))


def hold_out_path(study) -> None:
    """Held-out runs of every calibrated set on the path but the last (whose runs are the study's
    ``after`` of :meth:`~.study.Study.held_out`, not run twice), and each set's held-out error and
    gain (:func:`~.gain.held_out_gain`, as the headline's)."""
    held = [t for t in study.tests if t.role == "held-out"]
    last = len(study.path) - 1
    for j, entry in enumerate(study.path):
        purpose = "after" if j == last else f"joint{j}-after"
        if j != last:
            study.simulate(study.requests(calibrated_spec(study, entry["calibration"]), purpose, held, study.options.seeds))
        entry["held_out_purpose"] = purpose
        entry["held_out_error"], entry["held_out_error_se"] = held_out_error(study, purpose)
        # the headline's gain (gain.py, weighted, bootstrap interval) for every set alike
        g = held_out_gain([HeldOutTest(t.id, study.seed_mean_error("base", t), study.seed_mean_error(purpose, t))
                           for t in held]).summary()
        entry["held_out_gain"] = {k: g[k] for k in ("mean", "lower95", "upper95")}


def combinations(study) -> list[dict]:
    """Every combination the selection tried, the winner alone first: mechanisms, k, χ², EBIC,
    and for those on the forward path the fitted values, the calibration error (f after), the
    held-out error [mean, se] and gain {mean, lower95, upper95}; the others null with the reason (module docstring)."""
    sel = study.selection
    if sel is None:
        return []
    on_path = {tuple(e["mechanisms"]): e for e in study.path}
    rows, seen = [], set()
    for c in (sel.start, *sel.tried):
        if c is None or c.mechanisms in seen:
            continue
        seen.add(c.mechanisms)
        e = on_path.get(c.mechanisms)
        cal = e["calibration"] if e else None
        rows.append({"mechanisms": list(c.mechanisms), "k": c.k, "chi2": c.chi2, "ebic": c.bic,
                     "selected": c.mechanisms == sel.final.mechanisms, "on_forward_path": e is not None,
                     "fitted": cal["fitted"] if cal else None,
                     "calibration_error": cal["objective_after"] if cal else None,
                     "held_out_error": [e.get("held_out_error"), e.get("held_out_error_se")] if e else None,
                     "held_out_gain": e.get("held_out_gain") if e else None,
                     "reason": None if e else NOT_ON_PATH})
    return rows


def not_separable(study) -> dict[str, list[str]]:
    """Per selected mechanism, the candidates it could not be told from: the selection step that
    added it (its not_separable group, it excluded); the winner: the ranking's runner-up where
    the ranking was ambiguous."""
    out = {m: [] for m in (study.selection.selected if study.selection else ())}
    r = study.ranking
    if r is not None and r.winner in out and r.ambiguous and r.runner_up:
        out[r.winner] = [r.runner_up]
    for s in (study.selection.steps if study.selection else ()):
        if s.added is not None and len(s.not_separable) > 1:
            out[s.added] = [m for m in s.not_separable if m != s.added]
    return out


def mechanisms_summary(study) -> list[dict]:
    """The final model's mechanisms in the order added: per parameter the value, the surrogate's
    interval (null without it), whether it lies on (within ON_BOUND = 2 % of the width of) its
    calibration bound, its
    plausible range and whether it is outside; and the candidates it is not separable from."""
    cal = study.calibration
    if cal is None:
        return []
    sur = cal.get("surrogate") or {}
    bounds = dict(zip(cal["parameters"], cal["bounds_fit_coordinates"]))
    seps = not_separable(study)
    out = []
    for n in cal["mechanisms"]:
        ps = {}
        for p in get(n).fitted:
            v = cal["fitted"][p.name]
            a, b = bounds[p.name]
            u = p.to_fit(v)
            near = u - a < ON_BOUND * (b - a) or b - u < ON_BOUND * (b - a)
            ps[p.name] = {"value": v, "interval": (sur.get("interval") or {}).get(p.name),
                          "on_bound": bool((sur.get("on_bound") or {}).get(p.name, near)),
                          "plausible": list(p.plausible) if p.plausible else None,
                          "outside_plausible": not p.is_plausible(v)}
        out.append({"name": n, "parameters": ps, "kept_baseline": cal["kept_baseline"],
                    "not_separable_from": seps.get(n, [])})
    return out
