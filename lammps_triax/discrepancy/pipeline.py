"""``lammps-triax diagnose``: what the simulation gets wrong, why, the fix, and what the fix gains.

Given measured triaxial tests (a tidy KFS-layout folder, or a folder of the database's
original ``.dat`` files) and a baseline program, :func:`diagnose` runs five steps:

1. **Compare.**  Every selected test is simulated with the baseline model, once per seed
   (seeds are replicate specimens), prepared at the test's p′0 and density (matching below),
   sheared to the test's strain (capped at ``max_strain``).  Per test: curve errors
   (:func:`~lammps_triax.discrepancy.features.curve_errors`) and features
   (:func:`curve_features`); across tests: the stiffness exponent n of E ∝ p′0^n per density
   group and the slope of the peak friction angle against relative density per pressure.
2. **Show what is wrong.**  Every feature's discrepancy in units of the seed scatter σ,
   ``z = (measured − mean over seeds) / σ``, ranked by |z|, with overlay figures.  σ is pooled
   over the tests of one kind (see :func:`noise_table`).
3. **Name the cause.**  For every candidate of :mod:`.mechanisms` a signature sweep: the
   baseline runs repeated with the mechanism's primary parameter stepped (paired seeds), giving
   the change of the ranking features per unit parameter; :func:`~.ranking.rank_mechanisms`
   fits each signature to the discrepancy vector (weighted least squares, noise units
   σ_d = √(σ² (1 + 1/n_seeds) + σ_lab²): the measured specimen scatters like a seed, the
   baseline is a mean of n_seeds) and names the winner with its explained fraction (score)
   and the runner-up, or says "no significant discrepancy" / "not explained".
4. **Extend and calibrate.**  The winner is switched on and its parameter(s) fitted on the
   calibration tests with scipy (bounded Brent for one parameter, Nelder–Mead for more) on
   the mean curve error, starting from the ranking's linear estimate; every evaluation is kept.
5. **Measure the gain** on the held-out tests: curve error before (baseline) and after
   (calibrated) per test, mean over seeds ± seed scatter, and ``gain = 1 − after/before``.

Density matching (recorded in diagnosis.json): ``relative_density`` (the study's method: the
DEM sample gets the test's relative density against the DEM's *own* limit void ratios, since
spheres cannot reach sand void ratios) or ``void_ratio`` (the same e0).  Both go through a
lookup e0(μ_prep) at each p′0, calibrated once from compressions of the baseline model at
the friction values of ``mu_grid``, with the limits e_min (μ_prep = 0) and e_max (the largest,
0.51 in the study) at ``limit_p_kPa`` (100 kPa, as in the study), cached in the output folder; the target RD uses the test's ``ID0`` column where
the data give one (lab data: against the lab limits; synthetic data: against the generating
model's limits), else ID0 from e0 and the KFS limits.  The preparation friction found for a
test is kept in every sweep and calibration run (the preparation protocol is held fixed).

Outputs: ``OUT/diagnosis.json``, ``OUT/report.md``, ``OUT/figures/*.png`` and the run folders
under ``OUT/runs`` (reused when the same spec is asked again).
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import pandas as pd

from lammps_triax.model.specs import Compress, Drained, Equilibrate, RunSpec, Undrained
from lammps_triax.discrepancy.features import (curve_errors, curve_from_history, drained_features, friction_density_trend,
                       secant_modulus_MPa, stiffness_exponent, undrained_features)
from lammps_triax.discrepancy.mechanisms import MECHANISMS, Context, get, library_table, runnable
from lammps_triax.discrepancy.ranking import RankingResult, rank_mechanisms

Matching = Literal["relative_density", "void_ratio"]
#: axial strains at which q (and eps_v or p′) become features, where the curves reach them
STRAIN_POINTS = (0.005, 0.01, 0.02, 0.05, 0.10, 0.20)
#: features that enter the discrepancy vector of the ranking (besides the strain points)
RANK_FEATURES = {"drained": ("E01_MPa", "E50_MPa", "eta_peak", "dil_min", "eps_v_max"),
                 "undrained": ("E01_MPa", "p_min_kPa")}
#: features that say nothing about the model (reference state, void ratio: matched by RD, not e)
NOT_COMPARED = ("q0_kPa", "p0_kPa", "eps_a_end", "e_end")
#: noise floor of a feature: relative for stresses and moduli, absolute for the rest
REL_FLOOR = 0.01
ABS_FLOOR = {"eps_v": 1e-4, "eta": 0.005, "dil": 0.01, "phi": 0.2}


@dataclass
class Options:
    """Settings of a diagnosis (all recorded in diagnosis.json)."""

    tests: Optional[list[str]] = None          # test ids (default: every triaxial compression test found)
    calibrate: Optional[list[str]] = None      # calibration subset (default: drained tests at the p′0 nearest 200 kPa)
    seeds: tuple[int, ...] = (1, 2, 3)         # replicate specimens of every simulated test
    signature_seeds: Optional[tuple[int, ...]] = None    # default: the first two seeds
    calibration_seeds: Optional[tuple[int, ...]] = None  # default: the first two seeds
    max_strain: float = 0.25                   # shear no further than this (fraction)
    rate: Optional[float] = None               # shearing strain rate (1/s); default: the program's
    matching: Matching = "relative_density"
    mu_grid: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.3, 0.51)
    matching_seeds: Optional[tuple[int, ...]] = None     # seeds of the density lookup (default: all seeds)
    mu_resolution: float = 0.005               # matched μ_prep is rounded to this
    density_step: float = 0.05                 # μ_prep step of the density signature (the matching nuisance)
    limit_p_kPa: Optional[float] = 100.0       # pressure of the DEM limit void ratios (the study's); None: each p′0
    density: Literal["lookup", "per_specimen"] = "lookup"   # per_specimen: lammps_triax.workflows.preparation per seed
    mechanisms: Optional[list[str]] = None     # candidates (default: every runnable one)
    p_ref: Optional[float] = None              # Pa, Hertz switch-on pressure (default: geometric mean of the p′0)
    alpha: float = 0.05
    maxiter: int = 10                          # optimiser evaluations
    jobs: int = 2
    scheduler: Optional[str] = None            # a Dask scheduler or cluster spec (lammps_triax.workflows.executor)
    lab_noise_rel: float = 0.01                # measurement noise of lab features (relative, stresses and moduli)
    lab_noise_abs: float = 1e-4                # ... and absolute, strains
    measured_scatter: float = 1.0              # specimen scatter of the measured data / that of one DEM seed
    figures: bool = True
    runs_dir: Optional[str] = None             # folder of the run folders (default OUT/runs); share it to reuse runs

    def resolved(self) -> "Options":
        o = dataclasses.replace(self)
        o.seeds = tuple(self.seeds)
        if len(o.seeds) < 2:
            raise ValueError("at least two seeds are needed: their scatter is the noise level")
        o.signature_seeds = tuple(self.signature_seeds or o.seeds[:2])
        o.calibration_seeds = tuple(self.calibration_seeds or o.seeds[:2])
        o.matching_seeds = tuple(self.matching_seeds or o.seeds)
        o.mechanisms = list(self.mechanisms or runnable())
        for m in o.mechanisms:
            if not get(m).runnable:
                raise ValueError(f"mechanism {m} is not runnable: {get(m).note}")
        return o


# ============================================================================ data
def load_measured(path, ids: Optional[Sequence[str]] = None) -> list:
    """Measured tests from a tidy KFS-layout folder (``tests.csv``) or a folder of ``.dat`` files.

    Without ``ids``: every triaxial compression test (TMD, TMU) of the folder."""
    from lammps_triax.lab.kfsdb import LabDatabase, LabDataMissing, read_dat
    path = Path(path)
    if (path / "tests.csv").is_file():
        db = LabDatabase(path)
        t = db.tests()
        if ids is None:
            t = t[t["type"].isin(["TMD", "TMU"]) & (t.get("loading", "triaxial compression") == "triaxial compression")]
            ids = list(t["test_id"])
        return [db.load(i) for i in ids]
    if not path.is_dir():
        raise LabDataMissing(path, what="measured data folder")
    files = {f.stem: f for f in sorted(path.rglob("*.dat"))}
    if not files:
        raise LabDataMissing(path, what="measured data (tests.csv or .dat files)")
    ids = list(ids) if ids is not None else [k for k in files if k.upper().startswith(("TMD", "TMU"))]
    missing = [i for i in ids if i not in files]
    if missing:
        raise KeyError(f"no .dat file for {', '.join(missing)} under {path}")
    return [read_dat(files[i]) for i in ids]


def target_rd(test) -> float:
    """Relative density to match: the data's ID0 column where given, else ID0 from e0 (KFS limits)."""
    v = test.meta.get("ID0") if test.meta else None
    return float(v) if v is not None and np.isfinite(float(v)) else float(test.ID0)


def nominal_p0_kPa(test) -> float:
    v = test.meta.get("p0_nominal_kPa") if test.meta else None
    return float(v) if v is not None and np.isfinite(float(v)) else round(float(test.p0_kPa), 1)


# ============================================================================ features
def _label(eps: float) -> str:
    return f"{100 * eps:g}pct".replace(".", "p")


def strain_points(eps_end: float) -> tuple[float, ...]:
    return tuple(s for s in STRAIN_POINTS if s <= 0.98 * eps_end)


