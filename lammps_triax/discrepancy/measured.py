"""The measured tests of a diagnosis: read from a tidy KFS-layout folder (``tests.csv``) or a
folder of the database's ``.dat`` files, and the reference state the matching aims at."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Optional

import numpy as np

from lammps_triax.lab.kfsdb import LabDatabase, LabDataError, LabDataMissing, read_dat


def load_measured(path, ids: Optional[Sequence[str]] = None) -> list:
    """Measured tests from a tidy KFS-layout folder (``tests.csv``) or a folder of ``.dat`` files.

    Without ``ids``: every triaxial compression test (TMD, TMU) of the folder."""
    path = Path(path)
    if (path / "tests.csv").is_file():
        db = LabDatabase(path)
        t = db.tests()
        if ids is None:
            t = t[t["type"].isin(["TMD", "TMU"]) & (t.get("loading", "triaxial compression") == "triaxial compression")]
            ids = list(t["test_id"])
        try:
            return [db.load(i) for i in ids]
        except KeyError as exc:          # an unknown test id: one line, not a KeyError's repr
            raise LabDataError(str(exc.args[0]) if exc.args else str(exc)) from None
    if not path.is_dir():
        raise LabDataMissing(path, what="measured data folder")
    files = {f.stem: f for f in sorted(path.rglob("*.dat"))}
    if not files:
        raise LabDataMissing(path, what="measured data (tests.csv or .dat files)")
    ids = list(ids) if ids is not None else [k for k in files if k.upper().startswith(("TMD", "TMU"))]
    missing = [i for i in ids if i not in files]
    if missing:
        raise LabDataError(f"no .dat file for {', '.join(missing)} under {path}")
    return [read_dat(files[i]) for i in ids]


def target_rd(test) -> float:
    """Relative density to match: the data's ID0 column where given, else ID0 from e0 (KFS limits)."""
    v = test.meta.get("ID0") if test.meta else None
    return float(v) if v is not None and np.isfinite(float(v)) else float(test.ID0)


def nominal_p0_kPa(test) -> float:
    """The test's nominal p′0 (tests.csv ``p0_nominal_kPa``), else its first row's p′ to 0.1 kPa."""
    v = test.meta.get("p0_nominal_kPa") if test.meta else None
    return float(v) if v is not None and np.isfinite(float(v)) else round(float(test.p0_kPa), 1)
