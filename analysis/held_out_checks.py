"""The per-test held-out check of the LAMMPS hidden-effect tests, case by case.

The hidden-effect tests (``tests/hidden_cases.py``, ``check_case``) ask of each held-out test: a test the baseline misses
beyond the seeds' noise (error before > 2 se of the difference) must improve; one the baseline
already meets may not get worse beyond that noise.  This study runs the CI cases and cohesion (the
same draws, runs and options, through ``make_case``) and writes, per held-out test, the errors
before and after, their noise, which branch of the check applies and whether it holds:

    python3 analysis/held_out_checks.py --runs runs/hidden --out analysis/results/held_out_checks

writes ``checks.csv`` and ``checks.md``.  Run folders are reused from ``--runs``
(the tests keep each file's under ``LAMMPS_TRIAX_HIDDEN_RUNS/<test file>`` where that is set).
"""
from __future__ import annotations

import sys

import pandas as pd

from hidden_study_cli import ROOT, case_args, markdown_table

sys.path.insert(0, str(ROOT / "tests"))          # the hidden-effect cases' set-up

CASES = ("interparticle_friction", "contact_stiffness", "hertz_mindlin", "rolling_resistance", "cohesion")


def rows_of(hidden: str, res: dict) -> list[dict]:
    from hidden_cases import held_out_check
    out = []
    for tid, v in sorted(res["held_out"]["per_test"].items()):
        before, after = v["error_before"], v["error_after"]
        must_improve, holds, noise = held_out_check(v)
        out.append({"hidden": hidden, "test": tid, "error_before": round(before, 4), "error_after": round(after, 4),
                    "noise_2se": round(noise, 4), "check": "must improve" if must_improve else "not worse beyond noise",
                    "holds": bool(holds), "margin": round((before if must_improve else before + noise) - after, 4)})
    return out


def main(argv=None) -> int:
    import hidden_cases as H
    a = case_args(__doc__, "held_out_checks", argv)
    rows = []
    for hidden in CASES:
        rows += rows_of(hidden, H.make_case(hidden, a.work, a.runs, figures=False)[1].res)
        print(*(f"{r['hidden']} {r['test']}: {r['check']}, holds {r['holds']}" for r in rows[-2:]), sep="\n", flush=True)
    df = pd.DataFrame(rows)
    a.out.mkdir(parents=True, exist_ok=True)
    df.to_csv(a.out / "checks.csv", index=False)
    lines = markdown_table(df)
    n_must = int((df["check"] == "must improve").sum())
    lines += ["", f"{n_must} of {len(df)} held-out tests fall under 'must improve'; "
              f"{int(df['holds'].sum())} of {len(df)} hold."]
    (a.out / "checks.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
