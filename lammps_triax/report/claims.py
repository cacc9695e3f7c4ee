"""The study's chapter-4 statements, each tested by numbers from our runs and the lab: claims.md.

Every row: the figure, the statement (our paraphrase), the measure, our number(s), the lab's, the
verdict and, where it differs or cannot be tested, why.  Verdicts use tolerances fixed here:

    strains (ε_v)          |DEM − lab| ≤ TOL_STRAIN (% absolute)   -> the same
    stresses, ratios       |DEM − lab| ≤ TOL_REL × |lab|            -> the same

"agrees" means our runs show what the statement says (which may be a difference from the lab,
e.g. "the densest sample dilates less than the lab"); "differs" says by how much.  A statement
whose test needs a run that is missing or not complete is "not testable".
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from lammps_triax.model.constants import LIMIT_P_KPA, MU_DENSE, MU_LOOSE
from lammps_triax.report import measures as M
from lammps_triax.report.figures import (CYCLIC_SERIES, DENSITY_SERIES, DP, DRAINED_SERIES, PERIODIC_SERIES, PRESSURE_SERIES, LabCurves,
                      curve)
from lammps_triax.report.runs import RunResult, RunSet

TOL_STRAIN = 0.5     # % absolute
_LIMITS_NOTE = re.compile(r"DEM limits at [0-9.]+ kPa: e_min ([0-9.]+), e_max ([0-9.]+)")
TOL_REL = 0.10       # relative

#: why our numbers may differ from the study's (named in the verdicts)
WHY = {
    "rate": "rate: we shear at I = 1e-3 (0.887 /s at 200 kPa, checked against I/4), the study at 0.08 /s "
            "(I ≈ 9e-5; cyclic 0.001 /s)",
    "rate_cyclic": "rate: our cyclic legs run at I = 1e-3 (0.886 /s), ~890× the study's 0.001 /s; the load is "
                   "checked for the reversal every 10 steps, so the overshoot measures our rate, not the study's",
    "kinematics": "kinematics: our periodic cell is YADE's affine cell (within 0.6 % of YADE in stiffness), "
                  "which the study's periodic runs also used",
    "boundary": "boundary: frictionless rigid walls, 1000 spheres, ~10 grains per side: wall layers are looser "
                "(Z_inner differs from Z)",
    "sample": "sample: 1000 spheres, our own cloud and density calibration; RD is against the DEM's own limit void "
              "ratios (see 'DEM limits' below; the study's walls: 0.65, 0.88), so e0 differs from the study's "
              "Tables 3.8–3.11",
    "stop": "stop: our cyclic stage stops at initial liquefaction (p′ ≤ 0.05 p′0 or 5 % double amplitude); "
            "the study goes on into post-liquefaction cycles",
    "nolab": "lab: TCUI7 is not in the KFS database folder (../shared/kfsdb), so there is no lab number",
}


@dataclass
class Claim:
    figure: str
    statement: str
    measure: str
    ours: str
    lab: str
    verdict: str
    why: str = ""


def _same_strain(a, b) -> bool:
    return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= TOL_STRAIN


def _same_rel(a, b) -> bool:
    return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= TOL_REL * abs(b)


def _missing(rs) -> list[str]:
    return [k for k, r in rs.items() if r is None or not r.complete]


def _get(runs: RunSet, keys) -> dict:
    return {f"{p}/{n}": runs.get(p, n) for p, n in keys}


def _short(key: str) -> str:
    return key.split("/", 1)[1]


def _ready(runs: RunSet, keys, fig, statement, measure, why=""):
    """(runs by key, None) when every run is there and complete, else (runs, the 'not testable' claim)."""
    rs = _get(runs, keys)
    return rs, (_untestable(fig, statement, measure, rs, why) if _missing(rs) else None)


def _untestable(fig, statement, measure, rs, why="") -> Claim:
    bad = _missing(rs)
    state = ", ".join(f"{_short(k)} {'missing' if rs[k] is None else rs[k].status}" for k in bad)
    return Claim(fig, statement, measure, "—", "—", f"not testable: {state}", why)


# ------------------------------------------------------------------------------------------ drained

def drained_volume(runs: RunSet, labs: LabCurves) -> Claim:
    st = "The two loosest drained samples follow the lab's ε_v–ε_a; the densest dilates less than the lab."
    ms = "ε_v at ε_a = 5 / 10 / 20 % [%], rigid walls"
    rs, no = _ready(runs, DRAINED_SERIES, "4.1", st, ms)
    if no:
        return no
    ours, lab, diffs = [], [], []
    for k, r in rs.items():
        lc = labs.get(r.compare_with).curve
        d = [M.at(curve(r), "eps_v", e) for e in (0.05, 0.10, 0.20)]
        lv = [M.at(lc, "eps_v", e) for e in (0.05, 0.10, 0.20)]
        ours.append(f"{_short(k)}: " + " / ".join(f"{v:.2f}" for v in d))
        lab.append(f"{r.compare_with}: " + " / ".join(f"{v:.2f}" for v in lv))
        diffs.append(np.array(d) - np.array(lv))
    loose_ok = all(np.all(np.abs(x) <= TOL_STRAIN) for x in diffs[:2])
    dense_less = diffs[2][-1] > TOL_STRAIN     # less negative ε_v: less dilative
    worst = max(float(np.nanmax(np.abs(x))) for x in diffs[:2])
    parts = [("loosest two agree with the lab" if loose_ok else
              f"loosest two differ from the lab by up to {worst:.2f} % in ε_v"),
             (f"densest dilates less than the lab (by {diffs[2][-1]:.2f} % at 20 %)" if dense_less else
              f"densest is not less dilative than the lab (Δε_v at 20 % = {diffs[2][-1]:+.2f} %)")]
    verdict = ("agrees: " if loose_ok and dense_less else "differs: ") + "; ".join(parts)
    return Claim("4.1", st, ms, "; ".join(ours), "; ".join(lab), verdict,
                 "" if loose_ok and dense_less else WHY["sample"] + "; " + WHY["rate"])


def drained_stress(runs: RunSet, labs: LabCurves) -> Claim:
    st = ("Drained q matches the lab at small strain (the contact stiffness is right); the peak q is missed, "
          "most for the densest sample.")
    ms = "q at ε_a = 1 %, peak q [kPa], rigid walls"
    rs, no = _ready(runs, DRAINED_SERIES, "4.2", st, ms)
    if no:
        return no
    ours, lab, small, peak = [], [], [], []
    for k, r in rs.items():
        c, lc = curve(r), labs.get(r.compare_with).curve
        q1, lq1 = M.at(c, "q_kPa", 0.01), M.at(lc, "q_kPa", 0.01)
        qp, lqp = float(c.q_kPa.max()), float(lc.q_kPa.max())
        ours.append(f"{_short(k)}: {q1:.0f} / {qp:.0f}")
        lab.append(f"{r.compare_with}: {lq1:.0f} / {lqp:.0f}")
        small.append(M.rel(q1, lq1))
        peak.append(M.rel(qp, lqp))
    small_ok = all(abs(x) <= TOL_REL for x in small)
    peak_missed = all(abs(x) > TOL_REL for x in peak) or abs(peak[2]) > TOL_REL
    densest_worst = abs(peak[2]) >= max(abs(peak[0]), abs(peak[1]))
    verdict = ("agrees" if small_ok and peak_missed and densest_worst else "differs") + (
        f": q at 1 % differs from the lab by {', '.join(f'{100 * x:+.0f} %' for x in small)}; "
        f"peak q by {', '.join(f'{100 * x:+.0f} %' for x in peak)} (loose → dense)")
    return Claim("4.2", st, ms, "; ".join(ours), "; ".join(lab), verdict,
                 "" if small_ok else WHY["sample"] + "; " + WHY["boundary"])


def _cs(e_cs: float, end: float) -> str:
    return f"{e_cs:.3g} %" if math.isfinite(e_cs) else f"not reached by {100 * end:.1f} %"


def critical_state(runs: RunSet, labs: LabCurves) -> Claim:
    st = ("DEM reaches the critical state near ε_a = 20 %, the lab only near 30–35 %; both end at the same "
          "ultimate q.")
    ms = (f"ε_a from which |dε_v/dε_a| < {M.CS_RATE} (2 % windows) [%]; dε_v/dε_a over 20–25 %; q at 25 % "
          "(lab: at its last strain) [kPa]")
    rs, no = _ready(runs, DRAINED_SERIES, "4.2", st, ms)
    if no:
        return no
    ours, lab, qd, cs = [], [], [], []
    for k, r in rs.items():
        c, lc = curve(r), labs.get(r.compare_with).curve
        e_cs, le_cs = M.cs_strain(c), M.cs_strain(lc)
        lend = M.end_strain(lc)
        q25, lqe = M.at(c, "q_kPa", min(0.25, M.end_strain(c))), M.at(lc, "q_kPa", lend)
        ours.append(f"{_short(k)}: {_cs(e_cs, M.end_strain(c))}, {M.fmt(M.dilatancy(c, 0.20, 0.25), 2)}, {q25:.0f}")
        lab.append(f"{r.compare_with}: {_cs(le_cs, lend)}, "
                   f"{M.fmt(M.dilatancy(lc, 0.20, min(0.25, lend)), 2)}, {lqe:.0f}")
        qd.append(M.rel(q25, lqe))
        cs.append(e_cs)
    cs_ok = all(math.isfinite(x) and x <= 25 for x in cs)
    q_ok = all(abs(x) <= TOL_REL for x in qd)
    m_walls = [M.eta_end(curve(r)) for r in rs.values()]
    per = [runs.get(DP, k.split("/")[1]) for k in rs]
    m_per = [M.eta_end(curve(r)) for r in per if r is not None and r.complete]
    m_lab = [M.eta_end(labs.get(r.compare_with).curve) for r in rs.values()]
    verdict = (("agrees" if cs_ok and q_ok else "differs") +
               f": DEM at critical state from {', '.join(M.fmt(x) + ' %' if math.isfinite(x) else 'not reached' for x in cs)} (loose → dense); "
               f"ultimate q vs lab {', '.join(f'{100 * x:+.0f} %' for x in qd)}; q/p′ at the end: walls "
               f"{', '.join(f'{x:.3f}' for x in m_walls)}" + (f", periodic {', '.join(f'{x:.3f}' for x in m_per)}" if m_per else "")
               + f", lab {', '.join(f'{x:.3f}' for x in m_lab)}")
    why = ("the DEM's ultimate stress ratio is the same with walls and in the periodic cell, so the boundary does not "
           "explain it; the study's own DEM ended at q = 500 kPa (q/p′ 1.36, its chapter 5); " + WHY["rate"]
           + "; " + WHY["sample"])
    return Claim("4.2", st, ms, "; ".join(ours), "; ".join(lab), verdict, "" if cs_ok and q_ok else why)


# ---------------------------------------------------------------------------------------- undrained

def _q_at_lab_end(r: RunResult, lc) -> tuple[float, float, float]:
    """(ε, q_DEM, q_lab) at the lab's last strain or the DEM's, whichever comes first (ε in %)."""
    e = min(M.end_strain(lc), M.end_strain(curve(r)))
    return 100 * e, M.at(curve(r), "q_kPa", e), M.at(lc, "q_kPa", e)


def undrained_strength(runs: RunSet, labs: LabCurves, series=DENSITY_SERIES, fig="4.3",
                       st="Undrained, rigid walls: RD 0.35 and 0.62 follow the lab's slope and reach its ultimate q; "
                          "RD 0.88 ends below the lab at the same strain.",
                       expect: Callable = lambda i, slope_ok, q_ok, below: (slope_ok and q_ok) if i < 2 else below
                       ) -> Claim:
    ms = "q at ε_a = 1 % (slope); q at the lab's last strain [kPa]"
    rs, no = _ready(runs, series, fig, st, ms)
    if no:
        return no
    ours, lab, parts, okk = [], [], [], []
    for i, (k, r) in enumerate(rs.items()):
        lc = labs.get(r.compare_with).curve
        q1, lq1 = M.at(curve(r), "q_kPa", 0.01), M.at(lc, "q_kPa", 0.01)
        e, qe, lqe = _q_at_lab_end(r, lc)
        ours.append(f"{_short(k)}: {M.fmt(q1)} ; {M.fmt(qe)} at {e:.2g} %")
        lab.append(f"{r.compare_with}: {M.fmt(lq1)} ; {M.fmt(lqe)}")
        d1, de = M.rel(q1, lq1), M.rel(qe, lqe)
        okk.append(expect(i, abs(d1) <= TOL_REL, abs(de) <= TOL_REL, de < -TOL_REL))
        parts.append(f"{_short(k)} {100 * d1:+.0f} % / {100 * de:+.0f} %")
    verdict = ("agrees" if all(okk) else "differs") + ": DEM − lab at 1 % / at the lab's last strain: " + ", ".join(parts)
    return Claim(fig, st, ms, "; ".join(ours), "; ".join(lab), verdict,
                 "" if all(okk) else WHY["sample"] + "; " + WHY["rate"])


def loose_qss(runs: RunSet, labs: LabCurves) -> Claim:
    st = ("Undrained RD 0.35 (walls): the quasi-steady state and the SSL slope match the lab; the instability "
          "point is not reached (q stays above the lab's at the same p′).")
    ms = "p′ and q at the QSS [kPa]; q at the instability state (IS) [kPa]; SSL slope q/p′ over the last 1 % of ε_a"
    rs, no = _ready(runs, DENSITY_SERIES[:1], "4.4", st, ms)
    if no:
        return no
    r = next(iter(rs.values()))
    lc = labs.get(r.compare_with).curve
    d, lq = M.qss(curve(r)), M.qss(lc)
    eta, leta = M.eta_end(curve(r)), M.eta_end(lc)
    ours = (f"QSS {'at p′ ' + M.fmt(d['p_qss']) + ', q ' + M.fmt(d['q_qss']) if d['reached'] else 'not reached (p′_min ' + M.fmt(d['p_min']) + ')'}; "
            f"IS q {M.fmt(d['q_is'])}; M {M.fmt(eta)}")
    lab = (f"{r.compare_with}: QSS {'at p′ ' + M.fmt(lq['p_qss']) + ', q ' + M.fmt(lq['q_qss']) if lq['reached'] else 'not reached'}; "
           f"IS q {M.fmt(lq['q_is'])}; M {M.fmt(leta)}")
    qss_ok = d["reached"] and lq["reached"] and _same_rel(d["p_qss"], lq["p_qss"])
    m_ok = _same_rel(eta, leta)
    is_above = not math.isfinite(d["q_is"]) or (math.isfinite(lq["q_is"]) and d["q_is"] > lq["q_is"] * (1 + TOL_REL))
    verdict = ("agrees" if qss_ok and m_ok and is_above else "differs") + (
        f": QSS p′ {M.fmt(d['p_qss'])} vs {M.fmt(lq['p_qss'])} kPa, SSL slope {M.fmt(eta)} vs {M.fmt(leta)} "
        f"({100 * M.rel(eta, leta):+.0f} %), IS {'not reached' if not math.isfinite(d['q_is']) else M.fmt(d['q_is']) + ' kPa'}"
        f" vs lab {M.fmt(lq['q_is'])} kPa")
    return Claim("4.4", st, ms, ours, lab, verdict, "" if qss_ok and m_ok else WHY["sample"] + "; " + WHY["boundary"])


def _qss_table(rs: dict, labs: LabCurves):
    ours, lab, reached, lreached = [], [], [], []
    for k, r in rs.items():
        lcur = labs.get(r.compare_with)
        d = M.qss(curve(r))
        ours.append(f"{_short(k)}: p′_min/p′0 {d['p_min'] / d['p0']:.2f}, QSS {'yes' if d['reached'] else 'no'}, "
                    f"IS {'yes' if math.isfinite(d['q_is']) else 'no'}")
        reached.append(d["reached"])
        if lcur is not None:
            lq = M.qss(lcur.curve)
            lab.append(f"{r.compare_with}: p′_min/p′0 {lq['p_min'] / lq['p0']:.2f}, QSS {'yes' if lq['reached'] else 'no'}")
            lreached.append(lq["reached"])
    return ours, lab, reached, lreached


def dense_no_qss(runs: RunSet, labs: LabCurves) -> Claim:
    st = "Undrained RD 0.62 and RD 0.88 (walls) reach neither the quasi-steady state nor the instability point."
    ms = f"p′_min/p′0; QSS = p′ falls by ≥ {100 * M.QSS_DROP:g} % of p′0 and rises again; IS = a q peak before it"
    rs, no = _ready(runs, DENSITY_SERIES[1:], "4.4", st, ms)
    if no:
        return no
    ours, lab, reached, _ = _qss_table(rs, labs)
    ok = not any(reached)
    return Claim("4.4", st, ms, "; ".join(ours), "; ".join(lab),
                 ("agrees" if ok else "differs") + f": QSS reached by {sum(reached)} of 2 DEM samples",
                 "" if ok else WHY["sample"] + "; " + WHY["rate"])


def _z_claim(runs, series, fig, st, loose_first: bool) -> Claim:
    ms = "Z at start / minimum (at ε_a, p′) / end; ε_a of p′_min"
    rs, no = _ready(runs, series, fig, st, ms)
    if no:
        return no
    ours, oks = [], []
    for i, (k, r) in enumerate(rs.items()):
        c = curve(r)
        z, q = M.z_stats(c), M.qss(c)
        eps_pmin = 100 * float(c.eps_a.iloc[int(c.p_kPa.idxmin())])
        ours.append(f"{_short(k)}: {z['Z0']:.2f} / {z['Z_min']:.2f} (at {z['eps_Zmin']:.2g} %, {z['p_Zmin']:.0f} kPa) / "
                    f"{z['Z_end']:.2f}; p′_min at {eps_pmin:.2g} %")
        drops = z["Z_min"] < z["Z0"] - 0.1
        rises = z["Z_end"] > z["Z_min"] + 0.1
        oks.append(drops and rises)
    ok = all(oks)
    return Claim(fig, st, ms, "; ".join(ours), "lab: Z not measured",
                 ("agrees" if ok else "differs") + f": Z falls and then rises again in {sum(oks)} of {len(oks)} runs",
                 "" if ok else WHY["rate"] + "; " + WHY["sample"])


def z_density(runs, labs) -> Claim:
    return _z_claim(runs, DENSITY_SERIES, "4.5",
                    "Z of the loosest undrained sample drops to a very low value until the QSS, then Z and p′ rise "
                    "together; the two denser samples' Z rises once they are on the SSL.", True)


def pressure_strength(runs, labs) -> Claim:
    return undrained_strength(
        runs, labs, PRESSURE_SERIES, "4.6",
        "Undrained at RD 0.62 (walls): at 200 kPa the slope and the ultimate q match the lab; at 300 and 400 kPa "
        "the ultimate q is below the lab's.",
        lambda i, slope_ok, q_ok, below: (slope_ok and q_ok) if i == 0 else below)


def pressure_path(runs, labs) -> Claim:
    st = ("Undrained, p′0 200/300/400 kPa (walls): the 400 kPa sample loses some p′, towards the lab's QSS; all "
          "three follow the lab's SSL slope.")
    ms = "p′_min/p′0; SSL slope q/p′ over the last 1 % of ε_a (DEM vs lab)"
    rs, no = _ready(runs, PRESSURE_SERIES, "4.7", st, ms)
    if no:
        return no
    ours, lab, m_ok = [], [], []
    drops = []
    for k, r in rs.items():
        c, lc = curve(r), labs.get(r.compare_with).curve
        d, lq = M.qss(c), M.qss(lc)
        eta, leta = M.eta_end(c), M.eta_end(lc)
        ours.append(f"{_short(k)}: {d['p_min'] / d['p0']:.2f}, M {eta:.3g}")
        lab.append(f"{r.compare_with}: {lq['p_min'] / lq['p0']:.2f}, M {leta:.3g}")
        m_ok.append(_same_rel(eta, leta))
        drops.append(1 - d["p_min"] / d["p0"])
    ok = drops[2] >= M.QSS_DROP and drops[2] == max(drops) and all(m_ok)
    return Claim("4.7", st, ms, "; ".join(ours), "; ".join(lab),
                 ("agrees" if ok else "differs") + f": p′ drop {', '.join(f'{100 * x:.0f} %' for x in drops)} "
                 f"(200 → 400 kPa); SSL slope within {100 * TOL_REL:g} % of the lab in {sum(m_ok)} of 3",
                 "" if ok else WHY["sample"] + "; " + WHY["rate"])


def z_pressure(runs, labs) -> Claim:
    return _z_claim(runs, PRESSURE_SERIES, "4.8",
                    "Z of the three pressures drops until they reach the SSL (then rises).", False)


def periodic_vs_walls(runs: RunSet, labs: LabCurves) -> Claim:
    st = ("Periodic cell (Table 3.11): RD 0.62 comes closer to the lab's q at its last strain than with walls; "
          "the densest is lower but follows the lab's initial part better than with walls.")
    ms = "q at the lab's last strain and at ε_a = 1 %: periodic / walls / lab [kPa]"
    rs, no = _ready(runs, PERIODIC_SERIES[1:] + DENSITY_SERIES[1:], "4.9", st, ms)
    if no:
        return no
    (kp2, p2), (kp6, p6), (kw2, w2), (kw6, w6) = rs.items()
    l2, l6 = labs.get(p2.compare_with).curve, labs.get(p6.compare_with).curve
    _, qp2, lq2 = _q_at_lab_end(p2, l2)
    _, qw2, _ = _q_at_lab_end(w2, l2)
    qp6_1, qw6_1, lq6_1 = (M.at(curve(p6), "q_kPa", 0.01), M.at(curve(w6), "q_kPa", 0.01), M.at(l6, "q_kPa", 0.01))
    _, qp6e, lq6e = _q_at_lab_end(p6, l6)
    _, qw6e, _ = _q_at_lab_end(w6, l6)
    closer2 = abs(qp2 - lq2) < abs(qw2 - lq2)
    lower6 = qp6e < qw6e
    better6 = abs(qp6_1 - lq6_1) < abs(qw6_1 - lq6_1)
    ok = closer2 and lower6 and better6
    ours = (f"TMU2 end: {qp2:.0f} / {qw2:.0f}; TMU6 end: {qp6e:.0f} / {qw6e:.0f}; TMU6 at 1 %: "
            f"{qp6_1:.0f} / {qw6_1:.0f}")
    lab = f"TMU2 end: {lq2:.0f}; TMU6 end: {lq6e:.0f}; TMU6 at 1 %: {lq6_1:.0f}"
    verdict = ("agrees" if ok else "differs") + (
        f": RD 0.62 periodic {'closer to' if closer2 else 'farther from'} the lab than walls "
        f"({qp2 - lq2:+.0f} vs {qw2 - lq2:+.0f} kPa); densest periodic {'lower' if lower6 else 'not lower'} than walls, "
        f"initial part {'closer' if better6 else 'not closer'} ({qp6_1 - lq6_1:+.0f} vs {qw6_1 - lq6_1:+.0f} kPa at 1 %)")
    return Claim("4.9", st, ms, ours, lab, verdict, "" if ok else WHY["kinematics"] + "; " + WHY["sample"])


def periodic_paths(runs: RunSet, labs: LabCurves) -> Claim:
    st = ("Periodic cell: the loosest sample becomes unstable near the SSL; RD 0.62 approaches the lab's QSS in "
          "part; neither reproduces the lab fully.")
    ms = "p′_min/p′0, QSS reached (periodic; lab)"
    rs, no = _ready(runs, PERIODIC_SERIES[:2], "4.10", st, ms)
    if no:
        return no
    ours, lab, reached, lreached = _qss_table(rs, labs)
    r5 = next(iter(rs.values()))
    d5 = M.qss(curve(r5))
    ok = d5["p_min"] / d5["p0"] < 1 - M.QSS_DROP
    return Claim("4.10", st, ms, "; ".join(ours), "; ".join(lab),
                 ("agrees" if ok else "differs") + f": the loosest periodic sample's p′ never falls below "
                 f"{d5['p_min'] / d5['p0']:.2f} p′0 (no instability); at the walls' μ_prep the periodic cell packs "
                 f"denser (e0 {r5.e0:.3f})", "" if ok else WHY["sample"])


def ssl_all(runs: RunSet, labs: LabCurves) -> Claim:
    st = "In every undrained case the slope of the steady-state line matches the lab (the chapter's conclusion)."
    ms = "SSL slope q/p′ over the last 1 % of ε_a, DEM vs lab (all undrained runs with a lab test)"
    rs = _get(runs, tuple(dict.fromkeys(DENSITY_SERIES + PRESSURE_SERIES + PERIODIC_SERIES)))
    rs = {k: r for k, r in rs.items() if r is not None and r.complete}
    if not rs:
        return Claim("4.3–4.10", st, ms, "—", "—", "not testable: no complete undrained run")
    ours, lab, d = [], [], []
    for k, r in rs.items():
        lc = labs.get(r.compare_with)
        if lc is None:
            continue
        eta, leta = M.eta_end(curve(r)), M.eta_end(lc.curve)
        ours.append(f"{_short(k)} {eta:.3g}")
        lab.append(f"{r.compare_with} {leta:.3g}")
        d.append(M.rel(eta, leta))
    n_ok = sum(abs(x) <= TOL_REL for x in d)
    return Claim("4.3–4.10", st, ms, ", ".join(ours), ", ".join(lab),
                 ("agrees" if n_ok == len(d) else "differs") + f": within {100 * TOL_REL:g} % in {n_ok} of {len(d)}; "
                 f"DEM − lab {min(d) * 100:+.0f} … {max(d) * 100:+.0f} %",
                 "" if n_ok == len(d) else WHY["sample"] + "; the DEM runs stop at 10 %, the lab at 3–27 %")


# ------------------------------------------------------------------------------------------- cyclic

def _nliq(r: RunResult) -> str:
    s = r.cyclic_summary or {}
    nl = s.get("N_liq", {})
    return ", ".join(f"{c} {v['cycle'] if isinstance(v, dict) else v}" for c, v in nl.items())


def liquefaction(runs: RunSet, labs: LabCurves) -> Claim:
    st = "Cyclic, q_amp = 60 kPa (walls): RD 0.68 and 0.47 do not liquefy, RD 0.32 does."
    ms = "N_liq per criterion (p′ drop to 0.05 p′0, r_u ≥ 0.95, 5 % double amplitude); cycles run"
    rs = _get(runs, CYCLIC_SERIES)
    present = {k: r for k, r in rs.items() if r is not None}
    if len(present) < 3:
        return _untestable("4.11", st, ms, rs, WHY["nolab"])
    ours, liq = [], []
    for k, r in rs.items():
        s = r.cyclic_summary or {}
        ours.append(f"{_short(k)}: {_nliq(r) or 'no summary'}; {s.get('cycles_complete', '?')} cycles; "
                    f"{'liquefied' if s.get('liquefied') else 'not liquefied'}"
                    + ("" if r.complete else f" [{r.status}: {r.reason}]"))
        liq.append(bool(s.get("liquefied")))
    ok = liq == [True, False, False]
    return Claim("4.11", st, ms, "; ".join(ours), "TCUI7 (RD 0.67): not in the database",
                 ("agrees" if ok else "differs") + f": liquefied: RD 0.32 {liq[0]}, 0.47 {liq[1]}, 0.68 {liq[2]}",
                 WHY["nolab"] + ("" if ok else "; " + WHY["rate_cyclic"] + "; " + WHY["sample"]))


def overshoot(runs: RunSet, labs: LabCurves) -> Claim:
    st = "In the cyclic test of RD 0.32, q overshoots the 60 kPa amplitude (a dynamic effect of the strain rate)."
    ms = "|q| at the reversals / q_amp: largest, and mean per cycle"
    rs = _get(runs, CYCLIC_SERIES)
    r = rs[f"{CYCLIC_SERIES[0][0]}/{CYCLIC_SERIES[0][1]}"]
    if r is None or r.cycles is None:
        return _untestable("4.11", st, ms, {k: v for k, v in list(rs.items())[:1]})
    ours = []
    for k, rr in rs.items():
        if rr is None or rr.cycles is None:
            continue
        c = rr.cycles
        per = c[["overshoot_max", "overshoot_min"]].max(axis=1)      # |q| at the reversals / q_amp
        ours.append(f"{_short(k)}: max {np.nanmax(per):.3f}, mean {np.nanmean(per):.3f} over {len(c)} cycles")
    mx = float(np.nanmax(r.cycles[["overshoot_max", "overshoot_min"]].to_numpy()))
    ok = mx > 1.01
    return Claim("4.11", st, ms, "; ".join(ours), "TCUI7: not in the database",
                 ("agrees" if ok else "differs") + f": largest overshoot {100 * (mx - 1):.1f} % above 60 kPa for RD 0.32",
                 WHY["rate_cyclic"])


def p_decay(runs: RunSet, labs: LabCurves) -> Claim:
    st = ("RD 0.32 cyclic: p′ first densifies for a few cycles, then decays per cycle about as in the lab, to "
          "zero at liquefaction.")
    ms = "p′ at the compression reversal of cycles 1, 2, … [kPa]; mean decay per cycle after cycle 2"
    r = runs.get(*CYCLIC_SERIES[0])
    if r is None or r.cycles is None:
        return _untestable("4.11", st, ms, {"/".join(CYCLIC_SERIES[0]): r}, WHY["nolab"])
    p = r.cycles["p_at_max_rev_kPa"].dropna().to_numpy()
    dec = float(-np.mean(np.diff(p[1:]))) if len(p) > 2 else math.nan
    first_up = len(p) > 1 and p[1] >= p[0]
    return Claim("4.11", st, ms, f"{', '.join(f'{v:.0f}' for v in p[:12])}{' …' if len(p) > 12 else ''}; "
                 f"mean decay {M.fmt(dec)} kPa/cycle", "TCUI7: not in the database",
                 f"not testable against the lab ({'p′ rises first' if first_up else 'no initial rise of p′'}; "
                 f"decay {M.fmt(dec)} kPa per cycle)", WHY["nolab"])


def post_liquefaction(runs: RunSet, labs: LabCurves) -> Claim:
    st = "After one post-liquefaction cycle the axial strain of RD 0.32 reaches about 8 %, more than in the lab."
    ms = "largest |ε_a| and double amplitude of the last cycle [%]"
    r = runs.get(*CYCLIC_SERIES[0])
    if r is None or r.cycles is None:
        return _untestable("4.12", st, ms, {"/".join(CYCLIC_SERIES[0]): r}, WHY["stop"])
    c = r.cycles.iloc[-1]
    return Claim("4.12", st, ms, f"|ε_a| max {100 * max(abs(c.eps_a_min), abs(c.eps_a_max)):.2f} %, double amplitude "
                 f"{100 * c.eps_a_da:.2f} % in cycle {int(c.cycle)}", "TCUI7: not in the database",
                 "not testable: our stage ends at initial liquefaction, before any post-liquefaction cycle",
                 WHY["stop"] + "; " + WHY["nolab"])


def z_cyclic(runs: RunSet, labs: LabCurves) -> Claim:
    st = ("RD 0.32 cyclic: Z starts near 3.7, stays within 3.2–3.7 for many cycles with a falling trend, and "
          "drops below 1.9 at liquefaction.")
    ms = "Z at the start; Z range over all but the last cycle; smallest Z in the last cycle"
    r = runs.get(*CYCLIC_SERIES[0])
    if r is None or r.cycles is None:
        return _untestable("4.13", st, ms, {"/".join(CYCLIC_SERIES[0]): r})
    c = r.cycles
    z0 = float(r.shear.Z.iloc[0])
    pre = c.iloc[:-1] if len(c) > 1 else c
    zlast = float(c.Z_min.iloc[-1])
    ok = zlast < 1.9
    return Claim("4.13", st, ms, f"Z0 {z0:.2f}; {pre.Z_min.min():.2f}–{pre.Z_max.max():.2f} over cycles 1–{len(pre)}; "
                 f"last cycle min {zlast:.2f}", "lab: Z not measured",
                 ("agrees" if ok else "differs") + f": Z falls to {zlast:.2f} at liquefaction (threshold 1.9); "
                 f"starts at {z0:.2f} (study ≈ 3.7)", "" if ok else WHY["sample"] + "; " + WHY["rate_cyclic"])


CLAIMS = (drained_volume, drained_stress, critical_state, undrained_strength, loose_qss, dense_no_qss, z_density,
          pressure_strength, pressure_path, z_pressure, periodic_vs_walls, periodic_paths, ssl_all, liquefaction,
          overshoot, p_decay, post_liquefaction, z_cyclic)


def claims(runs: RunSet, labs: Optional[LabCurves] = None) -> list[Claim]:
    labs = labs or LabCurves()
    return [f(runs, labs) for f in CLAIMS]


def _cell(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def markdown(rows: list[Claim], runs: RunSet) -> str:
    """claims.md: the table, the tolerances and the rates the runs used."""
    lines = ["# The study's chapter 4, claim by claim", "",
             "Generated by `lammps_triax.report.claims` from the run folders (do not edit by hand). "
             f"Tolerances: strains ±{TOL_STRAIN:g} % absolute, stresses and ratios ±{100 * TOL_REL:g} % of the lab. "
             "Lab: the KFS database (../shared/kfsdb). RD of DEM samples against the DEM's own limit void ratios.", "",
             "| fig. | the study says (paraphrased) | measure | our runs | lab | verdict | why (where it differs) |",
             "|---|---|---|---|---|---|---|"]
    for c in rows:
        lines.append("| " + " | ".join(_cell(x) for x in (c.figure, c.statement, c.measure, c.ours, c.lab, c.verdict,
                                                            c.why)) + " |")
    lims = {}
    for r in runs.runs.values():
        m = _LIMITS_NOTE.search(r.spec.get("notes", "") or "")
        lim = (float(m.group(1)), float(m.group(2))) if m else (
            (r.limits["e_min"], r.limits["e_max"]) if r.limits else None)
        if lim:
            lims.setdefault(r.boundary, lim)
    lines += ["", "## DEM limits", "", "RD of the DEM samples is (e_max − e0)/(e_max − e_min) with these limits at "
              f"{LIMIT_P_KPA:g} kPa (μ_prep {MU_DENSE:g} and {MU_LOOSE:g}, lammps_triax.workflows.preparation): "
              + "; ".join(f"{b}: e_min {a:.4f}, e_max {c:.4f}" for b, (a, c) in sorted(lims.items()))
              + ". The study's rigid-wall limits: e_min 0.65, e_max 0.88 (its Table 3.7)."]
    lines += ["", "## Runs and rates", "", "| run | status | boundary | p′0 [kPa] | e0 | RD | shear | rate [1/s] | I | checked |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(runs.runs.values(), key=lambda r: r.key):
        rt = r.rate
        lines.append(f"| {r.key} | {r.status}{(': ' + _cell(r.reason)) if r.reason else ''} | {r.boundary} | "
                     f"{r.p0_kPa:g} | {M.fmt(r.e0, 4)} | {M.fmt(r.rd, 2)} | {r.stage_kind or '—'} | "
                     f"{M.fmt(rt.get('rate'))} | {M.fmt(rt.get('I'), 2)} | {rt.get('verified', '—')} |")
    return "\n".join(lines) + "\n"
