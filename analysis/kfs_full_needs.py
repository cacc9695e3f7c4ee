"""What the missed targets of the committed full KFS study would need (lammps_triax/discrepancy/needs.py).

The study (analysis/results/kfs_full) missed n of E01 in the three density groups and p′_min of
TMU2 and TMU5.  Its report gives the numbers; the physics a missed target needs is computed by
``needs.target_needs`` from the study's signature runs (each candidate's probe against the
baseline, seed 1), which a rerun of the study writes into report.md itself.  This script computes
the same thing for the committed study without its 760 runs: it takes the study's matched
preparation frictions, options, fitted model and targets from its diagnosis.json and runs only
the probes the missed targets need:

* the baseline, every seed (the targets' seed scatter), and every candidate's probe at the
  signature seeds, of the tests the missed targets name;
* the drained tests only to ``--probe-strain`` (default 1 %): their targets use E01, the secant
  modulus at 0.1 %, which the first rows of a run fix; the undrained tests to their own end.

``needs.json`` checks that the short baseline runs are the study's as far as E01 goes: each test's
seed-mean E01 against the committed diagnosis's ``discrepancies`` (the 25 % runs).

    python3 analysis/kfs_full_needs.py --out analysis/results/kfs_full/needs --runs-dir runs/kfs_full_needs --jobs 2

writes ``needs.json`` and ``needs.md``.  ``--add-mechanisms NAME ...`` adds candidates the study did
not have (their probes are run; the study's own runs are reused from ``--runs-dir``):

    python3 analysis/kfs_full_needs.py --out analysis/results/kfs_full/needs_packing --runs-dir runs/kfs_full_needs \
        --jobs 2 --add-mechanisms packing_stiffness_exponent
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lammps_triax.discrepancy.design import baseline_spec  # noqa: E402
from lammps_triax.discrepancy.measured import load_measured  # noqa: E402
from lammps_triax.discrepancy.needs import exponent_value, feature_value, target_needs  # noqa: E402
from lammps_triax.discrepancy.options import Options  # noqa: E402
from lammps_triax.discrepancy.study import Study  # noqa: E402
from lammps_triax.discrepancy.targets import _exponent, _mean_se, _values, needs_lines  # noqa: E402
from lammps_triax.io import atomic_write_text  # noqa: E402
from lammps_triax.model.specs import Material  # noqa: E402
from lammps_triax.workflows.executor import using  # noqa: E402


def _fmt(v, digits=3):     # a table cell: "–" for a missing number
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{digits}g}"


def candidates_table(x: dict) -> str:
    lines = ["| candidate | effect of its probe | noise | Δu (fit coord.) | model → needed | closes |",
             "|---|---|---|---|---|---|"]
    for c in x["needs"]["candidates"]:
        lines.append(f"| {c['mechanism']} | {_fmt(c.get('effect'))} | {_fmt(c.get('effect_noise'))} | "
                     f"{_fmt(c.get('delta_u'))} | {c['reason']} | {'yes' if c['closes'] else 'no'} |")
    return "\n".join(lines)


def study_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of :func:`setup_study` (the committed study, where to write and run)."""
    ap.add_argument("--diagnosis", default="analysis/results/kfs_full/diagnosis.json")
    ap.add_argument("--measured", default="../shared/kfsdb")
    ap.add_argument("--baseline", default="programs/diagnose/kfs_full.toml")
    ap.add_argument("--out", required=True)
    ap.add_argument("--runs-dir", required=True)
    ap.add_argument("--jobs", type=int, default=2)
    return ap


def setup_study(diagnosis: str, measured: str, baseline: str, out, runs_dir: str, jobs: int,
                add_mechanisms=()) -> tuple[dict, object, Study]:
    """The committed study's diagnosis, its baseline spec, and a :class:`Study` with its options,
    tests and matched densities (its density lookups are not repeated), its candidates plus
    ``add_mechanisms``."""
    d = json.loads(Path(diagnosis).read_text())
    o = d["options"]
    options = Options(seeds=tuple(o["seeds"]), signature_seeds=tuple(o["signature_seeds"]), max_strain=o["max_strain"],
                      inertial_number=o["inertial_number"],
                      mechanisms=list(o["mechanisms"]) + [m for m in add_mechanisms if m not in o["mechanisms"]],
                      calibrate=list(o["calibrate"]), target_tests=o["target_tests"],
                      liquefied_fraction=o["liquefied_fraction"], jobs=jobs, runs_dir=runs_dir, figures=False)
    base, _ = baseline_spec(baseline)
    study = Study(load_measured(measured, ids=o["tests"]), base, out, options)
    assert abs(study.ctx.p_ref / 1e3 - d["reference_pressure_kPa"]) < 1e-6, "not the study's reference pressure"
    matched = {t["id"]: t for t in d["tests"]}
    for t in study.tests:                       # the study's matched densities: its lookups are not repeated
        t.mu_prep = matched[t.id]["mu_prep"]
        t.mu_by_seed = {int(k): v for k, v in matched[t.id]["mu_by_seed"].items()}
    return d, base, study


