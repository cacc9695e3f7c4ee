"""Readers for the Karlsruhe fine sand (KFS) laboratory database.

Two sources give the same :class:`LabTest`:

* the tidy CSV copy (``tests.csv`` plus ``TMD/``, ``TMU/``, ``TMU-MT-AP/``, ``OE/``; strains
  in %, stresses in kPa), read by :class:`LabDatabase`;
* the database's original whitespace ``.dat`` files (header lines, then numeric rows),
  read by :func:`read_dat`.

The data are *not* part of this package.  The folder is found, in this order, from the
``path`` argument, the environment variable ``LAMMPS_TRIAX_KFSDB``, or ``../shared/kfsdb``
next to the repository root.

Common curve schema (``LabTest.curve``, one row per measurement, original order kept):

=========  =======================================================================
column     meaning
=========  =======================================================================
eps_a      axial strain, fraction (not %), compression positive
eps_v      volumetric strain, fraction, > 0 = contraction (drained tests; NaN undrained)
q_kPa      deviator stress q = sigma_a - sigma_r (negative in extension)
p_kPa      effective mean stress p' = (sigma_a' + 2 sigma_r') / 3
u_kPa      pore-water pressure incl. back pressure (undrained; NaN otherwise)
e          void ratio (drained/OE: measured; undrained: e0 if known, else NaN)
=========  =======================================================================

Oedometer (OE) curves add ``sigma_a_kPa`` (vertical stress); their q, p are NaN because the
lateral stress was not measured, and eps_v = eps_a (no lateral strain).
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

EMIN: float = 0.677
"""Minimum void ratio of KFS (DIN 18126)."""
EMAX: float = 1.054
"""Maximum void ratio of KFS (DIN 18126)."""

ENV_VAR = "LAMMPS_TRIAX_KFSDB"
CURVE_COLUMNS: tuple[str, ...] = ("eps_a", "eps_v", "q_kPa", "p_kPa", "u_kPa", "e")

# column names of the tidy CSVs, in the tidy order
_TMD_COLS = ["eps1_pct", "epsv_pct", "eps3_pct", "epsq_pct", "e", "q_kPa", "p_kPa", "eta"]
_TMU_COLS = ["eps1_pct", "u_kPa", "sigma3_kPa", "sigma3_eff_kPa",
             "sigma1_kPa", "sigma1_eff_kPa", "p_kPa", "q_kPa"]
_OE_COLS = ["sigma1_kPa", "eps1_pct", "e"]
# column order of the original .dat files when the header cannot be read
_DAT_ORDER = {
    "TMD": _TMD_COLS,
    "TMU": _TMU_COLS,
    "TMU-MT": ["eps1_pct", "sigma3_kPa", "sigma3_eff_kPa", "sigma1_kPa", "sigma1_eff_kPa",
               "u_kPa", "p_kPa", "q_kPa"],
    "OE": _OE_COLS,
}
_DAT_ORDER["TMU-AP"] = _DAT_ORDER["TMU-MT"]
# header token of the .dat files -> tidy column name
_HEADER_TOKENS = {"eps1": "eps1_pct", "epsv": "epsv_pct", "eps3": "eps3_pct", "epsq": "epsq_pct",
                  "void ratio": "e", "porenzahl": "e", "e": "e", "q": "q_kPa", "p": "p_kPa",
                  "eta": "eta", "u": "u_kPa", "sigma3": "sigma3_kPa", "sigma3'": "sigma3_eff_kPa",
                  "sigma1": "sigma1_kPa", "sigma1'": "sigma1_eff_kPa"}


class LabDataError(ValueError):
    """Measured data that cannot be used as they are (a missing column, no e0 where it is needed)."""


#: where a test's curve lies in the KFS layout, by type (when tests.csv has no ``csv`` column)
LAYOUT_FOLDERS = {"TMU-MT": "TMU-MT-AP", "TMU-AP": "TMU-MT-AP"}
#: the columns of a tidy curve file that the common schema is made from, by type
NEEDED_COLUMNS = {"TMD": ("eps1_pct", "epsv_pct", "e", "q_kPa", "p_kPa"), "OE": ("eps1_pct", "e", "sigma1_kPa"),
                  "TMU": ("eps1_pct", "q_kPa", "p_kPa", "u_kPa")}


def numeric_rows(raw: pd.DataFrame, test_type: str, where: str) -> tuple[pd.DataFrame, list[int]]:
    """The rows of a tidy curve whose needed columns are all numbers, and the (1-based, header = 0)
    numbers of the rows dropped: non-numeric cells and NaN.  A missing column is a LabDataError."""
    cols = NEEDED_COLUMNS.get(test_type, NEEDED_COLUMNS["TMU"])
    missing = [c for c in cols if c not in raw.columns]
    if missing:
        raise LabDataError(f"{where}: no column {', '.join(missing)} (a {test_type} curve needs {', '.join(cols)})")
    out = raw.copy()
    for c in cols:
        out[c] = pd.to_numeric(out[c], errors="coerce")
    bad = out[list(cols)].isna().any(axis=1).to_numpy()
    if bad.all():
        raise LabDataError(f"{where}: no row with numbers in all of {', '.join(cols)}")
    return out[~bad].reset_index(drop=True), [int(i) + 1 for i in np.flatnonzero(bad)]


class LabDataMissing(FileNotFoundError):
    """The KFS database folder (or a file in it) is not where it was looked for."""

    def __init__(self, path: Path | str, what: str = "KFS lab database folder"):
        self.path = Path(path)
        super().__init__(
            f"{what} not found: {self.path}. Point to the tidy kfsdb folder (the one holding "
            f"tests.csv) with LabDatabase(path=...) or the environment variable {ENV_VAR}; "
            f"by default it is looked for at ../shared/kfsdb relative to the repository root.")


def default_kfsdb_path() -> Path:
    """Folder of the tidy database: ``$LAMMPS_TRIAX_KFSDB`` or ``<repo>/../shared/kfsdb``."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    return Path(__file__).resolve().parents[2] / ".." / "shared" / "kfsdb"


