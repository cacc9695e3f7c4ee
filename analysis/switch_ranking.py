"""Ranking of a switch with its parent's switch-on, on the LAMMPS hidden-effect cases.

Cohesion's DMT contact is the Hertz contact at the study's reference pressure plus adhesion;
its signature is taken over the Hertz probe.  Fitted alone, that signature leaves the Hertz part
of a hidden DMT contact to the other candidates.  ``ranking.rank_mechanisms(switched=...)`` fits it
as the Hertz switch-on plus adhesion, with two tests (the adhesion adds, and the data take Hertz
at its switch-on).  This study ranks each LAMMPS hidden-effect case of
``tests/hidden_cases.py`` (the same draws, runs and options, stopped after the ranking) both
ways, from the same discrepancy vector, signatures and noise covariance:

    python3 analysis/switch_ranking.py --runs runs/hidden --out analysis/results/switch_ranking

writes ``rankings.csv`` (per case and reading: winner, runner-up, every candidate's explained
fraction; for the switched cohesion its p-values) and ``rankings.md``.  Run folders are reused
from ``--runs`` (the tests keep each file's under ``LAMMPS_TRIAX_HIDDEN_RUNS/<test file>`` where that is set).
"""
from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from hidden_study_cli import ROOT, case_args, markdown_table

sys.path.insert(0, str(ROOT / "tests"))          # the hidden-effect cases' set-up

CASES = ("cohesion", "hertz_mindlin", "contact_stiffness", "interparticle_friction", "rolling_resistance",
         "contact_stiffness+interparticle_friction", "viscous_damping", None)


def case_study(hidden, root: Path, runs: Path):
    import hidden_cases as H
    return H.make_case(hidden, root, runs, figures=False, stop_after="ranking")[1]


def rows_of(hidden, study) -> list[dict]:
    from lammps_triax.discrepancy.ranking import rank_mechanisms
    sigs = study.ranked_signatures
    out = []
    for reading, switched in (("plain", None), ("switched", study.switched(list(sigs)))):
        r = rank_mechanisms(study.d, sigs, cov=study.rank_cov, alpha=study.options.alpha, switched=switched)
        row = {"hidden": hidden or "none", "reading": reading, "chi2": round(r.chi2_total, 1), "n": r.n_features,
               "winner": r.winner or "none", "runner_up": r.runner_up or ""}
        row.update({f"explained_{f.name}": round(f.score, 3) for f in r.fits})
        coh = next((f for f in r.fits if f.name == "cohesion"), None)
        if coh is not None and coh.switched_on:
            row.update(cohesion_p_adds=float(f"{coh.p_value:.3g}"), cohesion_p_switch=float(f"{coh.p_switch:.3g}"))
        out.append(row)
    return out


def main(argv=None) -> int:
    a = case_args(__doc__, "switch_ranking", argv)
    rows = []
    for hidden in CASES:
        rows += rows_of(hidden, case_study(hidden, a.work, a.runs))
        print(rows[-2]["hidden"], rows[-2]["winner"], "->", rows[-1]["winner"], flush=True)
    df = pd.DataFrame(rows)
    a.out.mkdir(parents=True, exist_ok=True)
    df.to_csv(a.out / "rankings.csv", index=False)
    cols = ["hidden", "reading", "chi2", "winner", "runner_up", "explained_cohesion", "cohesion_p_adds", "cohesion_p_switch"]
    t = df[[c for c in cols if c in df]].astype(object).fillna("")
    (a.out / "rankings.md").write_text("\n".join(markdown_table(t)) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
