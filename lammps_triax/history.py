"""Reading a run's ``history.csv`` (stages separated by ``#`` comment lines)."""
from __future__ import annotations

from pathlib import Path

import pandas as pd


def read_history(path) -> pd.DataFrame:
    """history.csv → DataFrame (one row per output step; strains as fractions, stresses in kPa)."""
    path = Path(path)
    if path.is_dir():
        path = path / "history.csv"
    df = pd.read_csv(path, comment="#")
    return df.reset_index(drop=True)