def _at(curve: pd.DataFrame, col: str, eps: float) -> float:
    ea, y = curve["eps_a"].to_numpy(float), curve[col].to_numpy(float)
    hit = np.flatnonzero(ea >= eps)
    if hit.size == 0:
        return float("nan")
    k = int(hit[0])
    if k == 0 or ea[k] == ea[k - 1]:
        return float(y[k])
    return float(y[k - 1] + (y[k] - y[k - 1]) * (eps - ea[k - 1]) / (ea[k] - ea[k - 1]))


def curve_features(curve: pd.DataFrame, kind: str, eps_end: float) -> dict[str, float]:
    """Features of one curve cut at ``eps_end``: those of :func:`~.features.drained_features` /
    :func:`~.features.undrained_features` plus q (and eps_v, or p′) at :data:`STRAIN_POINTS`
    below eps_end, and for undrained curves the secant modulus E01 at 0.1 %."""
    c = curve[curve["eps_a"] <= eps_end * (1 + 1e-9)].reset_index(drop=True)
    pts = strain_points(eps_end)
    if kind == "drained":
        f = drained_features(c).as_dict()
        for s in pts:
            f[f"q_at_{_label(s)}_kPa"] = _at(c, "q_kPa", s)
            f[f"eps_v_at_{_label(s)}"] = _at(c, "eps_v", s)
        return f
    f = undrained_features(c, strains=pts).as_dict()
    f["E01_MPa"] = secant_modulus_MPa(c, 0.001)
    return f


def rank_feature_names(kind: str, eps_end: float) -> list[str]:
    pts = strain_points(eps_end)
    names = list(RANK_FEATURES[kind])
    for s in pts:
        names.append(f"q_at_{_label(s)}_kPa")
        names.append(f"eps_v_at_{_label(s)}" if kind == "drained" else f"p_at_{_label(s)}_kPa")
    if kind == "drained" and eps_end >= 0.15:
        names.append("eta_cs")
    return names


def _relative(name: str) -> bool:
    return name.endswith("_kPa") or name.endswith("_MPa")


def _scale(name: str, mean: float, p0_kPa: float) -> float:
    """What a feature's scatter is relative to: |mean| for moduli, max(|mean|, p′0/10) for stresses
    (a stress near zero, e.g. the q of an instability that does not occur, has no relative
    scatter), 1 for strains and ratios (absolute scatter)."""
    if name.endswith("_MPa"):
        return abs(mean)
    if name.endswith("_kPa"):
        return max(abs(mean), 0.1 * p0_kPa)
    return 1.0


def _floor(name: str) -> float:
    for k, v in ABS_FLOOR.items():
        if name.startswith(k):
            return v
    return ABS_FLOOR["eta"]


def curve_error(sim: pd.DataFrame, lab: pd.DataFrame, kind: str) -> tuple[float, dict[str, float]]:
    """Mean of the normalised RMSEs of :func:`~.features.curve_errors` (drained: q, eps_v;
    undrained: p′, q, q–p′ path) and the components."""
    ce = curve_errors(sim, lab, kind).as_dict()
    return float(np.nanmean(list(ce.values()))), ce


def mean_curve(curves: Sequence[pd.DataFrame], n: int = 201) -> pd.DataFrame:
    """The seed-mean response: every curve resampled at n axial strains over their common range
    (linear interpolation) and averaged column by column."""
    lo = max(float(c["eps_a"].min()) for c in curves)
    hi = min(float(c["eps_a"].max()) for c in curves)
    grid = np.linspace(lo, hi, n)
    out = {"eps_a": grid}
    for col in ("eps_v", "q_kPa", "p_kPa", "e"):
        ys = []
        for c in curves:
            x, y = c["eps_a"].to_numpy(float), c[col].to_numpy(float)
            order = np.argsort(x, kind="stable")
            ys.append(np.interp(grid, x[order], y[order]))
        out[col] = np.mean(ys, axis=0)
    out["u_kPa"] = np.full(n, np.nan)
    return pd.DataFrame(out)


def model_error(curves: Sequence[pd.DataFrame], lab: pd.DataFrame, kind: str) -> tuple[float, float]:
    """Curve error of a model on one test: :func:`curve_error` of the seed-mean curve
    (:func:`mean_curve`), and its jackknife standard error over the seeds,
    se = √((n − 1)/n Σ_i (E_(i) − Ē)²), E_(i) the error of the mean without seed i."""
    e = curve_error(mean_curve(curves), lab, kind)[0]
    n = len(curves)
    if n < 2:
        return e, float("nan")
    jk = np.array([curve_error(mean_curve([c for j, c in enumerate(curves) if j != i]), lab, kind)[0]
                   for i in range(n)])
    return e, float(math.sqrt((n - 1) / n * np.sum((jk - jk.mean()) ** 2)))


# ============================================================================ density matching
def _isotonic(y: np.ndarray) -> np.ndarray:
    """Non-decreasing least-squares fit (pool adjacent violators)."""
    blocks = [[float(v), 1] for v in y]
    i = 0
    while i < len(blocks) - 1:
        if blocks[i][0] > blocks[i + 1][0]:
            v = (blocks[i][0] * blocks[i][1] + blocks[i + 1][0] * blocks[i + 1][1]) / (blocks[i][1] + blocks[i + 1][1])
            blocks[i] = [v, blocks[i][1] + blocks[i + 1][1]]
            del blocks[i + 1]
            i = max(i - 1, 0)
        else:
            i += 1
    return np.concatenate([[v] * n for v, n in blocks])


@dataclass
class DensityLookup:
    """Void ratio after preparation against the preparation friction at one p′0 (mean over seeds).

    e0 is the void ratio of the prepared specimen (end of the compress stage).  The DEM's limit
    void ratios are e_min = e(μ_prep = 0) and e_max = e(μ_prep = largest of the grid) at the limit
    pressure (``limits``; the study's 100 kPa), or at this p′0 when no limit pressure is given;
    RD = (e_max − e0) / (e_max − e_min) with e0 at p′0.  Between grid points
    e0(μ) is interpolated linearly on its isotonic (non-decreasing) fit."""

    p0_kPa: float
    mu: list[float]
    e: list[float]
    e_seeds: list[list[float]]
    limits: Optional[tuple[float, float]] = None      # (e_min, e_max) at the limit pressure
    limit_p_kPa: Optional[float] = None

    @property
    def e_fit(self) -> np.ndarray:
        return _isotonic(np.asarray(self.e, float))

    @property
    def e_min(self) -> float:
        return float(self.limits[0]) if self.limits else float(self.e_fit[0])

    @property
    def e_max(self) -> float:
        return float(self.limits[1]) if self.limits else float(self.e_fit[-1])

    def rd(self, e: float) -> float:
        return (self.e_max - e) / (self.e_max - self.e_min)

    def mu_for_e(self, e: float) -> tuple[float, bool]:
        """(μ_prep giving void ratio e at p′0, whether e lay inside the reachable range)."""
        ef, mu = self.e_fit, np.asarray(self.mu, float)
        inside = ef[0] <= e <= ef[-1]
        e = min(max(e, ef[0]), ef[-1])
        keep = np.concatenate([[True], np.diff(ef) > 0])
        return float(np.interp(e, ef[keep], mu[keep])), bool(inside)

    def mu_for_rd(self, rd: float) -> tuple[float, bool]:
        return self.mu_for_e(self.e_max - rd * (self.e_max - self.e_min))


def prepared_void_ratio(history: pd.DataFrame) -> float:
    """e0 of a specimen: the void ratio at the end of its compress stage, i.e. as prepared (the
    shearing friction is switched on afterwards), as in :mod:`lammps_triax.workflows.preparation`."""
    comp = history[history["stage"] == "compress"]
    return float(comp["e"].iloc[-1]) if len(comp) else float("nan")


def preparation_spec(base: RunSpec, p0_kPa: float, mu: float, seed: int) -> RunSpec:
    """Compression and re-equilibration only (the lookup's runs)."""
    comp, equi = _prep_stages(base)
    return dataclasses.replace(base, name=f"prep_p{p0_kPa:g}_mu{mu:g}_s{seed}", stages=(comp, equi),
                               sample=dataclasses.replace(base.sample, p0=p0_kPa * 1e3, mu_prep=mu, seed=seed,
                                                          target_e0=None, target_rd=None))


