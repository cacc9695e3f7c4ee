"""What a diagnosis costs: the simulations it asks for, by purpose, before it runs
(``lammps-triax diagnose --plan``), and what it ran (``diagnosis.json`` ``simulations``).

Simulations by purpose, as :mod:`.study` and :mod:`.joint` request them:

    matching     |p′0| × |μ grid| × |matching seeds| compressions, plus the two limit
                 frictions × matching seeds at limit_p where that is not a test pressure;
                 as many again for every re-matching under an extended model (Options.rematch)
    baseline     tests × seeds
    signatures   (candidates + the density nuisance) × tests × signature seeds
    calibration  per mechanism set: evaluations × calibration tests × calibration seeds, with
                 evaluations = the GP budget (default 10 per fitted parameter), or scipy's
                 maxiter (bounded, one parameter) or maxiter × parameters (Nelder–Mead); a
                 first set the curves do not confirm is calibrated once more, as the ranking's
                 runner-up (:func:`.joint.first_set`), not held out
    held-out     per kept set: held-out tests × seeds

A partial diagnosis (``Options.stop_after``) asks for no calibration and no held-out runs, and,
stopped after the baseline, for no signatures.

The first three are fixed by the options.  How many sets the data select is not: the plan
gives the range from none (no significant discrepancy) to ``max_mechanisms`` sets built from
the candidates with the most fitted parameters, and the runner-up's calibration in the first
set's place (the candidate with the most fitted parameters after the first set's).

Cost of one simulation (particle-steps, n × steps): the shear stage's exact length
ε_end / (ε̇ Δt) (:func:`lammps_triax.lammps.plan.strain_stage_steps`, Δt of its spec), plus the servo
stages', which no spec fixes: the compression's steps from a fit to measured runs,
steps = a n^b (:data:`COMPRESS_STEPS`), and the re-equilibration's (:data:`EQUILIBRATE_STEPS`).
Time: particle-steps × the measured wall time per particle-step of one run with two in parallel
on the 2-core dev machine (:data:`US_PER_PARTICLE_STEP`); both from
``analysis/results/sample_size`` (1000-sphere runs, 500-2000 for the fit).  A signature run takes
the steps of its probe's spec; calibration and held-out runs those of the baseline (their
parameters are not known before the data pick them).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional, Sequence

from lammps_triax.discrepancy.mechanisms import get
from lammps_triax.lammps.plan import spec_time_step, strain_stage_steps
from lammps_triax.model.specs import RunSpec

_dt = lru_cache(maxsize=64)(spec_time_step)   # the study asks for the Δt of a few specs many times

#: the purpose groups, in the order a study runs them
GROUPS = ("matching", "baseline", "signatures", "calibration", "held-out")
#: compression steps ≈ a n^b (fit to the sample-size study's 27 compressions, 500-2000 spheres:
#: b = -0.02, so none; they depend on the preparation friction instead, 28 k loose to 68 k dense)
COMPRESS_STEPS = (41000.0, 0.0)
#: steps of the re-equilibration (a servo stage, typically a few chunks)
EQUILIBRATE_STEPS = 1000
#: µs of wall time per particle-step, one run per core, two runs in parallel (2-core dev machine;
#: the sample-size study: 0.50 / 0.57 / 0.50 at 500 / 1000 / 2000 spheres, mean of 27 runs 0.52)
US_PER_PARTICLE_STEP = 0.52
#: where the three constants above come from
SOURCE = "analysis/results/sample_size/summary.md"


def group_of(purpose: str) -> str:
    """The purpose group of a run table purpose: base, sig-*, cal<i> / joint<j>-cal<i>, after / joint<j>-after."""
    if purpose == "base":
        return "baseline"
    if purpose.startswith("sig-"):
        return "signatures"
    if purpose == "after" or purpose.endswith("-after"):
        return "held-out"
    if purpose.startswith("cal") or "-cal" in purpose:
        return "calibration"
    return "other"


def evaluations(options, k: int) -> int:
    """Evaluations of a calibration of k fitted parameters (:func:`.joint.calibrate`)."""
    if options.calibration == "gp":
        return int(options.calibration_budget or 10 * k)
    return int(options.maxiter if k == 1 else options.maxiter * k)


def run_steps(spec: RunSpec, compression_reused: bool = False) -> int:
    """Estimated steps of one run of ``spec`` (module docstring): servo stages from the fits,
    strain-controlled ones exact; ``compression_reused``: stage 1 starts from a complete run's
    restart (:func:`shares_first_stage`), so it costs nothing."""
    steps = 0
    for st in spec.stages:
        if st.kind == "compress" and compression_reused:
            continue
        if st.kind == "compress":
            a, b = COMPRESS_STEPS
            steps += int(round(a * spec.sample.n ** b))
        elif st.kind == "equilibrate":
            steps += EQUILIBRATE_STEPS
        else:
            steps += strain_stage_steps(st, _dt(spec))
    return steps


@dataclass
class Budget:
    """Simulations and particle-steps by purpose group; calibration and held-out as [least, most]."""

    counts: dict = field(default_factory=dict)            # group -> [least, most]
    particle_steps: dict = field(default_factory=dict)    # group -> [least, most]
    sets: list = field(default_factory=list)               # the largest path: mechanisms and fitted parameters per set
    jobs: int = 2
    cautions: list = field(default_factory=list)          # what the design cannot fit (design.calibration_cautions)

    def total(self, i: int) -> float:
        return sum(v[i] for v in self.particle_steps.values())

    def hours(self, i: int, us: Optional[float] = None) -> float:
        """Wall hours with ``jobs`` runs in parallel (one core each) at ``us`` µs per particle-step
        (default :data:`US_PER_PARTICLE_STEP`)."""
        us = US_PER_PARTICLE_STEP if us is None else us
        return self.total(i) * us * 1e-6 / self.jobs / 3600.0

    def record(self) -> dict:
        return {"counts": {g: list(self.counts[g]) for g in GROUPS},
                "particle_steps": {g: [float(x) for x in self.particle_steps[g]] for g in GROUPS},
                "simulations": [sum(v[0] for v in self.counts.values()), sum(v[1] for v in self.counts.values())],
                "hours": [self.hours(0), self.hours(1)], "jobs": self.jobs, "largest_path": self.sets,
                "cautions": list(self.cautions),
                "cost_model": {"us_per_particle_step": US_PER_PARTICLE_STEP, "compress_steps_a_b": list(COMPRESS_STEPS),
                               "equilibrate_steps": EQUILIBRATE_STEPS, "source": SOURCE}}

    def table(self) -> str:
        lines = ["| purpose | simulations | particle-steps (10⁹) |", "|---|---|---|"]
        for g in GROUPS:
            c, p = self.counts[g], self.particle_steps[g]
            rng = (lambda v, f: f(v[0]) if v[0] == v[1] else f"{f(v[0])} – {f(v[1])}")
            lines.append(f"| {g} | {rng(c, str)} | {rng(p, lambda x: f'{x / 1e9:.1f}')} |")
        r = self.record()
        lines.append(f"| **total** | {r['simulations'][0]} – {r['simulations'][1]} | "
                     f"{self.total(0) / 1e9:.1f} – {self.total(1) / 1e9:.1f} |")
        lines.append("")
        lines.append(f"Estimated wall time with {self.jobs} runs in parallel: {self.hours(0):.1f} – {self.hours(1):.1f} h "
                     f"at {US_PER_PARTICLE_STEP:g} µs per particle-step (the 2-core dev machine, {SOURCE}).")
        lines += [f"Caution: {c}." for c in self.cautions]
        return "\n".join(lines)


def _most_fitted_first(candidates) -> list[str]:
    return sorted(candidates, key=lambda m: -len(get(m).fitted))


def largest_path(candidates, max_mechanisms: int) -> list[tuple[tuple[str, ...], int]]:
    """The sets of the most expensive path: the candidates with the most fitted parameters added
    one by one, each set with its number of fitted parameters."""
    sets, names = [], ()
    for m in _most_fitted_first(candidates)[:max_mechanisms]:
        names = names + (m,)
        sets.append((names, sum(len(get(n).fitted) for n in names)))
    return sets


def largest_alternative(candidates) -> list[tuple[tuple[str, ...], int]]:
    """The most expensive runner-up calibration in the first set's place (:func:`.joint.first_set`):
    the candidate with the most fitted parameters after the first set's; none for one candidate."""
    return [((m,), len(get(m).fitted)) for m in _most_fitted_first(candidates)[1:2]]


