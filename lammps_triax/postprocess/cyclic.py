"""Cyclic stages: per-cycle table and liquefaction analysis (cyclic triaxial and simple shear).

Inputs are the run folder's files: the stage's rows of ``history.csv`` (every
``history_every`` steps plus the stage's last state), ``stage<i>_reversals.csv`` (the state
at every load reversal, written by ``templates/cycling.j2``) and, for DSS, ``stage<i>_shear.csv``
(τ, γ, σ′v per history row).

Counting: leg k (k = 1, 2, ...) runs from reversal k − 1 (the stage start for k = 1) to
reversal k, compression (or +τ) on odd legs; cycle n holds legs 2n − 1 and 2n.  A state at a
reversal belongs to the leg that ends there.

Liquefaction criteria (threshold ``ru_liq`` or the strain limit of the stage):

    p_drop    1 − p′/p′0 ≥ ru_liq       (initial liquefaction; DSS: not used)
    r_u       Δu/p′0 ≥ ru_liq           (Δu = p′0 + q/3 − p′; DSS: Δu = σ′v0 − σ′v, over σ′v0)
    eps_da    |ε_a − ε_a,rev| ≥ eps_da_liq    (double amplitude: the strain since the last reversal,
    gamma_da  |γ − γ_rev| ≥ gamma_da_liq       i.e. the peak-to-peak strain of the current leg;
                                               legs 2, 3, ... only: the first leg starts at no
                                               reversal, and one that never reaches the amplitude
                                               is a failed leg, the reversal budget, not liquefaction)

N_liq of a criterion is the cycle (1-based) of the first state meeting it, or "not reached".
The strain criterion is checked on history rows and on reversal states, so its N_liq is
exact to one history interval (the stage's own stop, every halt_every steps, ends on the
last row).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd

NOT_REACHED = "not reached"
CYCLE_FILE = "cycles.csv"


@dataclass(frozen=True)
class Measures:
    """Column names of one cyclic stage kind."""

    load: str        # the reversed load: q (triaxial) or τ (simple shear), kPa
    p: str           # the effective stress whose decay is liquefaction: p′ or σ′v, kPa
    strain: str      # the driven strain: ε_a or γ
    da: str          # name of the double-amplitude criterion
    criteria: tuple  # criteria reported


MEASURES = {
    "cyclic": Measures("q_kPa", "p_kPa", "eps_a", "eps_da", ("p_drop", "r_u", "eps_da")),
    "dss": Measures("tau_kPa", "sv_kPa", "gamma", "gamma_da", ("r_u", "gamma_da")),
}


def read_reversals(path) -> pd.DataFrame:
    """stage<i>_reversals.csv → DataFrame (empty when the stage never reversed)."""
    return pd.read_csv(path)


def leg_of(steps, reversal_steps) -> np.ndarray:
    """Leg number (1-based) of each step: 1 + the number of reversals strictly before it."""
    return 1 + np.searchsorted(np.asarray(reversal_steps, dtype=np.int64), np.asarray(steps, dtype=np.int64),
                               side="left")


def cycle_of_leg(leg) -> np.ndarray:
    """Cycle n holds legs 2n − 1 and 2n."""
    return (np.asarray(leg) + 1) // 2


def stage_states(rows: pd.DataFrame, rev: pd.DataFrame, m: Measures) -> pd.DataFrame:
    """History rows and reversal states of one stage, by step, with leg, cycle and the leg's strain span."""
    cols = ["step", m.load, m.p, m.strain, "Z", "r_u"]
    both = pd.concat([rows[cols].assign(reversal=False), rev[cols].assign(reversal=True)], ignore_index=True)
    both = both.sort_values(["step", "reversal"]).drop_duplicates("step", keep="last").reset_index(drop=True)
    both["leg"] = leg_of(both.step, rev.step)
    both["cycle"] = cycle_of_leg(both.leg)
    start = np.concatenate([[0.0], rev[m.strain].to_numpy(float)])   # strain at each leg's start
    both["span"] = np.abs(both[m.strain].to_numpy(float) - start[both.leg.to_numpy() - 1])
    return both


def cycle_table(states: pd.DataFrame, rev: pd.DataFrame, amp_kPa: float, m: Measures) -> pd.DataFrame:
    """One row per (started) cycle: load extremes and overshoot, p′ at the reversals, strain and Z ranges."""
    L, P, S = m.load.removesuffix("_kPa"), m.p.removesuffix("_kPa"), m.strain
    out = []
    rev = rev.assign(leg=np.arange(1, len(rev) + 1))
    for n, c in states.groupby("cycle"):
        r_up = rev[rev.leg == 2 * n - 1]      # the reversal at +amp that ends the cycle's first leg
        r_dn = rev[rev.leg == 2 * n]          # the reversal at −amp that ends it
        out.append({
            "cycle": int(n), "complete": bool(len(r_dn)),
            "step_start": int(c.step.min()), "step_end": int(c.step.max()),
            f"{L}_max_kPa": float(c[m.load].max()), f"{L}_min_kPa": float(c[m.load].min()),
            "overshoot_max": float(r_up[m.load].iloc[0] / amp_kPa) if len(r_up) else np.nan,
            "overshoot_min": float(-r_dn[m.load].iloc[0] / amp_kPa) if len(r_dn) else np.nan,
            f"{P}_at_max_rev_kPa": float(r_up[m.p].iloc[0]) if len(r_up) else np.nan,
            f"{P}_at_min_rev_kPa": float(r_dn[m.p].iloc[0]) if len(r_dn) else np.nan,
            f"{P}_min_kPa": float(c[m.p].min()),
            f"{S}_min": float(c[S].min()), f"{S}_max": float(c[S].max()),
            f"{S}_da": float(c.span.max()),
            "Z_min": float(c.Z.min()), "Z_max": float(c.Z.max()), "r_u_max": float(c.r_u.max()),
        })
    return pd.DataFrame(out)