def density_lookups(base: RunSpec, p0s_kPa: Sequence[float], mu_grid: Sequence[float], seeds: Sequence[int],
                    out, jobs: int = 2, limit_p_kPa: Optional[float] = 100.0) -> dict[float, DensityLookup]:
    """:class:`DensityLookup` of the model of ``base`` at every p′0, with the limit void ratios at
    ``limit_p_kPa`` (μ_prep = first and last of ``mu_grid``; None: at each p′0).  Runs reused from ``out``."""
    from lammps_triax.workflows.sweep import run_specs
    keys = [(p, mu, s) for p in p0s_kPa for mu in mu_grid for s in seeds]
    if limit_p_kPa is not None and limit_p_kPa not in p0s_kPa:
        keys += [(limit_p_kPa, mu, s) for mu in (mu_grid[0], mu_grid[-1]) for s in seeds]
    res = run_specs([preparation_spec(base, p, mu, s) for p, mu, s in keys], out, jobs=jobs)
    e: dict = {}
    for (p, mu, s), r in zip(keys, res):
        if r.ok:
            rec = json.loads((r.folder / "run.json").read_text())
            e.setdefault(p, {}).setdefault(mu, []).append(float(rec["stages"][0]["e"]))   # the prepared specimen
    limits = None
    if limit_p_kPa is not None:
        lim = e.get(limit_p_kPa, {})
        if not (lim.get(mu_grid[0]) and lim.get(mu_grid[-1])):
            raise RuntimeError(f"limit void ratios at {limit_p_kPa:g} kPa: the compressions failed")
        limits = (float(np.mean(lim[mu_grid[0]])), float(np.mean(lim[mu_grid[-1]])))
    out_: dict[float, DensityLookup] = {}
    for p in p0s_kPa:
        mus = [mu for mu in mu_grid if e.get(p, {}).get(mu)]
        if len(mus) < 2:
            raise RuntimeError(f"density lookup at {p:g} kPa: fewer than two preparations completed")
        out_[p] = DensityLookup(p, mus, [float(np.mean(e[p][mu])) for mu in mus], [e[p][mu] for mu in mus],
                                limits, limit_p_kPa)
    return out_


# ============================================================================ the study
@dataclass
class PlannedTest:
    """One measured test and how it is simulated."""

    id: str
    kind: str
    p0_kPa: float
    e0: float
    rd: float
    eps_end: float
    mu_prep: float = float("nan")
    mu_by_seed: dict = field(default_factory=dict)   # per-specimen μ_prep (density = 'per_specimen')
    e_target: float = float("nan")                   # void ratio at p′0 the matching aims at
    matched_inside: bool = True
    role: str = "held-out"               # or "calibration"
    lab: object = None                   # the LabTest (not serialised)

    def record(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k != "lab"}
        return d


def _prep_stages(base: RunSpec) -> tuple:
    comp = next((s for s in base.stages if s.kind == "compress"), Compress())
    equi = next((s for s in base.stages if s.kind == "equilibrate"), Equilibrate())
    return dataclasses.replace(comp, p=None), dataclasses.replace(equi, p=None)


def _shear_rate(base: RunSpec, kind: str, rate: Optional[float]) -> float:
    if rate is not None:
        return rate
    st = next((s for s in base.stages if s.kind == kind), None) or \
        next((s for s in base.stages if s.kind in ("drained", "undrained")), None)
    return st.rate if st is not None else 0.08


def spec_for_test(base: RunSpec, t: PlannedTest, seed: int, rate: float, tag: str = "base") -> RunSpec:
    """The simulation of test t with the model of ``base``: prepared at p′0 with the matched
    μ_prep, then sheared drained or undrained to t.eps_end."""
    comp, equi = _prep_stages(base)
    shear_base = next((s for s in base.stages if s.kind == t.kind), None)
    if t.kind == "drained":
        shear = dataclasses.replace(shear_base, rate=rate, inertial_number=None, eps_a_end=t.eps_end, cell_pressure=None) \
            if shear_base is not None else Drained(rate=rate, eps_a_end=t.eps_end)
    else:
        shear = dataclasses.replace(shear_base, rate=rate, inertial_number=None, eps_a_end=t.eps_end) \
            if shear_base is not None else Undrained(rate=rate, eps_a_end=t.eps_end)
    return dataclasses.replace(
        base, name=f"{t.id}_{tag}_s{seed}", stages=(comp, equi, shear), compare_with=t.id,
        sample=dataclasses.replace(base.sample, p0=t.p0_kPa * 1e3, mu_prep=t.mu_by_seed.get(seed, t.mu_prep), seed=seed,
                                   target_e0=None, target_rd=None))


