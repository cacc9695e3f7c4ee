"""The held-out gain of a diagnosis: how much of the held-out curve error the calibrated model
removes, each test weighted by how well its own gain is known, with a bootstrap interval over
the seeds.  The one place for the formula: :func:`held_out_gain` (:meth:`.study.Study.held_out`
feeds it the runs; diagnosis.json's ``gain`` is its :meth:`HeldOutGain.summary`).

**Estimate.**  Per held-out test t: b_t and a_t the curve errors of the seed-mean curve before
(baseline) and after (calibrated model), :func:`~.curves.model_error`; se_b,t and se_a,t their
jackknife standard errors over the seeds; g_t = 1 − a_t/b_t the test's own gain.  The held-out
gain is the inverse-variance weighted mean of the per-test gains,

    G = Σ_t v_t g_t / Σ_t v_t  =  1 − Σ_t w_t a_t / Σ_t w_t b_t,      w_t = v_t / b_t,

    v_t = 1 / max(σ_t², σ_floor²),      σ_t² = (se_a,t² + se_b,t²) / b_t²,

σ_t the delta-method standard error of g_t taken at no gain (a_t = b_t), so that a test's weight
does not depend on its own gain estimate (a test that by chance gains more gets no more say), and
σ_floor = :data:`SD_FLOOR` = 0.05.  The weights reported per test are v_t / Σ v.

*Why weight.*  The plain ratio 1 − Σ a_t / Σ b_t (``unweighted``, the former definition) is
Σ_t b_t g_t / Σ_t b_t: every test counts by its error before, so the tests the baseline fits
worst count most — and those are the ones whose error scatters most between seeds.  On a measured
dataset a loose undrained test that liquefies in some seeds and not in others (error 0.3 to 0.7
between seeds) turned gains of +45 % and +46 % on the two informative held-out tests into −55 %
overall.  Weighting by 1/var(g_t) makes a test count by how well its own gain is known.

*Why the floor.*  With 3–4 seeds a jackknife variance has 2–3 degrees of freedom: it comes out
below a tenth of the true one in one test in ten (2 degrees) to one in twenty-five (3), and a
test with a tiny se would take all the weight.  The seed scatter is also not a test's whole
uncertainty (matched density, specimen size).  σ_floor = 0.05 says that no test's gain is known
better than ±5 %: among tests at least that precise, G is their plain mean.

*Fixed, not random effects; disagreement reported.*  The interval is over the seeds, for these
held-out tests.  A random-effects mean (DerSimonian–Laird: a between-test variance τ² added to
every σ_t²) would estimate τ² from the very disagreement the weights are there to discount, and
from two or three informative tests a τ² is barely estimated at all; in tests/test_gain.py's
version of the issue's case it gives τ = 0.20 and moves weight from the two informative tests to
the scattering one (G +30 % instead of +44 %).  It answers another question, the gain on a
typical further test.  Instead the disagreement is reported beside the mean (``heterogeneity``: Cochran's Q = Σ v_t (g_t − G)², its χ² p-value, I²), and report.md names the
held-out tests that got worse: a positive G with a small p says that the mechanism helps the
well-determined tests, not every test.

*Tests left out, missing se.*  A test without a finite, positive b_t or a finite a_t (no completed
runs on a side) has weight 0 and is listed in ``excluded``.  A test whose σ_t is not finite (a
single completed seed on a side) counts as the least certain test: σ_t = the largest finite σ
among the others.

**Interval.**  A bootstrap over the seeds, B = :data:`N_BOOTSTRAP` replicates from a generator
seeded with :data:`BOOTSTRAP_SEED` (the same runs give the same interval).  In a replicate, each
test's seeds are drawn with replacement — one draw for both sides where the same seeds were run
before and after (paired: a seed is a packing, shared by the baseline and the calibrated runs),
independent draws otherwise — and b*_t, a*_t are the curve errors of the resampled seed means
(each seed's curve counted as often as drawn; only C(2n − 1, n) distinct draws exist per test, 35
for 4 seeds, each computed once), g*_t = 1 − a*_t/b*_t.  The weights stay those of the estimate
(the interval is G's at these weights; the noise of the weights is second order), and

    G*_r = G + Σ_t v_t k_t (g*_t − g_t) / Σ_t v_t,      k_t = √(n_t / (n_t − 1)),

k_t the small-sample factor: the bootstrap variance of a mean of n seeds is (n − 1)/n times the
unbiased one (3/4 for 4 seeds); n_t is the smaller seed count of the two sides (k_t = 1 for a
single seed, which then adds no scatter).  The floor holds here too: a test whose deviations
k_t (g*_t − g_t) scatter by less than σ_floor has them scaled up to σ_floor (deviations that are
all 0, e.g. a kept baseline, stay 0).  ``se`` is the standard deviation of the G*_r, ``lower95``
/ ``upper95`` their 2.5 and 97.5 percentiles.

*Coverage* (tests/test_gain.py: 6 tests of 4 seeds with known per-test gains, one of them
bimodal, the truth at the estimate's weights): without k_t and the floor in the interval the
95 % interval covered the truth in 78 % of 300 draws, with k_t alone 83 %, with both 96 % (3 seeds:
69 %, 77 %, 91 %; the test's own 150 draws of 4 seeds: 96 %).  Its weak point is the one the floor addresses: a test whose 3–4 seeds happen
to agree has a small bootstrap scatter *and* a large weight.

Cost: no new simulation, 2 × 35 curve errors per test of 4 seeds (about 1 ms each).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.curves import curve_error, mean_curve

#: no test's gain is known better than this (standard error of g_t = 1 − a_t/b_t, a fraction)
SD_FLOOR = 0.05
#: bootstrap replicates and the seed of their generator
N_BOOTSTRAP = 2000
BOOTSTRAP_SEED = 18
#: the definition, one line (diagnosis.json's gain.weighting)
WEIGHTING = ("inverse-variance weighted mean of the per-test gains g = 1 - a/b, var(g) = (se_a^2 + se_b^2)/b^2 "
             f"floored at {SD_FLOOR:g}^2; = 1 - sum(w a)/sum(w b), w = 1/(var(g) b) "
             "(lammps_triax/discrepancy/gain.py)")


class SeedMeanError:
    """One side (before or after) of one held-out test: the curve error of a seed mean as a
    function of how often each seed is counted (``counts``, one non-negative integer per seed,
    not all 0); every distinct count vector is computed once."""

    def __init__(self, seeds: Sequence[int], error_of_counts: Callable[[tuple[int, ...]], float]):
        self.seeds = tuple(seeds)
        self._f = error_of_counts
        self._cache: dict[tuple[int, ...], float] = {}

    @classmethod
    def from_curves(cls, seeds: Sequence[int], curves: Sequence[pd.DataFrame], lab: pd.DataFrame,
                    kind: str) -> "SeedMeanError":
        """The study's: :func:`~.curves.curve_error` of :func:`~.curves.mean_curve` of the seeds'
        curves, each repeated as often as counted (counts 1, 1, …: :func:`~.curves.model_error`)."""
        curves = list(curves)

        def f(counts):
            return curve_error(mean_curve([c for c, k in zip(curves, counts) for _ in range(k)]), lab, kind)[0]
        return cls(seeds, f)

    @classmethod
    def from_seed_errors(cls, seeds: Sequence[int], errors: Sequence[float]) -> "SeedMeanError":
        """Where only each seed's own error is at hand (synthetic checks, an older diagnosis.json's
        ``errors_*_seeds``): the error of a seed mean taken as the count-weighted mean of the seeds'
        errors (an upper bound of the seed-mean curve's error, by the triangle inequality)."""
        e = np.asarray(errors, float)
        return cls(seeds, lambda counts: float(np.dot(counts, e) / np.sum(counts)))

    @property
    def n(self) -> int:
        return len(self.seeds)

    def __call__(self, counts) -> float:
        key = tuple(int(k) for k in counts)
        if key not in self._cache:
            self._cache[key] = float(self._f(key))
        return self._cache[key]

    def error(self) -> float:
        """The error of the seed mean (every seed once)."""
        return self((1,) * self.n) if self.n else float("nan")

    def jackknife_se(self) -> float:
        """se = √((n − 1)/n Σ_i (E_(i) − Ē)²), E_(i) the error of the mean without seed i (as
        :func:`~.curves.model_error`); NaN below two seeds."""
        n = self.n
        if n < 2:
            return float("nan")
        jk = np.array([self(tuple(0 if j == i else 1 for j in range(n))) for i in range(n)])
        return float(math.sqrt((n - 1) / n * np.sum((jk - jk.mean()) ** 2)))

    def errors_of(self, counts: np.ndarray) -> np.ndarray:
        """The error of every row of ``counts`` (B × n), each distinct row computed once."""
        uniq, inv = np.unique(counts, axis=0, return_inverse=True)
        vals = np.array([self(tuple(u)) for u in uniq])
        return vals[np.asarray(inv).reshape(-1)]


@dataclass(frozen=True)
class HeldOutTest:
    """One held-out test: its seed-mean error before and after calibration."""

    id: str
    before: SeedMeanError
    after: SeedMeanError

    @property
    def paired(self) -> bool:
        """The same seeds were run before and after: one bootstrap draw for both sides."""
        return self.before.seeds == self.after.seeds and self.before.n > 0


@dataclass
class HeldOutGain:
    """What :func:`held_out_gain` finds: the weighted gain, its bootstrap interval, the unweighted
    ratio, and per test its errors, gain, σ (before the floor) and weight."""

    mean: float
    se: float
    lower95: float
    upper95: float
    unweighted: float
    unweighted_se: float
    n_bootstrap: int
    bootstrap_seed: int
    sd_floor: float
    per_test: dict[str, dict] = field(default_factory=dict)
    heterogeneity: dict = field(default_factory=dict)
    excluded: list[str] = field(default_factory=list)
    replicates: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)

    def summary(self) -> dict:
        """diagnosis.json's ``gain``."""
        return {"mean": self.mean, "se": self.se, "lower95": self.lower95, "upper95": self.upper95,
                "weighting": WEIGHTING if self.sd_floor == SD_FLOOR else WEIGHTING.replace(
                    f"{SD_FLOOR:g}^2", f"{self.sd_floor:g}^2"),
                "unweighted": self.unweighted, "unweighted_se": self.unweighted_se,
                "n_bootstrap": self.n_bootstrap, "bootstrap_seed": self.bootstrap_seed, "sd_floor": self.sd_floor,
                "heterogeneity": dict(self.heterogeneity), "excluded": list(self.excluded)}


