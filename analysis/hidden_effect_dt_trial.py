"""The LAMMPS hidden-effect cases at Δt = 0.3 √(m/k) instead of 0.2: time per run, and the answers.

A trial for CI time (the cases are most of the suite's).  Two parts:

* ``timing``: four runs of the cases' model (200 spheres, medium at 400 kPa and dense at 50 kPa,
  seeds 1-2) at each Δt factor, side by side in one sweep of two workers; wall time, steps and the
  shear response (q and ε_v at 0.5 % and 4 %) of each;
* ``cases``: the control and the four CI cases (``tests/hidden_cases.py``: the same draws and
  options) at Δt factor 0.3, with the tests' design (calibration on the 50 kPa tests) and with one
  calibration test at each pressure (SYN-dense-50, SYN-medium-400; the other two held out).

    python3 analysis/hidden_effect_dt_trial.py --runs runs/hidden_dt03 --out analysis/results/hidden_effect_dt_trial

writes ``timing.csv``, ``cases.csv`` and ``summary.md``.  Run folders are reused from ``--runs``
(a timing row then shows the wall time the run took when it ran).
"""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from hidden_study_cli import ROOT, case_args, markdown_table

sys.path.insert(0, str(ROOT / "tests"))          # the hidden-effect cases' set-up

FACTORS = (0.2, 0.3)
#: (μ_prep, p′0 in Pa) of the timing runs: the medium sample at the high pressure, the dense at the low
TIMING_SAMPLES = ((0.2, 400e3), (0.03, 50e3))
DESIGNS = {"50 kPa": None, "both pressures": ["SYN-dense-50", "SYN-medium-400"]}


def dt_base(factor: float):
    import hidden_cases as H
    from lammps_triax.model.specs import Numerics
    return dataclasses.replace(H.BASE, numerics=Numerics(dt_factor=factor))


def timing(runs: Path) -> pd.DataFrame:
    from lammps_triax.workflows.sweep import run_specs
    specs = []
    for f in FACTORS:
        b = dt_base(f)
        for mu, p0 in TIMING_SAMPLES:
            for seed in (1, 2):
                specs.append(dataclasses.replace(b, name=f"dt{f}_mu{mu}_p{p0 / 1e3:g}_s{seed}",
                                                 sample=dataclasses.replace(b.sample, p0=p0, mu_prep=mu, seed=seed)))
    rows = []
    for f, s, r in zip([f for f in FACTORS for _ in range(4)], specs, run_specs(specs, runs, jobs=2)):
        rec = json.loads((Path(r.folder) / "run.json").read_text())
        d = r.history[r.history.stage == "drained"]
        ea, ev = d.eps_a - d.eps_a.iloc[0], d.eps_v - d.eps_v.iloc[0]
        row = {"dt_factor": f, "mu_prep": s.sample.mu_prep, "p0_kPa": s.sample.p0 / 1e3, "seed": s.sample.seed,
               "wall_s": round(rec["wall_s"], 1), "steps": sum(st["steps"] for st in rec["stages"]),
               "e0": round(rec["stages"][0]["e"], 4)}
        for x in (0.005, 0.04):
            row[f"q_kPa_{x:g}"] = round(float(np.interp(x, ea, d.q_kPa)), 1)
            row[f"eps_v_{x:g}"] = round(float(np.interp(x, ea, ev)), 5)
        rows.append(row)
    return pd.DataFrame(rows)


def cases(work: Path, runs: Path) -> pd.DataFrame:
    import hidden_cases as H
    from lammps_triax.discrepancy.joint import NOT_CONFIRMED
    rows = []
    for design, cal in DESIGNS.items():
        for hidden in (None, *H.CI):
            changes = {"figures": False} | ({"calibrate": cal} if cal else {})
            res = H.make_case(hidden, work / design.replace(" ", "_"), runs, base=dt_base(0.3), **changes)[1].res
            rk, g, c = res["ranking"], res["gain"], res["calibration"]
            rows.append({"design": design, "hidden": hidden or "none", "winner": rk["winner"] or "none",
                         "score": round(rk["scores"].get(rk["winner"], float("nan")), 3) if rk["winner"] else "",
                         "runner_up": rk["runner_up"] or "", "cause": res["cause"] or "none",
                         "not_confirmed": ", ".join(x["mechanisms"][0] for x in res["rejected"]
                                                    if x["reason"] == NOT_CONFIRMED),
                         "fitted": "" if c is None else ", ".join(f"{k} {v:.4g}" for k, v in c["fitted"].items()),
                         "cal_error": "" if c is None else f"{c['objective_before']:.4f} -> {c['objective_after']:.4f}",
                         "gain": "" if g is None else round(g["mean"], 3),
                         "gain_lower95": "" if g is None else round(g["lower95"], 3),
                         "answer_key": "pass" if not H.verdict(res, hidden) else "; ".join(H.verdict(res, hidden)),
                         # the per-test held-out check of hidden_cases.check_case: the tests it fails
                         "held_out_check": ", ".join(tid for tid, v in ((res["held_out"] or {}).get("per_test") or {}).items()
                                                     if not H.held_out_check(v)[1]) or ("all hold" if g else "")})
            print(rows[-1], flush=True)
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    a = case_args(__doc__, "hidden_effect_dt_trial", argv)
    a.out.mkdir(parents=True, exist_ok=True)
    t = timing(a.runs / "timing")
    t.to_csv(a.out / "timing.csv", index=False)
    c = cases(a.work, a.runs / "cases")
    c.to_csv(a.out / "cases.csv", index=False)
    w = t.groupby("dt_factor")["wall_s"].sum()
    lines = ["# The hidden-effect cases at Δt factor 0.3", "", "## Time per run (side by side, one sweep of two workers)", ""]
    lines += markdown_table(t)
    lines += ["", f"Wall time of the four runs: {w[0.3]:.1f} s at 0.3 against {w[0.2]:.1f} s at 0.2 "
              f"(ratio {w[0.3] / w[0.2]:.2f}).", "", "## The cases at 0.3", ""]
    lines += markdown_table(c)
    (a.out / "summary.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
