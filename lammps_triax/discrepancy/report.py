"""The outputs of a diagnosis: the diagnosis dict (diagnosis.json), the figures and report.md,
each file written atomically (:mod:`lammps_triax.io`)."""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.budget import GROUPS, study_budget
from lammps_triax.discrepancy.joint import NOT_CONFIRMED, combinations, mechanisms_summary, parameter_of
from lammps_triax.discrepancy.mechanisms import get
from lammps_triax.discrepancy.noise import chi2_shares
from lammps_triax.discrepancy.targets import needs_lines, study_targets, targets_table
from lammps_triax.io import atomic_output, atomic_write_text


def _json(x):
    """x with numpy scalars and arrays as Python ones and non-finite floats as None."""
    if isinstance(x, dict):
        return {str(k): _json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return _json(x.tolist())
    return x


def diagnosis(study) -> dict:
    """The diagnosis dict of a study (what OUT/diagnosis.json holds; JSON-ready)."""
    r = study.ranking
    rank = None
    if r is not None:
        rank = {"decision": r.decision, "winner": r.winner, "runner_up": r.runner_up, "best": r.best,
                "significant": r.significant, "explained": r.explained, "ambiguous": r.ambiguous,
                "chi2_total": r.chi2_total, "n_features": r.n_features, "p_noise": r.p_noise,
                "scores": r.scores,
                "fits": [{"name": f.name, "score": f.score, "delta_theta": f.delta_theta, "se": f.delta_theta_se,
                          "chi2_residual": f.chi2_residual, "p_value": f.p_value, "significant": f.significant,
                          **({"switched_on": f.switched_on, "p_switch": f.p_switch} if f.switched_on else {})}
                         for f in r.fits],
                "dropped_features": r.dropped_features, "signature_steps": study.sig_steps,
                "chi2_shares": [{"feature": k, **v} for k, v in chi2_shares(study.d).to_dict("index").items()]
                if study.d is not None else [],
                "density_nuisance": study.density_nuisance,
                "excluded_candidates": study.excluded}
    sel = study.selection
    if rank is not None and sel is not None:
        rank["selection"] = {
            "criterion": "extended BIC (chi2 + k ln n + 2 ln C(M, |set|)), lammps_triax/discrepancy/selection.py",
            "selected": list(sel.selected), "ambiguous": sel.ambiguous, "description": sel.describe(),
            "steps": [{"added": s.added, "delta_bic": s.delta_bic, "not_separable": list(s.not_separable),
                       "tried": [{"mechanisms": list(c.mechanisms), "k": c.k, "chi2": c.chi2, "bic": c.bic}
                                 for c in s.tried]} for s in sel.steps]}
    cal = study.calibration
    g = study.gain
    disc = study.discrepancies() if study.noise is not None else pd.DataFrame()
    stop = study.options.stop_after
    return _json({
        "complete": stop is None,
        "stopped_after": stop,
        "matching": {"method": study.options.matching, "mu_grid": list(study.options.mu_grid),
                     "mu_resolution": study.options.mu_resolution,
                     "limit_p_kPa": study.options.limit_p_kPa,
                     "limits": {f"{p:g}": {"e_min": lk.e_min, "e_max": lk.e_max, "mu": lk.mu, "e": lk.e}
                                for p, lk in study.lookups.items()}},
        "tests": [t.record() for t in study.tests],
        "calibration_tests": [t.id for t in study.tests if t.role == "calibration"],
        "held_out_tests": [t.id for t in study.tests if t.role == "held-out"],
        "baseline": {"material": dataclasses.asdict(study.base.material), "n": study.base.sample.n,
                     "rates": study.rate, "seeds": list(study.options.seeds)},
        "reference_pressure_kPa": study.ctx.p_ref / 1e3,
        "errors_baseline": {t.id: dict(zip(("error", "se"), study.error("base", t)), seeds=study.errors("base", t))
                            for t in study.tests} if study.noise is not None else {},
        "discrepancies": disc.head(60).to_dict("records") if len(disc) else [],
        "ranking": rank,
        # the first set on the path: the ranking's winner, or its runner-up where the curves did
        # not confirm the winner (joint.first_set)
        "cause": study.path[0]["mechanisms"][0] if study.path else (r.winner if r is not None else None),
        "mechanisms": mechanisms_summary(study),
        "combinations": combinations(study),
        "path": [{"mechanisms": e["mechanisms"], "calibration_error": e["calibration"]["objective_after"],
                  "held_out_error": e["held_out_error"], "residual": e["residual"],
                  "rematched_mu_prep": {"calibration": e["calibration"].get("rematched_mu_prep"),
                                        "held_out": e.get("rematched_mu_prep")}} for e in study.path],
        "rejected": [{"mechanisms": x["mechanisms"], "calibration_error": x["calibration"]["objective_after"],
                      "reason": x["reason"]} for x in study.rejected],
        "fitted_parameters": cal["fitted"] if cal else None,
        "calibration": cal,
        "error_before": g["error_before"] if g else None,
        "error_after": g["error_after"] if g else None,
        "gain": g["gain"] if g else None,
        "held_out": g,
        "options": dataclasses.asdict(study.options),
        "failures": study.failures,
        "dropped": study.dropped,
        "cautions": list(study.cautions),
        "timings_s": study.timings,
        "simulations": study.simulations.record(),
        "targets": study_targets(study) if study.noise is not None else [],
        "plan": study_budget(study).record(),
    })


def _test_label(test: str) -> str:
    """A discrepancy row's test as the report names it: a trend feature's group of tests
    (ids joined by ``+``, discrepancies.py) by its size, e.g. "20 drained tests (TMD6 … TMD24)"."""
    ids = str(test).split("+")
    return test if len(ids) == 1 else f"{len(ids)} drained tests ({ids[0]} … {ids[-1]})"


def _simulations_table(res: dict) -> str:
    """What the study ran by purpose against what the plan allowed (budget.py)."""
    sims, plan = res.get("simulations") or {}, (res.get("plan") or {}).get("counts", {})
    lines = ["| purpose | requested | run | reused | failed | planned | simulation time (core-h) |",
             "|---|---|---|---|---|---|---|"]
    for g in (*GROUPS, "total"):
        c = sims.get(g, {})
        if g == "total":
            pl = (res.get("plan") or {}).get("simulations")
        else:
            pl = plan.get(g)
        pl_s = "" if not pl else (f"{pl[0]}" if pl[0] == pl[1] else f"{pl[0]} – {pl[1]}")
        lines.append(f"| {g} | {c.get('requested', 0)} | {c.get('run', 0)} | {c.get('reused', 0)} | {c.get('failed', 0)} "
                     f"| {pl_s} | {c.get('run_s', 0.0) / 3600:.2f} |")
    tot = (sims.get("total") or {}).get("run_s", 0.0)
    # core-hours only: reused runs ran in other sittings, with other numbers of runs in parallel,
    # so no wall time of this sitting's --jobs describes them
    lines += ["", f"Simulation time: the stages' wall time in each run's run.json, reused runs included (the time "
              f"they took when they ran), one core each: {tot / 3600:.2f} core-h."]
    return "\n".join(lines)


# ============================================================================ figures and report
def write_figures(study, folder: Path) -> list[Path]:
    """Overlays of every test, the discrepancies, the ranking, the calibration and the gain (PNG, each written atomically)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder.mkdir(parents=True, exist_ok=True)
    paths = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        with atomic_output(folder / name) as tmp:
            fig.savefig(tmp, dpi=90)
        plt.close(fig)
        paths.append(folder / name)

    after = study.after_purpose                                                # the model's held-out runs
    has_after = bool(study.table.rows(after))
    cal_tag = study.calibration["best_tag"] if study.calibration else None
    for t in study.tests:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        lab = t.lab.curve[t.lab.curve["eps_a"] <= t.eps_end * 1.0001]
        xs = [("eps_a", "q_kPa"), ("eps_a", "eps_v")] if t.kind == "drained" else [("eps_a", "q_kPa"), ("p_kPa", "q_kPa")]
        for ax, (x, y) in zip(axes, xs):
            sx = 100.0 if x == "eps_a" else 1.0
            sy = 100.0 if y == "eps_v" else 1.0
            ax.plot(lab[x] * sx, lab[y] * sy, "k-", lw=2, label="measured")
            for i, s in enumerate(study.seeds_of("base", t.id)):
                c = study.table["base", t.id, s].curve
                ax.plot(c[x] * sx, c[y] * sy, color="tab:blue", lw=1, alpha=0.7, label="baseline (seeds)" if i == 0 else None)
            for tag, color, lbl in ((after, "tab:red", "calibrated (seeds)"), (cal_tag, "tab:red", "calibrated (seeds)")):
                if tag is None:
                    continue
                seeds = study.seeds_of(tag, t.id)
                for i, s in enumerate(seeds):
                    c = study.table[tag, t.id, s].curve
                    ax.plot(c[x] * sx, c[y] * sy, color=color, lw=1, alpha=0.8, label=lbl if i == 0 else None)
                if seeds:
                    break
            ax.set_xlabel({"eps_a": "axial strain ε_a (%)", "p_kPa": "p′ (kPa)"}[x])
            ax.set_ylabel({"q_kPa": "q (kPa)", "eps_v": "volumetric strain ε_v (%)"}[y])
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"{t.id}: {t.kind}, p′0 = {t.p0_kPa:g} kPa, RD = {t.rd:.2f} ({t.role})")
        save(fig, f"overlay_{t.id}.png")
    disc = study.discrepancies()
    top = disc.dropna(subset=["z"]).head(15)
    if len(top):
        fig, ax = plt.subplots(figsize=(8, 5))
        ax.barh([f"{_test_label(a)}: {b}" for a, b in zip(top["test"], top["feature"])][::-1], top["z"].to_numpy()[::-1], color="tab:purple")
        ax.set_xlabel("discrepancy (measured − simulated) / seed scatter")
        ax.grid(alpha=0.3)
        save(fig, "discrepancies.png")
    if study.ranking is not None:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        names = list(study.ranking.scores)
        ax.bar(names, [100 * study.ranking.scores[n] for n in names],
               color=["tab:green" if n == study.ranking.winner else "tab:gray" for n in names])
        ax.set_ylabel("explained fraction (%)")
        ax.tick_params(axis="x", rotation=30)
        ax.set_title(study.ranking.winner or "no mechanism named")
        save(fig, "ranking.png")
    if study.calibration:
        ev = study.calibration["evaluations"]
        pname = study.calibration["parameters"][0]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.plot([e["values"][pname] for e in ev], [e["objective"] for e in ev], "o")
        ax.set_xlabel(pname)
        ax.set_ylabel("mean curve error (calibration tests)")
        if parameter_of(study.calibration["mechanisms"], pname).log:
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
        save(fig, "calibration.png")
    if has_after and study.gain:
        per = study.gain["per_test"]
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ids = list(per)
        x = np.arange(len(ids))
        ax.bar(x - 0.2, [per[i]["error_before"] for i in ids], 0.4,
               yerr=[np.nan_to_num(per[i]["error_before_se"]) for i in ids], label="baseline")
        ax.bar(x + 0.2, [per[i]["error_after"] for i in ids], 0.4,
               yerr=[np.nan_to_num(per[i]["error_after_se"]) for i in ids], label="calibrated")
        ax.set_xticks(x, ids, rotation=30)
        ax.set_ylabel("curve error (NRMSE)")
        ax.legend()
        save(fig, "gain.png")
    return paths


def _fmt(v, nd=3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{nd}g}"
    return str(v)


def cause_line(res: dict) -> str:
    """The report's first line: the named cause, or the selected mechanisms in the order added; a
    mechanism not separable from other candidates is named with them ("a or b"), never alone."""
    mechs = res.get("mechanisms") or []
    if res.get("stopped_after") == "baseline":
        return "**Cause:** not ranked (stopped after the baseline)"
    if not mechs:
        return f"**Cause:** {res['cause'] or 'none named'}"
    parts = [m["name"] if not m["not_separable_from"] else
             f"one of {' or '.join([m['name'], *m['not_separable_from']])} (not separable by these features)"
             for m in mechs]
    label = "Cause" if len(mechs) == 1 else "Causes (calibrated jointly, in the order added)"
    return f"**{label}:** {' + '.join(parts)}"


def _combinations(res: dict) -> list[str]:
    """The table of every combination the forward selection tried."""
    L = ["", "## Combinations tried (re-ranked residuals, extended BIC)", "",
         "Each set on the path is calibrated jointly and held out; its residual is re-ranked with the "
         "set's own mechanisms kept in (χ² and EBIC of that fit; the winner alone: the ranking's fit); "
         "the other sets a step tried are not calibrated (a full calibration each, for sets the "
         "criterion rejected).", "",
         "| mechanisms | k | χ² | EBIC | calibration error | held-out error | held-out gain (95 %) | |",
         "|---|---|---|---|---|---|---|---|"]
    for c in res["combinations"]:
        ho, hg = c["held_out_error"], c.get("held_out_gain")
        hos = "–" if ho is None else f"{_fmt(ho[0], 4)} ± {_fmt(ho[1], 2)}"
        hgs = "–" if not hg else f"{_pct(hg['mean'])} ({_pct(hg['lower95'])} … {_pct(hg['upper95'])})"
        L.append(f"| {' + '.join(c['mechanisms'])} | {c['k']} | {_fmt(c['chi2'], 4)} | {_fmt(c['ebic'], 4)} | "
                 f"{_fmt(c['calibration_error'], 4)} | {hos} | {hgs} | {'**selected**' if c['selected'] else c['reason'] or ''} |")
    return L


def _disagree(gain: dict, alpha: float = 0.05) -> bool:
    """The per-test gains disagree beyond their σ (the gain's heterogeneity p below ``alpha``)."""
    p = (gain.get("heterogeneity") or {}).get("p")
    return p is not None and p < alpha


def _pct(v) -> str:
    """A fraction as a whole percentage ("–" for None or non-finite)."""
    if v is None or not np.isfinite(v):
        return "–"
    return f"{100 * v:.0f} %"


def write_report(study, res: dict, path: Path, figs: Sequence[Path]) -> None:
    """report.md of a study (written atomically)."""
    L = ["# Diagnosis: measured vs simulated", ""]
    if res.get("stopped_after"):
        L += [f"**Partial diagnosis: stopped after the {res['stopped_after']}** (`--stop-after "
              f"{res['stopped_after']}`): "
              + ("no signature run, no cause ranked, " if res["stopped_after"] == "baseline" else "")
              + "nothing calibrated; every 'after' below is the baseline's. The same command without "
              "`--stop-after` continues from these runs.", ""]
    if res.get("cautions"):
        L += ["**Cautions** (the design, said before any run):", ""] + [f"- {c}" for c in res["cautions"]] + [""]
    r = res["ranking"]
    L += [f"{cause_line(res)} — {r['decision'] if r else ''}", ""]
    for x in res.get("rejected") or []:        # joint.first_set
        if x["reason"] == NOT_CONFIRMED:
            m = x["mechanisms"][0]
            L += [f"**Not confirmed:** {m} — no value its calibration tried fitted the calibration tests better "
                  "than the baseline: the ranking's linear estimate is not borne out by the curves"
                  + (f"; the runner-up {res['cause']} is calibrated in its place." if r and m == r["winner"]
                     else f", so it did not take the place of {res['cause']}, whose calibration keeps the baseline."), ""]
    if res["gain"] is not None:
        g, gg = res["held_out"], res["gain"]
        L += [f"**Held-out gain:** {_pct(gg['mean'])} (95 % interval {_pct(gg['lower95'])} … {_pct(gg['upper95'])}, "
              f"bootstrap se {_pct(gg['se'])}; each test weighted by the inverse variance of its own gain); "
              f"unweighted 1 − mean after / mean before: {_pct(gg['unweighted'])} "
              f"(curve error {g['error_before']:.4f} ± {g['error_before_se']:.4f} → "
              f"{g['error_after']:.4f} ± {g['error_after_se']:.4f})"
              + ("; the per-test gains disagree (see *Gain on held-out tests*)" if _disagree(gg) else ""), ""]
    L += ["## Tests and matching", "",
          f"Matching: {res['matching']['method']}; reference pressure for switching on Hertz: "
          f"{res['reference_pressure_kPa']:.0f} kPa.", "",
          "| test | kind | p′0 (kPa) | e0 | RD | μ_prep | ε_end (%) | role | baseline error |", "|---|---|---|---|---|---|---|---|---|"]
    for t in study.tests:
        eb = res["errors_baseline"].get(t.id, {}).get("error")
        L.append(f"| {t.id} | {t.kind} | {t.p0_kPa:g} | {_fmt(t.e0)} | {_fmt(t.rd)} | {t.mu_prep:g}"
                 f"{'' if t.matched_inside else ' (clipped)'} | {100 * t.eps_end:.3g} | {t.role} | {_fmt(eb)} |")
    L += ["", "DEM limit void ratios per p′0: " + ", ".join(
        f"{p} kPa: e_min {v['e_min']:.3f}, e_max {v['e_max']:.3f}" for p, v in res["matching"]["limits"].items()), ""]
    L += ["## What is wrong (largest discrepancies, in units of the seed scatter)", "",
          "| test | feature | measured | simulated | seed sd | z |", "|---|---|---|---|---|---|"]
    for row in res["discrepancies"][:20]:
        L.append(f"| {_test_label(row['test'])} | {row['feature']} | {_fmt(row['measured'])} | {_fmt(row['simulated'])} | "
                 f"{_fmt(row['seed_sd'])} | {_fmt(row['z'], 2)} |")
    if r:
        L += ["", "## Named cause: mechanism ranking", "",
              f"χ² of the discrepancy vector: {r['chi2_total']:.1f} over {r['n_features']} features "
              f"(p = {r['p_noise']:.2g}).", "",
              "| mechanism | explained | Δθ (fit coordinates) | ± | p |", "|---|---|---|---|---|"]
        for f in r["fits"]:
            on = (f" (with {f['switched_on']} switched on; its switch-on's size p = {_fmt(f['p_switch'], 2)})"
                  if f.get("switched_on") else "")
            L.append(f"| {f['name']}{on} | {100 * f['score']:.0f} % | {_fmt(f['delta_theta'][0])} | {_fmt(f['se'][0])} | "
                     f"{_fmt(f['p_value'], 2)} |")
        if r.get("selection"):
            s = r["selection"]
            L += ["", f"Preview, linearised at the baseline (extended BIC, selection.py): {s['description']}"
                  + (" (some not separable by these features)" if s["ambiguous"] else "")
                  + ". The model's mechanisms come from the re-ranked residuals of the calibrated sets (below)."]
        if r.get("chi2_shares"):
            L += ["", "Features that carry most of χ² (d = measured − simulated in noise units; floors in "
                  "lammps_triax/discrepancy/noise.py):", "", "| feature | d | share of χ² | cumulative |", "|---|---|---|---|"]
            for s in r["chi2_shares"]:
                L.append(f"| {s['feature']} | {_fmt(s['d'], 2)} | {100 * s['share']:.1f} % | {100 * s['cumulative']:.0f} % |")
    if res.get("combinations"):
        L += _combinations(res)
    cal = res["calibration"]
    if cal:
        L += ["", f"## Extension and calibration: {cal['mechanism']}", ""]
        L += [f"{get(m).meaning}" if len(cal["mechanisms"]) == 1 else f"- {m}: {get(m).meaning}" for m in cal["mechanisms"]]
        for m in res["mechanisms"]:
            if m["not_separable_from"]:
                L += ["", f"{m['name']} is not separable from {', '.join(m['not_separable_from'])} by these features: "
                      "the data do not tell which of them it is."]
        L += ["",
              f"Fitted on {', '.join(cal['calibration_tests'])} (seeds {cal['seeds']}) with {cal['method']}: "
              + ", ".join(f"{k} = {v:.4g}" for k, v in cal["fitted"].items())
              + f"; calibration error {cal['objective_before']:.4f} → {cal['objective_after']:.4f}.", ""]
        if cal.get("kept_baseline"):
            L += ["No evaluation beat the baseline on the calibration tests: the baseline is kept (held-out gain 0).", ""]
        for k, v in (cal.get("outside_plausible") or {}).items():
            L += [f"**{k} = {v['value']:.4g} is outside its plausible range [{v['plausible'][0]:g}, {v['plausible'][1]:g}]** "
                  f"({v['source']}): the mechanism fits, but not as the physics it stands for.", ""]
        L += ["| # | parameters | error |", "|---|---|---|"]
        for e in cal["evaluations"]:
            L.append(f"| {e['index']} | {', '.join(f'{k} = {v:.4g}' for k, v in e['values'].items())} | {e['objective']:.4f} |")
        g, gg = res["held_out"], res["gain"]
        L += ["", "## Gain on held-out tests", "",
              f"Gain = {gg['weighting']}; 95 % interval: bootstrap over the seeds ({gg['n_bootstrap']} replicates, "
              f"paired where the same seeds ran before and after). Unweighted: 1 − mean after / mean before.", "",
              "| test | error before | error after | gain | ± (σ of the gain) | weight |", "|---|---|---|---|---|---|"]
        for tid, v in g["per_test"].items():
            L.append(f"| {tid} | {_fmt(v['error_before'])} ± {_fmt(v['error_before_se'], 2)} | "
                     f"{_fmt(v['error_after'])} ± {_fmt(v['error_after_se'], 2)} | {_pct(v['gain'])} | "
                     f"{_pct(v.get('gain_sd'))} | {_fmt(v.get('weight'), 2)} |")
        L.append(f"| **all, weighted** | | | **{_pct(gg['mean'])}** | 95 % {_pct(gg['lower95'])} … "
                 f"{_pct(gg['upper95'])} | 1 |")
        L.append(f"| all, unweighted | {g['error_before']:.4f} | {g['error_after']:.4f} | {_pct(gg['unweighted'])} | "
                 f"{_pct(gg.get('unweighted_se'))} | |")
        if gg.get("excluded"):
            L.append(f"\nLeft out of the gain (no completed runs on a side): {', '.join(gg['excluded'])}.")
        worse = [tid for tid, v in g["per_test"].items() if v["gain"] is not None and v["gain"] < 0]
        if _disagree(gg):
            h = gg["heterogeneity"]
            L.append(f"\nThe per-test gains disagree beyond their uncertainties (Cochran's Q = {h['Q']:.1f} for "
                     f"{h['df']} degrees of freedom, p = {h['p']:.2g}, I² = {100 * h['I2']:.0f} %): the weighted gain "
                     "is that of the well-determined tests, not of every test"
                     + (f"; worse after calibration: {', '.join(worse)}." if worse else "."))
        elif worse:
            L.append(f"\nWorse after calibration: {', '.join(worse)}.")
    if res.get("dropped"):
        L += ["", "## Left out", ""] + [f"- {f}" for f in res["dropped"]]
    if res["failures"]:
        L += ["", "## Failed runs", ""] + [f"- {f}" for f in res["failures"]]
    L += ["", "## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in figs]
    L += ["", f"Time: " + ", ".join(f"{k} {v:.0f} s" for k, v in res["timings_s"].items())]
    L += ["", "## Simulations", "", _simulations_table(res)]
    if res.get("targets"):
        missed = [x["name"] for x in res["targets"] if not x["met"]]
        L += ["", "## Targets", "", targets_table(res["targets"]), "",
              f"Met {sum(x['met'] for x in res['targets'])} of {len(res['targets'])}"
              + (f"; missed: {', '.join(missed)}." if missed else ".")]
        needs = needs_lines(res["targets"])
        if needs:
            L += ["", "What the missed targets would need (each candidate's signature runs against the baseline's, "
                      "linear; lammps_triax/discrepancy/needs.py):", ""] + needs
    atomic_write_text(path, "\n".join(L) + "\n")
