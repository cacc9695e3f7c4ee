"""The settings of a diagnosis (``lammps-triax diagnose``), recorded in diagnosis.json.

:class:`Options` is the one place of their defaults: the CLI (:mod:`lammps_triax.cli.diagnose`)
reads them from here (:func:`default`) and never types them again.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal, Optional

from lammps_triax.discrepancy.mechanisms import get, runnable
from lammps_triax.model.constants import LIMIT_P_KPA, MU_DENSE, MU_LOOSE
from lammps_triax.model.validation import SpecError

Matching = Literal["relative_density", "void_ratio"]
Density = Literal["lookup", "per_specimen"]
Calibration = Literal["bounded", "gp"]
StopAfter = Literal["baseline", "ranking"]


@dataclass
class Options:
    """Settings of a diagnosis (all recorded in diagnosis.json)."""

    tests: Optional[list[str]] = None          # test ids (default: every triaxial compression test found)
    calibrate: Optional[list[str]] = None      # calibration subset (default: drained tests at the p′0 nearest 200 kPa)
    target_tests: Optional[list[str]] = None   # drained tests of the friction-angle targets (default: the calibration tests; targets.py)
    seeds: tuple[int, ...] = (1, 2, 3)         # replicate specimens of every simulated test
    signature_seeds: Optional[tuple[int, ...]] = None    # default: the first two seeds
    calibration_seeds: Optional[tuple[int, ...]] = None  # default: the first two seeds
    max_strain: float = 0.25                   # shear no further than this (fraction)
    rate: Optional[float] = None               # shearing strain rate (1/s); default: the program's
    inertial_number: Optional[float] = None    # shear every test at this I at its p′0 instead (rates.VERIFIED_I = 1e-3 is checked)
    matching: Matching = "relative_density"
    mu_grid: tuple[float, ...] = (MU_DENSE, 0.05, 0.1, 0.2, 0.3, MU_LOOSE)
    matching_seeds: Optional[tuple[int, ...]] = None     # seeds of the density lookup (default: all seeds)
    mu_resolution: float = 0.005               # matched μ_prep is rounded to this
    density_step: float = 0.05                 # μ_prep step of the density signature (the matching nuisance)
    limit_p_kPa: Optional[float] = LIMIT_P_KPA  # pressure of the DEM limit void ratios (the study's); None: each p′0
    density: Density = "lookup"                # per_specimen: lammps_triax.workflows.preparation per seed
    rematch: bool = False                      # re-match the densities under an extended model that changes the packings (study.py)
    rematch_rd: float = 0.02                   # ... a mechanism whose probe shifts the prepared RD by more than this
    mechanisms: Optional[list[str]] = None     # candidates (default: every runnable one)
    p_ref: Optional[float] = None              # Pa, Hertz switch-on pressure (default: geometric mean of the p′0)
    alpha: float = 0.05
    maxiter: int = 10                          # optimiser evaluations (Nelder-Mead: per fitted parameter)
    calibration: Calibration = "gp"           # gp: the GP surrogate (gp_calibration.py; it models the noise); bounded: scipy
    calibration_budget: Optional[int] = None   # evaluations of the GP calibration (default 10 per parameter)
    max_mechanisms: int = 3                    # the largest set the re-ranked residuals may build (joint.py)
    jobs: int = 2
    scheduler: Optional[str] = None            # a Dask scheduler or cluster spec (lammps_triax.workflows.executor)
    lab_noise_rel: float = 0.01                # measurement noise of lab features (relative, stresses and moduli)
    lab_noise_abs: float = 1e-4                # ... and absolute, strains
    lab_noise_kPa: float = 1.0                 # ... and the absolute resolution of stresses (kPa; noise.py)
    liquefied_fraction: float = 0.05           # p′ below this fraction of p′0 reads as "≈ 0" (noise.py)
    measured_scatter: float = 1.0              # specimen scatter of the measured data / that of one DEM seed
    figures: bool = True
    stop_after: Optional[StopAfter] = None     # a partial diagnosis: stop after the baseline or the ranking (study.py)
    runs_dir: Optional[str] = None             # folder of the run folders (default OUT/runs); share it to reuse runs

    def resolved(self) -> "Options":
        """A copy with every default that depends on others filled in (seed subsets, candidates)."""
        o = dataclasses.replace(self)
        o.seeds = tuple(self.seeds)
        if len(o.seeds) < 2:
            raise SpecError("at least two seeds are needed: their scatter is the noise level")
        o.signature_seeds = tuple(self.signature_seeds or o.seeds[:2])
        o.calibration_seeds = tuple(self.calibration_seeds or o.seeds[:2])
        o.matching_seeds = tuple(self.matching_seeds or o.seeds)
        if self.inertial_number is not None and not (0 < self.inertial_number <= 1e-2):
            raise SpecError(f"inertial_number = {self.inertial_number:g} must be in (0, 0.01] "
                            "(quasi-static shear; 1e-3 is the checked one, lammps_triax/model/rates.py)")
        if self.inertial_number is not None and self.rate is not None:
            raise SpecError("give rate or inertial_number, not both")
        if self.stop_after not in (None, "baseline", "ranking"):
            raise SpecError(f"stop_after = {self.stop_after!r}: give 'baseline', 'ranking' or nothing (the whole study)")
        o.mechanisms = list(self.mechanisms or runnable())
        for m in o.mechanisms:
            if not get(m).runnable:
                raise SpecError(f"mechanism {m} is not runnable: {get(m).note}")
        return o


def default(name: str):
    """The default of the option ``name`` (what the CLI offers when it is not given)."""
    f = {f.name: f for f in dataclasses.fields(Options)}[name]
    return f.default_factory() if f.default is dataclasses.MISSING else f.default
