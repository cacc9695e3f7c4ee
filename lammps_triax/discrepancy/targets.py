"""The targets a diagnosis is held to, each before (the baseline) and after (the model), against
the lab: ``diagnosis.json`` ``targets``, a list of {name, feature, tests, lab, before, before_se,
after, after_se, tolerance, met}.

* **held-out gain**: the weighted held-out curve-error reduction (:mod:`.gain`) at least
  ``MIN_GAIN`` with its lower 95 % bound above 0;
* **peak friction angle** of each target test within ``PHI_TOL_DEG``;
* **friction angle at the end of drained shear** (φ over its last 2 %, ``phi_cs_deg``) of each
  target test sheared to at least ``END_STRAIN``, within ``PHI_TOL_DEG``;

  the target tests are ``Options.target_tests`` (drained), by default the drained calibration
  tests.  A study that calibrates on other tests than those its targets name (the KFS study:
  targets on TMD8/13/23 at 200 kPa, calibration at three pressures) holds them out;
* **stiffness exponent n of E01** in each density group (the lab's ``density_group``; groups of
  at least three drained tests at two or more pressures): n of E01 = E_ref (p′0/100 kPa)^n
  fitted over the group's tests (:func:`~.features.stiffness_exponent`; simulations: the seed
  mean of each test), within ``N_TOL``;
* **p′_min** of each undrained test whose lab specimen liquefies (lab p′_min below half its p′0),
  within ``P_MIN_TOL_KPA``.

The model's runs of a test are those the diagnosis ends with (:func:`.joint.model_runs`): its best
calibration evaluation on the calibration tests, its held-out runs on the others; the baseline's
where nothing was calibrated.  Standard errors are over seeds (sd/√n; for n, the fit's).

A missed target whose lab and model values are known carries ``needs`` (:mod:`.needs`): what each
candidate's signature runs say it would take to close the gap, and which candidates would.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from lammps_triax.discrepancy.features import stiffness_exponent
from lammps_triax.discrepancy.joint import model_runs
from lammps_triax.discrepancy.needs import exponent_value, feature_value, target_needs

MIN_GAIN = 0.30
PHI_TOL_DEG = 2.0
END_STRAIN = 0.2
N_TOL = 0.15
P_MIN_TOL_KPA = 25.0


def _values(study, purpose: str, t, seeds, feat: str) -> list[float]:
    ok = study.table.seeds(purpose, t.id, seeds)
    vals = [study.table.features(purpose, t.id, s).get(feat, np.nan) for s in ok]
    return [float(v) for v in vals if np.isfinite(v)]


def _mean_se(vals: list[float]) -> tuple[float, float]:
    if not vals:
        return float("nan"), float("nan")
    return float(np.mean(vals)), (float(np.std(vals, ddof=1) / math.sqrt(len(vals))) if len(vals) > 1 else float("nan"))


def _feature_target(study, name: str, feat: str, t, tol: float) -> dict:
    lab = float(study.lab_feat[t.id].get(feat, np.nan))
    b, bse = _mean_se(_values(study, "base", t, study.options.seeds, feat))
    purpose, seeds = model_runs(study, t)
    a, ase = _mean_se(_values(study, purpose, t, seeds, feat))
    return {"name": name, "feature": feat, "tests": [t.id], "lab": lab, "before": b, "before_se": bse,
            "after": a, "after_se": ase, "tolerance": tol,
            "met": bool(np.isfinite(a) and np.isfinite(lab) and abs(a - lab) <= tol)}


def _group(t) -> Optional[str]:
    g = (t.lab.meta or {}).get("density_group") if t.lab is not None else None
    if not isinstance(g, str) or g.split()[0] not in ("loose", "medium", "dense"):
        return None
    return g.split()[0]


def _exponent(p0s, Es) -> tuple[float, float]:
    ok = [(p, e) for p, e in zip(p0s, Es) if np.isfinite(e) and e > 0]
    if len(ok) < 3 or len({round(p, -1) for p, _ in ok}) < 2:
        return float("nan"), float("nan")
    f = stiffness_exponent([p for p, _ in ok], [e for _, e in ok])
    return float(f.n), float(f.n_se)


def group_exponent(study, purpose: str, tests, seeds=None) -> tuple[float, float]:
    """(n, se) of E01 ∝ p′0^n over ``tests`` from each test's seed-mean E01 of its runs ``purpose``."""
    seeds = seeds or study.options.seeds
    return _exponent([t.p0_kPa for t in tests],
                     [_mean_se(_values(study, purpose, t, seeds, "E01_MPa"))[0] for t in tests])