def relative_density(e: float | np.ndarray, emin: float = EMIN,
                     emax: float = EMAX) -> float | np.ndarray:
    """Relative density ``ID = (emax - e) / (emax - emin)`` (0 = loosest, 1 = densest)."""
    ID = (emax - np.asarray(e, dtype=float)) / (emax - emin)
    return float(ID) if ID.ndim == 0 else ID


def void_ratio(ID: float | np.ndarray, emin: float = EMIN,
               emax: float = EMAX) -> float | np.ndarray:
    """Inverse of :func:`relative_density`: ``e = emax - ID (emax - emin)``."""
    e = emax - np.asarray(ID, dtype=float) * (emax - emin)
    return float(e) if e.ndim == 0 else e


@dataclass
class LabTest:
    """One laboratory test in the common schema (see the module docstring)."""

    id: str
    type: str                 # TMD, TMU, TMU-MT, TMU-AP, OE
    drainage: str             # "drained" or "undrained"
    p0_kPa: float             # p' at the first row (NaN for OE)
    e0: float                 # initial void ratio (NaN where unknown)
    ID0: float                # relative density from e0 (NaN where unknown)
    curve: pd.DataFrame
    loading: str = ""         # "triaxial compression", "triaxial extension", "oedometric"
    source: str = ""          # file the data came from
    meta: dict = field(default_factory=dict)

    @property
    def is_drained(self) -> bool:
        return self.drainage == "drained"

    @property
    def kind(self) -> str:
        """Feature family: ``"drained"``, ``"undrained"`` or ``"oedometric"``."""
        return "oedometric" if self.type == "OE" else self.drainage


def _test_type(test_id: str) -> str:
    for t in ("TMU-MT", "TMU-AP", "TMD", "TMU", "OE"):
        if test_id.upper().startswith(t):
            return t
    raise ValueError(f"cannot tell the test type from the id {test_id!r}; pass test_type=")


