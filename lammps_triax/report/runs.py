"""Finished run folders as the report reads them: status, density, rate, shear rows, lab match.

A run folder is one ``OUT/<program>/<run>/`` of ``lammps-triax run`` (``run.json`` + ``history.csv``,
``cycles.csv`` for cyclic stages).  :func:`collect` expands folders of run folders (a program's
folder, a whole ``OUT``) and refuses, with one line, a folder that holds no run.

Relative density of a DEM sample, RD = (e_max − e0)/(e_max − e_min) against the DEM's own limit
void ratios (:mod:`lammps_triax.workflows.preparation`), comes from, in this order: the calibration note a
``target_rd`` run carries in run.json (``preparation: ... RD 0.551 (DEM limits ...)``), a
``limits.json`` ({boundary: {"e_min", "e_max"}}) in the folder or up to two levels above it, or
the compressions cached in ``OUT/_preparation`` (read only, never computed here).
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd

from lammps_triax.postprocess.run import history_with_stage_index
from lammps_triax.lab.kfsdb import relative_density
from lammps_triax.model.validation import SpecError
from lammps_triax.model.record import RunRecord, RunRecordError

SHEAR_KINDS = ("drained", "undrained", "cyclic")
LIMITS_FILE = "limits.json"
_RD_NOTE = re.compile(r"e0 ([0-9.]+), RD ([-0-9.]+) \(DEM limits")


class ReportError(SpecError):
    """A folder the report cannot read (no run.json, no history): the CLI prints one line, exit 2."""


@dataclass
class RunResult:
    """One run folder, read once."""

    path: Path
    record: dict
    history: pd.DataFrame                 # history.csv with stage_index
    cycles: Optional[pd.DataFrame] = None
    limits: Optional[dict] = None         # {"e_min", "e_max"} of its boundary, if known
    stage_kind: str = ""                  # the first shear stage's kind ("" if none)
    stage_index: int = 0

    @property
    def name(self) -> str:
        return str(self.record.get("name", self.path.name))

    @property
    def program(self) -> str:
        return self.path.parent.name

    @property
    def key(self) -> str:
        return f"{self.program}/{self.name}"

    @property
    def status(self) -> str:
        return str(self.record.get("status", "unknown"))

    @property
    def complete(self) -> bool:
        """Every stage of the plan finished (status 'complete')."""
        return self.status == "complete"

    @property
    def reason(self) -> str:
        return str(self.record.get("reason") or "")

    @property
    def spec(self) -> dict:
        return self.record.get("spec", {})

    @property
    def boundary(self) -> str:
        return self.spec.get("sample", {}).get("boundary", "periodic")

    @property
    def p0_kPa(self) -> float:
        return float(self.spec.get("sample", {}).get("p0", np.nan)) / 1e3

    @property
    def compare_with(self) -> Optional[str]:
        return self.spec.get("compare_with")

    @property
    def e0(self) -> float:
        """Void ratio at the start of the first shear stage (the end of the preparation)."""
        prep = [s for s in self.record.get("stages", []) if s.get("kind") in ("compress", "equilibrate")
                and s.get("complete")]
        return float(prep[-1]["e"]) if prep else float("nan")

    @property
    def rd(self) -> float:
        m = _RD_NOTE.search(self.spec.get("notes", "") or "")
        if m:
            return float(m.group(2))
        if self.limits and np.isfinite(self.e0):
            return float(relative_density(self.e0, self.limits["e_min"], self.limits["e_max"]))
        return float("nan")

    @property
    def shear(self) -> pd.DataFrame:
        """Rows of the first shear stage (strains from its start, as history.csv writes them)."""
        return self.history[self.history.stage_index == self.stage_index].reset_index(drop=True)

    @property
    def rate(self) -> dict:
        """The first shear stage's rate (1/s), I, where it came from and whether I is in the checked range."""
        for st in self.record.get("plan", {}).get("stages", []):
            if st.get("index") == self.stage_index:   # run.json's plan holds the stage's rate record flat
                return {"rate": st.get("rate"), "I": st.get("inertial_number"), "from": st.get("rate_from"),
                        "verified": st.get("rate_verified")}
        return {}

    @property
    def cyclic_summary(self) -> Optional[dict]:
        cyc = self.record.get("summary", {}).get("cyclic")
        return cyc[0] if isinstance(cyc, list) and cyc else cyc

    def label(self, with_status: bool = True) -> str:
        """'DEM TMD8_RD055, RD 0.55' (+ the status where the run is not complete)."""
        rd = self.rd
        text = f"DEM {self.name}" + (f", RD {rd:.2f}" if np.isfinite(rd) else f", e0 {self.e0:.3f}")
        return text + (f" [{self.status.upper()}: {self.reason or 'not finished'}]"
                       if with_status and not self.complete else "")


