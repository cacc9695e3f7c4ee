"""Sample preparation: the DEM's limit void ratios, compression curves and density targets.

Limit void ratios (the study, §3.2.4): the run's own cloud (same grading, boundary, size and
seed) compressed isotropically to p_lim = 100 kPa with μ_prep = 0 gives the densest state,
e_min, with μ_prep = 0.51 (27°) the loosest, e_max (the three numbers: lammps_triax.model.constants).
Compression curves (§3.2.5): the same two samples compressed further, 100 → 150 → 200 → 300 →
400 kPa, one compress stage per pressure with the preparation friction kept (:func:`limits`,
``lammps-triax limits``).

Relative density against these limits (§3.2.6, invariants.relative_density):

    RD = (e_max − e0)/(e_max − e_min),   e0 the void ratio after the first (compress) stage at p′0

Target density (:func:`calibrate`): e0 at p′0 grows with μ_prep, so a target RD (or e0) is met
by a bracketing secant (Illinois) search for μ_prep in [0, μ_max] on e0(μ_prep) − e_target
(secant steps in a coordinate in which e0 is nearly linear, :data:`MU_SCALE`),
each evaluation the run's own first stage on the same cloud and seed, until |RD − RD_target|
≤ tol_rd (0.02).  The run then repeats that compression exactly (serial runs are
deterministic), so it reaches the RD found here.  A target outside [e0(μ_max), e0(0)] fails
with the reachable range in the message.

Cache: every compression is stored in ``prep-<key>.json`` in the cache folder, the key a hash
of what decides the result (material, grading, sample without its density settings, numerics,
the compress stage's settings, the output intervals), so limits and calibration points are
computed once per key; the compression runs themselves stay in ``runs/<key>/`` beside it.
Several processes may share the cache (``lammps-triax run --jobs``): the store is changed under
a file lock, and a compression another process is running is waited for, not repeated.
The output intervals belong to the key because they change the trajectory a little (the
history row's unbalanced force goes through pair->single()), and a small sample's e0 is
sensitive to that: 200 spheres gave e_min 0.536 with rows every 500 steps and 0.522 every 1000.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from lammps_triax.model.constants import LIMIT_P_KPA, MU_DENSE, MU_LOOSE
from lammps_triax.model.invariants import relative_density, void_ratio_at_rd
from lammps_triax.io import atomic_write_json, read_json
from lammps_triax.model.specs import Compress, RunSpec
from lammps_triax.model.validation import SpecError, to_dict
from lammps_triax.runs.lock import FileLock

#: bump when the way a compression is run changes (invalidates every cache entry)
METHOD_VERSION = 1
ENV_CACHE = "LAMMPS_TRIAX_PREPARATION"
ROW_KEYS = ("p", "e", "e_inner", "Z", "Z_inner", "Zm", "sxx", "syy", "szz", "ub")


class PreparationError(SpecError):
    """A density target that cannot be met (outside the reachable range, or no convergence)."""


@dataclass(frozen=True)
class LimitSettings:
    """How the limit void ratios and compression curves are defined (the study's choices)."""

    p: float = LIMIT_P_KPA * 1e3         # Pa: pressure of e_min and e_max (100 kPa)
    mu_dense: float = MU_DENSE           # μ_prep of the densest state (e_min), 0
    mu_loose: float = MU_LOOSE           # μ_prep of the loosest state (e_max), 0.51 = tan 27°
    curve: tuple = (LIMIT_P_KPA * 1e3, 150e3, 200e3, 300e3, 400e3)   # Pa: compression curve pressures


@dataclass
class Limits:
    boundary: str
    n: int
    p: float
    e_min: float
    e_max: float
    mu_dense: float
    mu_loose: float
    curves: dict = field(default_factory=dict)   # μ → list of stage-end rows (p in Pa, e, ...)

    def rd(self, e: float) -> float:
        return float(relative_density(e, self.e_min, self.e_max))


@dataclass
class Calibration:
    """The result of :func:`calibrate`: μ_prep and what it gives at p′0."""

    mu_prep: float
    e0: float
    rd: float
    e_target: float
    rd_target: Optional[float]
    p0: float
    limits: Limits
    points: list        # (μ, e0) evaluated, in order

    def note(self) -> str:
        what = f"target RD {self.rd_target:g}" if self.rd_target is not None else f"target e0 {self.e_target:g}"
        return (f"{what} at {self.p0 / 1e3:g} kPa -> mu_prep {self.mu_prep:.4g}: e0 {self.e0:.4f}, RD {self.rd:.3f} "
                f"(DEM limits at {self.limits.p / 1e3:g} kPa: e_min {self.limits.e_min:.4f}, e_max {self.limits.e_max:.4f})")


# -- the cache ---------------------------------------------------------------------------

def default_cache_dir() -> Path:
    env = os.environ.get(ENV_CACHE)
    return Path(env) if env else Path.home() / ".cache" / "lammps_triax" / "preparation"


def cache_key(spec: RunSpec) -> tuple[str, dict]:
    """Hash of what decides a compression's result (not the name, density settings, p0 or output)."""
    st = spec.stages[0]
    if not isinstance(st, Compress) or st.kind != "compress":
        raise SpecError("preparation: the first stage must be 'compress'")
    sample = to_dict(spec.sample)
    for k in ("mu_prep", "target_e0", "target_rd", "p0"):
        sample.pop(k)
    compress = to_dict(st)
    compress.pop("p")
    # the output intervals change the trajectory slightly (the history row evaluates the
    # unbalanced force through 'compute pair/local force', i.e. pair->single()), and a small
    # sample's e0 follows the trajectory: they are part of the key
    output = {k: getattr(spec.output, k) for k in ("history_every", "dump_every")}
    key = {"method": METHOD_VERSION, "material": to_dict(spec.material), "grading": to_dict(spec.grading),
           "sample": sample, "numerics": to_dict(spec.numerics), "compress": compress, "output": output}
    text = json.dumps(key, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16], key


class Store:
    """The compressions of one cache key: series of compress stages, each (μ, pressures, rows).

    Several processes may share a store (``lammps-triax run --jobs``): every change is made under
    an exclusive lock on ``prep-<key>.lock`` by re-reading the file, applying the change and writing
    it back, so no process overwrites what another added; :meth:`find` re-reads the file first.
    """

    def __init__(self, spec: RunSpec, cache_dir=None):
        self.dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.key, self.key_dict = cache_key(spec)
        self.path = self.dir / f"prep-{self.key}.json"
        self.data = self._read()

    def _read(self) -> dict:
        return read_json(self.path) if self.path.exists() else {"key": self.key_dict, "series": [], "calibrations": []}

    def _update(self, change: Callable[[dict], None]) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        with FileLock(self.dir / f"prep-{self.key}.lock").held_for_block():
            self.data = self._read()
            change(self.data)
            atomic_write_json(self.path, self.data)

    def find(self, mu: float, pressures) -> Optional[list]:
        """Rows of a stored series with this μ that starts with these pressures (a prefix is enough)."""
        self.data = self._read()
        pressures = [float(p) for p in pressures]
        for s in self.data["series"]:
            if s["mu"] == mu and [float(p) for p in s["pressures"][:len(pressures)]] == pressures:
                return s["rows"][:len(pressures)]
        return None

    def add(self, mu: float, pressures, rows: list) -> None:
        entry = {"mu": mu, "pressures": [float(p) for p in pressures], "rows": rows}
        self._update(lambda d: d["series"].append(entry))

    def add_calibration(self, entry: dict) -> None:
        self._update(lambda d: d["calibrations"].append(entry))

    def run_dir(self, mu: float, pressures) -> Path:
        tag = "_".join(f"{p / 1e3:g}" for p in pressures)
        return self.dir / "runs" / self.key / f"mu{mu:.6g}_p{tag}kPa"


# -- compressions ----------------------------------------------------------------------------

def compress_pressure(spec: RunSpec) -> float:
    """p′0 (Pa) that the run's first (compress) stage compresses to: its own ``p``, else sample.p0."""
    return float(spec.stages[0].p or spec.sample.p0)


def compression_spec(spec: RunSpec, mu: float, pressures) -> RunSpec:
    """The run's cloud compressed with friction μ through ``pressures`` (Pa), one compress stage each."""
    st = spec.stages[0]
    sample = dataclasses.replace(spec.sample, mu_prep=float(mu), target_rd=None, target_e0=None,
                                 p0=float(pressures[0]))
    stages = tuple(dataclasses.replace(st, p=float(p)) for p in pressures)
    # the run's own output settings, restarts included: a run whose first stage this is can
    # start after it (first_stage_folder)
    name = f"prep_mu{mu:.6g}"
    return spec.replace(name=name, sample=sample, stages=stages, compare_with=None,
                        notes="lammps_triax.workflows.preparation compression")


def compress_series(spec: RunSpec, mu: float, pressures, store: Store, say: Callable = lambda s: None) -> list:
    """Stage-end rows (p in Pa, e, e_inner, Z, ...) of the cloud compressed with μ through ``pressures``."""
    rows = store.find(mu, pressures)
    if rows is not None:
        return rows
    from lammps_triax.runs.runner import run_spec
    cs = compression_spec(spec, mu, pressures)
    folder = store.run_dir(mu, pressures)
    folder.parent.mkdir(parents=True, exist_ok=True)
    # one process compresses, another that needs the same series waits and then reads it
    with FileLock(folder.parent / f"{folder.name}.lock").held_for_block():
        rows = store.find(mu, pressures)
        if rows is not None:
            return rows
        say(f"  compressing {spec.sample.n} spheres ({spec.sample.boundary}) with mu_prep = {mu:.4g} to "
            + ", ".join(f"{p / 1e3:g}" for p in pressures) + " kPa")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rec = run_spec(cs, folder, force=True, progress=False)
        rows = [{k: float(s[k]) for k in ROW_KEYS} | {"steps": int(s["steps"])} for s in rec["stages"]]
        store.add(mu, pressures, rows)
    return rows


def compress_cached(spec: RunSpec, mu: float, pressures, cache_dir=None, say: Callable = lambda s: None) -> list:
    """:func:`compress_series` into the cache folder ``cache_dir`` (an executor job: it takes the
    folder, not a :class:`Store`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compress_series(spec, mu, pressures, Store(spec, cache_dir), say)


def e0_at(spec: RunSpec, mu: float, p: float, store: Store, say: Callable = lambda s: None) -> float:
    """Void ratio after compressing the run's cloud with μ_prep = μ to p (the run's first stage)."""
    return compress_series(spec, mu, [p], store, say)[0]["e"]


def limits(spec: RunSpec, settings: LimitSettings = LimitSettings(), cache_dir=None, curves: bool = False,
           say: Callable = lambda s: None) -> Limits:
    """e_min (μ_dense) and e_max (μ_loose) at settings.p for the run's cloud; with ``curves`` also
    the compression curves through settings.curve (which must start at settings.p)."""
    store = Store(spec, cache_dir)
    pressures = list(settings.curve) if curves else [settings.p]
    if float(pressures[0]) != float(settings.p):
        raise SpecError(f"limits: the compression curve must start at the limit pressure {settings.p:g} Pa")
    out = {}
    for mu in (settings.mu_dense, settings.mu_loose):
        out[mu] = compress_series(spec, mu, pressures, store, say)
    e_min, e_max = out[settings.mu_dense][0]["e"], out[settings.mu_loose][0]["e"]
    return Limits(spec.sample.boundary, spec.sample.n, settings.p, e_min, e_max, settings.mu_dense,
                  settings.mu_loose, out if curves else {})


# -- target density ------------------------------------------------------------------------------

#: μ scale of the search coordinate t(μ) = (1 − exp(−μ/μc)) / (1 − exp(−μ_max/μc)): e0 rises
#: steeply at small μ_prep and flattens towards μ_max, and is nearly linear in t (the study's
#: periodic μ_prep table, RD 0.94/0.85/0.68/0.62/0.55/0.47/0.32 at μ 0/0.035/0.08/0.105/0.15/0.2/0.3,
#: lies within 0.05 of a straight line in t), so the secant steps in t, not in μ
MU_SCALE = 0.3


def _mu_point(mu: float) -> float:
    """μ_prep as the search evaluates and caches it (4 decimals)."""
    return round(float(mu), 4)


def _t(mu: float, mu_max: float) -> float:
    return (1 - math.exp(-mu / MU_SCALE)) / (1 - math.exp(-mu_max / MU_SCALE))


def _mu_of_t(t: float, mu_max: float) -> float:
    t = min(max(t, 0.0), 1.0)
    return -MU_SCALE * math.log(1 - t * (1 - math.exp(-mu_max / MU_SCALE)))


def calibrate(spec: RunSpec, target_rd: Optional[float] = None, target_e0: Optional[float] = None,
              mu_max: float = MU_LOOSE, tol_rd: float = 0.02, max_iter: int = 12, cache_dir=None,
              settings: LimitSettings = LimitSettings(), say: Callable = lambda s: None,
              check_only: bool = False) -> Optional[Calibration]:
    """μ_prep in [0, mu_max] whose compression to p′0 gives the target RD (or e0) within ±tol_rd.

    ``check_only``: stop after the reachability check (limits and the two ends of the μ range,
    :func:`shared_compressions`) and return None; raises PreparationError like the search."""
    if (target_rd is None) == (target_e0 is None):
        raise SpecError("calibrate: give target_rd or target_e0")
    store = Store(spec, cache_dir)
    lim = limits(spec, settings, cache_dir, say=say)
    if not lim.e_min < lim.e_max:
        raise PreparationError(f"the DEM limits are not ordered: e_min {lim.e_min:.4f} (mu {lim.mu_dense}) ≥ "
                               f"e_max {lim.e_max:.4f} (mu {lim.mu_loose}); no relative density can be defined")
    span = lim.e_max - lim.e_min
    p0 = compress_pressure(spec)
    e_t = float(target_e0) if target_e0 is not None else float(void_ratio_at_rd(target_rd, lim.e_min, lim.e_max))
    tol_e = tol_rd * span
    f = {}

    def ev(mu: float) -> float:
        mu = _mu_point(mu)
        if mu not in f:
            f[mu] = e0_at(spec, mu, p0, store, say) - e_t
        return mu

    lo, hi = ev(0.0), ev(mu_max)
    e_lo, e_hi = f[lo] + e_t, f[hi] + e_t
    what = f"target RD {target_rd:g} (e0 {e_t:.4f})" if target_rd is not None else \
        f"target e0 {e_t:.4f} (RD {lim.rd(e_t):.3f})"
    if not (min(e_lo, e_hi) - tol_e <= e_t <= max(e_lo, e_hi) + tol_e):
        raise PreparationError(
            f"{what} at {p0 / 1e3:g} kPa is outside what mu_prep in [0, {mu_max:g}] reaches for this sample: "
            f"e0 from {e_lo:.4f} (mu_prep 0, RD {lim.rd(e_lo):.3f}) to {e_hi:.4f} (mu_prep {mu_max:g}, RD "
            f"{lim.rd(e_hi):.3f}); DEM limits at {lim.p / 1e3:g} kPa: e_min {lim.e_min:.4f}, e_max {lim.e_max:.4f}")
    if check_only:
        return None
    best = min(f, key=lambda m: abs(f[m]))
    a, fa, b, fb = lo, f[lo], hi, f[hi]
    side = 0   # which end the last step replaced (Illinois: halve the other's value if it repeats)
    for _ in range(max_iter):
        if abs(f[best]) <= tol_e or fa * fb > 0:
            break
        ta, tb = _t(a, mu_max), _t(b, mu_max)
        c = ev(_mu_of_t((ta * fb - tb * fa) / (fb - fa), mu_max))
        if c in (a, b):   # the rounded secant point is an end: bisect instead
            c = ev(0.5 * (a + b))
            if c in (a, b):
                break
        fc = f[c]
        if abs(fc) < abs(f[best]):
            best = c
        if fc * fb > 0:
            b, fb = c, fc
            fa = fa / 2 if side == -1 else fa
            side = -1
        else:
            a, fa = c, fc
            fb = fb / 2 if side == 1 else fb
            side = 1
    e0 = f[best] + e_t
    rd = lim.rd(e0)
    if abs(f[best]) > tol_e:
        raise PreparationError(f"{what}: no mu_prep within ±{tol_rd} RD after {len(f)} compressions; closest "
                               f"mu_prep {best:.4g} gives e0 {e0:.4f} (RD {rd:.3f}). Points (mu, e0): "
                               + ", ".join(f"({m:.4g}, {v + e_t:.4f})" for m, v in sorted(f.items())))
    cal = Calibration(best, e0, rd, e_t, target_rd, p0, lim, [(m, v + e_t) for m, v in f.items()])
    store.add_calibration({"target_rd": target_rd, "target_e0": target_e0, "p0": p0, "mu_max": mu_max,
                           "tol_rd": tol_rd, "mu_prep": best, "e0": e0, "rd": rd,
                           "e_min": lim.e_min, "e_max": lim.e_max})
    return cal


def shared_compressions(spec: RunSpec, mu_max: float = MU_LOOSE,
                        settings: LimitSettings = LimitSettings()) -> list[tuple[float, list]]:
    """(μ, pressures) that every density calibration of this run's cloud needs, whatever its
    target: the two limit states at settings.p and the two ends of the μ range at p′0 (the order
    :func:`calibrate` asks for them; they can be computed in parallel beforehand)."""
    p0 = compress_pressure(spec)
    need = [(float(settings.mu_dense), [float(settings.p)]), (float(settings.mu_loose), [float(settings.p)]),
            (0.0, [float(p0)]), (_mu_point(mu_max), [float(p0)])]
    return [x for i, x in enumerate(need) if x not in need[:i]]


def first_stage_folder(spec: RunSpec, cache_dir=None) -> Optional[Path]:
    """The cached compression of this spec's cloud with its μ_prep to p′0 (None if there is none):
    for a run with a density target, the calibration's last compression, which is the run's own
    first stage (``runs.runner.run_spec(first_stage_from=...)`` checks that and starts after it)."""
    st = spec.stages[0] if spec.stages else None
    if spec.sample.mu_prep is None or not isinstance(st, Compress) or st.kind != "compress":
        return None
    folder = Store(spec, cache_dir).run_dir(float(spec.sample.mu_prep), [compress_pressure(spec)])
    return folder if (folder / "run.json").exists() else None


def resolve_targets(spec: RunSpec, cache_dir=None, say: Callable = lambda s: None, **kw) -> RunSpec:
    """The spec with sample.target_rd / target_e0 replaced by the calibrated μ_prep (unchanged without targets).

    The calibration result goes into ``notes`` (and run.json with the spec); keyword arguments
    go to :func:`calibrate` (mu_max, tol_rd, ...).
    """
    s = spec.sample
    if s.target_rd is None and s.target_e0 is None:
        return spec
    if s.mu_prep is not None:
        raise SpecError(f"{spec.name}: sample: give mu_prep or a target density (target_e0/target_rd), not both")
    cal = calibrate(spec, target_rd=s.target_rd, target_e0=s.target_e0, cache_dir=cache_dir, say=say, **kw)
    say(f"{spec.name}: {cal.note()}")
    sample = dataclasses.replace(s, mu_prep=cal.mu_prep, target_rd=None, target_e0=None)
    notes = "; ".join(x for x in (spec.notes, f"preparation: {cal.note()}") if x)
    return spec.replace(sample=sample, notes=notes)


# -- table, figure and command line ------------------------------------------------------------------

TABLE_COLUMNS = ("boundary", "n", "seed", "mu_prep", "limit", "p_kPa", "e", "e_inner", "Z", "Z_inner", "Zm")


def limits_table(results: list) -> "pd.DataFrame":
    """One row per stage end of every compression curve in ``results`` (a list of (spec, Limits))."""
    import pandas as pd
    rows = []
    for spec, lim in results:
        for mu, series in lim.curves.items():
            role = "e_min" if mu == lim.mu_dense else "e_max"
            for i, r in enumerate(series):
                rows.append({"boundary": lim.boundary, "n": lim.n, "seed": spec.sample.seed, "mu_prep": mu,
                             "limit": role if i == 0 else "", "p_kPa": r["p"] / 1e3, "e": r["e"],
                             "e_inner": r["e_inner"], "Z": r["Z"], "Z_inner": r["Z_inner"], "Zm": r["Zm"]})
    return pd.DataFrame(rows, columns=list(TABLE_COLUMNS))


def plot_limits(table, path) -> Path:
    """Compression curves, e against log p′ (kPa), one line per boundary and μ_prep."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from lammps_triax.io import atomic_output
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for (bnd, mu), g in table.groupby(["boundary", "mu_prep"], sort=True):
        ls = "-" if bnd == "walls" else "--"
        ax.plot(g.p_kPa, g.e, ls, marker="o", label=f"{bnd}, μ_prep = {mu:g}" + (" (e_min)" if g.limit.iloc[0] == "e_min" else " (e_max)"))
    ax.set_xscale("log")
    ax.set_xlabel("p′ (kPa)")
    ax.set_ylabel("void ratio e")
    ax.set_title("DEM compression curves and limit void ratios")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def check_limit_settings(settings: LimitSettings) -> None:
    """``limits`` arguments: the limit pressure a stress the servo can hold, the curve an increasing
    series of pressures from it (each point compresses on from the one before)."""
    from lammps_triax.model.specs import P_MAX, P_MIN, UNIT_HINTS
    from lammps_triax.model.validation import check_range
    check_range("--p", settings.p, P_MIN, P_MAX, unit=" Pa",
                hint="the pressure of e_min and e_max, " + UNIT_HINTS["kPa"])
    c = [float(x) for x in settings.curve]
    for x in c:
        check_range("--curve", x, P_MIN, P_MAX, unit=" Pa", hint=UNIT_HINTS["kPa"])
    if c[0] != float(settings.p) or any(b <= a for a, b in zip(c, c[1:])):
        raise SpecError(f"--curve {' '.join(f'{x:g}' for x in c)}: give increasing pressures that start at --p "
                        f"{settings.p:g} Pa (the compression curve continues from the limit states, loading only)")