def _json(x):
    if isinstance(x, dict):
        return {str(k): _json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return _json(x.tolist())
    return x


class Study:
    """One diagnosis: the measured tests, the baseline, the runs and every intermediate result.

    The steps are methods (:meth:`prepare`, :meth:`compare`, :meth:`discrepancies`,
    :meth:`signatures`, :meth:`name_cause`, :meth:`calibrate`, :meth:`held_out`); :func:`diagnose`
    calls them in order.  All runs go through :func:`lammps_triax.workflows.sweep.run_specs` into
    ``out/runs`` and are reused when asked again."""

    def __init__(self, tests: Sequence, base: RunSpec, out, options: Options = Options(), log=print):
        self.options = options.resolved()
        self.base = base
        self.out = Path(out)
        self.runs = Path(self.options.runs_dir) if self.options.runs_dir else self.out / "runs"
        self.log = log
        o = self.options
        plans = []
        for lt in tests:
            if lt.kind not in ("drained", "undrained"):
                raise ValueError(f"{lt.id}: only triaxial drained/undrained tests can be diagnosed, not {lt.kind}")
            eps_lab = float(np.nanmax(lt.curve["eps_a"]))
            if eps_lab <= 0:
                raise ValueError(f"{lt.id}: only triaxial compression is supported (max eps_a = {eps_lab:g})")
            plans.append(PlannedTest(lt.id, lt.kind, nominal_p0_kPa(lt), float(lt.e0), target_rd(lt),
                                  round(min(eps_lab, o.max_strain), 4), lab=lt))
        self.tests: list[PlannedTest] = plans
        cal = o.calibrate
        if cal is None:
            dr = [t for t in plans if t.kind == "drained"] or plans
            best = min(abs(t.p0_kPa - 200.0) for t in dr)
            cal = [t.id for t in dr if abs(t.p0_kPa - 200.0) == best]
        unknown = set(cal) - {t.id for t in plans}
        if unknown:
            raise KeyError(f"calibration tests {sorted(unknown)} are not among the tests")
        for t in plans:
            t.role = "calibration" if t.id in cal else "held-out"
        p0s = sorted({t.p0_kPa for t in plans})
        self.ctx = Context(p_ref=o.p_ref or 1e3 * float(np.exp(np.mean(np.log(p0s)))))
        self.rate = {k: _shear_rate(base, k, o.rate) for k in ("drained", "undrained")}
        self.timings: dict[str, float] = {}
        self.lookups: dict[float, DensityLookup] = {}
        self.sim: dict = {}            # (tag, test id, seed) -> curve
        self.e_prep: dict = {}         # (tag, test id, seed) -> void ratio of the prepared specimen
        self.feat: dict = {}           # (tag, test id, seed) -> features
        self.lab_feat: dict[str, dict] = {}
        self.noise: Optional[pd.DataFrame] = None
        self.ranking: Optional[RankingResult] = None
        self.sig: dict[str, pd.Series] = {}
        self.d: Optional[pd.Series] = None
        self.calibration: Optional[dict] = None
        self.gain: Optional[dict] = None
        self.failures: list[str] = []
        # what the diagnosis left out, one line each in the report: measured rows that were not
        # numbers, tests whose baseline runs failed, features no signature could be computed for
        self.dropped: list[str] = [f"{lt.id}: data rows {', '.join(map(str, lt.meta['dropped_rows']))} of "
                                   f"{lt.meta.get('csv', lt.source)} are not numbers (dropped)"
                                   for lt in tests if lt.meta and lt.meta.get("dropped_rows")]

    # ----------------------------------------------------------------- helpers
    def _timed(self, name: str, t0: float) -> None:
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0

    def by_id(self, test_id: str) -> PlannedTest:
        return next(t for t in self.tests if t.id == test_id)

    def by_kind(self, test_id: str) -> str:
        return self.by_id(test_id).kind

    def simulate(self, jobs: Sequence[tuple[str, PlannedTest, int, RunSpec]]) -> dict:
        """Run (tag, test, seed, spec) jobs; store and return the shear curves by (tag, id, seed)."""
        from lammps_triax.workflows.sweep import run_specs
        res = run_specs([j[3] for j in jobs], self.runs, jobs=self.options.jobs)
        got = {}
        for (tag, t, seed, _), r in zip(jobs, res):
            if not r.ok:
                self.failures.append(f"{r.folder.name}: {(r.error or r.status).splitlines()[0]}")
                continue
            c = curve_from_history(r.history, t.kind)
            self.e_prep[(tag, t.id, seed)] = prepared_void_ratio(r.history)
            got[(tag, t.id, seed)] = c
            self.sim[(tag, t.id, seed)] = c
            self.feat[(tag, t.id, seed)] = curve_features(c, t.kind, t.eps_end)
        return got

    def model_jobs(self, spec: RunSpec, tag: str, tests: Sequence[PlannedTest], seeds: Sequence[int]) -> list:
        return [(tag, t, s, spec_for_test(spec, t, s, self.rate[t.kind], tag)) for t in tests for s in seeds]

    # ----------------------------------------------------------------- 0. matching
    def prepare(self) -> None:
        t0 = time.perf_counter()
        o = self.options
        p0s = sorted({t.p0_kPa for t in self.tests})
        self.lookups = density_lookups(self.base, p0s, o.mu_grid, o.matching_seeds, self.runs / "matching", o.jobs,
                                       o.limit_p_kPa)
        for t in self.tests:
            lk = self.lookups[t.p0_kPa]
            if o.matching == "relative_density":
                if not np.isfinite(t.rd):
                    raise ValueError(f"{t.id}: no relative density known; use matching='void_ratio'")
                mu, inside = lk.mu_for_rd(t.rd)
            else:
                if not np.isfinite(t.e0):
                    raise ValueError(f"{t.id}: no void ratio known; use matching='relative_density'")
                mu, inside = lk.mu_for_e(t.e0)
            t.mu_prep = round(round(mu / o.mu_resolution) * o.mu_resolution, 6)
            t.matched_inside = inside
            t.e_target = lk.e_max - t.rd * (lk.e_max - lk.e_min) if o.matching == "relative_density" else t.e0
        if o.density == "per_specimen":
            self._per_specimen()
        self._timed("prepare", t0)

    def _per_specimen(self) -> None:
        """μ_prep of every (test, seed) from :func:`lammps_triax.workflows.preparation.resolve_targets`: each
        specimen's own cloud, limits at ``limit_p_kPa``, a secant search to ±0.02 in RD (serial, cached)."""
        from lammps_triax.workflows.preparation import LimitSettings, resolve_targets
        o = self.options
        seeds = sorted(set(o.seeds) | set(o.signature_seeds) | set(o.calibration_seeds))
        settings = LimitSettings(p=1e3 * (o.limit_p_kPa or 100.0), curve=(1e3 * (o.limit_p_kPa or 100.0),),
                                 mu_loose=o.mu_grid[-1])
        from lammps_triax.workflows.executor import Job, using
        jobs = []
        for t in self.tests:
            for seed in seeds:
                spec = spec_for_test(self.base, t, seed, self.rate[t.kind])
                target = {"target_rd": t.rd} if o.matching == "relative_density" else {"target_e0": t.e0}
                spec = dataclasses.replace(spec, sample=dataclasses.replace(spec.sample, mu_prep=None, **target))
                jobs.append(Job(resolve_targets, (spec,), {"cache_dir": self.runs / "preparation", "settings": settings,
                                                           "mu_max": o.mu_grid[-1]}, label=f"{t.id}_s{seed}"))
        with using(o.jobs, o.scheduler, say=self.log) as ex:   # (the cache's locks keep shared compressions single)
            specs = ex.run_all(jobs, "the density calibration", desc="calibrations")
        for (t, seed), spec in zip([(t, s) for t in self.tests for s in seeds], specs):
            t.mu_by_seed[seed] = spec.sample.mu_prep
        for t in self.tests:
            t.mu_prep = float(np.mean(list(t.mu_by_seed.values())))

    # ----------------------------------------------------------------- 1. compare
    def compare(self) -> None:
        t0 = time.perf_counter()
        o = self.options
        self.simulate(self.model_jobs(self.base, "base", self.tests, o.seeds))
        for t in list(self.tests):
            ok = [s for s in o.seeds if ("base", t.id, s) in self.feat]
            if len(ok) < 2:      # no scatter: the test is left out, the others are diagnosed
                why = "; ".join(f for f in self.failures if f.startswith(f"{t.id}_base_s")) or "runs failed"
                self.dropped.append(f"{t.id}: left out, {len(ok)} of {len(o.seeds)} baseline runs completed ({why})")
                self.log(f"  {self.dropped[-1]}")
                self.tests.remove(t)
                continue
            self.lab_feat[t.id] = curve_features(t.lab.curve, t.kind, t.eps_end)
        if not self.tests:
            raise RuntimeError(f"no test has two completed baseline runs: {'; '.join(self.failures[:5])}")
        if not any(t.role == "held-out" for t in self.tests) or not any(t.role == "calibration" for t in self.tests):
            raise RuntimeError("after leaving out the failed tests, no calibration or no held-out test is left: "
                               + "; ".join(self.dropped))
        self.noise = noise_table(self)
        self._timed("compare", t0)

    def seeds_of(self, tag: str, test_id: str, seeds: Optional[Sequence[int]] = None) -> list[int]:
        return [s for s in (seeds or self.options.seeds) if (tag, test_id, s) in self.feat]

    def errors(self, tag: str, t: PlannedTest, seeds: Optional[Sequence[int]] = None) -> list[float]:
        """Curve error of every seed's run of test t."""
        return [curve_error(self.sim[(tag, t.id, s)], t.lab.curve, t.kind)[0] for s in self.seeds_of(tag, t.id, seeds)]

    def error(self, tag: str, t: PlannedTest, seeds: Optional[Sequence[int]] = None) -> tuple[float, float]:
        """:func:`model_error` of the runs ``tag`` of test t: (error of the seed mean, jackknife se)."""
        curves = [self.sim[(tag, t.id, s)] for s in self.seeds_of(tag, t.id, seeds)]
        if not curves:
            return float("nan"), float("nan")
        return model_error(curves, t.lab.curve, t.kind)

    # ----------------------------------------------------------------- 2. what is wrong
    def sigma_d(self, t: PlannedTest, name: str) -> float:
        """Noise of measured − seed mean: √(σ² (s² + 1/n) + σ_lab²), s = ``measured_scatter``
        (1: the measured specimen scatters like one DEM specimen)."""
        if (t.id, name) not in self.noise.index:
            return float("nan")                           # no scatter known: the feature is left out
        sig = self.noise.loc[(t.id, name), "sigma"]
        n = len(self.seeds_of("base", t.id))
        scale = self.noise.loc[(t.id, name), "scale"]
        lab = self.options.lab_noise_rel * scale if _relative(name) else self.options.lab_noise_abs
        return float(math.sqrt(sig ** 2 * (self.options.measured_scatter ** 2 + 1 / n) + lab ** 2))

    def discrepancies(self) -> pd.DataFrame:
        """Every feature of every test: measured, simulated (seed mean), seed scatter, z = Δ/σ."""
        rows = []
        for t in self.tests:
            seeds = self.seeds_of("base", t.id)
            names = sorted((set(self.lab_feat[t.id]) & set(self.feat[("base", t.id, seeds[0])])) - set(NOT_COMPARED))
            for name in names:
                sim = np.array([self.feat[("base", t.id, s)][name] for s in seeds], float)
                meas = float(self.lab_feat[t.id][name])
                if not (np.isfinite(meas) and np.all(np.isfinite(sim))):
                    continue
                if (t.id, name) in self.noise.index:
                    sig = float(self.noise.loc[(t.id, name), "sigma"])
                else:
                    sig = max(float(np.std(sim, ddof=1)), REL_FLOOR * abs(sim.mean()) if _relative(name) else _floor(name))
                rows.append({"test": t.id, "kind": t.kind, "feature": name, "measured": meas,
                             "simulated": float(sim.mean()), "seed_sd": sig,
                             "z": (meas - float(sim.mean())) / sig if sig > 0 else float("nan"),
                             "ranked": name in rank_feature_names(t.kind, t.eps_end)})
        df = pd.DataFrame(rows)
        df = pd.concat([df, self.trend_discrepancies()], ignore_index=True)
        return df.reindex(df["z"].abs().sort_values(ascending=False).index).reset_index(drop=True)

    def trend_discrepancies(self) -> pd.DataFrame:
        """Trends across tests: stiffness exponent n (E50, E01) per density group and the slope of
        φ_peak against RD per pressure; scatter from the trends of each seed's specimens or
        propagated from the features' scatter, whichever is larger (:func:`_trend_row`)."""
        rows = []
        dr = [t for t in self.tests if t.kind == "drained"]
        seeds = self.options.seeds

        def per_seed(tests, fn):
            vals = []
            for s in seeds:
                if all(("base", t.id, s) in self.feat for t in tests):
                    try:
                        vals.append(fn([self.feat[("base", t.id, s)] for t in tests]))
                    except (ValueError, ZeroDivisionError, FloatingPointError):
                        pass
            return np.array([v for v in vals if np.isfinite(v)], float)

        def propagated(group, x, name, log):
            """σ of a least-squares slope on x from the features' pooled scatter:
            σ² = Σ_i ((x_i − x̄)/Sxx)² σ_i², σ_i of ln f (relative σ) or of f."""
            x = np.asarray(x, float)
            w = (x - x.mean()) / float(((x - x.mean()) ** 2).sum())
            sig = []
            for t in group:
                if (t.id, name) not in self.noise.index:
                    return float("nan")
                row = self.noise.loc[(t.id, name)]
                sig.append(row["sigma"] / abs(row["mean"]) if log else row["sigma"])
            return float(math.sqrt(np.sum(w ** 2 * np.asarray(sig) ** 2)))

        for group in _density_groups(dr):
            if len({t.p0_kPa for t in group}) < 2:
                continue
            p0 = [t.p0_kPa for t in group]
            for mod in ("E50_MPa", "E01_MPa"):
                def fn(fs, mod=mod):
                    return stiffness_exponent(p0, [f[mod] for f in fs]).n
                sim = per_seed(group, fn)
                try:
                    meas = fn([self.lab_feat[t.id] for t in group])
                except (ValueError, ZeroDivisionError):
                    continue
                rows.append(_trend_row("+".join(t.id for t in group), f"n_{mod.split('_')[0]}", meas, sim,
                                       propagated(group, np.log(p0), mod, True)))
        for group in _pressure_groups(dr):
            if len(group) < 2:
                continue
            rd = [t.rd for t in group]
            if np.ptp(rd) < 0.1:
                continue

            def fn(fs):
                return friction_density_trend(rd, [f["phi_peak_deg"] for f in fs]).slope
            sim = per_seed(group, fn)
            try:
                meas = fn([self.lab_feat[t.id] for t in group])
            except (ValueError, ZeroDivisionError):
                continue
            rows.append(_trend_row("+".join(t.id for t in group), "dphi_peak_dRD_deg", meas, sim,
                                   propagated(group, rd, "phi_peak_deg", False)))
        return pd.DataFrame(rows)

    def discrepancy_vector(self) -> pd.Series:
        """d over (test, ranking feature), in units of σ_d."""
        vals = {}
        for t in self.tests:
            seeds = self.seeds_of("base", t.id)
            for name in rank_feature_names(t.kind, t.eps_end):
                sim = [self.feat[("base", t.id, s)].get(name, np.nan) for s in seeds]
                meas = self.lab_feat[t.id].get(name, np.nan)
                vals[f"{t.id}:{name}"] = (meas - float(np.mean(sim))) / self.sigma_d(t, name)
        return pd.Series(vals, dtype=float)

    # ----------------------------------------------------------------- 3. name the cause
    def signatures(self) -> dict[str, pd.Series]:
        t0 = time.perf_counter()
        o = self.options
        jobs, steps = [], {}
        for name in o.mechanisms:
            spec, du = get(name).probe(self.base, self.ctx)
            steps[name] = du
            jobs += self.model_jobs(spec, f"sig-{name}", self.tests, o.signature_seeds)
        for t in self.tests:          # the density nuisance: the same tests prepared a little looser (or denser)
            dt = dataclasses.replace(t, mu_prep=self._density_probe(t), mu_by_seed={})
            jobs += [("sig-density", t, seed, spec_for_test(self.base, dt, seed, self.rate[t.kind], "sig-density"))
                     for seed in o.signature_seeds]
        self.simulate(jobs)
        self.sig = {}
        for name in o.mechanisms:
            col = {}
            for t in self.tests:
                seeds = [s for s in o.signature_seeds if (f"sig-{name}", t.id, s) in self.feat and ("base", t.id, s) in self.feat]
                for feat in rank_feature_names(t.kind, t.eps_end):
                    if not seeds:
                        col[f"{t.id}:{feat}"] = np.nan
                        continue
                    diff = [self.feat[(f"sig-{name}", t.id, s)].get(feat, np.nan) - self.feat[("base", t.id, s)].get(feat, np.nan)
                            for s in seeds]
                    col[f"{t.id}:{feat}"] = float(np.mean(diff)) / steps[name] / self.sigma_d(t, feat)
            self.sig[name] = pd.Series(col, dtype=float)
        self.sig_steps = steps
        self.density_signature()
        self._timed("signatures", t0)
        return self.sig

    def _density_probe(self, t: PlannedTest) -> float:
        step = self.options.density_step
        hi = self.options.mu_grid[-1]
        return round(t.mu_prep + step if t.mu_prep + step <= hi else t.mu_prep - step, 6)

    def density_signature(self) -> None:
        """The matching nuisance: features per unit μ_prep (σ_d units, paired seeds), and per test
        the uncertainty σ_μ of the matched μ_prep,

            σ_μ² = (Δe² + σ_lim²) / (de0/dμ)²,

        Δe = e_target − mean e0 of the baseline seeds (the mismatch the matching left),
        σ_lim = σ_e √(RD² + (1 − RD)²) / √n_lookup the error of the target from the lookup's limit
        void ratios (σ_e the seed scatter of e0; void-ratio matching: 0), de0/dμ the slope of the
        sweep.  :meth:`name_cause` adds Σ_t σ_μ,t² s_t s_tᵀ to the noise covariance, so that a
        discrepancy that a slightly different preparation density would explain is not blamed
        on a mechanism."""
        o = self.options
        self.sig_density = {}
        self.density_nuisance = {}
        e0_sd = self._e0_scatter()
        for t in self.tests:
            dmu = self._density_probe(t) - t.mu_prep
            seeds = [s for s in o.signature_seeds if ("sig-density", t.id, s) in self.feat and ("base", t.id, s) in self.feat]
            for feat in rank_feature_names(t.kind, t.eps_end):
                diff = [self.feat[("sig-density", t.id, s)].get(feat, np.nan) - self.feat[("base", t.id, s)].get(feat, np.nan)
                        for s in seeds]
                self.sig_density[f"{t.id}:{feat}"] = float(np.mean(diff)) / dmu / self.sigma_d(t, feat) if seeds else np.nan
            e_base = [self.e_prep[("base", t.id, s)] for s in self.seeds_of("base", t.id)]
            slope = (float(np.mean([self.e_prep[("sig-density", t.id, s)] - self.e_prep[("base", t.id, s)]
                                    for s in seeds])) / dmu) if seeds else float("nan")
            de = t.e_target - float(np.mean(e_base))
            rd = t.rd if o.matching == "relative_density" else float("nan")
            lim = e0_sd * math.sqrt(rd ** 2 + (1 - rd) ** 2) / math.sqrt(len(o.matching_seeds)) if np.isfinite(rd) else 0.0
            sigma_mu = math.sqrt(de ** 2 + lim ** 2) / abs(slope) if np.isfinite(slope) and slope != 0 else float("nan")
            self.density_nuisance[t.id] = {"e_target": t.e_target, "e0_baseline": float(np.mean(e_base)),
                                           "delta_e": de, "sigma_limits": lim, "de0_dmu": slope, "sigma_mu": sigma_mu}
        self.sig_density = pd.Series(self.sig_density, dtype=float)

    def _e0_scatter(self) -> float:
        """Seed scatter of e0 at fixed μ_prep, pooled over the tests."""
        v, dof = 0.0, 0
        for t in self.tests:
            e = [self.e_prep[("base", t.id, s)] for s in self.seeds_of("base", t.id)]
            if len(e) > 1:
                v += float(np.var(e, ddof=1)) * (len(e) - 1)
                dof += len(e) - 1
        return math.sqrt(v / dof) if dof else 0.0

    def noise_covariance(self, names: Sequence[str]) -> np.ndarray:
        """Covariance of the discrepancy vector in σ_d units: I + Σ_t σ_μ,t² s_t s_tᵀ (density nuisance)."""
        c = np.eye(len(names))
        sd = getattr(self, "sig_density", None)
        if sd is None or not len(sd):
            return c
        for t in self.tests:
            sig_mu = self.density_nuisance.get(t.id, {}).get("sigma_mu", float("nan"))
            if not np.isfinite(sig_mu):
                continue
            v = np.array([sd.get(n, 0.0) if n.startswith(f"{t.id}:") else 0.0 for n in names], float)
            v = np.nan_to_num(v)
            c += sig_mu ** 2 * np.outer(v, v)
        return c

    def name_cause(self, ranker: Callable[..., RankingResult] = None) -> RankingResult:
        """Rank the candidates (``ranker`` defaults to :func:`~.ranking.rank_mechanisms`)."""
        ranker = ranker or rank_mechanisms
        self.d = self.discrepancy_vector()
        finite = np.isfinite(self.d.to_numpy())
        sigs, self.excluded = {}, {}
        for name, col in self.sig.items():      # a signature with failed runs would drop those features for all
            missing = finite & ~np.isfinite(col.reindex(self.d.index).to_numpy())
            if missing.sum() > 0.1 * finite.sum():
                self.excluded[name] = f"signature missing for {int(missing.sum())} of {int(finite.sum())} features"
            else:
                sigs[name] = col
        if not sigs:   # every candidate misses the same features (a test's signature runs failed): drop them
            d, sigs, lost = drop_unsigned_features(self.d, self.sig)
            if not sigs:
                raise RuntimeError(f"no candidate has a signature: {self.excluded}; failed runs: {self.failures[:5]}")
            self.dropped += [f"feature {name}: left out, no candidate's signature runs completed for it" for name in lost]
            self.excluded, self.d = {}, d
        self.ranking = ranker(self.d, sigs, cov=self.noise_covariance(list(self.d.index)), alpha=self.options.alpha)
        return self.ranking

    # ----------------------------------------------------------------- 4. calibrate
    def calibrate(self, name: Optional[str] = None) -> dict:
        """Fit the mechanism's parameters on the calibration tests (every evaluation recorded)."""
        from scipy import optimize
        t0 = time.perf_counter()
        o = self.options
        name = name or (self.ranking.winner if self.ranking else None)
        if name is None:
            raise ValueError("no mechanism to calibrate")
        mech = get(name)
        cal = [t for t in self.tests if t.role == "calibration"]
        du = float(self.ranking.delta_theta[name][0]) if self.ranking and name in self.ranking.delta_theta else 0.0
        du = float(np.clip(du, -4 * abs(self.sig_steps.get(name, 1.0)), 4 * abs(self.sig_steps.get(name, 1.0))))
        start = mech.start(self.base, du, self.ctx)
        params = mech.fitted
        base_vals = mech.values(self.base)
        lo_hi = []
        for p in params:
            c = p.to_fit(start[p.name])
            a, b = c - p.halfwidth, c + p.halfwidth
            if p.off is None and not (mech.switch is not None and not mech.is_on(self.base)):
                u0 = p.to_fit(base_vals[p.name])        # a tuned parameter: the baseline stays inside
                a, b = min(a, u0), max(b, u0)
            blo, bhi = p.fit_bounds()
            lo_hi.append((max(a, blo), min(b, bhi)))
        evals: list[dict] = []

        def objective(u) -> float:
            u = np.atleast_1d(u)
            vals = {p.name: p.clip(p.from_fit(float(x))) for p, x in zip(params, u)}
            spec = mech.apply(self.base, vals, self.ctx)
            tag = f"cal{len(evals)}"
            self.simulate(self.model_jobs(spec, tag, cal, o.calibration_seeds))
            per = {t.id: self.error(tag, t, o.calibration_seeds)[0] for t in cal}
            obj = float(np.mean(list(per.values())))
            obj = obj if np.isfinite(obj) else float("inf")
            evals.append({"index": len(evals), "values": vals, "objective": obj, "tag": tag, "per_test": per})
            self.log(f"  calibration {len(evals)}: {', '.join(f'{k} = {v:.4g}' for k, v in vals.items())} "
                     f"-> error {obj:.4f}")
            return obj

        if len(params) == 1:
            (a, b), = lo_hi
            optimize.minimize_scalar(objective, bounds=(a, b), method="bounded",
                                     options={"xatol": 0.05 * params[0].halfwidth, "maxiter": o.maxiter})
            method = "scipy.optimize.minimize_scalar(method='bounded')"
        else:
            x0 = [min(max(params[i].to_fit(start[p.name]), lo_hi[i][0]), lo_hi[i][1]) for i, p in enumerate(params)]
            optimize.minimize(objective, x0, method="Nelder-Mead", bounds=lo_hi,
                              options={"maxfev": o.maxiter, "xatol": 0.02, "fatol": 1e-3})
            method = "scipy.optimize.minimize(method='Nelder-Mead')"
        best = min(evals, key=lambda e: e["objective"])
        base_err = {t.id: self.error("base", t, o.calibration_seeds)[0] for t in cal}
        self.calibration = {
            "mechanism": name, "method": method, "parameters": [p.name for p in params],
            "bounds_fit_coordinates": lo_hi, "start": start, "fitted": best["values"], "best_tag": best["tag"],
            "objective_before": float(np.mean(list(base_err.values()))), "objective_after": best["objective"],
            "calibration_tests": [t.id for t in cal], "seeds": list(o.calibration_seeds), "evaluations": evals,
            "spec_material": dataclasses.asdict(mech.apply(self.base, best["values"], self.ctx).material)}
        self._timed("calibrate", t0)
        return self.calibration

    # ----------------------------------------------------------------- 5. gain
    def held_out(self) -> dict:
        """Curve errors before/after on the held-out tests (all seeds), per test and overall."""
        t0 = time.perf_counter()
        o = self.options
        mech = get(self.calibration["mechanism"])
        spec = mech.apply(self.base, self.calibration["fitted"], self.ctx)
        held = [t for t in self.tests if t.role == "held-out"]
        if not held:
            raise ValueError("no held-out tests: give fewer calibration tests")
        self.simulate(self.model_jobs(spec, "after", held, o.seeds))
        per = {}
        for t in held:
            (eb, sb), (ea, sa) = self.error("base", t), self.error("after", t)
            per[t.id] = {"kind": t.kind, "p0_kPa": t.p0_kPa, "rd": t.rd, "error_before": eb, "error_before_se": sb,
                         "error_after": ea, "error_after_se": sa, "gain": 1.0 - ea / eb,
                         "errors_before_seeds": self.errors("base", t), "errors_after_seeds": self.errors("after", t)}
        before = float(np.mean([v["error_before"] for v in per.values()]))
        after = float(np.mean([v["error_after"] for v in per.values()]))
        sb = math.sqrt(np.nansum([v["error_before_se"] ** 2 for v in per.values()])) / len(per)
        sa = math.sqrt(np.nansum([v["error_after_se"] ** 2 for v in per.values()])) / len(per)
        gain = 1.0 - after / before
        gain_se = (after / before) * math.hypot(sa / after if after else 0.0, sb / before)
        self.gain = {"held_out_tests": [t.id for t in held], "per_test": per, "error_before": before,
                     "error_before_se": sb, "error_after": after, "error_after_se": sa, "gain": gain,
                     "gain_se": gain_se, "definition": "curve error of the seed-mean curve; ± jackknife over seeds; "
                                                       "gain = 1 - after/before"}
        self._timed("held_out", t0)
        return self.gain

    # ----------------------------------------------------------------- output
    def result(self) -> dict:
        r = self.ranking
        rank = None
        if r is not None:
            rank = {"decision": r.decision, "winner": r.winner, "runner_up": r.runner_up, "best": r.best,
                    "significant": r.significant, "explained": r.explained, "ambiguous": r.ambiguous,
                    "chi2_total": r.chi2_total, "n_features": r.n_features, "p_noise": r.p_noise,
                    "scores": r.scores,
                    "fits": [{"name": f.name, "score": f.score, "delta_theta": f.delta_theta, "se": f.delta_theta_se,
                              "chi2_residual": f.chi2_residual, "p_value": f.p_value, "significant": f.significant}
                             for f in r.fits],
                    "dropped_features": r.dropped_features, "signature_steps": getattr(self, "sig_steps", {}),
                    "density_nuisance": getattr(self, "density_nuisance", {}),
                    "excluded_candidates": getattr(self, "excluded", {})}
        cal = self.calibration
        g = self.gain
        disc = self.discrepancies() if self.noise is not None else pd.DataFrame()
        return _json({
            "matching": {"method": self.options.matching, "mu_grid": list(self.options.mu_grid),
                         "mu_resolution": self.options.mu_resolution,
                         "limit_p_kPa": self.options.limit_p_kPa,
                         "limits": {f"{p:g}": {"e_min": lk.e_min, "e_max": lk.e_max, "mu": lk.mu, "e": lk.e}
                                    for p, lk in self.lookups.items()}},
            "tests": [t.record() for t in self.tests],
            "calibration_tests": [t.id for t in self.tests if t.role == "calibration"],
            "held_out_tests": [t.id for t in self.tests if t.role == "held-out"],
            "baseline": {"material": dataclasses.asdict(self.base.material), "n": self.base.sample.n,
                         "rates": self.rate, "seeds": list(self.options.seeds)},
            "reference_pressure_kPa": self.ctx.p_ref / 1e3,
            "errors_baseline": {t.id: dict(zip(("error", "se"), self.error("base", t)), seeds=self.errors("base", t))
                                for t in self.tests} if self.noise is not None else {},
            "discrepancies": disc.head(60).to_dict("records") if len(disc) else [],
            "ranking": rank,
            "cause": r.winner if r is not None else None,
            "fitted_parameters": cal["fitted"] if cal else None,
            "calibration": cal,
            "error_before": g["error_before"] if g else None,
            "error_after": g["error_after"] if g else None,
            "gain": g["gain"] if g else None,
            "held_out": g,
            "options": dataclasses.asdict(self.options),
            "failures": self.failures,
            "dropped": self.dropped,
            "timings_s": self.timings,
        })


def drop_unsigned_features(d: pd.Series, sig: dict) -> tuple[pd.Series, dict, list[str]]:
    """(d, signatures, dropped feature names) without the features of d that some candidate's
    signature misses (NaN), so that every candidate is ranked on the same features."""
    bad = pd.Series(False, index=d.index)
    for col in sig.values():
        bad |= ~np.isfinite(col.reindex(d.index).to_numpy(float))
    lost = [n for n in d.index[bad.to_numpy()] if np.isfinite(d[n])]
    keep = d.index[~bad.to_numpy()]
    if not np.isfinite(d[keep].to_numpy(float)).any():
        return d[keep], {}, lost
    return d[keep], {k: v.reindex(keep) for k, v in sig.items()}, lost


def _trend_row(tests: str, name: str, meas: float, sim: np.ndarray, sigma_propagated: float = float("nan")) -> dict:
    """A trend's discrepancy; its scatter is the larger of the spread of the per-seed trends and
    the value propagated from the features' pooled scatter (few seeds give an unreliable spread)."""
    sd = float(np.std(sim, ddof=1)) if len(sim) > 1 else float("nan")
    sd = float(np.nanmax([sd, sigma_propagated])) if np.isfinite([sd, sigma_propagated]).any() else float("nan")
    mean = float(np.mean(sim)) if len(sim) else float("nan")
    return {"test": tests, "kind": "trend", "feature": name, "measured": float(meas), "simulated": mean,
            "seed_sd": sd, "z": (meas - mean) / sd if sd and np.isfinite(sd) and sd > 0 else float("nan"),
            "ranked": False}


def _density_groups(tests: Sequence[PlannedTest], gap: float = 0.12) -> list[list[PlannedTest]]:
    """Tests split into groups of similar relative density (a new group after a gap in RD)."""
    ts = sorted(tests, key=lambda t: t.rd)
    groups: list[list[PlannedTest]] = []
    for t in ts:
        if groups and t.rd - groups[-1][-1].rd <= gap:
            groups[-1].append(t)
        else:
            groups.append([t])
    return groups


def _pressure_groups(tests: Sequence[PlannedTest]) -> list[list[PlannedTest]]:
    out: dict[float, list] = {}
    for t in tests:
        out.setdefault(round(t.p0_kPa, -1), []).append(t)
    return list(out.values())


def _se(values) -> float:
    v = np.asarray(values, float)
    return float(np.std(v, ddof=1) / math.sqrt(len(v))) if len(v) > 1 else float("nan")


def noise_table(study, min_dof: int = 4) -> pd.DataFrame:
    """Seed scatter σ of every feature of every test.

    The scatter of a feature is pooled over the tests of one kind and density group
    (:func:`_density_groups`; groups with fewer than ``min_dof`` degrees of freedom pool over
    the whole kind): relative to :func:`_scale` for moduli and stresses, absolute for strains and
    ratios, c² = ν/(ν − 2) · Σ_t (n_t − 1) var_t / scale_t² / ν with ν = Σ_t (n_t − 1) (the
    factor makes 1/c² unbiased, which the χ² of the ranking needs), then
    σ_t = max(c · scale_t, floor)."""
    rows = []
    for kind in ("drained", "undrained"):
        tests = [t for t in study.tests if t.kind == kind]
        if not tests:
            continue
        names = sorted({n for t in tests for n in rank_feature_names(t.kind, t.eps_end)} |
                       {n for k, f in study.feat.items() if k[0] == "base" for n in f
                        if n not in NOT_COMPARED and study.by_kind(k[1]) == kind})
        for name in names:
            stats_: dict = {}
            for t in tests:
                seeds = study.seeds_of("base", t.id)
                v = np.array([study.feat[("base", t.id, s)].get(name, np.nan) for s in seeds], float)
                v = v[np.isfinite(v)]
                if len(v) < 2:
                    continue
                scale = _scale(name, float(v.mean()), t.p0_kPa)
                if scale > 0:
                    stats_[t.id] = (scale, float(v.mean()), float(np.var(v, ddof=1)) / scale ** 2, len(v) - 1)

            def pooled(ids):
                dof = sum(stats_[i][3] for i in ids)
                if dof == 0:
                    return float("nan"), 0
                c2 = sum(stats_[i][2] * stats_[i][3] for i in ids) / dof
                return c2 * (dof / (dof - 2) if dof > 2 else 3.0), dof

            whole = pooled(list(stats_))
            for group in _density_groups(tests):
                ids = [t.id for t in group if t.id in stats_]
                c2, dof = pooled(ids)
                if dof < min_dof:
                    c2, dof = whole
                for i in ids:
                    scale, mean = stats_[i][0], stats_[i][1]
                    floor = REL_FLOOR * scale if _relative(name) else _floor(name)
                    rows.append({"test": i, "feature": name, "mean": mean, "scale": scale,
                                 "sigma": max(math.sqrt(c2) * scale, floor), "dof": dof})
    return pd.DataFrame(rows).set_index(["test", "feature"])


# ============================================================================ run it all
def baseline_spec(program) -> tuple[RunSpec, Optional[list[int]]]:
    """The base run of a program (its first run) and the program's seeds, if it lists any."""
    if isinstance(program, RunSpec):
        return program, None
    from lammps_triax.model.program import load_program
    prog = load_program(program)
    seeds = prog.raw.get("seeds")
    return prog.runs[0], (list(seeds) if seeds else None)


def run_study(measured, baseline, out, options: Options = Options(), ranker=None, log=print) -> Study:
    """The whole pipeline (module docstring): runs every step, writes OUT/diagnosis.json,
    OUT/report.md and the figures, and returns the :class:`Study` (its ``result`` is the
    diagnosis dict).  ``measured``: a folder or a list of LabTest objects; ``baseline``: a
    program path or a RunSpec; ``ranker`` replaces :func:`~.ranking.rank_mechanisms`."""
    from lammps_triax.workflows.executor import using
    with using(options.jobs, options.scheduler, say=log):   # one cluster for every sweep of the study
        return _run_study(measured, baseline, out, options, ranker, log)


def _run_study(measured, baseline, out, options: Options, ranker, log) -> Study:
    t_start = time.perf_counter()
    base, prog_seeds = baseline_spec(baseline)
    if prog_seeds and options.seeds == Options().seeds:
        options = dataclasses.replace(options, seeds=tuple(prog_seeds))
    from lammps_triax.discrepancy.checks import validate_options
    tests = validate_options(measured, baseline, out, options)     # every input, before any simulation
    study = Study(tests, base, out, options, log=log)
    log(f"diagnose: {len(study.tests)} tests, seeds {list(study.options.seeds)}, matching {study.options.matching}")
    study.prepare()
    log("  matched μ_prep: " + ", ".join(f"{t.id} {t.mu_prep:g}" for t in study.tests))
    study.compare()
    study.signatures()
    r = study.name_cause(ranker)
    log(f"  ranking: {r.decision}")
    if r.winner is not None:
        study.calibrate()
        g = study.held_out()
        log(f"  held-out error {g['error_before']:.4f} -> {g['error_after']:.4f}, gain {100 * g['gain']:.0f} %")
    study.timings["total"] = time.perf_counter() - t_start
    res = study.result()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "diagnosis.json").write_text(json.dumps(res, indent=1))
    figs = write_figures(study, out / "figures") if study.options.figures else []
    write_report(study, res, out / "report.md", figs)
    study.res = res
    return study