def _limits_near(folder: Path, boundary: str) -> Optional[dict]:
    for d in (folder, folder.parent, folder.parent.parent):
        f = d / LIMITS_FILE
        if f.is_file():
            lim = json.loads(f.read_text()).get(boundary)
            if lim:
                return {"e_min": float(lim["e_min"]), "e_max": float(lim["e_max"])}
    return None


def cached_limits(record: dict, cache_dir: Path) -> Optional[dict]:
    """e_min, e_max of a run's cloud from the compressions cached in ``cache_dir`` (no new run)."""
    from lammps_triax.workflows.preparation import LimitSettings, Store
    from lammps_triax.model.specs import run_spec_from_dict
    if not cache_dir.is_dir():
        return None
    try:
        spec = run_spec_from_dict({k: v for k, v in record["spec"].items() if k != "notes"})
        store = Store(spec, cache_dir)
    except (SpecError, KeyError, TypeError):
        return None
    s = LimitSettings()
    dense, loose = store.find(s.mu_dense, [s.p]), store.find(s.mu_loose, [s.p])
    if not dense or not loose:
        return None
    return {"e_min": float(dense[0]["e"]), "e_max": float(loose[0]["e"])}


def read_run(folder) -> RunResult:
    """One run folder; ReportError (one line) when it is not one."""
    folder = Path(folder)
    rec_path = folder / "run.json"
    if not rec_path.is_file():
        raise ReportError(f"{folder}: no run.json (not a run folder of lammps-triax run)")
    try:
        record = RunRecord.read(rec_path).to_dict()
    except RunRecordError as exc:
        raise ReportError(str(exc)) from None
    if not (folder / "history.csv").is_file():
        raise ReportError(f"{folder}: run.json but no history.csv (status {record.get('status', '?')})")
    h = history_with_stage_index(folder)
    plans = record.get("plan", {}).get("stages", [])
    first = next((s for s in plans if s.get("kind") in SHEAR_KINDS), None)
    cyc = folder / "cycles.csv"
    res = RunResult(folder, record, h, pd.read_csv(cyc) if cyc.is_file() else None,
                    stage_kind=first["kind"] if first else "", stage_index=int(first["index"]) if first else 0)
    res.limits = _limits_near(folder, res.boundary)
    if res.limits is None and not _RD_NOTE.search(res.spec.get("notes", "") or ""):
        res.limits = cached_limits(record, folder.parent.parent / "_preparation")
    return res


def run_folders(paths) -> list[Path]:
    """Run folders in ``paths``: each a run folder, or a folder of run folders up to two levels
    down (``_preparation`` and other ``_`` folders left out)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            raise ReportError(f"{p}: no such folder")
        if (p / "run.json").is_file():
            out.append(p)
            continue
        found = sorted(q.parent for q in list(p.glob("*/run.json")) + list(p.glob("*/*/run.json"))
                       if not any(part.startswith("_") for part in q.relative_to(p).parts))
        if not found:
            raise ReportError(f"{p}: no run.json in it or in its sub-folders (give run folders of lammps-triax run)")
        out += found
    return list(dict.fromkeys(out))


@dataclass
class RunSet:
    """The runs of a report, by key ``program/run``."""

    runs: dict = field(default_factory=dict)

    @classmethod
    def read(cls, paths) -> "RunSet":
        return cls({r.key: r for r in map(read_run, run_folders(paths))})

    def get(self, program: str, name: str) -> Optional[RunResult]:
        return self.runs.get(f"{program}/{name}")

    def of_kind(self, kind: str) -> list[RunResult]:
        return [r for r in self.runs.values() if r.stage_kind == kind]

    def incomplete(self) -> list[RunResult]:
        return [r for r in self.runs.values() if not r.complete]


def write_limits_json(limits_csv, path) -> Path:
    """``limits.json`` ({boundary: {e_min, e_max, p_kPa}}) from the ``limits.csv`` of ``lammps-triax limits``."""
    from lammps_triax.io import atomic_write_json
    t = pd.read_csv(limits_csv)
    t = t[t["limit"].isin(("e_min", "e_max"))]       # the first row of each μ_prep series
    out = {}
    for b, g in t.groupby("boundary"):
        lim = dict(zip(g["limit"], g["e"]))
        out[str(b)] = {"e_min": float(lim["e_min"]), "e_max": float(lim["e_max"]), "p_kPa": float(g.p_kPa.iloc[0])}
    atomic_write_json(path, out)
    return Path(path)