def _curve_from_tidy(df: pd.DataFrame, test_type: str, e0: float) -> pd.DataFrame:
    """Convert tidy-CSV columns (strain in %) to the common schema (strain as fraction)."""
    n = len(df)
    nan = np.full(n, np.nan)
    eps_a = df["eps1_pct"].to_numpy(float) / 100.0
    if test_type == "TMD":
        out = {"eps_a": eps_a, "eps_v": df["epsv_pct"].to_numpy(float) / 100.0,
               "q_kPa": df["q_kPa"].to_numpy(float), "p_kPa": df["p_kPa"].to_numpy(float),
               "u_kPa": nan, "e": df["e"].to_numpy(float)}
    elif test_type == "OE":
        out = {"eps_a": eps_a, "eps_v": eps_a.copy(), "q_kPa": nan, "p_kPa": nan.copy(),
               "u_kPa": nan.copy(), "e": df["e"].to_numpy(float),
               "sigma_a_kPa": df["sigma1_kPa"].to_numpy(float)}
    else:
        out = {"eps_a": eps_a, "eps_v": nan, "q_kPa": df["q_kPa"].to_numpy(float),
               "p_kPa": df["p_kPa"].to_numpy(float), "u_kPa": df["u_kPa"].to_numpy(float),
               "e": np.full(n, e0)}
    return pd.DataFrame(out)


def _make_test(test_id: str, test_type: str, raw: pd.DataFrame, e0: float | None,
               source: str, meta: dict | None = None) -> LabTest:
    if test_type in ("TMD", "OE"):
        e0 = float(raw["e"].iloc[0]) if e0 is None or not np.isfinite(e0) else float(e0)
    e0 = float("nan") if e0 is None else float(e0)
    curve = _curve_from_tidy(raw, test_type, e0)
    if test_type == "OE":
        p0, drainage, loading = float("nan"), "drained", "oedometric"
    else:
        p0 = float(curve["p_kPa"].iloc[0])
        drainage = "drained" if test_type == "TMD" else "undrained"
        loading = "triaxial compression" if curve["eps_a"].iloc[-1] >= 0 else "triaxial extension"
    ID0 = relative_density(e0) if np.isfinite(e0) else float("nan")
    return LabTest(id=test_id, type=test_type, drainage=drainage, p0_kPa=p0, e0=e0, ID0=ID0,
                   curve=curve, loading=loading, source=source, meta=dict(meta or {}))


class LabDatabase:
    """The tidy KFS database folder.

    >>> db = LabDatabase()              # $LAMMPS_TRIAX_KFSDB or ../shared/kfsdb  # doctest: +SKIP
    >>> db.load("TMD8").e0              # doctest: +SKIP
    0.858911
    """

    def __init__(self, path: Path | str | None = None):
        self.path = Path(path).expanduser() if path is not None else default_kfsdb_path()
        if not (self.path / "tests.csv").is_file():
            raise LabDataMissing(self.path)
        self._tests: pd.DataFrame | None = None

    def _read(self, name: str) -> pd.DataFrame:
        f = self.path / name
        if not f.is_file():
            raise LabDataMissing(f, what=f"KFS database file {name!r}")
        return pd.read_csv(f)

    def tests(self) -> pd.DataFrame:
        """``tests.csv``: one row of metadata per test (p0, e0, ID0, n_rows, csv, ...)."""
        if self._tests is None:
            self._tests = self._read("tests.csv")
        return self._tests.copy()

    def ids(self, test_type: str | None = None) -> list[str]:
        """Test ids in database order, optionally of one type (TMD, TMU, TMU-MT, TMU-AP, OE)."""
        t = self.tests()
        if test_type is not None:
            t = t[t["type"] == test_type]
        return list(t["test_id"])

    def characteristics(self) -> pd.DataFrame:
        """``characteristics.csv`` as computed by the database's own ``characterize.py``."""
        return self._read("characteristics.csv")

    def stiffness_exponents(self) -> pd.DataFrame:
        """``stiffness_exponents.csv`` (fits of E ~ p0^n over density groups)."""
        return self._read("stiffness_exponents.csv")

    def load(self, test_id: str) -> LabTest:
        """One test as a :class:`LabTest` (e0: first row for TMD/OE, else ``tests.csv``)."""
        t = self.tests()
        row = t[t["test_id"] == test_id]
        if row.empty:
            raise KeyError(f"unknown test id {test_id!r}; known: {', '.join(t['test_id'])}")
        r = row.iloc[0]
        typ = str(r["type"]) if "type" in r.index and isinstance(r["type"], str) else _test_type(test_id)
        csv = r.get("csv")
        if not isinstance(csv, str) or not csv:      # the KFS layout: <type folder>/<id>.csv
            csv = f"{LAYOUT_FOLDERS.get(typ, typ)}/{test_id}.csv"
        raw, dropped = numeric_rows(self._read(csv), typ, str(self.path / csv))
        # TMD/OE: e0 from the file's first row (full precision); undrained: from tests.csv
        e0 = None if typ in ("TMD", "OE") else float(pd.to_numeric(pd.Series([r.get("e0")]), errors="coerce").iloc[0])
        meta = r.to_dict() | {"csv": csv}
        if dropped:
            meta["dropped_rows"] = dropped
            import warnings
            warnings.warn(f"{test_id}: {len(dropped)} rows of {csv} hold non-numbers or NaN and are dropped "
                          f"(data rows {', '.join(map(str, dropped[:8]))}{', ...' if len(dropped) > 8 else ''})",
                          stacklevel=2)
        return _make_test(test_id, typ, raw, e0, source=str(self.path / csv), meta=meta)