def diagnose(measured, baseline, out, options: Options = Options(), ranker=None, log=print) -> dict:
    """:func:`run_study` and return the diagnosis dict (what OUT/diagnosis.json holds)."""
    return run_study(measured, baseline, out, options, ranker, log).res


# ============================================================================ figures and report
def write_figures(study: Study, folder: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder.mkdir(parents=True, exist_ok=True)
    paths = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        fig.savefig(folder / name, dpi=90)
        plt.close(fig)
        paths.append(folder / name)

    has_after = any(k[0] == "after" for k in study.sim)
    cal_tag = study.calibration["best_tag"] if study.calibration else None
    for t in study.tests:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        lab = t.lab.curve[t.lab.curve["eps_a"] <= t.eps_end * 1.0001]
        xs = [("eps_a", "q_kPa"), ("eps_a", "eps_v")] if t.kind == "drained" else [("eps_a", "q_kPa"), ("p_kPa", "q_kPa")]
        for ax, (x, y) in zip(axes, xs):
            sx = 100.0 if x == "eps_a" else 1.0
            sy = 100.0 if y == "eps_v" else 1.0
            ax.plot(lab[x] * sx, lab[y] * sy, "k-", lw=2, label="measured")
            for i, s in enumerate(study.seeds_of("base", t.id)):
                c = study.sim[("base", t.id, s)]
                ax.plot(c[x] * sx, c[y] * sy, color="tab:blue", lw=1, alpha=0.7, label="baseline (seeds)" if i == 0 else None)
            for tag, color, lbl in (("after", "tab:red", "calibrated (seeds)"), (cal_tag, "tab:red", "calibrated (seeds)")):
                if tag is None:
                    continue
                seeds = study.seeds_of(tag, t.id)
                for i, s in enumerate(seeds):
                    c = study.sim[(tag, t.id, s)]
                    ax.plot(c[x] * sx, c[y] * sy, color=color, lw=1, alpha=0.8, label=lbl if i == 0 else None)
                if seeds:
                    break
            ax.set_xlabel({"eps_a": "axial strain ε_a (%)", "p_kPa": "p′ (kPa)"}[x])
            ax.set_ylabel({"q_kPa": "q (kPa)", "eps_v": "volumetric strain ε_v (%)"}[y])
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"{t.id}: {t.kind}, p′0 = {t.p0_kPa:g} kPa, RD = {t.rd:.2f} ({t.role})")
        save(fig, f"overlay_{t.id}.png")
    disc = study.discrepancies()
    top = disc.dropna(subset=["z"]).head(15)
    if len(top):
        fig, ax = plt.subplots(figsize=(8, 5))
        ax.barh([f"{a}: {b}" for a, b in zip(top["test"], top["feature"])][::-1], top["z"].to_numpy()[::-1], color="tab:purple")
        ax.set_xlabel("discrepancy (measured − simulated) / seed scatter")
        ax.grid(alpha=0.3)
        save(fig, "discrepancies.png")
    if study.ranking is not None:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        names = list(study.ranking.scores)
        ax.bar(names, [100 * study.ranking.scores[n] for n in names],
               color=["tab:green" if n == study.ranking.winner else "tab:gray" for n in names])
        ax.set_ylabel("explained fraction (%)")
        ax.tick_params(axis="x", rotation=30)
        ax.set_title(study.ranking.winner or "no mechanism named")
        save(fig, "ranking.png")
    if study.calibration:
        ev = study.calibration["evaluations"]
        pname = study.calibration["parameters"][0]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.plot([e["values"][pname] for e in ev], [e["objective"] for e in ev], "o")
        ax.set_xlabel(pname)
        ax.set_ylabel("mean curve error (calibration tests)")
        if get(study.calibration["mechanism"]).param(pname).log:
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
        save(fig, "calibration.png")
    if has_after and study.gain:
        per = study.gain["per_test"]
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ids = list(per)
        x = np.arange(len(ids))
        ax.bar(x - 0.2, [per[i]["error_before"] for i in ids], 0.4,
               yerr=[np.nan_to_num(per[i]["error_before_se"]) for i in ids], label="baseline")
        ax.bar(x + 0.2, [per[i]["error_after"] for i in ids], 0.4,
               yerr=[np.nan_to_num(per[i]["error_after_se"]) for i in ids], label="calibrated")
        ax.set_xticks(x, ids, rotation=30)
        ax.set_ylabel("curve error (NRMSE)")
        ax.legend()
        save(fig, "gain.png")
    return paths


