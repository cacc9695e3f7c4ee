"""The command line and table writer shared by the studies of the LAMMPS hidden-effect cases
(``analysis/switch_ranking.py``, ``analysis/held_out_checks.py``)."""
from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def case_args(doc: str, name: str, argv=None) -> argparse.Namespace:
    """--runs (the cases' run folders, reused where they are there), --work (the
    generated data and studies) and --out (analysis/results/NAME)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / "hidden")
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / name)
    ap.add_argument("--out", type=Path, default=ROOT / "analysis" / "results" / name)
    return ap.parse_args(argv)


def markdown_table(df: pd.DataFrame) -> list[str]:
    """The rows of ``df`` as markdown table lines (values as str)."""
    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    return lines + ["| " + " | ".join(str(v) for v in r) + " |" for r in df.itertuples(index=False)]