def gain_sd(before, after, se_before, se_after) -> np.ndarray:
    """σ_t = √(se_a,t² + se_b,t²) / b_t: the delta-method se of g_t = 1 − a_t/b_t at a_t = b_t."""
    b = np.asarray(before, float)
    return np.sqrt(np.asarray(se_after, float) ** 2 + np.asarray(se_before, float) ** 2) / b


def inverse_variances(before, after, se_before, se_after, sd_floor: float = SD_FLOOR) -> np.ndarray:
    """v_t = 1 / max(σ_t², σ_floor²) (module docstring), a non-finite σ_t replaced by the largest
    finite one; 0 for a test without finite errors (or b_t ≤ 0)."""
    b, a = np.asarray(before, float), np.asarray(after, float)
    ok = np.isfinite(b) & np.isfinite(a) & (b > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        sd = np.where(ok, gain_sd(np.where(ok, b, 1.0), a, se_before, se_after), np.nan)
    finite = ok & np.isfinite(sd)
    worst = float(np.max(sd[finite])) if finite.any() else sd_floor
    sd = np.where(ok & ~finite, worst, sd)
    return np.where(ok, 1.0 / np.maximum(np.nan_to_num(sd, nan=np.inf), sd_floor) ** 2, 0.0)


def gain_weights(before, after, se_before, se_after, sd_floor: float = SD_FLOOR) -> np.ndarray:
    """The weights v_t / Σ v of :func:`inverse_variances` (summing to 1; all 0 without a usable test)."""
    v = inverse_variances(before, after, se_before, se_after, sd_floor)
    return v / v.sum() if v.sum() > 0 else v


def heterogeneity(gains, inv_var, mean: float) -> dict:
    """Do the per-test gains agree within their σ?  Cochran's Q = Σ v_t (g_t − G)² (the floored
    v_t), its p-value against χ² with (tests − 1) degrees of freedom, and I² = max(0, (Q − df)/Q),
    the share of the gains' spread beyond what their σ explain."""
    from scipy import stats
    g, v = np.asarray(gains, float), np.asarray(inv_var, float)
    use = v > 0
    df = int(use.sum()) - 1
    if df < 1:
        return {"Q": float("nan"), "df": max(df, 0), "p": float("nan"), "I2": float("nan")}
    q = float(np.sum(v[use] * (g[use] - mean) ** 2))
    return {"Q": q, "df": df, "p": float(stats.chi2.sf(q, df)), "I2": max(0.0, (q - df) / q) if q > 0 else 0.0}


def weighted_gain(before, after, weights) -> float:
    """Σ v_t g_t / Σ v_t with g_t = 1 − a_t/b_t (tests of weight 0 left out); equals
    1 − Σ w a / Σ w b for w = v / b, and the unweighted 1 − Σ a / Σ b for v ∝ b."""
    b, a, v = (np.asarray(x, float) for x in (before, after, weights))
    use = v > 0
    if not use.any():
        return float("nan")
    return float(np.sum(v[use] * (1.0 - a[use] / b[use])) / np.sum(v[use]))


def unweighted_gain(before, after) -> float:
    """1 − mean(a)/mean(b) over the tests with finite errors: the former definition."""
    b, a = np.asarray(before, float), np.asarray(after, float)
    ok = np.isfinite(b) & np.isfinite(a)
    return float(1.0 - np.mean(a[ok]) / np.mean(b[ok])) if ok.any() else float("nan")


def _counts(rng: np.random.Generator, n: int, n_boot: int) -> np.ndarray:
    """B draws of n seeds with replacement, as counts per seed (B × n)."""
    idx = rng.integers(0, n, size=(n_boot, n))
    return (idx[:, :, None] == np.arange(n)).sum(axis=1)


def bootstrap_gains(tests: Sequence[HeldOutTest], n_boot: int = N_BOOTSTRAP,
                    seed: int = BOOTSTRAP_SEED) -> np.ndarray:
    """g*_t of every replicate (B × tests; module docstring), each test from its own generator
    stream (seed, test index): paired draws where the same seeds ran before and after."""
    out = np.full((n_boot, len(tests)), np.nan)
    for i, t in enumerate(tests):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i,)))
        if t.before.n == 0 or t.after.n == 0:
            continue
        cb = _counts(rng, t.before.n, n_boot)
        ca = cb if t.paired else _counts(rng, t.after.n, n_boot)
        out[:, i] = 1.0 - t.after.errors_of(ca) / t.before.errors_of(cb)
    return out


