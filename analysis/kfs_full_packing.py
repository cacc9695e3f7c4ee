"""Can the packing-dependent exponent close the three n targets of the full KFS study at once?

The full study (analysis/results/kfs_full) missed n of E01 in all three density groups; its needs
(analysis/results/kfs_full/needs) showed one rough-contact exponent m cannot close them together:
they ask for m 1.28 (loose), 0.79 (medium) and 0.57 (dense).  The candidate
``packing_stiffness_exponent`` (m(I_D) = m + s (1 − I_D), model.contact) has that shape.  This
script takes the study's calibrated model and changes only its exponents:

1. the two candidates' effects on n in each group, from the probe runs of
   ``kfs_full_needs.py --add-mechanisms packing_stiffness_exponent`` (its needs.json: each probe
   against the baseline at the signature seed, per signature step h);
2. (Δm, s) by least squares over the three groups, linear in the probes' effects,
   Σ_c e_gc/h_c Δu_c = gap_g (the same linear estimate as needs.py, two candidates together);
3. the calibrated model with m + Δm and s, run for every drained test of the groups at every seed
   of the study, sheared to ``--strain`` (E01 is the secant at 0.1 %), and n per group fitted as
   the study's targets are (targets.group_exponent: over the seed-mean E01 of each test), beside the
   study's own "after" (its calibrated model's 25 % runs: short runs of a spec give its E01
   exactly, as kfs_full/needs/needs.json ``E01_check`` shows for the baseline).

With every group in step 2, step 3 shows what the mechanism can express, not a prediction;
``--fit`` leaves groups out of step 2, and those are predicted.  The study's own test of the
mechanism is a new study with it among the candidates (its calibration fits m and s to curves,
not to n).

    python3 analysis/kfs_full_packing.py --out analysis/results/kfs_full/packing --runs-dir runs/kfs_full_needs --jobs 2

``--fit loose dense --run medium`` sets the two values from the loose and dense gaps only and
simulates the medium group, held out from them.  ``--broyden analysis/results/kfs_full/packing/packing.json``
takes a second step from the first check (Broyden's update of the probes' matrix with what the
first values did; the probes are linear at the baseline, the model is the calibrated one):

    python3 analysis/kfs_full_packing.py --out analysis/results/kfs_full/packing_step2 --runs-dir runs/kfs_full_needs \
        --jobs 2 --broyden analysis/results/kfs_full/packing/packing.json

writes ``packing.json`` and ``packing.md``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "analysis"))

from kfs_full_needs import setup_study, study_arguments  # noqa: E402
from lammps_triax.discrepancy import mechanisms as M  # noqa: E402
from lammps_triax.discrepancy.targets import N_TOL, group_exponent  # noqa: E402
from lammps_triax.io import atomic_write_text  # noqa: E402
from lammps_triax.model.specs import Material  # noqa: E402
from lammps_triax.workflows.executor import using  # noqa: E402

PAIR = ("stiffness_exponent", "packing_stiffness_exponent")
GROUPS = ("loose", "medium", "dense")


def group_of(x: dict) -> str:
    return next(g for g in GROUPS if f"{g} group" in x["name"])


def solve(targets: list[dict]) -> dict:
    """(Δu per candidate) from the needs of the n targets: least squares of Σ_c e_gc/h_c Δu_c = gap_g."""
    A, b = [], []
    for x in targets:
        c = x["needs"]["candidates"]
        by = {k["mechanism"]: k for k in c}
        A.append([by[name]["effect"] / by[name]["step"] for name in PAIR])
        b.append(x["needs"]["gap"])
    du, *_ = np.linalg.lstsq(np.array(A), np.array(b), rcond=None)
    return {"delta_u": dict(zip(PAIR, (float(v) for v in du))), "A": A, "gaps": b, "names": [x["name"] for x in targets],
            "predicted_gap_left": [float(v) for v in np.array(b) - np.array(A) @ du]}


def broyden(previous: dict, fit_groups) -> dict:
    """A quasi-Newton step from a first check (its packing.json): the probes' matrix A updated by
    Broyden's rank-one rule with what the first values did, J = A + (Δf − A Δx) Δxᵀ / (Δxᵀ Δx)
    (Δx the first (Δm, s), Δf its measured change of n per group against the study's calibrated
    model), then Σ_c J_gc Δu_c = gap_g by least squares over ``fit_groups``."""
    A = np.array(previous["linear_estimate"]["A"])
    dx = np.array([previous["linear_estimate"]["delta_u"][name] for name in PAIR])
    rows = {group_of(r): r for r in previous["targets"]}
    order = [group_of({"name": n}) for n in previous["linear_estimate"]["names"]]
    df = np.array([rows[g]["packing"] - rows[g]["study_after"] for g in order])
    J = A + np.outer(df - A @ dx, dx) / (dx @ dx)
    keep = [i for i, g in enumerate(order) if g in fit_groups]
    gaps = np.array(previous["linear_estimate"]["gaps"])
    du, *_ = np.linalg.lstsq(J[keep], gaps[keep], rcond=None)
    return {"delta_u": dict(zip(PAIR, (float(v) for v in du))), "A": J[keep].tolist(), "gaps": gaps[keep].tolist(),
            "names": [previous["linear_estimate"]["names"][i] for i in keep],
            "predicted_gap_left": [float(v) for v in gaps[keep] - J[keep] @ du],
            "broyden_from": {"delta_x": dx.tolist(), "delta_f": df.tolist(), "probe_matrix": A.tolist()}}


def main(argv=None) -> int:
    ap = study_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--needs", default="analysis/results/kfs_full/needs_packing/needs.json")
    ap.add_argument("--strain", type=float, default=0.01)
    ap.add_argument("--fit", nargs="+", default=list(GROUPS), choices=GROUPS,
                    help="the density groups whose gaps set (Δm, s) (default: all three)")
    ap.add_argument("--broyden", default=None, metavar="PACKING_JSON",
                    help="take the values by a quasi-Newton step from this earlier check (its packing.json)")
    ap.add_argument("--run", nargs="+", default=list(GROUPS), choices=GROUPS,
                    help="the density groups simulated with them (default: all three)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    d, base, study = setup_study(a.diagnosis, a.measured, a.baseline, a.out, a.runs_dir, a.jobs, PAIR)
    needs = json.loads(Path(a.needs).read_text())
    all_n = [x for x in needs["targets"] if x["feature"] == "n(E01_MPa)"]
    lin = solve([x for x in all_n if group_of(x) in a.fit])
    if a.broyden:
        lin = broyden(json.loads(Path(a.broyden).read_text()), a.fit)
    n_targets = [x for x in all_n if group_of(x) in a.run]
    calibrated = Material(**d["calibration"]["spec_material"])
    m_new = calibrated.stiffness_exponent + lin["delta_u"]["stiffness_exponent"]
    s_new = lin["delta_u"]["packing_stiffness_exponent"]
    mech = {name: M.get(name) for name in PAIR}
    m_new, s_new = mech[PAIR[0]].primary.clip(m_new), mech[PAIR[1]].primary.clip(s_new)
    model = dataclasses.replace(base, material=dataclasses.replace(calibrated, stiffness_exponent=m_new,
                                                                   stiffness_exponent_slope=s_new))
    tests = {t.id: t for t in study.tests}
    ids = [i for x in n_targets for i in x["tests"]]
    short = [dataclasses.replace(tests[i], eps_end=min(tests[i].eps_end, a.strain)) for i in ids]
    requests = study.requests(model, "packing", short, study.options.seeds)
    print(f"kfs_full_packing: m {calibrated.stiffness_exponent:.3g} -> {m_new:.3g}, s 0 -> {s_new:.3g}; "
          f"{len(requests)} runs", flush=True)
    with using(a.jobs, None, say=print):
        study.simulate(requests)

    rows = []
    for x in n_targets:
        n_new, se_new = group_exponent(study, "packing", [tests[i] for i in x["tests"]])
        rows.append({"name": x["name"], "tests": x["tests"], "lab": x["lab"], "before": x["before"],
                     "study_after": x["after"], "study_after_se": x["after_se"], "packing": n_new, "packing_se": se_new,
                     "tolerance": N_TOL, "met": bool(abs(n_new - x["lab"]) <= N_TOL),
                     "role": "fitted" if group_of(x) in a.fit else "held out",
                     "rd": [round(tests[i].rd, 3) for i in x["tests"]]})
    res = {"source": [a.diagnosis, a.needs] + ([a.broyden] if a.broyden else []), "strain": a.strain, "fit_groups": a.fit, "run_groups": a.run,
           "linear_estimate": lin,
           "m": {"calibrated": calibrated.stiffness_exponent, "new": m_new}, "s": s_new,
           "s_plausible": list(mech[PAIR[1]].primary.plausible), "targets": rows, "failures": study.failures,
           "simulations": study.simulations.record(), "time_s": time.perf_counter() - t0}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "packing.json", json.dumps(res, indent=1))
    L = ["# The packing-dependent exponent against the three n targets of the full KFS study", "",
         f"The calibrated model of `{a.diagnosis}` with its exponent m {calibrated.stiffness_exponent:.3g} → "
         f"**{m_new:.3g}** and the packing slope s 0 → **{s_new:.3g}** (m(I_D) = m + s (1 − I_D); s's plausible "
         f"range {mech[PAIR[1]].primary.plausible[0]:g}–{mech[PAIR[1]].primary.plausible[1]:g}), the two values "
         + (f"by a quasi-Newton (Broyden) step from the first check `{a.broyden}`: the probes' matrix updated with "
            "what its values did, " if a.broyden else "")
         + f"from the probes of `{a.needs}` by least squares over the gaps of the {', '.join(a.fit)} group(s) "
         f"(linear estimate of the gap left there: {', '.join(f'{v:+.3f}' for v in lin['predicted_gap_left'])}). "
         f"Drained tests sheared to {100 * a.strain:g} %, seeds {list(study.options.seeds)}; n fitted over each "
         "group's seed-mean E01. A group whose gap set the two values shows what the mechanism can express; "
         "a group held out from them is a prediction.", "",
         "| target | role | lab | baseline | calibrated model (the study's) | with the packing slope | met (± 0.15) |",
         "|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['name']} | {r['role']} | {r['lab']:.3f} | {r['before']:.3f} | {r['study_after']:.3f} ± "
                 f"{r['study_after_se']:.3f} | {r['packing']:.3f} ± {r['packing_se']:.3f} | "
                 f"{'yes' if r['met'] else 'no'} |")
    if study.failures:
        L += ["", "## Failed runs", ""] + [f"- {f}" for f in study.failures]
    tot = res["simulations"]["total"]
    L += ["", f"{tot['requested']} simulations ({tot['run']} run, {tot['reused']} reused), "
              f"{res['time_s']:.0f} s wall with --jobs {a.jobs}."]
    atomic_write_text(out / "packing.md", "\n".join(L) + "\n")
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
