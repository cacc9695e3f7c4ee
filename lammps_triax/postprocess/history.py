"""Reading a run's ``history.csv`` (stages separated by ``#`` comment lines)."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd


def read_history(path) -> pd.DataFrame:
    """history.csv → DataFrame (one row per output step; strains as fractions, stresses in kPa)."""
    path = Path(path)
    if path.is_dir():
        path = path / "history.csv"
    df = pd.read_csv(path, comment="#")
    return df.reset_index(drop=True)


#: (figure name, history column) of shear_figures: q and p′ in kPa, eps_v in %
SHEAR_FIGURES = (("q", "q_kPa"), ("p", "p_kPa"), ("eps_v", "eps_v"))


#: axial strain by which a stage's last row may fall short of a requested strain and still give it
END_SLACK = 1e-5


def shear_figures(history: pd.DataFrame, stage: str, strains: Sequence[float],
                  columns: Sequence[tuple[str, str]] = SHEAR_FIGURES) -> dict[str, float]:
    """``{"q@5": ...}``: a shear stage's values at axial strains counted from the stage start.

    Linear interpolation between history rows; eps_v is also counted from the stage start and
    given in %; NaN beyond the stage's last row (a run that stopped early), except within
    ``END_SLACK`` of it: a stage that ends at its target strain stops on the step that reaches
    it within the stage-end tolerance (measured: 0.09999978 for 0.10), and that row counts.
    """
    sh = history[history.stage == stage]
    ea = (sh.eps_a - sh.eps_a.iloc[0]).to_numpy()
    out = {}
    for e in strains:
        at = ea[-1] if ea[-1] < e <= ea[-1] + END_SLACK else e
        for name, col in columns:
            y = (sh[col] - (sh[col].iloc[0] if col == "eps_v" else 0.0)).to_numpy()
            out[f"{name}@{100 * e:g}"] = float(np.interp(at, ea, y, right=np.nan)) * (100 if col == "eps_v" else 1)
    return out
