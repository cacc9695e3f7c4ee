"""Density matching: the DEM specimen of a measured test is prepared at the test's relative
density (against the DEM's own limit void ratios) or void ratio.

:func:`density_lookups` calibrates e0(μ_prep) at each p′0 from compressions of the baseline at
the frictions of the μ_prep grid, with the limit void ratios at ``limit_p_kPa``
(:mod:`lammps_triax.model.constants`); :func:`match_tests` finds each test's μ_prep in them;
:func:`per_specimen_mu` instead calibrates every specimen with
:mod:`lammps_triax.workflows.preparation`.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.design import PlannedTest, Simulate, prep_stages, spec_for_test, sweep_simulate
from lammps_triax.model.constants import LIMIT_P_KPA
from lammps_triax.model.specs import RunSpec
from lammps_triax.model.validation import SpecError
from lammps_triax.model.record import RunRecord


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
    pressure (``limits``; the study's LIMIT_P_KPA), or at this p′0 when no limit pressure is given;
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
    comp, equi = prep_stages(base)
    return dataclasses.replace(base, name=f"prep_p{p0_kPa:g}_mu{mu:g}_s{seed}", stages=(comp, equi),
                               sample=dataclasses.replace(base.sample, p0=p0_kPa * 1e3, mu_prep=mu, seed=seed,
                                                          target_e0=None, target_rd=None))


def density_lookups(base: RunSpec, p0s_kPa: Sequence[float], mu_grid: Sequence[float], seeds: Sequence[int],
                    out, jobs: int = 2, limit_p_kPa: Optional[float] = LIMIT_P_KPA,
                    simulate: Simulate = sweep_simulate) -> dict[float, DensityLookup]:
    """:class:`DensityLookup` of the model of ``base`` at every p′0, with the limit void ratios at
    ``limit_p_kPa`` (μ_prep = first and last of ``mu_grid``; None: at each p′0).  The preparations
    run through ``simulate`` (default: LAMMPS, runs reused from ``out``)."""
    keys = [(p, mu, s) for p in p0s_kPa for mu in mu_grid for s in seeds]
    if limit_p_kPa is not None and limit_p_kPa not in p0s_kPa:
        keys += [(limit_p_kPa, mu, s) for mu in (mu_grid[0], mu_grid[-1]) for s in seeds]
    res = simulate([preparation_spec(base, p, mu, s) for p, mu, s in keys], out, jobs)
    e: dict = {}
    for (p, mu, s), r in zip(keys, res):
        if r.ok:
            rec = RunRecord.from_directory(r.folder)
            e.setdefault(p, {}).setdefault(mu, []).append(float(rec.stages[0]["e"]))   # the prepared specimen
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


def match_tests(tests: Sequence[PlannedTest], lookups: dict[float, DensityLookup], matching: str,
                mu_resolution: float) -> list[PlannedTest]:
    """The tests with their μ_prep from the lookup at their p′0 (rounded to ``mu_resolution``),
    whether the target lay inside the lookup's range, and the void ratio aimed at."""
    out = []
    for t in tests:
        lk = lookups[t.p0_kPa]
        if matching == "relative_density":
            if not np.isfinite(t.rd):
                raise SpecError(f"{t.id}: no relative density known; use matching='void_ratio'")
            mu, inside = lk.mu_for_rd(t.rd)
        else:
            if not np.isfinite(t.e0):
                raise SpecError(f"{t.id}: no void ratio known; use matching='relative_density'")
            mu, inside = lk.mu_for_e(t.e0)
        out.append(dataclasses.replace(
            t, mu_prep=round(round(mu / mu_resolution) * mu_resolution, 6), matched_inside=inside,
            e_target=lk.e_max - t.rd * (lk.e_max - lk.e_min) if matching == "relative_density" else t.e0))
    return out


def per_specimen_mu(tests: Sequence[PlannedTest], base: RunSpec, rates: dict, options, runs: Path,
                    log: Callable = print) -> list[PlannedTest]:
    """The tests with the μ_prep of every (test, seed) from
    :func:`lammps_triax.workflows.preparation.resolve_targets`: each specimen's own cloud, limits
    at ``limit_p_kPa``, a secant search to ±0.02 in RD (serial, cached); μ_prep their mean."""
    from lammps_triax.workflows.executor import Job, using
    from lammps_triax.workflows.preparation import LimitSettings, resolve_targets
    o = options
    seeds = sorted(set(o.seeds) | set(o.signature_seeds) | set(o.calibration_seeds))
    limit_p = 1e3 * (o.limit_p_kPa or LIMIT_P_KPA)
    settings = LimitSettings(p=limit_p, curve=(limit_p,), mu_loose=o.mu_grid[-1])
    jobs = []
    for t in tests:
        for seed in seeds:
            spec = spec_for_test(base, t, seed, rates[t.kind], inertial_number=o.inertial_number)
            target = {"target_rd": t.rd} if o.matching == "relative_density" else {"target_e0": t.e0}
            spec = dataclasses.replace(spec, sample=dataclasses.replace(spec.sample, mu_prep=None, **target))
            jobs.append(Job(resolve_targets, (spec,), {"cache_dir": runs / "preparation", "settings": settings,
                                                       "mu_max": o.mu_grid[-1]}, label=f"{t.id}_s{seed}"))
    with using(o.jobs, o.scheduler, say=log) as ex:   # (the cache's locks keep shared compressions single)
        specs = ex.run_all(jobs, "the density calibration", desc="calibrations")
    by_test: dict[str, dict] = {t.id: {} for t in tests}
    for (t, seed), spec in zip([(t, s) for t in tests for s in seeds], specs):
        by_test[t.id][seed] = spec.sample.mu_prep
    return [dataclasses.replace(t, mu_by_seed=by_test[t.id], mu_prep=float(np.mean(list(by_test[t.id].values()))))
            for t in tests]
