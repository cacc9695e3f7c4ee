"""What run.json says about a run's plan (``plan``) and its outcome (``summary``)."""
from __future__ import annotations

from pathlib import Path

from lammps_triax.lammps.plan import RunPlan, prep_friction


def plan_record(plan: RunPlan) -> dict:
    """run.json's ``plan`` (and an exported deck's spec.json ``plan``): the plan as run."""
    c = plan.classes
    return {
        "n": plan.n, "cloud_side_m": plan.side, "cloud_solid_fraction": c.solid_volume() / plan.side**3,
        "size_classes": {"diameter_m": c.diameters.tolist(), "count": c.counts.tolist(), "basis": plan.spec.grading.basis},
        "d50_dem_m": plan.d50, "solid_volume_m3": c.solid_volume(),
        "dt_s": plan.dt, "dt_scale_s": plan.dt_scale, "dt_over_scale": plan.dt / plan.dt_scale,
        "friction_prep": prep_friction(plan.spec),
        "stages": [{"index": s.index, "kind": s.kind, "label": s.label, "budget_steps": s.budget,
                    "rate": s.rate, **{k: v for k, v in s.params.items() if k != "rate_record"},
                    **s.params.get("rate_record", {})} for s in plan.stages],
        "warnings": plan.warnings,
        **({"walls": {"Ew_Pa": plan.walls.Ew, "kn_N_per_m": [w.kn for w in plan.walls.params],
                      "friction": plan.walls.params[0].mu, "servo_every": plan.walls.servo_every,
                      "max_velocity_m_per_s": plan.walls.max_velocity,
                      "inner_cutoff_m": plan.walls.inner_cutoff}} if plan.walls is not None else {}),
        **({"packing": {"file": plan.packing.source, "box_m": plan.packing.L.tolist(),
                        "e": plan.packing.void_ratio()}} if plan.packing is not None else {}),
    }


def friction_after(plan: RunPlan, stage_index: int) -> float:
    """Interparticle friction in force after stages 1..stage_index (pair_coeffs on resume)."""
    mu = prep_friction(plan.spec)
    for s in plan.stages[:stage_index]:
        if s.params.get("friction") is not None:
            mu = s.params["friction"]
    return mu


def summarise(folder: Path, record: dict) -> dict:
    """Headline numbers of a finished run (from history.csv and the stage records of ``record``,
    run.json's object): run.json's ``summary``."""
    from lammps_triax.postprocess.history import read_history
    out: dict = {}
    st = {s["label"]: s for s in record.get("stages", [])}
    for prep in ("equilibrate", "compress"):
        if prep in st:
            out["after_compression"] = {k: st[prep][k] for k in ("e", "p", "Z", "Zm", "sxx", "syy", "szz")}
            break
    try:
        h = read_history(folder / "history.csv")
    except (OSError, ValueError):
        return out
    for label in ("drained", "undrained"):
        sh = h[h.stage == label]
        if len(sh):
            i = sh.q_kPa.idxmax()
            out[label] = {"q_peak_kPa": float(sh.q_kPa[i]), "eps_a_at_peak": float(sh.eps_a[i]),
                          "eps_a_end": float(sh.eps_a.iloc[-1]), "eps_v_end": float(sh.eps_v.iloc[-1]),
                          "p_end_kPa": float(sh.p_kPa.iloc[-1]), "q_end_kPa": float(sh.q_kPa.iloc[-1]),
                          "I_max": float(sh.I.max())}
    # cyclic and DSS stages: per-cycle table (cycles.csv) and liquefaction (lammps_triax.postprocess.cyclic)
    from lammps_triax.postprocess.cyclic import summarise_cyclic
    cyc = summarise_cyclic(folder, record, h)
    if cyc:
        out["cyclic"] = cyc
    return out