def _fmt(v, nd=3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{nd}g}"
    return str(v)


def write_report(study: Study, res: dict, path: Path, figs: Sequence[Path]) -> None:
    L = ["# Diagnosis: measured vs simulated", ""]
    r = res["ranking"]
    L += [f"**Cause:** {res['cause'] or 'none named'} — {r['decision'] if r else ''}", ""]
    if res["gain"] is not None:
        g = res["held_out"]
        L += [f"**Held-out gain:** {100 * g['gain']:.0f} % ± {100 * g['gain_se']:.0f} % "
              f"(curve error {g['error_before']:.4f} ± {g['error_before_se']:.4f} → "
              f"{g['error_after']:.4f} ± {g['error_after_se']:.4f})", ""]
    L += ["## Tests and matching", "",
          f"Matching: {res['matching']['method']}; reference pressure for switching on Hertz: "
          f"{res['reference_pressure_kPa']:.0f} kPa.", "",
          "| test | kind | p′0 (kPa) | e0 | RD | μ_prep | ε_end (%) | role | baseline error |", "|---|---|---|---|---|---|---|---|---|"]
    for t in study.tests:
        eb = res["errors_baseline"].get(t.id, {}).get("error")
        L.append(f"| {t.id} | {t.kind} | {t.p0_kPa:g} | {_fmt(t.e0)} | {_fmt(t.rd)} | {t.mu_prep:g}"
                 f"{'' if t.matched_inside else ' (clipped)'} | {100 * t.eps_end:.3g} | {t.role} | {_fmt(eb)} |")
    L += ["", "DEM limit void ratios per p′0: " + ", ".join(
        f"{p} kPa: e_min {v['e_min']:.3f}, e_max {v['e_max']:.3f}" for p, v in res["matching"]["limits"].items()), ""]
    L += ["## What is wrong (largest discrepancies, in units of the seed scatter)", "",
          "| test | feature | measured | simulated | seed sd | z |", "|---|---|---|---|---|---|"]
    for row in res["discrepancies"][:20]:
        L.append(f"| {row['test']} | {row['feature']} | {_fmt(row['measured'])} | {_fmt(row['simulated'])} | "
                 f"{_fmt(row['seed_sd'])} | {_fmt(row['z'], 2)} |")
    if r:
        L += ["", "## Named cause: mechanism ranking", "",
              f"χ² of the discrepancy vector: {r['chi2_total']:.1f} over {r['n_features']} features "
              f"(p = {r['p_noise']:.2g}).", "",
              "| mechanism | explained | Δθ (fit coordinates) | ± | p |", "|---|---|---|---|---|"]
        for f in r["fits"]:
            L.append(f"| {f['name']} | {100 * f['score']:.0f} % | {_fmt(f['delta_theta'][0])} | {_fmt(f['se'][0])} | "
                     f"{_fmt(f['p_value'], 2)} |")
    cal = res["calibration"]
    if cal:
        L += ["", f"## Extension and calibration: {cal['mechanism']}", "",
              f"{get(cal['mechanism']).meaning}", "",
              f"Fitted on {', '.join(cal['calibration_tests'])} (seeds {cal['seeds']}) with {cal['method']}: "
              + ", ".join(f"{k} = {v:.4g}" for k, v in cal["fitted"].items())
              + f"; calibration error {cal['objective_before']:.4f} → {cal['objective_after']:.4f}.", "",
              "| # | parameters | error |", "|---|---|---|"]
        for e in cal["evaluations"]:
            L.append(f"| {e['index']} | {', '.join(f'{k} = {v:.4g}' for k, v in e['values'].items())} | {e['objective']:.4f} |")
        g = res["held_out"]
        L += ["", "## Gain on held-out tests", "", "| test | error before | error after | gain |", "|---|---|---|---|"]
        for tid, v in g["per_test"].items():
            L.append(f"| {tid} | {_fmt(v['error_before'])} ± {_fmt(v['error_before_se'], 2)} | "
                     f"{_fmt(v['error_after'])} ± {_fmt(v['error_after_se'], 2)} | {100 * v['gain']:.0f} % |")
        L.append(f"| **all** | {g['error_before']:.4f} | {g['error_after']:.4f} | **{100 * g['gain']:.0f} %** |")
    if res.get("dropped"):
        L += ["", "## Left out", ""] + [f"- {f}" for f in res["dropped"]]
    if res["failures"]:
        L += ["", "## Failed runs", ""] + [f"- {f}" for f in res["failures"]]
    L += ["", "## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in figs]
    L += ["", f"Time: " + ", ".join(f"{k} {v:.0f} s" for k, v in res["timings_s"].items())]
    path.write_text("\n".join(L) + "\n")


# ============================================================================ CLI
def _diagnose_cli(args) -> int:
    opts = Options(tests=args.tests, calibrate=args.calibrate, seeds=tuple(args.seeds),
                   signature_seeds=tuple(args.signature_seeds) if args.signature_seeds else None,
                   calibration_seeds=tuple(args.calibration_seeds) if args.calibration_seeds else None,
                   max_strain=args.max_strain, rate=args.rate, matching=args.matching, density=args.density,
                   mu_grid=tuple(args.mu_grid), mu_resolution=args.mu_resolution, limit_p_kPa=args.limit_p,
                   matching_seeds=tuple(args.matching_seeds) if args.matching_seeds else None,
                   mechanisms=args.mechanisms, maxiter=args.maxiter, jobs=args.jobs, scheduler=args.scheduler,
                   p_ref=args.p_ref * 1e3 if args.p_ref else None, measured_scatter=args.measured_scatter,
                   runs_dir=str(args.runs_dir) if args.runs_dir else None, figures=not args.no_figures)
    res = diagnose(args.measured_dir, args.baseline, args.out, opts)
    gain = f"{100 * res['gain']:.0f} %" if res["gain"] is not None else "–"
    print(f"cause: {res['cause']}; held-out gain: {gain}; see {args.out / 'report.md'}")
    return 0


def _mechanisms_cli(args) -> int:
    if args.json:
        print(json.dumps([m.describe() for m in MECHANISMS.values()], indent=1))
    else:
        print(library_table())
    return 0


def add_cli(sub) -> None:
    d = sub.add_parser("diagnose", help="compare with measured tests, name the cause, extend, calibrate, measure the gain")
    d.add_argument("measured_dir", type=Path, help="tidy KFS-layout folder (tests.csv) or folder of .dat files")
    d.add_argument("--baseline", type=Path, required=True, help="program (TOML) of the baseline model")
    d.add_argument("--out", type=Path, required=True, help="output folder (diagnosis.json, report.md, runs/)")
    d.add_argument("--tests", nargs="*", help="test ids (default: every triaxial compression test)")
    d.add_argument("--calibrate", nargs="*", help="calibration test ids (default: drained tests nearest 200 kPa)")
    d.add_argument("--seeds", nargs="*", type=int, default=[1, 2, 3])
    d.add_argument("--max-strain", type=float, default=0.25, help="shear no further than this (fraction)")
    d.add_argument("--rate", type=float, default=None, help="shearing strain rate (1/s; default: the program's)")
    d.add_argument("--matching", choices=["relative_density", "void_ratio"], default="relative_density")
    d.add_argument("--mechanisms", nargs="*", help=f"candidates (default: {' '.join(runnable())})")
    d.add_argument("--maxiter", type=int, default=10, help="optimiser evaluations")
    d.add_argument("--p-ref", type=float, default=None, help="kPa, Hertz switch-on pressure (default: geometric mean p′0)")
    d.add_argument("--jobs", type=int, default=2, help="simulations in parallel (local Dask worker processes)")
    from lammps_triax.workflows.executor import add_scheduler_option
    add_scheduler_option(d)
    d.add_argument("--signature-seeds", nargs="*", type=int, help="seeds of the signature sweeps (default: first two)")
    d.add_argument("--calibration-seeds", nargs="*", type=int, help="seeds of the calibration (default: first two)")
    d.add_argument("--density", choices=["lookup", "per_specimen"], default="lookup",
                   help="lookup: e0(mu_prep) per p'0, seed mean; per_specimen: lammps_triax.workflows.preparation per seed")
    d.add_argument("--mu-grid", nargs="*", type=float, default=list(Options().mu_grid),
                   help="preparation frictions of the density lookup (first and last: the limit void ratios)")
    d.add_argument("--mu-resolution", type=float, default=Options().mu_resolution)
    d.add_argument("--matching-seeds", nargs="*", type=int, help="seeds of the density lookup (default: all seeds)")
    d.add_argument("--limit-p", type=float, default=100.0, help="kPa, pressure of the DEM limit void ratios")
    d.add_argument("--measured-scatter", type=float, default=1.0,
                   help="specimen scatter of the measured data relative to one DEM seed's (default 1)")
    d.add_argument("--runs-dir", type=Path, default=None, help="folder of the run folders (default OUT/runs)")
    d.add_argument("--no-figures", action="store_true")
    d.set_defaults(func=_diagnose_cli)
    m = sub.add_parser("mechanisms", help="list the candidate mechanisms of the diagnosis")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=_mechanisms_cli)