def shares_first_stage(study, spec: RunSpec) -> bool:
    """Whether the runs of ``spec`` end stage 1 as the baseline's of the same test and seed
    (:func:`lammps_triax.runs.reuse.first_stage_key`; e.g. a change of the shearing friction
    only): the sweep then starts them from the baseline run's stage-1 restart."""
    import dataclasses
    import math
    import warnings
    from lammps_triax.lammps.plan import build_plan
    from lammps_triax.runs.reuse import first_stage_key
    t = study.tests[0]
    if not math.isfinite(t.mu_prep):      # before the matching: any preparation friction compares the models
        t = dataclasses.replace(t, mu_prep=0.1, mu_by_seed={})
    seed = study.options.seeds[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return first_stage_key(build_plan(study.spec_for_test(spec, t, seed, "x"))) == \
            first_stage_key(build_plan(study.spec_for_test(study.base, t, seed, "x")))


def n_matching(options, tests) -> int:
    """Compressions of the density lookups (:func:`.matching.density_lookups`)."""
    p0s = sorted({t.p0_kPa for t in tests})
    n = len(p0s) * len(options.mu_grid) * len(options.matching_seeds)
    if options.limit_p_kPa is not None and options.limit_p_kPa not in p0s:
        n += 2 * len(options.matching_seeds)
    return n


def group_counts(options, tests, fitted: Sequence[int], kept: int, rematch_lookups: int) -> dict:
    """Simulations by purpose group (the module docstring's formulas) of a study of ``tests``
    under ``options`` whose path calibrates sets of ``fitted`` parameters each (kept or
    rejected), keeps ``kept`` of them (their held-out runs) and makes ``rematch_lookups``
    re-matching lookups."""
    o = options
    n_cal = sum(t.role == "calibration" for t in tests)
    n_held = sum(t.role == "held-out" for t in tests)
    n_match = n_matching(o, tests)
    return {"matching": n_match * (1 + rematch_lookups), "baseline": len(tests) * len(o.seeds),
            "signatures": 0 if o.stop_after == "baseline" else (len(o.mechanisms) + 1) * len(tests) * len(o.signature_seeds),
            "calibration": sum(evaluations(o, k) for k in fitted) * n_cal * len(o.calibration_seeds),
            "held-out": kept * n_held * len(o.seeds)}


def study_budget(study, jobs: Optional[int] = None) -> Budget:
    """The budget of ``study`` (a :class:`~.study.Study` before it runs: tests planned, options
    resolved): counts from :func:`group_counts` for no set (least) and for the largest path with
    two re-matching lookups per set (most), particle-steps from :func:`run_steps`."""
    o = study.options
    tests, base = study.tests, study.base
    n = base.sample.n
    cal = [t for t in tests if t.role == "calibration"]
    held = [t for t in tests if t.role == "held-out"]

    def ps(spec: RunSpec, ts, seeds, purpose: str, reused: bool = False) -> float:
        return float(sum(n * run_steps(study.spec_for_test(spec, t, s, purpose), reused) for t in ts for s in seeds))

    # a partial diagnosis (Options.stop_after) calibrates nothing: no set on its path
    sets = [] if o.stop_after is not None else largest_path(o.mechanisms, o.max_mechanisms)
    alts = [] if o.stop_after is not None else largest_alternative(o.mechanisms)   # calibrated, not held out
    # re-matching (Options.rematch): at most two lookups per set, at its calibration's start and its fitted values
    least = group_counts(o, tests, [], 0, 0)
    most = group_counts(o, tests, [k for _, k in sets + alts], len(sets),
                        2 * len(sets + alts) if o.rematch else 0)
    b = Budget(jobs=jobs or o.jobs, cautions=list(study.cautions))
    b.counts = {g: [least[g], most[g]] for g in GROUPS}
    a, e = COMPRESS_STEPS
    per_prep = n * (a * n ** e + EQUILIBRATE_STEPS)
    b.particle_steps["matching"] = [least["matching"] * per_prep, most["matching"] * per_prep]
    b.particle_steps["baseline"] = [ps(base, tests, o.seeds, "base")] * 2
    sig = 0.0
    shares = {}
    for m in o.mechanisms:
        spec, _ = get(m).probe(base, study.ctx)
        shares[m] = shares_first_stage(study, spec)
        sig += ps(spec, tests, o.signature_seeds, f"sig-{m}", shares[m])
    sig += ps(base, tests, o.signature_seeds, "sig-density")
    b.particle_steps["signatures"] = [sig, sig] if most["signatures"] else [0.0, 0.0]
    b.sets = [{"mechanisms": list(s), "fitted_parameters": k, "evaluations": evaluations(o, k),
               "compression_reused": all(shares[m] for m in s)} for s, k in sets]
    cal_ps = held_ps = 0.0
    for s_ in b.sets:
        r = s_["compression_reused"]
        cal_ps += s_["evaluations"] * ps(base, cal, o.calibration_seeds, "cal0", r)
        held_ps += ps(base, held, o.seeds, "after", r)
    for s, k in alts:
        cal_ps += evaluations(o, k) * ps(base, cal, o.calibration_seeds, "alt-cal0", all(shares[m] for m in s))
    b.particle_steps["calibration"] = [0.0, cal_ps]
    b.particle_steps["held-out"] = [0.0, held_ps]
    return b


def path_counts(study) -> dict:
    """The simulations the path that ``study`` took asks for (:func:`group_counts`: every set
    calibrated, kept or rejected; held-out runs for the kept ones): what ``study.simulations``
    must show, computed from the options and the path alone."""
    sets = [e["calibration"] for e in study.path] + [r["calibration"] for r in study.rejected]
    return group_counts(study.options, study.tests, [len(c["parameters"]) for c in sets], len(study.path),
                        study.rematch_lookups)


class Counts:
    """Simulations a study ran, by purpose group and outcome (run / reused / failed), and their
    simulation seconds (:func:`run_seconds`: reused runs count the time they took when they ran,
    so a study continued over several sessions adds up to what it cost)."""

    def __init__(self) -> None:
        self._c: dict[str, Counter] = {g: Counter() for g in GROUPS}
        self._s: dict[str, float] = {g: 0.0 for g in GROUPS}

    def add(self, group: str, status: str, seconds: float = 0.0) -> None:
        self._c.setdefault(group, Counter())[status] += 1
        self._s[group] = self._s.get(group, 0.0) + float(seconds)

    def record(self) -> dict:
        """{group: {requested, run, reused, failed, run_s}} and the totals."""
        out = {}
        for g, c in self._c.items():
            req = sum(c.values())
            out[g] = {"requested": req, "run": c.get("complete", 0), "reused": c.get("reused", 0),
                      "failed": req - c.get("complete", 0) - c.get("reused", 0), "run_s": self._s.get(g, 0.0)}
        out["total"] = {k: sum(v[k] for v in out.values()) for k in ("requested", "run", "reused", "failed", "run_s")}
        return out


def run_seconds(folder) -> float:
    """Simulation seconds of one run folder: the wall time of the stages it ran itself (run.json
    ``stages[].wall_s``; a stage 1 taken from another run's restart, ``first_stage_from.used``, is
    that run's, not this one's).  One core each, as the runs ran; the part of an interrupted
    attempt that a resume ran again is not counted.  0 where there is no record."""
    from lammps_triax.model.record import RunRecordError, read_record
    try:
        rec = read_record(folder)
    except (OSError, RunRecordError):
        return 0.0
    if rec is None:
        return 0.0
    stages = rec.get("stages") or []
    if (rec.get("first_stage_from") or {}).get("used") and stages:
        stages = stages[1:]
    return float(sum(st.get("wall_s") or 0.0 for st in stages))


def status_of(result) -> str:
    """complete, reused or failed, of one simulator result."""
    s = getattr(result, "status", None)
    if not getattr(result, "ok", s in ("complete", "reused")):
        return "failed"
    return s if s in ("complete", "reused") else "complete"

