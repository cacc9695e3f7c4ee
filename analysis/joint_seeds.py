"""Two mechanisms hidden at once, over many draws: how often the diagnosis keeps exactly both, fits
them within tolerance, and what it gains on the held-out tests (the closed-form fake simulator of
tests/fake_simulator.py, the set-up of tests/test_study_joint.py; seconds per study).

    python3 analysis/joint_seeds.py [--seeds 4200-4211] [--calibration gp|bounded] [--out analysis/results/joint_seeds]

Writes OUT/<calibration>.csv (one row per draw) and prints the summary line.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_study_joint import HIDDEN, MIN_GAIN, TOLERANCE, hidden_data, off_by, study_of  # noqa: E402
from verdicts import verdict_set  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="4200-4211")
    ap.add_argument("--calibration", choices=("gp", "bounded"), default="gp")
    ap.add_argument("--out", type=Path, default=ROOT / "analysis" / "results" / "joint_seeds")
    a = ap.parse_args(argv)
    lo, hi = map(int, a.seeds.split("-"))
    rows = []
    for seed in range(lo, hi + 1):
        root = Path(tempfile.mkdtemp())
        values, folder = hidden_data(root / "measured", seed)
        res = study_of(folder, root / "out", opts=dict(calibration=a.calibration)).res
        names = [m["name"] for m in res["mechanisms"]]
        err = off_by(res["calibration"]["fitted"], values) if set(names) == set(HIDDEN) else {}
        problems = verdict_set(res, set(HIDDEN), MIN_GAIN)
        rows.append({"seed": seed, "model": " + ".join(names), "cause": res["cause"],
                     **{f"hidden_{m}": values[m] for m in HIDDEN},
                     **{f"error_{m}": err.get(m) for m in HIDDEN},
                     "within_tolerance": bool(err) and all(abs(err[m]) <= TOLERANCE[m] for m in HIDDEN),
                     "gain": res["gain"]["mean"], "gain_lower95": res["gain"]["lower95"],
                     "verdict": "; ".join(problems) or "pass"})
        print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    a.out.mkdir(parents=True, exist_ok=True)
    df.to_csv(a.out / f"{a.calibration}.csv", index=False, float_format="%.6g")
    print(f"{a.calibration}: both and only both kept in {(df['verdict'] == 'pass').sum()} of {len(df)}; "
          f"within tolerance {int(df['within_tolerance'].sum())} of {len(df)}; "
          f"gain {df['gain'].min():.2f}-{df['gain'].max():.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
