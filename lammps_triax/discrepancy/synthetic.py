"""Synthetic "measured" data made with the simulator itself, written in the tidy layout of the
KFS database (``tests.csv`` plus ``TMD/``, ``TMU/``), so that the diagnosis pipeline reads
them exactly as it reads lab data (:class:`lammps_triax.lab.kfsdb.LabDatabase`).

Measurement noise is added to the measured channels, as a lab would have it: Gaussian,
independent per row, with standard deviations ``q_kPa``, ``p_kPa`` (undrained: p′ through
the pore pressure) and ``eps_v`` (volume change).  Strains are in % in the files.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.curves import mean_curve
from lammps_triax.discrepancy.design import PlannedTest, Simulate, spec_for_test, sweep_simulate
from lammps_triax.discrepancy.features import curve_from_history
from lammps_triax.discrepancy.matching import density_lookups, prepared_void_ratio
from lammps_triax.model.constants import LIMIT_P_KPA, MU_DENSE, MU_LOOSE

#: back pressure written into the synthetic undrained files (kPa), as in TMU1–12
BACK_PRESSURE_KPA = 200.0


@dataclass
class Noise:
    """Standard deviations of the measurement noise per row."""

    q_kPa: float = 0.5
    p_kPa: float = 0.5
    eps_v: float = 2e-5


@dataclass
class SyntheticTest:
    """One synthetic test: a curve in the common schema plus what a lab would report."""

    id: str
    kind: str                    # "drained" or "undrained"
    curve: pd.DataFrame          # common schema (eps_a, eps_v, q_kPa, p_kPa, e)
    e0: float
    ID0: float                   # relative density against the generating model's own limit void ratios
    meta: dict = field(default_factory=dict)

    @property
    def p0_kPa(self) -> float:
        return float(self.curve["p_kPa"].iloc[0])


def with_noise(curve: pd.DataFrame, kind: str, rng: np.random.Generator, noise: Noise = Noise()) -> pd.DataFrame:
    """The curve with measurement noise on q, eps_v (drained) or q, p′ (undrained); the first row
    (the reference state) is kept exact, as a lab re-zeroes its transducers there."""
    c = curve.copy().reset_index(drop=True)
    n = len(c)
    eq = rng.normal(0.0, noise.q_kPa, n)
    eq[0] = 0.0
    c["q_kPa"] = c["q_kPa"] + eq
    if kind == "drained":
        ev = rng.normal(0.0, noise.eps_v, n)
        ev[0] = 0.0
        c["eps_v"] = c["eps_v"] + ev
        c["p_kPa"] = c["p_kPa"].iloc[0] + (c["q_kPa"] - c["q_kPa"].iloc[0]) / 3.0   # constant cell pressure
    else:
        ep = rng.normal(0.0, noise.p_kPa, n)
        ep[0] = 0.0
        c["p_kPa"] = c["p_kPa"] + ep
    return c


def tidy_table(t: SyntheticTest) -> pd.DataFrame:
    """The test as a tidy KFS CSV table (strains in %)."""
    c = t.curve
    ea = c["eps_a"].to_numpy(float) * 100.0
    q, p = c["q_kPa"].to_numpy(float), c["p_kPa"].to_numpy(float)
    if t.kind == "drained":
        ev = c["eps_v"].to_numpy(float) * 100.0
        e3 = (ev - ea) / 2.0
        return pd.DataFrame({"eps1_pct": ea, "epsv_pct": ev, "eps3_pct": e3, "epsq_pct": 2.0 / 3.0 * (ea - e3),
                             "e": t.e0 - (1.0 + t.e0) * ev / 100.0, "q_kPa": q, "p_kPa": p, "eta": q / p})
    s3_eff, s1_eff = p - q / 3.0, p + 2.0 * q / 3.0
    s3 = np.full(len(c), t.p0_kPa + BACK_PRESSURE_KPA)          # constant total cell pressure
    u = s3 - s3_eff
    return pd.DataFrame({"eps1_pct": ea, "u_kPa": u, "sigma3_kPa": s3, "sigma3_eff_kPa": s3_eff,
                         "sigma1_kPa": s3 + q, "sigma1_eff_kPa": s1_eff, "p_kPa": p, "q_kPa": q})


def write_measured(folder, tests: Sequence[SyntheticTest]) -> Path:
    """Write the tests as a tidy database folder (``tests.csv``, ``TMD/<id>.csv``, ``TMU/<id>.csv``)."""
    folder = Path(folder)
    rows = []
    for t in tests:
        typ = "TMD" if t.kind == "drained" else "TMU"
        (folder / typ).mkdir(parents=True, exist_ok=True)
        rel = f"{typ}/{t.id}.csv"
        tidy_table(t).to_csv(folder / rel, index=False, float_format="%.10g")
        rows.append({"test_id": t.id, "type": typ, "drainage": t.kind, "loading": "triaxial compression",
                     "p0_kPa": t.p0_kPa, "p0_nominal_kPa": round(t.p0_kPa), "e0": t.e0, "ID0": t.ID0,
                     "n_rows": len(t.curve), "csv": rel, **t.meta})
    pd.DataFrame(rows).to_csv(folder / "tests.csv", index=False)
    return folder


# ----------------------------------------------------------------------------- generating
@dataclass(frozen=True)
class TestDef:
    """A synthetic test to make: id, drained/undrained, p′0 (kPa), the preparation friction
    that sets its density, strain to shear to, and the seeds of its specimens."""

    __test__ = False      # not a pytest test class, despite its name

    id: str
    kind: str
    p0_kPa: float
    mu_prep: float
    eps_end: float
    seeds: tuple[int, ...]


def generate(model, defs, out, rate: float, rng: np.random.Generator, noise: Noise = Noise(),
             limit_mus=(MU_DENSE, MU_LOOSE), limit_seeds=(1,), jobs: int = 2, runs_dir=None,
             limit_p_kPa: float = LIMIT_P_KPA, simulate: Simulate = sweep_simulate) -> list[SyntheticTest]:
    """Simulate every test with ``model`` (a RunSpec: the "true" material) and add measurement noise.

    A test is the mean curve of its specimens (:func:`~.curves.mean_curve`): a lab specimen
    holds far more grains than a DEM sample, so its response scatters less than one DEM
    specimen's; several DEM specimens stand in for it.  Its relative density is taken against
    the model's *own* limit void ratios (as a lab reports RD against its sand's limits):
    compressions at μ_prep = ``limit_mus`` at ``limit_p_kPa``.  Runs go through ``simulate`` (default:
    LAMMPS) to ``runs_dir`` (default OUT/runs)."""
    from lammps_triax.workflows.executor import using
    with using(jobs):   # one cluster for the limits and the tests
        return _generate(model, defs, out, rate, rng, noise, limit_mus, limit_seeds, jobs, runs_dir, limit_p_kPa,
                         simulate)


def _generate(model, defs, out, rate, rng, noise, limit_mus, limit_seeds, jobs, runs_dir, limit_p_kPa, simulate):
    out = Path(out)
    runs = Path(runs_dir) if runs_dir else out / "runs"
    limits = density_lookups(model, [limit_p_kPa], limit_mus, limit_seeds, runs / "matching", jobs, limit_p_kPa,
                             simulate=simulate)
    lim = limits[limit_p_kPa]
    jobs_ = [(d, s, spec_for_test(model, PlannedTest(d.id, d.kind, d.p0_kPa, float("nan"), float("nan"), d.eps_end,
                                                mu_prep=d.mu_prep), s, rate, tag="measured"))
             for d in defs for s in d.seeds]
    res = simulate([j[2] for j in jobs_], runs, jobs)
    curves: dict[str, list] = {}
    e_prep: dict[str, list] = {}
    for (d, s, _), r in zip(jobs_, res):
        if not r.ok:
            raise RuntimeError(f"synthetic test {d.id}, seed {s} failed: {r.error}")
        curves.setdefault(d.id, []).append(curve_from_history(r.history, d.kind))
        e_prep.setdefault(d.id, []).append(prepared_void_ratio(r.history))
    tests = []
    for d in defs:
        c = mean_curve(curves[d.id])
        e0 = float(np.mean(e_prep[d.id]))          # as prepared (before the shearing friction is set)
        tests.append(SyntheticTest(d.id, d.kind, with_noise(c, d.kind, rng, noise), e0, lim.rd(e0),
                                   meta={"specimens": len(d.seeds)}))
    return tests