def _exponent_target(study, group: str, tests) -> dict:
    p0s = [t.p0_kPa for t in tests]
    lab_n, lab_se = _exponent(p0s, [study.lab_feat[t.id].get("E01_MPa", np.nan) for t in tests])
    b_n, b_se = group_exponent(study, "base", tests)
    def after(t) -> float:
        purpose, seeds = model_runs(study, t)
        return _mean_se(_values(study, purpose, t, seeds, "E01_MPa"))[0]
    a_n, a_se = _exponent(p0s, [after(t) for t in tests])
    return {"name": f"stiffness exponent n of E01, {group} group", "feature": "n(E01_MPa)",
            "tests": [t.id for t in tests], "lab": lab_n, "lab_se": lab_se, "before": b_n, "before_se": b_se,
            "after": a_n, "after_se": a_se, "tolerance": N_TOL,
            "met": bool(np.isfinite(a_n) and np.isfinite(lab_n) and abs(a_n - lab_n) <= N_TOL)}


def study_targets(study) -> list[dict]:
    """The targets of the module docstring for the tests ``study`` has (a target whose tests it
    lacks is not listed)."""
    out = []
    g = study.gain["gain"] if study.gain else None
    if g is not None:
        out.append({"name": "held-out curve-error reduction", "feature": "gain", "tests": study.gain["held_out_tests"],
                    "lab": None, "before": 0.0, "before_se": 0.0, "after": g["mean"], "after_se": g.get("se"),
                    "lower95": g["lower95"], "tolerance": f">= {MIN_GAIN:g}, lower95 > 0",
                    "met": bool(g["mean"] >= MIN_GAIN and g["lower95"] > 0)})
    elif study.ranking is not None:
        out.append({"name": "held-out curve-error reduction", "feature": "gain", "tests": [], "lab": None,
                    "before": 0.0, "before_se": 0.0, "after": None, "after_se": None,
                    "tolerance": f">= {MIN_GAIN:g}, lower95 > 0", "met": False,
                    "note": "no mechanism named: nothing calibrated, nothing held out"})
    ids = study.options.target_tests
    targeted = [t for t in study.tests if t.kind == "drained" and (t.id in ids if ids is not None else t.role == "calibration")]
    valued = []       # (target, its value from one purpose's seed, the p′0 its noise floor is taken at)
    for t in targeted:
        valued.append((_feature_target(study, f"peak friction angle {t.id}", "phi_peak_deg", t, PHI_TOL_DEG),
                       feature_value(study, t.id, "phi_peak_deg"), t.p0_kPa))
    for t in targeted:
        if t.eps_end >= END_STRAIN:
            valued.append((_feature_target(study, f"friction angle at the end of drained shear {t.id} "
                                                  f"({100 * t.eps_end:.0f} %)", "phi_cs_deg", t, PHI_TOL_DEG),
                           feature_value(study, t.id, "phi_cs_deg"), t.p0_kPa))
    groups: dict[str, list] = {}
    for t in study.tests:
        if t.kind == "drained" and _group(t):
            groups.setdefault(_group(t), []).append(t)
    for name in ("loose", "medium", "dense"):
        ts = groups.get(name, [])
        if len(ts) >= 3 and len({round(t.p0_kPa, -1) for t in ts}) >= 2:
            valued.append((_exponent_target(study, name, ts), exponent_value(study, ts, _exponent), float("nan")))
    for t in study.tests:
        pm = study.lab_feat.get(t.id, {}).get("p_min_kPa", np.nan) if t.kind == "undrained" else np.nan
        if np.isfinite(pm) and pm < 0.5 * t.p0_kPa:
            valued.append((_feature_target(study, f"p′_min {t.id}", "p_min_kPa", t, P_MIN_TOL_KPA),
                           feature_value(study, t.id, "p_min_kPa"), t.p0_kPa))
    model = study.calibrated_spec(study.calibration) if study.calibration else study.base
    for x, value, p0 in valued:
        if study.sig_steps and not x["met"] and np.isfinite(x["lab"]) and np.isfinite(x["after"]):
            x["needs"] = target_needs(study, x, value, p0, model)
        out.append(x)
    return out


def targets_table(targets: list[dict]) -> str:
    """The targets as a markdown table (report.md)."""
    def f(v, se=None):
        if v is None or (isinstance(v, float) and not np.isfinite(v)):
            return "–"
        s = f"{v:.3g}"
        return s + (f" ± {se:.2g}" if se is not None and np.isfinite(se) else "")
    lines = ["| target | lab | before | after | tolerance | met |", "|---|---|---|---|---|---|"]
    for x in targets:
        tol = x["tolerance"] if isinstance(x["tolerance"], str) else f"± {x['tolerance']:g}"
        lines.append(f"| {x['name']} | {f(x['lab'], x.get('lab_se'))} | {f(x['before'], x.get('before_se'))} | "
                     f"{f(x['after'], x.get('after_se'))} | {tol} | {'yes' if x['met'] else '**no**'} |")
    return "\n".join(lines)


def needs_lines(targets: list[dict]) -> list[str]:
    """One line per missed target that carries ``needs``: its gap and what would close it (report.md)."""
    return [f"- **{x['name']}** (lab {x['lab']:.3g}, model {x['after']:.3g}, gap {x['needs']['gap']:+.3g}): "
            f"{x['needs']['summary']}." for x in targets if x.get("needs")]