def main(argv=None) -> int:
    ap = study_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--probe-strain", type=float, default=0.01)
    ap.add_argument("--add-mechanisms", nargs="*", default=[],
                    help="candidates beyond the study's own (their probes are run too)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    d, base, study = setup_study(a.diagnosis, a.measured, a.baseline, a.out, a.runs_dir, a.jobs, a.add_mechanisms)
    options = study.options
    missed = [x for x in d["targets"] if not x["met"] and x["feature"] != "gain"]
    ids = sorted({i for x in missed for i in x["tests"]}, key=d["options"]["tests"].index)
    tests = {t.id: t for t in study.tests}
    probe = [dataclasses.replace(tests[i], eps_end=min(tests[i].eps_end, a.probe_strain))
             if tests[i].kind == "drained" else tests[i] for i in ids]
    probes, study.sig_steps = study.probe_requests(probe)      # the study's own signature probes
    requests = study.requests(base, "base", probe, options.seeds) + probes
    print(f"kfs_full_needs: {len(missed)} missed targets on {len(ids)} tests, {len(requests)} runs", flush=True)
    with using(a.jobs, None, say=print):
        study.simulate(requests)
    model = dataclasses.replace(base, material=Material(**d["calibration"]["spec_material"]))
    out = []
    for x in missed:
        x = dict(x)
        if x["feature"] == "n(E01_MPa)":
            value, p0 = exponent_value(study, [tests[i] for i in x["tests"]], _exponent), float("nan")
        else:
            value, p0 = feature_value(study, x["tests"][0], x["feature"]), tests[x["tests"][0]].p0_kPa
        x["needs"] = target_needs(study, x, value, p0, model)
        out.append(x)
    # the short baseline runs against the study's: seed-mean E01 of every drained test
    study_E01 = {r["test"]: r["simulated"] for r in d["discrepancies"] if r["feature"] == "E01_MPa"}
    check = {}
    for t in probe:
        if t.kind == "drained" and t.id in study_E01:
            E = _mean_se(_values(study, "base", t, options.seeds, "E01_MPa"))[0]
            check[t.id] = {"E01_probe": E, "E01_study": study_E01[t.id], "rel_diff": E / study_E01[t.id] - 1}
    res = {"source": a.diagnosis, "probe_strain": a.probe_strain, "targets": out, "failures": study.failures,
           "simulations": study.simulations.record(),
           "E01_check": check, "max_abs_rel_diff_E01": max((abs(v["rel_diff"]) for v in check.values()), default=None),
           "time_s": time.perf_counter() - t0}
    outdir = Path(a.out)
    outdir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(outdir / "needs.json", json.dumps(res, indent=1))
    L = ["# What the missed targets of the full KFS study would need", "",
         f"From `{a.diagnosis}` and {len(requests)} probe runs (`analysis/kfs_full_needs.py`): each candidate's "
         f"probe against the baseline at the signature seeds {list(options.signature_seeds)}, linear in the "
         f"candidate's fit coordinate (`lammps_triax/discrepancy/needs.py`); drained tests sheared to "
         f"{100 * a.probe_strain:g} % (their targets use E01), undrained to their own end.", "",
         f"Baseline E01 (seed mean) of the short runs against the study's 25 % runs, on the {len(check)} "
         f"tests whose E01 the study's diagnosis.json lists under `discrepancies`: largest relative "
         f"difference {_fmt(res['max_abs_rel_diff_E01'], 2)}.", ""] + needs_lines(out)
    for x in out:
        L += ["", f"## {x['name']}", "",
              f"lab {_fmt(x['lab'])}, model {_fmt(x['after'])}, gap {x['needs']['gap']:+.3g} (tolerance ± "
              f"{x['tolerance']:g}); the baseline's seed scatter of it {_fmt(x['needs']['scatter'], 2)}.", "",
              candidates_table(x)]
    if study.failures:
        L += ["", "## Failed runs", ""] + [f"- {f}" for f in study.failures]
    atomic_write_text(outdir / "needs.md", "\n".join(L) + "\n")
    print("\n".join(needs_lines(out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
