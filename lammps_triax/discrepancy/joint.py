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

**The path** (:func:`calibrate_path`): re-rank the residual.  The ranking's winner is
calibrated and held out first, once the curves confirm it (:func:`first_set`: the ranking is
linear, and a winner that at no value it is tried at fits the calibration tests better than the
baseline is not confirmed; the ranking's runner-up, where significant, is calibrated in its
place).  Then the *residual* discrepancy of that calibrated model,

    d′_i = (measured_i − seed mean of the calibrated model's runs_i) / σ_d,i(n′),

(calibration tests: the best evaluation's runs, n′ calibration seeds; held-out tests: its
held-out runs, all seeds; σ_d with the runs' own seed count) is fitted by the baseline's
signatures with the set's own mechanisms kept in (:func:`~.selection.forward_select` from the
set), and the candidate the extended BIC adds is added: so a residual that the set's own
signatures explain (a calibration the linear estimate could not reach) adds nothing, while one
that needs a new signature adds it.  The larger set is calibrated jointly, starting from the
previous set's fitted values, and kept only if its calibration error beats the previous set's
by twice the noise of that difference (:func:`objective_noise`: never worse than the start,
applied to each step, and not better by chance); then held out; and so on, up to
``max_mechanisms``.  Every set on the path is calibrated and held out; the other combinations
each residual step tried are reported with their χ² and EBIC only: calibrating every tried
combination costs a full calibration (``maxiter`` batches of runs) each, M − j of them at step j,
for sets the criterion already rejected.  The selection of :meth:`~.study.Study.rank` (from the
baseline's discrepancy, linearised at the baseline) is reported beside it as the preview.
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from typing import Optional

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.curves import rank_feature_names
from lammps_triax.discrepancy.gain import HeldOutTest, held_out_gain
from lammps_triax.discrepancy.gp_calibration import ON_BOUND, calibrate as gp_calibrate
from lammps_triax.discrepancy.mechanisms import Parameter, apply_all, get
from lammps_triax.discrepancy.selection import forward_select
from lammps_triax.model.specs import RunSpec
from lammps_triax.model.validation import SpecError

NOT_ON_PATH = "not calibrated: not on the forward path"
REJECTED = "calibrated, not kept: its calibration error did not beat the previous set's by twice its noise"
NOT_CONFIRMED = ("calibrated, not kept: no value tried fitted the calibration tests better than the baseline (the "
                 "ranking's linear estimate not confirmed by the curves)")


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


def calibrate(study, names: Sequence[str], delta_u: Optional[Mapping[str, float]] = None, prefix: str = "cal",
              start_values: Optional[Mapping[str, float]] = None) -> dict:
    """Fit the set ``names`` jointly (module docstring).  ``delta_u``: the linear estimate of each
    mechanism's primary parameter (default: the ranking's); ``prefix``: the run purposes of the
    evaluations (``prefix0``, ``prefix1``, ...); ``start_values``: parameters that start at these
    values instead (those of the mechanisms a previous step already fitted)."""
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
        st.update({k: v for k, v in (start_values or {}).items() if k in st})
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
    rematched = None
    if study.changes_packing(names):     # prepared at the lab's RD of the extended model's own limits (its start values)
        cal = study.rematched(spec_of(study, names, {k: start[k] for k in (p.name for p in params)}), cal)
        rematched = {t.id: t.mu_prep for t in cal}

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
        "calibration_tests": [t.id for t in cal], "seeds": list(o.calibration_seeds), "evaluations": evals,
        "rematched_mu_prep": rematched}
    res["spec_material"] = dataclasses.asdict(calibrated_spec(study, res).material)
    study._timed("calibrate", t0)
    return res


def parameter_of(names: Sequence[str], pname: str) -> Parameter:
    """The fitted parameter ``pname`` of one of the mechanisms ``names``."""
    return next(p for _, p in _params(names) if p.name == pname)


# ============================================================================ the path
def held_out_error(study, purpose: str) -> tuple[float, float]:
    """Mean curve error of the runs ``purpose`` over the held-out tests, and its se
    (√(Σ_t se_t²) / n, se_t the jackknife se of test t's seed-mean error)."""
    held = [t for t in study.tests if t.role == "held-out"]
    errs = [study.error(purpose, t) for t in held]
    return (float(np.mean([e for e, _ in errs])),
            math.sqrt(float(np.nansum([s ** 2 for _, s in errs]))) / len(errs))


def hold_out(study, entry: dict, purpose: str) -> None:
    """The held-out runs of a calibrated set (``purpose``), its held-out error and gain
    (:func:`~.gain.held_out_gain`, as the headline's)."""
    held = [t for t in study.tests if t.role == "held-out"]
    spec = calibrated_spec(study, entry["calibration"])
    if not entry["calibration"].get("kept_baseline") and study.changes_packing(entry["mechanisms"]):
        held = study.rematched(spec, held)          # at the fitted values (Options.rematch)
        entry["rematched_mu_prep"] = {t.id: t.mu_prep for t in held}
    study.simulate([r for r in study.requests(spec, purpose, held, study.options.seeds)
                    if not study.table.has(purpose, r.test.id, r.seed)])
    entry["held_out_purpose"] = purpose
    entry["held_out_error"], entry["held_out_error_se"] = held_out_error(study, purpose)
    g = held_out_gain([HeldOutTest(t.id, study.seed_mean_error("base", t), study.seed_mean_error(purpose, t))
                       for t in held]).summary()
    entry["held_out_gain"] = {k: g[k] for k in ("mean", "lower95", "upper95")}


def model_runs(study, t, entry: Optional[dict] = None) -> tuple[str, tuple]:
    """(purpose, seeds) of the runs of test t with the model of path entry ``entry`` (default the
    last kept set): the calibration's best evaluation on calibration tests, the held-out runs on the
    others, the baseline where there is no set or its calibration kept the baseline."""
    o = study.options
    entry = entry if entry is not None else (study.path[-1] if study.path else None)
    if entry is None or entry["calibration"].get("kept_baseline"):
        return "base", tuple(o.seeds)
    if t.role == "calibration":
        return entry["calibration"]["best_tag"], tuple(o.calibration_seeds)
    return entry["held_out_purpose"], tuple(o.seeds)


def residual_vector(study, entry: dict) -> pd.Series:
    """d′ of a calibrated set over the ranking's features (module docstring)."""
    vals = {}
    for t in study.tests:
        purpose, seeds = model_runs(study, t, entry)
        ok = study.table.seeds(purpose, t.id, seeds)
        for name in rank_feature_names(t.kind, t.eps_end):
            sim = [study.table.features(purpose, t.id, s).get(name, np.nan) for s in ok]
            meas = study.lab_feat[t.id].get(name, np.nan)
            vals[f"{t.id}:{name}"] = ((meas - float(np.mean(sim))) / study.sigma_d(t, name, len(ok))
                                      if ok else float("nan"))
    return pd.Series(vals, dtype=float).reindex(study.d.index)


def residual_selection(study, entry: dict):
    """One forward step on the residual of a calibrated set, its mechanisms kept in
    (:func:`~.selection.forward_select`), or None where no candidate is left."""
    names = tuple(entry["mechanisms"])
    sigs = study.ranked_signatures
    if not set(sigs) - set(names) or not set(names) <= set(sigs):
        return None
    return forward_select(residual_vector(study, entry), sigs, cov=study.rank_cov, start=names,
                          max_mechanisms=len(names) + 1, switched=study.switched(sigs))


def objective_noise(study, a: dict, b: dict) -> float:
    """The noise of the difference of two calibrations' objectives f (mean curve error over the
    calibration tests at each one's best point): √(se_a² + se_b²), se = √(Σ_t se_t²) / n_t with
    se_t the jackknife se over the calibration seeds of test t's seed-mean error.  A larger set
    must beat the smaller one's f by twice this: the best of many noisy evaluations is lower than
    its point's true error, more so the more points a search tries, so a bare "lower" would keep
    any mechanism whose calibration merely drew a lucky specimen."""
    o = study.options
    cal = [t for t in study.tests if t.role == "calibration"]

    def se(c: dict) -> float:
        tag = "base" if c.get("kept_baseline") else c["best_tag"]
        return math.sqrt(float(np.nansum([study.error(tag, t, o.calibration_seeds)[1] ** 2 for t in cal]))) / len(cal)
    return math.hypot(se(a), se(b))


def first_set(study) -> tuple[tuple[str, ...], dict]:
    """The first set and its calibration: the ranking's winner (run purposes ``cal<i>``), unless
    its calibration keeps the baseline (no value tried beats it: the linear ranking named a
    mechanism that the curves do not confirm, e.g. an adhesion whose linear signature mimics a
    stiffness change) and the ranking's runner-up is significant on its own: then the runner-up
    is calibrated (``alt-cal<i>``) and, if it beats the baseline, is the first set, the winner
    going to ``study.rejected``; if it does not either, it goes there and the winner's calibration
    (the baseline) stands.  One alternative only: each costs a full calibration."""
    r = study.ranking
    names = (r.winner,)
    cal = calibrate(study, names, None, "cal")
    fit = next((f for f in r.fits if f.name == r.runner_up), None)
    if not cal.get("kept_baseline") or fit is None or not fit.significant:
        return names, cal
    alt = calibrate(study, (r.runner_up,), None, "alt-cal")
    if alt.get("kept_baseline"):
        study.rejected.append({"mechanisms": [r.runner_up], "calibration": alt, "reason": NOT_CONFIRMED})
        study.log(f"  {r.winner} not confirmed by its calibration, nor the runner-up {r.runner_up}: the baseline stands")
        return names, cal
    study.rejected.append({"mechanisms": list(names), "calibration": cal, "reason": NOT_CONFIRMED})
    study.log(f"  {r.winner} not confirmed by its calibration (no value beat the baseline): the runner-up "
              f"{r.runner_up} takes its place")
    return (r.runner_up,), alt


def calibrate_path(study, max_mechanisms: Optional[int] = None) -> list[dict]:
    """The path of re-ranked residuals (module docstring): {winner} calibrated (purposes ``cal0``...)
    and held out (``after``), then each set the residual asks for (``joint{j}-cal0``...,
    ``joint{j}-after``).  ``study.path``: one entry per kept set {mechanisms, calibration,
    held_out_purpose, held_out_error, held_out_error_se, held_out_gain, residual}, up to
    ``max_mechanisms`` (default ``Options.max_mechanisms``); a set whose
    calibration did not beat the previous one is kept in ``study.rejected``; the last kept set
    is ``study.calibration``, the model."""
    max_mechanisms = max_mechanisms or study.options.max_mechanisms
    du: Optional[dict] = None
    start_values: Optional[dict] = None
    study.path, study.rejected = [], []
    names, cal = first_set(study)
    while True:
        j = len(study.path)
        if j:
            cal = calibrate(study, names, du, f"joint{j}-cal", start_values)
        prev = study.path[-1]["calibration"] if j else None
        if prev is not None and not cal["objective_after"] < prev["objective_after"] - 2 * objective_noise(study, prev, cal):
            study.rejected.append({"mechanisms": list(names), "calibration": cal, "reason": REJECTED,
                                   "noise": objective_noise(study, prev, cal)})
            study.log(f"  {' + '.join(names)}: {REJECTED}")
            break
        entry = {"mechanisms": list(names), "calibration": cal, "residual": None}
        hold_out(study, entry, "after" if j == 0 else f"joint{j}-after")
        study.path.append(entry)
        if len(names) >= max_mechanisms:
            break
        sel = residual_selection(study, entry)
        step = sel.steps[0] if sel is not None and sel.steps else None
        if sel is not None:
            entry["residual"] = {"chi2": sel.chi2_total, "n_features": sel.n_features,
                                 "chi2_set": sel.start.chi2 if sel.start else None,
                                 "added": step.added if step else None,
                                 "delta_bic": step.delta_bic if step else None,
                                 "not_separable": list(step.not_separable) if step else [],
                                 "tried": [{"mechanisms": list(c.mechanisms), "k": c.k, "chi2": c.chi2, "ebic": c.bic}
                                           for c in (step.tried if step else ())]}
        if step is None or step.added is None:
            break
        combo = next(c for c in step.tried if c.mechanisms[-1] == step.added)
        du = {step.added: float(combo.delta_theta[step.added][0])}
        # the kept mechanisms start where the residual's fit moves them from their fitted values
        # (the new one takes over part of what they absorbed alone)
        start_values = dict(cal["fitted"])
        for n in names:
            prim = get(n).primary
            if prim.name in start_values and n in combo.delta_theta:
                step_n = abs(study.sig_steps.get(n, 1.0))
                shift = float(np.clip(combo.delta_theta[n][0], -4 * step_n, 4 * step_n))
                start_values[prim.name] = prim.clip(prim.from_fit(prim.to_fit(start_values[prim.name]) + shift))
        names = names + (step.added,)
        study.log(f"  residual of {' + '.join(entry['mechanisms'])}: + {step.added} (ΔBIC {step.delta_bic:+.1f})")
    study.calibration = study.path[-1]["calibration"]
    return study.path


def combinations(study) -> list[dict]:
    """Every set calibrated (the path, then the rejected ones) and every other combination the
    residual steps tried: mechanisms, k, the residual χ² and EBIC of the step that tried it (the
    winner alone: the ranking's fit), and for the calibrated ones the fitted values, the
    calibration error (f after), the held-out error [mean, se] and gain {mean, lower95, upper95};
    the others null with the reason (module docstring)."""
    if not study.path:
        return []
    final = tuple(study.path[-1]["mechanisms"])
    fit_of: dict = {}
    r = study.ranking
    for w in dict.fromkeys((study.path[0]["mechanisms"][0], *(x["mechanisms"][0] for x in study.rejected
                                                              if x["reason"] == NOT_CONFIRMED))):
        f = next((x for x in r.fits if x.name == w), None) if r is not None else None   # the ranking's fit
        if f is not None:
            fit_of[(w,)] = (1, f.chi2_residual, None)
    for e in study.path:
        for c in (e.get("residual") or {}).get("tried", []):
            fit_of.setdefault(tuple(c["mechanisms"]), (c["k"], c["chi2"], c["ebic"]))
    rows = []

    def row(mechs, cal=None, e=None, reason=None):
        k, chi2, ebic = fit_of.get(tuple(mechs), (len(mechs), None, None))
        rows.append({"mechanisms": list(mechs), "k": k, "chi2": chi2, "ebic": ebic,
                     "selected": tuple(mechs) == final, "on_forward_path": e is not None,
                     "fitted": cal["fitted"] if cal else None,
                     "calibration_error": cal["objective_after"] if cal else None,
                     "held_out_error": [e["held_out_error"], e["held_out_error_se"]] if e else None,
                     "held_out_gain": e["held_out_gain"] if e else None, "reason": reason})
    for e in study.path:
        row(e["mechanisms"], e["calibration"], e)
    for x in study.rejected:
        row(x["mechanisms"], x["calibration"], reason=x["reason"])
    done = {tuple(x["mechanisms"]) for x in rows}
    for m in fit_of:
        if m not in done:
            row(m, reason=NOT_ON_PATH)
    return rows


def not_separable(study) -> dict[str, list[str]]:
    """Per mechanism of the model, the candidates it could not be told from: the residual step
    that added it (its not_separable group, it excluded); the winner: the ranking's runner-up
    where the ranking was ambiguous."""
    out = {m: [] for m in (study.path[-1]["mechanisms"] if study.path else ())}
    r = study.ranking
    if r is not None and r.winner in out and r.ambiguous and r.runner_up:
        out[r.winner] = [r.runner_up]
    for e in study.path:
        res = e.get("residual") or {}
        if res.get("added") in out and len(res.get("not_separable", [])) > 1:
            out[res["added"]] = [m for m in res["not_separable"] if m != res["added"]]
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
