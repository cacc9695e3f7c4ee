"""The inputs of a diagnosis, checked before its first compression (``lammps-triax diagnose``).

:func:`validate_options` turns every input a diagnosis cannot use into one :class:`SpecError`
naming it (the CLI prints it as one line, exit 2): the measured data (folder, test ids, the
columns and e0 / ID0 the matching needs), the calibration subset, seeds, mechanisms, strain,
rate, the μ_prep grid of the density lookup, the baseline program and the output folder.  It
returns the measured tests, so that they are read once.  The target tests are checked here too
(:func:`check_target_tests`), but called by ``Study.__init__``, once.  Nothing here runs LAMMPS.
"""
from __future__ import annotations

import difflib
from pathlib import Path
from typing import Sequence

import numpy as np

from lammps_triax.discrepancy.measured import load_measured, target_rd
from lammps_triax.model.validation import SpecError


def _unknown(what: str, bad: Sequence[str], known: Sequence[str]) -> SpecError:
    close = difflib.get_close_matches(bad[0], list(known), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    shown = ", ".join(list(known)[:8]) + (", ..." if len(known) > 8 else "")
    return SpecError(f"{what} {', '.join(map(repr, bad))} unknown{hint}; known: {shown}")


def _positive(key: str, value, allow_none: bool = True) -> None:
    if value is None and allow_none:
        return
    if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
        raise SpecError(f"{key} {value!r}: give a positive number")


def check_seeds(options) -> None:
    seeds = list(options.seeds)
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise SpecError(f"--seeds {' '.join(map(str, seeds))}: give at least two different seeds "
                        "(their scatter is the noise level of every discrepancy)")
    for key, sub in (("--signature-seeds", options.signature_seeds), ("--calibration-seeds", options.calibration_seeds),
                     ("--matching-seeds", options.matching_seeds)):
        if sub is not None and (not sub or len(set(sub)) != len(sub)):
            raise SpecError(f"{key} {' '.join(map(str, sub))}: give distinct seeds (or leave it out)")


def check_mechanisms(names) -> None:
    from lammps_triax.discrepancy.mechanisms import MECHANISMS, get
    if names is None:
        return
    if not names:
        raise SpecError("--mechanisms: give at least one candidate (or leave it out for every runnable one)")
    bad = [m for m in names if m not in MECHANISMS]
    if bad:
        raise _unknown("mechanism", bad, list(MECHANISMS))
    for m in names:
        if not get(m).runnable:
            raise SpecError(f"mechanism {m!r} cannot be run: {get(m).note}")


def check_mu_grid(grid) -> None:
    g = [float(x) for x in grid]
    if len(g) < 2 or any(b <= a for a, b in zip(g, g[1:])) or g[0] < 0 or g[-1] > 1:
        raise SpecError(f"--mu-grid {' '.join(f'{x:g}' for x in g)}: give at least two increasing preparation "
                        "frictions in [0, 1] (the first and last are the limit void ratios the lookup brackets)")


def check_tests(tests, options) -> None:
    """The selected measured tests: triaxial compression, the density the matching needs, and the
    calibration subset among them with at least one test left out for the held-out gain."""
    if not tests:
        raise SpecError("no measured test to diagnose (the folder holds no triaxial compression test)")
    for t in tests:
        if t.kind not in ("drained", "undrained"):
            raise SpecError(f"{t.id}: only triaxial drained/undrained tests can be diagnosed, not {t.kind}")
        if not np.nanmax(t.curve["eps_a"].to_numpy(float)) > 0:
            raise SpecError(f"{t.id}: only triaxial compression is supported (no positive axial strain)")
        if options.matching == "relative_density" and not np.isfinite(target_rd(t)):
            raise SpecError(f"{t.id}: no relative density (neither ID0 nor e0 in tests.csv); give it, or use "
                            "--matching void_ratio")
        if options.matching == "void_ratio" and not np.isfinite(t.e0):
            raise SpecError(f"{t.id}: no e0 in tests.csv (an undrained curve holds no void ratio); give it, or use "
                            "--matching relative_density")
    ids = [t.id for t in tests]
    if options.calibrate is not None:
        if not options.calibrate:
            raise SpecError("--calibrate: give at least one test id (or leave it out for the default)")
        bad = [c for c in options.calibrate if c not in ids]
        if bad:
            raise _unknown("calibration test", bad, ids)
        if set(options.calibrate) >= set(ids):
            raise SpecError("--calibrate names every test: leave at least one out for the held-out gain")
    # --target-tests: checked once, by Study.__init__, which every diagnosis (CLI, run_study, a
    # Study made directly) passes right after this and before any run


def check_target_tests(tests, target_tests) -> None:
    """``--target-tests``: drained tests among those diagnosed (the friction-angle targets)."""
    if target_tests is None:
        return
    if not target_tests:
        raise SpecError("--target-tests: give at least one drained test id (or leave it out for the calibration tests)")
    kind = {t.id: t.kind for t in tests}
    bad = [i for i in target_tests if i not in kind]
    if bad:
        raise _unknown("target test", bad, list(kind))
    undrained = [i for i in target_tests if kind[i] != "drained"]
    if undrained:
        raise SpecError(f"--target-tests {' '.join(undrained)}: undrained; the friction-angle targets are drained "
                        "tests' (an undrained test's target is its p′_min)")


def load_tests(measured, ids):
    """The measured tests of a folder (tidy tests.csv or .dat files), with one-line errors."""
    from lammps_triax.lab.kfsdb import LabDatabase, LabDataError, LabDataMissing
    path = Path(measured)
    if not path.exists():
        raise SpecError(f"measured data folder not found: {path}")
    if not path.is_dir():
        raise SpecError(f"{path} is a file; give the folder of the measured data (tests.csv or .dat files)")
    if ids is not None:
        if not ids:
            raise SpecError("--tests: give at least one test id (or leave it out for every triaxial compression test)")
        if (path / "tests.csv").is_file():
            try:
                t = LabDatabase(path).tests()
            except (LabDataMissing, ValueError, OSError) as exc:
                raise SpecError(f"{path / 'tests.csv'}: cannot be read ({exc})") from None
            if "test_id" not in t.columns:
                raise SpecError(f"{path / 'tests.csv'}: no test_id column")
            bad = [i for i in ids if i not in set(t["test_id"])]
            if bad:
                raise _unknown("test id", bad, list(t["test_id"]))
    try:
        return load_measured(path, ids)
    except (LabDataError, LabDataMissing) as exc:
        raise SpecError(str(exc)) from None


def validate_options(measured, baseline, out, options) -> list:
    """Every input of a diagnosis (module docstring); returns the measured tests (LabTest objects)."""
    from lammps_triax.model.program import load_program
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SpecError(f"--out {out} is a file; give a folder for diagnosis.json, report.md and the runs")
    if options.runs_dir is not None and Path(options.runs_dir).is_file():
        raise SpecError(f"--runs-dir {options.runs_dir} is a file; give a folder")
    check_seeds(options)
    check_mechanisms(options.mechanisms)
    check_mu_grid(options.mu_grid)
    if not (0 < options.max_strain <= 0.5):
        raise SpecError(f"--max-strain {options.max_strain:g}: give an axial strain in (0, 0.5] (a fraction, not %)")
    _positive("--rate", options.rate)
    _positive("--p-ref", options.p_ref)
    _positive("--limit-p", options.limit_p_kPa)
    _positive("--mu-resolution", options.mu_resolution, allow_none=False)
    _positive("--measured-scatter", options.measured_scatter, allow_none=False)
    if not (isinstance(options.lab_noise_kPa, (int, float)) and np.isfinite(options.lab_noise_kPa)
            and options.lab_noise_kPa >= 0):
        raise SpecError(f"--lab-noise-kPa {options.lab_noise_kPa!r}: give a stress resolution >= 0 in kPa")
    if options.calibration not in ("bounded", "gp"):
        raise SpecError(f"--calibration {options.calibration!r}: use 'bounded' or 'gp'")
    if not (isinstance(options.max_mechanisms, int) and options.max_mechanisms >= 1):
        raise SpecError(f"--max-mechanisms {options.max_mechanisms!r}: give at least 1")
    if options.calibration_budget is not None and not (isinstance(options.calibration_budget, int)
                                                       and options.calibration_budget >= 2):
        raise SpecError(f"--calibration-budget {options.calibration_budget!r}: give at least 2 evaluations")
    if not (isinstance(options.liquefied_fraction, (int, float)) and 0 <= options.liquefied_fraction < 1):
        raise SpecError(f"--liquefied-fraction {options.liquefied_fraction!r}: give a fraction of p′0 in [0, 1)")
    for key, v in (("--jobs", options.jobs), ("--maxiter", options.maxiter)):
        if v < 1:
            raise SpecError(f"{key} {v}: give at least 1")
    if isinstance(baseline, (str, Path)):
        load_program(baseline)
    tests = load_tests(measured, options.tests) if isinstance(measured, (str, Path)) else list(measured)
    check_tests(tests, options)
    return tests
