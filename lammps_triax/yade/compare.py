"""Comparison of a LAMMPS and a YADE shear history of the same state: figures, table, overlays.

Figures of one history (compression positive, strains from the stage start):

    E_sec     initial stiffness, secant to eps_a = 0.1 %: (q(0.1 %) − q0)/0.001   (MPa)
    q@k       deviator stress at eps_a = k % (k = 1, 2, 5, 10)                      (kPa)
    eps_v@k   volumetric strain at eps_a = k %                                     (%)
    p@k       mean effective stress at eps_a = k % (undrained: the stress path)     (kPa)
    q_peak    largest q, and eps_peak the axial strain where it occurs             (kPa, %)
    Z0, Z_end coordination number at the start and at the end of the stage

Values are interpolated linearly between history rows (NaN beyond the stage's end).

Tolerances, fixed before anything was measured (issue 6); "rel" is |L − Y|/|Y|, "abs" is |L − Y|
in the figure's unit.  The issue sets E_sec, q@1/2/5, eps_v@5 and Z0; the others follow the same
reasoning (a chaotic packing diverges with strain, so later figures get wider bands).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd

STRAINS = (0.01, 0.02, 0.05, 0.10)

#: name -> (kind, tolerance[, floor]): fixed before measuring.  Stresses: relative, but never
#: tighter than ``floor`` kPa (1 % of p′0 = 200 kPa), since an undrained loose sample that
#: liquefies has q, p′ → 0 and a relative difference of two near-zero numbers says nothing.
TOLERANCES = {
    "E_sec_MPa": ("rel", 0.02),
    "q@1_kPa": ("rel", 0.05, 2.0), "q@2_kPa": ("rel", 0.05, 2.0), "q@5_kPa": ("rel", 0.05, 2.0),
    "q@10_kPa": ("rel", 0.075, 2.0),
    "eps_v@1_pct": ("abs", 0.3), "eps_v@2_pct": ("abs", 0.3), "eps_v@5_pct": ("abs", 0.3), "eps_v@10_pct": ("abs", 0.5),
    "p@1_kPa": ("rel", 0.05, 2.0), "p@2_kPa": ("rel", 0.05, 2.0), "p@5_kPa": ("rel", 0.05, 2.0),
    "p@10_kPa": ("rel", 0.075, 2.0),
    "q_peak_kPa": ("rel", 0.05, 2.0), "eps_peak_pct": ("abs", 2.0),
    "Z0": ("rel", 0.02), "Z_end": ("rel", 0.03),
}


def read(path, initial: Optional[dict] = None) -> pd.DataFrame:
    """A shear history (LAMMPS history.csv or the YADE CSV: the same columns), one stage only.

    ``initial`` (p_kPa, q_kPa, Z of the exported state) is put in front when the first row is
    later than the stage start (LAMMPS writes its rows on multiples of history_every)."""
    h = pd.read_csv(path, comment="#")
    h = h[h.stage.isin(("drained", "undrained"))].reset_index(drop=True)
    if initial is not None and (len(h) == 0 or h.eps_a.iloc[0] > 0):
        row = {c: np.nan for c in h.columns}
        row.update({"eps_a": 0.0, "eps_v": 0.0, "stage": h.stage.iloc[0] if len(h) else "drained", **initial})
        h = pd.concat([pd.DataFrame([row]), h], ignore_index=True)
    return h


def _at(h: pd.DataFrame, col: str, eps: float) -> float:
    """Value at eps_a = eps; NaN beyond the last row, except within history.END_SLACK of it (a stage
    that ends at its target strain stops on the step that reaches it within the stage-end tolerance)."""
    from lammps_triax.postprocess.history import END_SLACK
    if len(h) == 0 or h.eps_a.iloc[-1] < eps - END_SLACK:
        return math.nan
    return float(np.interp(min(eps, float(h.eps_a.iloc[-1])), h.eps_a.to_numpy(), h[col].to_numpy()))


def figures(h: pd.DataFrame) -> dict:
    """The figures of the module docstring for one history."""
    out = {"E_sec_MPa": (_at(h, "q_kPa", 0.001) - h.q_kPa.iloc[0]) / 0.001 / 1e3}
    for e in STRAINS:
        k = f"{round(e * 100):d}"
        out[f"q@{k}_kPa"] = _at(h, "q_kPa", e)
        out[f"eps_v@{k}_pct"] = 100 * _at(h, "eps_v", e)
        out[f"p@{k}_kPa"] = _at(h, "p_kPa", e)
    i = int(h.q_kPa.idxmax())
    out["q_peak_kPa"] = float(h.q_kPa[i])
    out["eps_peak_pct"] = 100 * float(h.eps_a[i])
    out["Z0"] = float(h.Z.iloc[0])
    out["Z_end"] = float(h.Z.iloc[-1])
    out["eps_end_pct"] = 100 * float(h.eps_a.iloc[-1])
    return out


def difference(name: str, lammps: float, yade: float) -> tuple[float, Optional[bool]]:
    """(difference in the tolerance's sense, within tolerance?) — None where there is no tolerance."""
    kind, tol, *floor = TOLERANCES.get(name, (None, None))
    if kind is None or not (math.isfinite(lammps) and math.isfinite(yade)):
        return math.nan, None
    if kind == "abs":
        d = abs(lammps - yade)
        return d, bool(d <= tol)
    d = abs(lammps - yade) / abs(yade) if yade != 0 else math.inf
    return d, bool(d <= tol or (floor and abs(lammps - yade) <= floor[0]))


def table(rows: list[dict]) -> pd.DataFrame:
    """rows: {run, stage, code, **figures}; one line per (run, stage, figure): YADE, each LAMMPS
    kinematics, their difference from YADE, the tolerance and whether it holds."""
    df = pd.DataFrame(rows)
    out = []
    for (run, stage), g in df.groupby(["run", "stage"], sort=False):
        y = g[g.code == "yade"]
        for name in [c for c in df.columns if c not in ("run", "stage", "code")]:
            line = {"run": run, "stage": stage, "figure": name}
            yv = float(y[name].iloc[0]) if len(y) else math.nan
            line["yade"] = yv
            for _, r in g[g.code != "yade"].iterrows():
                code = r.code
                line[code] = float(r[name])
                d, ok = difference(name, float(r[name]), yv)
                line[f"diff_{code}"] = d
                line[f"ok_{code}"] = ok
            line["tolerance"] = tolerance_text(name)
            out.append(line)
    return pd.DataFrame(out)


def tolerance_text(name: str) -> str:
    kind, tol, *floor = TOLERANCES.get(name, (None, None))
    if kind is None:
        return ""
    if kind == "abs":
        return f"{tol:g} (abs)"
    return f"{100 * tol:g} %" + (f" or {floor[0]:g} kPa" if floor else "")


def markdown(df: pd.DataFrame) -> str:
    """The table as markdown (numbers with 4 significant digits, differences in % for 'rel')."""
    codes = [c for c in df.columns if c.startswith("diff_")]
    lines = []
    for (run, stage), g in df.groupby(["run", "stage"], sort=False):
        names = [c[5:] for c in codes]
        lines.append(f"\n**{run} — {stage}**\n")
        head = ["figure", "YADE"] + [f"LAMMPS {n}" for n in names] + [f"Δ {n}" for n in names] + ["tolerance"]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for _, r in g.iterrows():
            rel = TOLERANCES.get(r.figure, ("abs", 0))[0] == "rel"
            cells = [r.figure, _num(r.yade)] + [_num(r[n]) for n in names]
            for n in names:
                d, ok = r[f"diff_{n}"], r[f"ok_{n}"]
                cells.append("" if not np.isfinite(d) else (f"{100 * d:.2f} %" if rel else f"{d:.3g}")
                             + ("" if ok is None or (isinstance(ok, float) and math.isnan(ok)) else (" ✓" if ok else " ✗")))
            cells.append(r.tolerance)
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _num(v) -> str:
    return "" if v is None or not np.isfinite(v) else f"{v:.4g}"


def overlay(histories: dict, path: Path, title: str = "") -> Path:
    """q and eps_v (drained) or q and p (undrained) against eps_a, every code in one figure (kPa, %)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    undrained = any((h.stage == "undrained").any() for h in histories.values())
    fig, ax = plt.subplots(1, 3 if undrained else 2, figsize=(13 if undrained else 10, 4))
    style = {"yade": dict(color="k", lw=2.2)}
    for code, h in histories.items():
        kw = style.get(code, dict(lw=1.3))
        lab = "YADE" if code == "yade" else ("LAMMPS" if code == "walls" else f"LAMMPS remap {code}")
        ax[0].plot(100 * h.eps_a, h.q_kPa, label=lab, **kw)
        if undrained:
            ax[1].plot(h.p_kPa, h.q_kPa, label=lab, **kw)
            ax[2].plot(100 * h.eps_a, h.p_kPa, label=lab, **kw)
        else:
            ax[1].plot(100 * h.eps_a, 100 * h.eps_v, label=lab, **kw)
    ax[0].set(xlabel="axial strain eps_a (%)", ylabel="q (kPa)")
    if undrained:
        ax[1].set(xlabel="p′ (kPa)", ylabel="q (kPa)")
        ax[2].set(xlabel="axial strain eps_a (%)", ylabel="p′ (kPa)")
    else:
        ax[1].set(xlabel="axial strain eps_a (%)", ylabel="volumetric strain eps_v (%) (contraction +)")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