def held_out_gain(tests: Sequence[HeldOutTest], n_boot: int = N_BOOTSTRAP, seed: int = BOOTSTRAP_SEED,
                  sd_floor: float = SD_FLOOR) -> HeldOutGain:
    """The weighted held-out gain of ``tests`` with its bootstrap se and 95 % interval, the
    unweighted ratio beside it (module docstring)."""
    tests = list(tests)
    b = np.array([t.before.error() for t in tests])
    a = np.array([t.after.error() for t in tests])
    sb = np.array([t.before.jackknife_se() for t in tests])
    sa = np.array([t.after.jackknife_se() for t in tests])
    with np.errstate(divide="ignore", invalid="ignore"):
        iv = inverse_variances(b, a, sb, sa, sd_floor)
        v = iv / iv.sum() if iv.sum() > 0 else iv
        g = 1.0 - a / b
        sd = gain_sd(b, a, sb, sa)
    G = weighted_gain(b, a, v)
    use = v > 0
    n_t = np.array([min(t.before.n, t.after.n) for t in tests])
    k = np.where(n_t >= 2, np.sqrt(n_t / np.maximum(n_t - 1, 1)), 1.0)
    reps = np.full(n_boot, np.nan)
    if use.any():
        gs = bootstrap_gains(tests, n_boot, seed)
        dev = np.where(use, k * (gs - g), 0.0)
        sd_boot = np.std(dev, axis=0, ddof=1) if n_boot > 1 else np.zeros(len(tests))
        dev *= np.where(sd_boot > 0, np.maximum(1.0, sd_floor / np.where(sd_boot > 0, sd_boot, 1.0)), 1.0)
        reps = G + dev @ np.where(use, v, 0.0) / v[use].sum()
    fin = reps[np.isfinite(reps)]
    se, lo, hi = ((float(np.std(fin, ddof=1)), float(np.percentile(fin, 2.5)), float(np.percentile(fin, 97.5)))
                  if len(fin) > 1 else (float("nan"),) * 3)
    ok = np.isfinite(a) & np.isfinite(b)
    mb, ma = (float(np.mean(x[ok])) if ok.any() else float("nan") for x in (b, a))
    sbm = math.sqrt(np.nansum(sb[ok] ** 2)) / max(int(ok.sum()), 1)
    sam = math.sqrt(np.nansum(sa[ok] ** 2)) / max(int(ok.sum()), 1)
    u_se = (ma / mb) * math.hypot(sam / ma if ma else 0.0, sbm / mb) if ok.any() else float("nan")
    per = {t.id: {"error_before": b[i], "error_before_se": sb[i], "error_after": a[i], "error_after_se": sa[i],
                  "gain": g[i], "gain_sd": sd[i], "weight": float(v[i]), "paired": t.paired,
                  "seeds_before": list(t.before.seeds), "seeds_after": list(t.after.seeds)}
           for i, t in enumerate(tests)}
    return HeldOutGain(mean=G, se=se, lower95=lo, upper95=hi, unweighted=unweighted_gain(b, a), unweighted_se=u_se,
                       n_bootstrap=n_boot, bootstrap_seed=seed, sd_floor=sd_floor, per_test=per,
                       heterogeneity=heterogeneity(g, iv, G),
                       excluded=[t.id for t, u in zip(tests, use) if not u], replicates=reps)