def _header_columns(lines: list[str]) -> list[str] | None:
    """Tidy column names from the first header line whose every token is known."""
    for line in lines:
        s = line.replace("**", " ").strip()
        s = re.sub(r"eta\s*=\s*q\s*/\s*p", "eta", s, flags=re.I)
        toks = re.findall(r"void\s+ratio|\S+", s, flags=re.I)
        names = [_HEADER_TOKENS.get(re.sub(r"\s+", " ", t.lower())) for t in toks]
        if names and all(names):
            return names  # type: ignore[return-value]
    return None


def _parse_dat(text: str) -> tuple[list[str], np.ndarray]:
    head: list[str] = []
    rows: list[list[float]] = []
    for line in text.replace("\r", "").split("\n"):
        toks = line.split()
        if not toks:
            continue
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            if rows:
                raise ValueError(f"non-numeric line after the data: {line!r}") from None
            head.append(line)
            continue
        rows.append(vals)
    if not rows:
        raise ValueError("no numeric rows")
    if len({len(r) for r in rows}) != 1:
        raise ValueError("rows have different numbers of columns")
    return head, np.asarray(rows, dtype=float)


def read_dat(path: Path | str, test_type: str | None = None, test_id: str | None = None,
             e0: float | None = None) -> LabTest:
    """Read one original ``.dat`` file of the database into a :class:`LabTest`.

    The column order is taken from the header line (tokens ``eps1 epsv eps3 epsq void ratio
    q p eta=q/p``, ``... Porenzahl ...``, ``eps1 u sigma3 sigma3' sigma1 sigma1' p q``, etc.).
    If no header line can be read, the database's order for the test type is assumed; note
    that TMU-MT/TMU-AP files list ``eps1 sigma3 sigma3' sigma1 sigma1' u p q``, unlike TMU.
    ``test_id`` defaults to the file stem and ``test_type`` to the id's prefix. For undrained
    tests (no void-ratio column) ``e0`` may be given; otherwise it is NaN.
    """
    path = Path(path)
    if not path.is_file():
        raise LabDataMissing(path, what="KFS .dat file")
    test_id = test_id or path.stem
    test_type = test_type or _test_type(test_id)
    if test_type not in _DAT_ORDER:
        raise ValueError(f"unknown test type {test_type!r}")
    head, data = _parse_dat(path.read_bytes().decode("latin-1"))
    names = _header_columns(head) or _DAT_ORDER[test_type]
    if len(names) != data.shape[1]:
        raise ValueError(f"{path}: {data.shape[1]} columns, header/type gives {len(names)}")
    expected = _TMD_COLS if test_type == "TMD" else _OE_COLS if test_type == "OE" else _TMU_COLS
    if sorted(names) != sorted(expected):
        raise ValueError(f"{path}: columns {names} do not fit a {test_type} test")
    raw = pd.DataFrame(data, columns=names)[expected]
    return _make_test(test_id, test_type, raw, e0, source=str(path))