def criteria_met(states: pd.DataFrame, p0_kPa: float, ru_liq: float, da_liq: float, m: Measures) -> pd.DataFrame:
    """Boolean frame: which liquefaction criterion each state meets."""
    met = pd.DataFrame(index=states.index)
    if "p_drop" in m.criteria:
        met["p_drop"] = 1 - states[m.p] / p0_kPa >= ru_liq
    met["r_u"] = states.r_u >= ru_liq
    met[m.da] = (states.span >= da_liq) & (states.leg >= 2)   # a double amplitude lies between reversals
    return met


def n_liq(states: pd.DataFrame, met: pd.DataFrame) -> dict:
    """For each criterion: the cycle, leg, step of the first state meeting it, or 'not reached'."""
    out = {}
    for crit in met.columns:
        hit = states[met[crit].to_numpy()]
        if len(hit):
            first = hit.iloc[0]
            out[crit] = {"cycle": int(first.cycle), "leg": int(first.leg), "step": int(first.step)}
        else:
            out[crit] = NOT_REACHED
    return out


def initial_p(rows: pd.DataFrame, kind: str) -> float:
    """p′0 (σ′v0 for DSS) of the stage from any row: Δu = p′0 + q/3 − p′, resp. Δu = σ′v0 − σ′v."""
    r = rows.iloc[0]
    return float(r.du_kPa - r.q_kPa / 3 + r.p_kPa) if kind == "cyclic" else float(r.du_kPa + r.sv_kPa)


def analyse_stage(folder, stage_record: dict, stage_plan: dict, history: pd.DataFrame,
                  start: int = 0) -> tuple[pd.DataFrame, dict]:
    """(per-cycle table, summary) of one completed cyclic or DSS stage (steps start..end_step) of a run folder."""
    folder = Path(folder)
    kind, i = stage_plan["kind"], stage_plan["index"]
    m = MEASURES[kind]
    end = int(stage_record["end_step"])
    rows = history[(history.stage == stage_record["label"]) & (history.step >= start) & (history.step <= end)]
    rows = rows.drop_duplicates("step", keep="last").reset_index(drop=True)
    if kind == "dss":
        shear = pd.read_csv(folder / stage_plan["shear_file"]).drop_duplicates("step", keep="last")
        rows = rows.drop(columns=["r_u"]).merge(shear[["step", "gamma", "tau_kPa", "sv_kPa", "r_u"]], on="step")
    rev = read_reversals(folder / stage_plan["reversal_file"])
    amp_kPa = stage_plan["amp"] / 1e3
    da_liq = stage_plan["eps_da_liq"] if kind == "cyclic" else stage_plan["gamma_da_liq"]
    states = stage_states(rows, rev, m)
    p0 = initial_p(rows, kind)
    met = criteria_met(states, p0, stage_plan["ru_liq"], da_liq, m)
    table = cycle_table(states, rev, amp_kPa, m)
    last = met.iloc[-1]
    stopped = [c for c in stage_plan["stop_on"] if c in last.index and bool(last[c])]
    nrev = len(rev)
    reason = stopped[0] if stopped else ("max_cycles" if nrev >= 2 * stage_plan["max_cycles"] else "unknown")
    over = (rev[m.load].abs() / amp_kPa).to_numpy()
    summary = {
        "stage": i, "kind": kind, "amp_kPa": amp_kPa, f"{m.p.removesuffix('_kPa')}0_kPa": p0,
        f"{m.load.removesuffix('_kPa')}0_kPa": float(rows[m.load].iloc[0]),
        "reversals": nrev, "cycles_complete": nrev // 2,
        "liquefied": bool(stopped), "stopped_by": reason,
        "N_liq": n_liq(states, met),
        "overshoot_max": float(over.max()) if nrev else None,
        f"{m.p.removesuffix('_kPa')}_at_reversals_kPa": [float(v) for v in rev[m.p]],
    }
    return table.assign(stage=i), summary


def summarise_cyclic(folder, record: dict, history: Optional[pd.DataFrame] = None) -> list:
    """Analyse every completed cyclic/DSS stage of a run; writes ``cycles.csv``; returns the summaries."""
    from lammps_triax.postprocess.history import read_history
    from lammps_triax.io import atomic_output
    folder = Path(folder)
    plans = {s["index"]: s for s in record.get("plan", {}).get("stages", [])}
    stages = sorted((s for s in record.get("stages", []) if s.get("complete")), key=lambda s: s["index"])
    # a stage's rows lie between the end of the stage before it and its own end (Python runs and
    # collected decks both record end_step)
    starts = {s["index"]: int(prev["end_step"]) if prev else 0 for prev, s in zip([None] + stages[:-1], stages)}
    done = [s for s in stages if plans.get(s["index"], {}).get("kind") in MEASURES]
    if not done:
        return []
    history = read_history(folder / "history.csv") if history is None else history
    tables, out = [], []
    for s in done:
        table, summary = analyse_stage(folder, s, plans[s["index"]], history, starts[s["index"]])
        tables.append(table)
        out.append(summary)
    with atomic_output(folder / CYCLE_FILE) as tmp:
        cols = ["stage"] + [c for c in tables[0].columns if c != "stage"]
        pd.concat(tables, ignore_index=True).reindex(columns=list(dict.fromkeys(
            cols + [c for t in tables for c in t.columns]))).to_csv(tmp, index=False)
    return out
