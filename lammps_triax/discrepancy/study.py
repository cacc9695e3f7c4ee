"""``lammps-triax diagnose``: what the simulation gets wrong, why, the fix, and what the fix gains.

Given measured triaxial tests (a tidy KFS-layout folder, or a folder of the database's
original ``.dat`` files) and a baseline program, :func:`run_study` runs the steps of a
:class:`Study`, each a method, in order:

1. **Match densities** (:meth:`Study.match_densities`, :mod:`.matching`).  ``relative_density``
   (the study's method: the DEM sample gets the test's relative density against the DEM's *own*
   limit void ratios, since spheres cannot reach sand void ratios) or ``void_ratio`` (the same
   e0).  Both go through a lookup e0(μ_prep) at each p′0, calibrated once from compressions of
   the baseline model at the friction values of ``mu_grid``, with the limits e_min (μ_prep = 0)
   and e_max (the largest, MU_LOOSE in the study) at ``limit_p_kPa`` (LIMIT_P_KPA, as in the
   study; :mod:`lammps_triax.model.constants`); the target RD uses the test's ``ID0`` column
   where the data give one, else ID0 from e0 and the KFS limits.  The preparation friction
   found for a test is kept in every later run (the preparation protocol is held fixed).
2. **Baseline** (:meth:`Study.baseline`).  Every test simulated with the baseline model, once per
   seed (seeds are replicate specimens), sheared to the test's strain (capped at
   ``max_strain``); features (:func:`~.curves.curve_features`), the noise table
   (:func:`~.noise.noise_table`) and every feature's discrepancy in units of the seed scatter,
   ``z = (measured − mean over seeds) / σ``, with the trends across tests (:mod:`.discrepancies`).
3. **Signatures** (:meth:`Study.signatures`).  For every candidate of :mod:`.mechanisms` the
   baseline runs repeated with the mechanism's primary parameter stepped (paired seeds): the
   change of the ranking features per unit parameter (against the baseline runs, or against the
   runs of the candidate a mechanism needs, ``Mechanism.signature_over``: cohesion over Hertz);
   and the density nuisance.
4. **Ranking** (:meth:`Study.rank`).  :func:`~.ranking.rank_mechanisms` fits each signature to the
   discrepancy vector (weighted least squares, noise units σ_d = √(σ² (s² + 1/n_seeds) + σ_lab²))
   and names the winner with its explained fraction and the runner-up, or says "no significant
   discrepancy" / "not explained"; a switch that turns another candidate on (cohesion: Hertz) is
   fitted with that candidate's switch-on added (:meth:`Study.switched`).
5. **Calibration** (:meth:`Study.calibrate_path`, :mod:`.joint`).  The winner switched on and its
   parameter(s) fitted on the calibration tests with scipy (bounded Brent for one parameter,
   Nelder–Mead for more, or the ``gp`` surrogate) on the mean curve error, starting from the
   ranking's linear estimate; every evaluation is kept.  Then the residual is re-ranked: the
   calibrated model's own discrepancy, fitted by the signatures with its mechanisms kept in; a
   candidate the extended BIC (:mod:`.selection`) adds is calibrated jointly with the set (all
   parameters in one vector) and kept if it beats the set's calibration error; and so on.
6. **Held-out gain** (:meth:`Study.held_out`): curve error before (baseline) and after (the
   last set kept) per held-out test, error of the seed-mean curve ± jackknife over seeds, and
   the gain of :mod:`.gain`: the per-test gains 1 − after/before weighted by the inverse of
   their variance (floored), with a bootstrap interval over the seeds (no new simulation); every
   set on the path is held out as it is kept (:func:`~.joint.hold_out`).

``Options.stop_after`` ends a partial diagnosis after step 2 (``baseline``) or 4 (``ranking``);
its outputs say so (``complete: false``), and the same study without it continues from its runs.

Every simulation goes through one injectable simulator (``simulate``, default
:func:`~.design.sweep_simulate`: LAMMPS through :func:`lammps_triax.workflows.sweep.run_specs`);
the completed runs form the study's :class:`~.runtable.RunTable`.  Outputs (:mod:`.report`):
``OUT/diagnosis.json``, ``OUT/report.md``, ``OUT/figures/*.png`` and the run folders under
``OUT/runs`` (reused when the same spec is asked again).
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np
import pandas as pd

from lammps_triax.discrepancy import discrepancies as D, joint
from lammps_triax.discrepancy.budget import Counts, group_of, run_seconds, status_of
from lammps_triax.discrepancy.checks import check_target_tests, validate_options
from lammps_triax.discrepancy.curves import curve_error, curve_features, model_error, rank_feature_names
from lammps_triax.discrepancy.design import (PlannedTest, Simulate, baseline_spec, calibration_cautions, plan_tests,
                                             shear_rate, spec_for_test, sweep_simulate)
from lammps_triax.discrepancy.features import curve_from_history
from lammps_triax.discrepancy.gain import HeldOutTest, SeedMeanError, held_out_gain
from lammps_triax.discrepancy.matching import DensityLookup, density_lookups, match_tests, per_specimen_mu, prepared_void_ratio
from lammps_triax.discrepancy.mechanisms import Context, get
from lammps_triax.discrepancy.noise import e0_scatter, noise_covariance, noise_table, sigma_d
from lammps_triax.discrepancy.options import Options
from lammps_triax.discrepancy.ranking import RankingResult, rank_mechanisms
from lammps_triax.discrepancy.report import diagnosis, write_figures, write_report
from lammps_triax.discrepancy.runtable import Run, RunTable
from lammps_triax.discrepancy.selection import SelectionResult, forward_select
from lammps_triax.io import atomic_write_text
from lammps_triax.model.specs import RunSpec
from lammps_triax.model.validation import SpecError


class RunRequest(NamedTuple):
    """A simulation the study asks for: its purpose (the run table's), test, seed and spec."""

    purpose: str
    test: PlannedTest
    seed: int
    spec: RunSpec


class Study:
    """One diagnosis: the measured tests, the baseline, the run table and every intermediate result.

    The steps are methods (module docstring); :func:`run_study` calls them in order.  All runs go
    through ``simulate`` into ``runs_dir`` (default ``out/runs``)."""

    def __init__(self, tests: Sequence, base: RunSpec, out, options: Options = Options(), log=print,
                 simulate: Simulate = sweep_simulate):
        self.options = o = options.resolved()
        self.base = base
        self.out = Path(out)
        self.runs_dir = Path(o.runs_dir) if o.runs_dir else self.out / "runs"
        self.log = log
        self.simulator = simulate
        self.tests: list[PlannedTest] = plan_tests(tests, o.max_strain, o.calibrate)
        check_target_tests(self.tests, o.target_tests)       # the one check of --target-tests (checks.check_tests)
        p0s = sorted({t.p0_kPa for t in self.tests})
        self.ctx = Context(p_ref=o.p_ref or 1e3 * float(np.exp(np.mean(np.log(p0s)))))
        #: what the calibration subset cannot fit (design.calibration_cautions), said before any run
        self.cautions: list[str] = calibration_cautions(self.tests, o.mechanisms, self.ctx.p_ref)
        self.rate = {k: shear_rate(base, k, o.rate) for k in ("drained", "undrained")}
        self.timings: dict[str, float] = {}
        self.lookups: dict[float, DensityLookup] = {}
        self.table = RunTable()
        self.lab_feat: dict[str, dict] = {}
        self.noise: Optional[pd.DataFrame] = None
        self.sig: dict[str, pd.Series] = {}              # signature of every candidate (σ_d units per unit parameter)
        self.sig_steps: dict[str, float] = {}            # its parameter step (fit coordinates)
        self.packing_shifts: dict[str, float] = {}       # prepared-RD shift of each probe (packing_shift)
        self.sig_density = pd.Series(dtype=float)        # the density nuisance's signature (per unit μ_prep)
        self.density_nuisance: dict[str, dict] = {}      # per test: σ_μ of the matched μ_prep and its terms
        self.excluded: dict[str, str] = {}               # candidates left out of the ranking, and why
        self.d: Optional[pd.Series] = None
        self.ranking: Optional[RankingResult] = None
        self.selection: Optional[SelectionResult] = None   # further mechanisms the residual asks for (EBIC)
        self.calibration: Optional[dict] = None          # the selected set's (the model held out)
        self.path: list[dict] = []                       # every set on the path, calibrated and held out
        self.rejected: list[dict] = []                   # sets calibrated but not better than the previous one
        self.ranked_signatures: dict[str, pd.Series] = {}   # the candidates the ranking used, and its noise covariance
        self.rank_cov: Optional[np.ndarray] = None
        self.gain: Optional[dict] = None
        self.res: Optional[dict] = None
        self.failures: list[str] = []
        self.simulations = Counts()                      # what the study ran, by purpose group (budget.py)
        self.rematch_lookups = 0                         # density lookups under extended models (Options.rematch)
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

    def _counted(self, group: str) -> Simulate:
        """The simulator, counting its runs under ``group`` (``self.simulations``)."""
        def sim(specs, out, jobs):
            res = self.simulator(specs, out, jobs)
            for r in res:
                self.simulations.add(group, status_of(r), run_seconds(r.folder))
            return res
        return sim

    def simulate(self, requests: Sequence[RunRequest]) -> None:
        """Run the requests through the simulator; add the completed runs to the run table and a
        line per failed one to ``failures``."""
        res = self.simulator([r.spec for r in requests], self.runs_dir, self.options.jobs)
        for (purpose, t, seed, spec), r in zip(requests, res):
            self.simulations.add(group_of(purpose), status_of(r), run_seconds(r.folder))
            if not r.ok:
                self.failures.append(f"{r.folder.name}: {(r.error or r.status).splitlines()[0]}")
                continue
            c = curve_from_history(r.history, t.kind)
            self.table.add(Run(purpose, t.id, seed, spec, Path(r.folder), c, prepared_void_ratio(r.history),
                               curve_features(c, t.kind, t.eps_end)))

    def requests(self, spec: RunSpec, purpose: str, tests: Sequence[PlannedTest], seeds: Sequence[int]) -> list[RunRequest]:
        return [RunRequest(purpose, t, s, self.spec_for_test(spec, t, s, purpose)) for t in tests for s in seeds]

    def spec_for_test(self, spec: RunSpec, t: PlannedTest, seed: int, purpose: str) -> RunSpec:
        """:func:`~.design.spec_for_test` at the study's shear rate (or inertial number)."""
        return spec_for_test(spec, t, seed, self.rate[t.kind], purpose, inertial_number=self.options.inertial_number)

    def seeds_of(self, purpose: str, test_id: str, seeds: Optional[Sequence[int]] = None) -> list[int]:
        return self.table.seeds(purpose, test_id, seeds or self.options.seeds)

    def errors(self, purpose: str, t: PlannedTest, seeds: Optional[Sequence[int]] = None) -> list[float]:
        """Curve error of every seed's run of test t."""
        return [curve_error(c, t.lab.curve, t.kind)[0] for c in self.table.curves(purpose, t.id, seeds or self.options.seeds)]

    def error(self, purpose: str, t: PlannedTest, seeds: Optional[Sequence[int]] = None) -> tuple[float, float]:
        """:func:`~.curves.model_error` of the runs ``purpose`` of test t: (error of the seed mean, jackknife se)."""
        curves = self.table.curves(purpose, t.id, seeds or self.options.seeds)
        if not curves:
            return float("nan"), float("nan")
        return model_error(curves, t.lab.curve, t.kind)

    def seed_mean_error(self, purpose: str, t: PlannedTest) -> SeedMeanError:
        """The curve error of the runs ``purpose`` of test t as a function of how often each seed's
        curve enters the seed mean (:class:`~.gain.SeedMeanError`; the held-out bootstrap)."""
        seeds = self.seeds_of(purpose, t.id)
        return SeedMeanError.from_curves(seeds, self.table.curves(purpose, t.id, seeds), t.lab.curve, t.kind)

    def sigma_d(self, t: PlannedTest, name: str, n_seeds: Optional[int] = None) -> float:
        """:func:`~.noise.sigma_d` of feature ``name`` of test t, for a mean over ``n_seeds`` (default:
        its baseline seeds)."""
        o = self.options
        return sigma_d(self.noise, t.id, name, n_seeds or len(self.seeds_of("base", t.id)), o.measured_scatter,
                       o.lab_noise_rel, o.lab_noise_abs, o.lab_noise_kPa)

    def discrepancies(self) -> pd.DataFrame:
        """Every feature and trend: measured, simulated (seed mean), seed scatter, z (:mod:`.discrepancies`)."""
        return D.discrepancies(self.tests, self.table, self.lab_feat, self.noise, self.options.seeds,
                               liquefied_fraction=self.options.liquefied_fraction)

    # ----------------------------------------------------------------- 1. match densities
    def match_densities(self) -> None:
        """μ_prep of every test from the density lookups (or per specimen)."""
        t0 = time.perf_counter()
        o = self.options
        p0s = sorted({t.p0_kPa for t in self.tests})
        self.lookups = density_lookups(self.base, p0s, o.mu_grid, o.matching_seeds, self.runs_dir / "matching", o.jobs,
                                       o.limit_p_kPa, simulate=self._counted("matching"))
        self.tests = match_tests(self.tests, self.lookups, o.matching, o.mu_resolution)
        if o.density == "per_specimen":
            self.tests = per_specimen_mu(self.tests, self.base, self.rate, o, self.runs_dir, self.log)
        self._timed("prepare", t0)

    # ----------------------------------------------------------------- 2. baseline
    def baseline(self) -> None:
        """The baseline runs; tests with fewer than two completed seeds are left out; the noise table."""
        t0 = time.perf_counter()
        o = self.options
        self.simulate(self.requests(self.base, "base", self.tests, o.seeds))
        for t in list(self.tests):
            ok = self.seeds_of("base", t.id)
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
        self.noise = noise_table(self.tests, self.table, o.seeds, liquefied_fraction=o.liquefied_fraction)
        self._timed("compare", t0)

    # ----------------------------------------------------------------- 3. signatures
    def _paired_change(self, purpose: str, t: PlannedTest, feat: str, seeds: Sequence[int], ref: str = "base") -> float:
        return float(np.mean([self.table.features(purpose, t.id, s).get(feat, np.nan)
                              - self.table.features(ref, t.id, s).get(feat, np.nan) for s in seeds]))

    def _paired_seeds(self, purpose: str, t: PlannedTest, ref: str = "base") -> list[int]:
        return [s for s in self.options.signature_seeds if self.table.has(purpose, t.id, s) and self.table.has(ref, t.id, s)]

    def _signature_reference(self, name: str) -> str:
        """The runs a candidate's signature is taken against: the baseline's, or those of the
        candidate it is ranked over (``Mechanism.signature_over``) where that one is a candidate."""
        over = get(name).signature_over
        return f"sig-{over}" if over and over in self.options.mechanisms else "base"

    def probe_requests(self, tests: Sequence[PlannedTest]) -> tuple[list[RunRequest], dict[str, float]]:
        """Every candidate's signature probe of ``tests`` at the signature seeds, and each probe's
        step Δu (fit coordinates)."""
        requests, steps = [], {}
        for name in self.options.mechanisms:
            spec, du = get(name).probe(self.base, self.ctx)
            steps[name] = du
            requests += self.requests(spec, f"sig-{name}", tests, self.options.signature_seeds)
        return requests, steps

    def signatures(self) -> dict[str, pd.Series]:
        """Every candidate's signature (paired seeds) and the density nuisance's."""
        t0 = time.perf_counter()
        o = self.options
        requests, steps = self.probe_requests(self.tests)
        for t in self.tests:          # the density nuisance: the same tests prepared a little looser (or denser)
            dt = dataclasses.replace(t, mu_prep=self._density_probe(t), mu_by_seed={})
            requests += [RunRequest("sig-density", t, seed, self.spec_for_test(self.base, dt, seed, "sig-density"))
                         for seed in o.signature_seeds]
        self.simulate(requests)
        self.sig = {}
        for name in o.mechanisms:
            col = {}
            ref = self._signature_reference(name)
            for t in self.tests:
                seeds = self._paired_seeds(f"sig-{name}", t, ref)
                for feat in rank_feature_names(t.kind, t.eps_end):
                    col[f"{t.id}:{feat}"] = (self._paired_change(f"sig-{name}", t, feat, seeds, ref) / steps[name]
                                             / self.sigma_d(t, feat)) if seeds else np.nan
            self.sig[name] = pd.Series(col, dtype=float)
        self.sig_steps = steps
        self.packing_shifts = {name: self.packing_shift(name) for name in o.mechanisms}
        self.density_signature()
        self._timed("signatures", t0)
        return self.sig

    # ----------------------------------------------------------------- re-matching under an extended model
    def packing_shift(self, name: str) -> float:
        """Mean change of the prepared relative density that candidate ``name``'s probe makes
        (paired seeds, its signature runs against the baseline's, in units of each test's
        lookup e_max − e_min): a mechanism active during the compression (adhesion, a stiffer
        or rolling-resistant contact) changes the packings as well as the shear."""
        shifts = []
        for t in self.tests:
            lk = self.lookups.get(t.p0_kPa)
            if lk is None:
                continue
            for s in self._paired_seeds(f"sig-{name}", t):
                shifts.append((self.table.e_prep("base", t.id, s) - self.table.e_prep(f"sig-{name}", t.id, s))
                              / (lk.e_max - lk.e_min))
        return float(np.mean(shifts)) if shifts else 0.0

    def changes_packing(self, names: Sequence[str]) -> bool:
        """Whether the set ``names`` needs its densities re-matched (``Options.rematch``): one of
        them shifts the prepared relative density by more than ``Options.rematch_rd``."""
        o = self.options
        return o.rematch and any(abs(self.packing_shifts[n]) > o.rematch_rd for n in names)

    def rematched(self, spec: RunSpec, tests: Sequence[PlannedTest]) -> list[PlannedTest]:
        """``tests`` matched again under the model ``spec``: its own density lookups and limit
        void ratios (:func:`~.matching.density_lookups`, runs counted as matching), so that an
        extended model that packs looser or denser is prepared at the lab's relative density of
        its own limits, as the baseline is."""
        o = self.options
        p0s = sorted({t.p0_kPa for t in self.tests})
        lookups = density_lookups(spec, p0s, o.mu_grid, o.matching_seeds, self.runs_dir / "matching", o.jobs,
                                  o.limit_p_kPa, simulate=self._counted("matching"))
        self.rematch_lookups += 1
        return match_tests(tests, lookups, o.matching, o.mu_resolution)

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
        sweep.  :meth:`rank` adds Σ_t σ_μ,t² s_t s_tᵀ to the noise covariance, so that a
        discrepancy that a slightly different preparation density would explain is not blamed
        on a mechanism."""
        o = self.options
        sig_density: dict[str, float] = {}
        self.density_nuisance = {}
        e0_sd = e0_scatter(self.tests, self.table, o.seeds)
        for t in self.tests:
            dmu = self._density_probe(t) - t.mu_prep
            seeds = self._paired_seeds("sig-density", t)
            for feat in rank_feature_names(t.kind, t.eps_end):
                sig_density[f"{t.id}:{feat}"] = (self._paired_change("sig-density", t, feat, seeds) / dmu
                                                 / self.sigma_d(t, feat)) if seeds else np.nan
            e_base = [self.table.e_prep("base", t.id, s) for s in self.seeds_of("base", t.id)]
            slope = (float(np.mean([self.table.e_prep("sig-density", t.id, s) - self.table.e_prep("base", t.id, s)
                                    for s in seeds])) / dmu) if seeds else float("nan")
            de = t.e_target - float(np.mean(e_base))
            rd = t.rd if o.matching == "relative_density" else float("nan")
            lim = e0_sd * math.sqrt(rd ** 2 + (1 - rd) ** 2) / math.sqrt(len(o.matching_seeds)) if np.isfinite(rd) else 0.0
            sigma_mu = math.sqrt(de ** 2 + lim ** 2) / abs(slope) if np.isfinite(slope) and slope != 0 else float("nan")
            self.density_nuisance[t.id] = {"e_target": t.e_target, "e0_baseline": float(np.mean(e_base)),
                                           "delta_e": de, "sigma_limits": lim, "de0_dmu": slope, "sigma_mu": sigma_mu}
        self.sig_density = pd.Series(sig_density, dtype=float)

    # ----------------------------------------------------------------- 4. ranking
    def switched(self, names) -> dict[str, tuple[str, float]]:
        """Candidates whose switch turns another candidate's physics on (``Mechanism.signature_over``,
        the parent off in the baseline): candidate -> (parent, the parent's probe step), which the
        ranking fits as the parent's switch-on plus the candidate's own change (ranking.py)."""
        out = {}
        for name in names:
            over = get(name).signature_over
            if over in names and over in self.sig_steps and not get(over).is_on(self.base):
                out[name] = (over, float(self.sig_steps[over]))
        return out

    def rank(self, ranker: Optional[Callable[..., RankingResult]] = None) -> RankingResult:
        """Rank the candidates (``ranker`` defaults to :func:`~.ranking.rank_mechanisms`)."""
        ranker = ranker or rank_mechanisms
        self.d = D.discrepancy_vector(self.tests, self.table, self.lab_feat, self.options.seeds, self.sigma_d)
        finite = np.isfinite(self.d.to_numpy())
        sigs, self.excluded = {}, {}
        for name, col in self.sig.items():      # a signature with failed runs would drop those features for all
            missing = finite & ~np.isfinite(col.reindex(self.d.index).to_numpy())
            if missing.sum() > 0.1 * finite.sum():
                self.excluded[name] = f"signature missing for {int(missing.sum())} of {int(finite.sum())} features"
            else:
                sigs[name] = col
        if not sigs:   # every candidate misses the same features (a test's signature runs failed): drop them
            d, sigs, lost = D.drop_unsigned_features(self.d, self.sig)
            if not sigs:
                raise RuntimeError(f"no candidate has a signature: {self.excluded}; failed runs: {self.failures[:5]}")
            self.dropped += [f"feature {name}: left out, no candidate's signature runs completed for it" for name in lost]
            self.excluded, self.d = {}, d
        cov = noise_covariance(list(self.d.index), self.tests, self.sig_density, self.density_nuisance)
        switched = self.switched(sigs)
        self.ranking = ranker(self.d, sigs, cov=cov, alpha=self.options.alpha, switched=switched)
        self.ranked_signatures, self.rank_cov = sigs, cov     # the residual steps of joint.calibrate_path
        # the preview: which further candidates the baseline's discrepancy is worth by the extended
        # BIC, linearised at the baseline (the model's set comes from the re-ranked residuals)
        self.selection = forward_select(self.d, sigs, cov=cov, start=(self.ranking.winner,), switched=switched) \
            if self.ranking.winner in sigs else None
        return self.ranking

    # ----------------------------------------------------------------- 5. calibration
    def calibrate(self, name=None, delta_u: Optional[dict] = None) -> dict:
        """Fit the parameters of a mechanism, or of a tuple of mechanisms jointly, on the calibration
        tests (every evaluation recorded; :func:`~.joint.calibrate`); default: the ranking's winner."""
        name = name or (self.ranking.winner if self.ranking else None)
        if name is None:
            raise SpecError("no mechanism to calibrate")
        self.calibration = joint.calibrate(self, (name,) if isinstance(name, str) else tuple(name), delta_u)
        return self.calibration

    def calibrate_path(self) -> list[dict]:
        """Every set on the forward selection's path calibrated, the selected set last (the
        study's model; :func:`~.joint.calibrate_path`)."""
        return joint.calibrate_path(self)

    @property
    def after_purpose(self) -> str:
        """The run purpose of the model's held-out runs: the last set on the path's."""
        return self.path[-1]["held_out_purpose"] if self.path else "after"

    def calibrated_spec(self, cal: dict) -> RunSpec:
        """The model after calibration ``cal``: its mechanisms at the fitted values, or the baseline
        where the calibration found nothing better than it."""
        return joint.calibrated_spec(self, cal)

    # ----------------------------------------------------------------- 6. held-out gain
    def held_out(self) -> dict:
        """Curve errors before/after on the held-out tests (all seeds), per test and overall."""
        t0 = time.perf_counter()
        o = self.options
        spec = self.calibrated_spec(self.calibration)
        held = [t for t in self.tests if t.role == "held-out"]
        if not held:
            raise SpecError("no held-out tests: give fewer calibration tests")
        after = self.after_purpose                                           # the path ran them already
        self.simulate([r for r in self.requests(spec, after, held, o.seeds) if not self.table.has(after, r.test.id, r.seed)])
        hg = held_out_gain([HeldOutTest(t.id, self.seed_mean_error("base", t), self.seed_mean_error(after, t))
                            for t in held])
        per = {}
        for t in held:
            v = hg.per_test[t.id]
            per[t.id] = {"kind": t.kind, "p0_kPa": t.p0_kPa, "rd": t.rd,
                         **{k: v[k] for k in ("error_before", "error_before_se", "error_after", "error_after_se",
                                              "gain", "gain_sd", "weight", "paired", "seeds_before", "seeds_after")},
                         "errors_before_seeds": self.errors("base", t), "errors_after_seeds": self.errors(after, t)}
        self.gain = {"held_out_tests": [t.id for t in held], "per_test": per,
                     **dict(zip(("error_before", "error_before_se"), joint.held_out_error(self, "base"))),
                     **dict(zip(("error_after", "error_after_se"), joint.held_out_error(self, after))),
                     "gain": hg.summary(),
                     "definition": "curve error of the seed-mean curve, ± jackknife over seeds; gain: per-test gains "
                                   "1 - after/before, inverse-variance weighted, bootstrap interval over seeds "
                                   "(lammps_triax/discrepancy/gain.py); error_before/after: plain means over the tests"}
        self._timed("held_out", t0)
        return self.gain


# ============================================================================ run it all
def run_study(measured, baseline, out, options: Options = Options(), ranker=None, log=print,
              simulate: Simulate = sweep_simulate) -> Study:
    """Every step (module docstring); writes OUT/diagnosis.json, OUT/report.md and the figures and
    returns the :class:`Study` (its ``res`` is the diagnosis dict).  ``measured``: a folder or a
    list of LabTest objects; ``baseline``: a program path or a RunSpec; ``ranker`` replaces
    :func:`~.ranking.rank_mechanisms`; ``simulate`` the simulator (:data:`~.design.Simulate`)."""
    from lammps_triax.workflows.executor import using
    with using(options.jobs, options.scheduler, say=log):   # one cluster for every sweep of the study
        return _run_study(measured, baseline, out, options, ranker, log, simulate)


def _run_study(measured, baseline, out, options: Options, ranker, log, simulate) -> Study:
    t_start = time.perf_counter()
    base, prog_seeds = baseline_spec(baseline)
    if prog_seeds and options.seeds == Options().seeds:
        options = dataclasses.replace(options, seeds=tuple(prog_seeds))
    tests = validate_options(measured, baseline, out, options)     # every input, before any simulation
    study = Study(tests, base, out, options, log=log, simulate=simulate)
    log(f"diagnose: {len(study.tests)} tests, seeds {list(study.options.seeds)}, matching {study.options.matching}")
    for line in study.cautions:
        log(f"  caution: {line}")
    study.match_densities()
    log("  matched μ_prep: " + ", ".join(f"{t.id} {t.mu_prep:g}" for t in study.tests))
    study.baseline()
    stop = study.options.stop_after          # a partial diagnosis (Options.stop_after): diagnosis.json says so
    if stop != "baseline":
        study.signatures()
        r = study.rank(ranker)
        log(f"  ranking: {r.decision}")
    if stop is None and r.winner is not None:
        study.calibrate_path()
        g = study.held_out()
        gg = g["gain"]
        log(f"  held-out error {g['error_before']:.4f} -> {g['error_after']:.4f}, gain {100 * gg['mean']:.0f} % "
            f"(95 % {100 * gg['lower95']:.0f} … {100 * gg['upper95']:.0f} %; unweighted {100 * gg['unweighted']:.0f} %)")
    study.timings["total"] = time.perf_counter() - t_start
    res = diagnosis(study)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "diagnosis.json", json.dumps(res, indent=1))
    figs = write_figures(study, out / "figures") if study.options.figures else []
    write_report(study, res, out / "report.md", figs)
    study.res = res
    return study


def plan_study(measured, baseline, out, options: Options = Options()):
    """The :class:`~.budget.Budget` of a diagnosis, every input validated, nothing run."""
    from lammps_triax.discrepancy.budget import study_budget
    base, prog_seeds = baseline_spec(baseline)
    if prog_seeds and options.seeds == Options().seeds:
        options = dataclasses.replace(options, seeds=tuple(prog_seeds))
    tests = validate_options(measured, baseline, out, options)
    return study_budget(Study(tests, base, out, options, log=lambda *_: None))


def diagnose(measured, baseline, out, options: Options = Options(), ranker=None, log=print,
             simulate: Simulate = sweep_simulate) -> dict:
    """:func:`run_study` and return the diagnosis dict (what OUT/diagnosis.json holds)."""
    return run_study(measured, baseline, out, options, ranker, log, simulate).res
