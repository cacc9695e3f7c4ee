"""Several mechanisms at once: forward selection by the extended Bayesian information criterion.

Same linear model as :mod:`.ranking` (everything in noise units, whitened by the noise
covariance C = L Lᵀ): a set A of mechanisms explains the discrepancy d through the stacked
signature S_A = [S_m1 | S_m2 | ...] (n × k_A),

    δθ_A = argmin |W (d − S_A δθ)|²,   χ²_A = |W (d − S_A δθ_A)|²,   W = L⁻¹.

With Gaussian noise of known σ, −2 ln L_A = χ²_A + const, and the criterion is

    EBIC_A = χ²_A + k_A ln n + 2 ln C(M, |A|)          (Chen & Chen 2008, γ = 1)

(n features, M candidates, |A| mechanisms in the set).  A mechanism is added while EBIC falls:
adding one to a set of j costs ln n per parameter plus 2 ln((M − j)/(j + 1)).  Why this
criterion: BIC's ln n (Schwarz 1978) approximates the log Bayes factor with a unit-information
prior (Kass & Raftery 1995) and is consistent, where AIC's penalty of 2 keeps adding the
correlated candidates (friction, rolling resistance and density all raise the peak); the
extension adds the prior odds of choosing one set among C(M, |A|), without which the best of M
noise columns passes plain BIC often (measured with tests/test_selection.py's draws, M = 6
correlated candidates, n = 60, 300 pure-noise vectors: plain BIC adds one in 21 %, the extended
criterion in 3.3 %).

At every step all remaining candidates are tried and reported (:attr:`SelectionResult.tried`).
Candidates whose criterion after adding them lies within ``separable`` (default 2, "not worth
more than a bare mention" on Kass & Raftery's scale) of the best one's are *not separable* by
these features: the step reports them as a group, and the caller must not name one of them
alone as the cause.

**A switch that turns its parent's physics on** (``switched``, as in :mod:`.ranking`: cohesion's
DMT contact is the Hertz contact plus adhesion, its signature taken over the Hertz probe) enters
a set without its parent as what adding it does to the model, the parent's switch-on plus its
own parameters:

    χ²_A = |W (d − S_p u_p − S_A δθ)|²    (p the parent, u_p its switch-on step, p ∉ A),

with k_A counting the free columns only (the switch-on has no free coefficient).  In a set that
holds the parent as well, the parent's column is free and there is no offset.  So a residual
that does not take the parent's switch-on does not take the switch either, and one that is
mostly the parent's switch-on is credited to the switch only where its own columns add to it.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from lammps_triax.discrepancy.ranking import as_matrix, minus_switch_on
from lammps_triax.model.validation import SpecError


@dataclass(frozen=True)
class Combination:
    """One set of mechanisms fitted jointly."""

    mechanisms: tuple[str, ...]
    k: int                         # parameters (columns of the stacked signature)
    chi2: float                    # residual χ²
    bic: float                     # extended BIC: χ² + k ln n + 2 ln C(M, |set|)
    delta_theta: dict[str, np.ndarray]
    delta_theta_se: dict[str, np.ndarray]


@dataclass(frozen=True)
class SelectionStep:
    """One forward step: the candidates tried and the one added (None: none was worth it)."""

    tried: tuple[Combination, ...]
    added: str | None
    delta_bic: float               # BIC change of the best candidate (added if < 0)
    not_separable: tuple[str, ...]  # candidates within ``separable`` of the best (best included)


@dataclass(frozen=True)
class SelectionResult:
    selected: tuple[str, ...]
    final: Combination
    steps: tuple[SelectionStep, ...]
    n_features: int
    chi2_total: float
    features: list[str] = field(default_factory=list)
    start: Combination | None = None   # the start set alone, as fitted before the first step

    @property
    def tried(self) -> list[Combination]:
        return [c for s in self.steps for c in s.tried]

    @property
    def ambiguous(self) -> bool:
        """Whether some added mechanism had a candidate it could not be told from."""
        return any(s.added is not None and len(s.not_separable) > 1 for s in self.steps)

    def table(self) -> pd.DataFrame:
        """Every combination tried: mechanisms, k, χ², BIC, and whether it was selected."""
        rows = [{"mechanisms": " + ".join(c.mechanisms), "k": c.k, "chi2": c.chi2, "bic": c.bic,
                 "selected": c.mechanisms == self.final.mechanisms} for c in self.tried]
        return pd.DataFrame(rows)

    def describe(self) -> str:
        parts = []
        for i, s in enumerate(self.steps, 1):
            if s.added is None:
                parts.append(f"step {i}: nothing added (best ΔBIC {s.delta_bic:+.1f})")
            else:
                alt = [m for m in s.not_separable if m != s.added]
                parts.append(f"step {i}: + {s.added} (ΔBIC {s.delta_bic:+.1f})"
                             + (f", not separable from {', '.join(alt)}" if alt else ""))
        return "; ".join(parts)


def _fit(combo: tuple[str, ...], dw: np.ndarray, sw: Mapping[str, np.ndarray], n: int,
         switched: Mapping[str, tuple[str, float]] | None = None) -> Combination:
    prior = 2.0 * math.log(math.comb(len(sw), len(combo)))
    for m in combo:        # a switch without its parent in the set: the parent's switch-on, fixed
        parent = (switched or {}).get(m)
        if parent is not None and parent[0] not in combo:
            dw = minus_switch_on(dw, sw[parent[0]], parent[1])
    if not combo:
        chi2 = float(dw @ dw)
        return Combination((), 0, chi2, chi2 + prior, {}, {})
    a = np.hstack([sw[m] for m in combo])
    theta, *_ = np.linalg.lstsq(a, dw, rcond=None)
    r = dw - a @ theta
    k = int(np.linalg.matrix_rank(a))
    se = np.sqrt(np.clip(np.diag(np.linalg.pinv(a.T @ a)), 0.0, None))
    out_t, out_se, j = {}, {}, 0
    for m in combo:
        w = sw[m].shape[1]
        out_t[m], out_se[m] = theta[j:j + w], se[j:j + w]
        j += w
    chi2 = float(r @ r)
    return Combination(tuple(combo), k, chi2, chi2 + k * math.log(n) + prior, out_t, out_se)


def forward_select(d, signatures: Mapping[str, object], cov: np.ndarray | None = None,
                   start: Sequence[str] = (), max_mechanisms: int = 3, separable: float = 2.0,
                   feature_names: Sequence[str] | None = None,
                   switched: Mapping[str, tuple[str, float]] | None = None) -> SelectionResult:
    """Add mechanisms one at a time while the extended BIC falls (module docstring).

    ``d`` and the signatures are in noise units as for :func:`.ranking.rank_mechanisms`;
    ``start`` is the set already chosen (e.g. the ranking's winner), kept whatever its BIC.
    Features where d or any signature is not finite are dropped for all candidates alike.
    ``switched``: candidate -> (parent, the parent's switch-on step), as for the ranking; a
    pair whose parent has no signature here is fitted plainly.
    """
    if not signatures:
        raise SpecError("no candidate mechanisms")
    unknown = [m for m in start if m not in signatures]
    if unknown:
        raise SpecError(f"start mechanisms {unknown} have no signature (known: {', '.join(signatures)})")
    names = list(d.index) if isinstance(d, pd.Series) else (list(feature_names) if feature_names else None)
    dv = np.asarray(d, dtype=float)
    mats = {m: as_matrix(s, names, len(dv)) for m, s in signatures.items()}
    ok = np.isfinite(dv) & np.all([np.all(np.isfinite(a), axis=1) for a in mats.values()], axis=0)
    n = int(ok.sum())
    if n == 0:
        raise SpecError("no feature with a finite discrepancy and signature")
    chol = None if cov is None else np.linalg.cholesky(np.asarray(cov, dtype=float)[np.ix_(ok, ok)])

    def whiten(a):
        return a if chol is None else np.linalg.solve(chol, a)

    dw = whiten(dv[ok])
    sw = {m: whiten(a[ok]) for m, a in mats.items()}
    switched = {m: v for m, v in (switched or {}).items() if m in sw and v[0] in sw and v[0] != m}
    chosen = tuple(start)
    current = first = _fit(chosen, dw, sw, n, switched)
    steps = []
    while len(chosen) < max_mechanisms:
        left = [m for m in signatures if m not in chosen]
        if not left:
            break
        tried = tuple(sorted((_fit(chosen + (m,), dw, sw, n, switched) for m in left), key=lambda c: c.bic))
        best = tried[0]
        dbic = best.bic - current.bic
        close = tuple(c.mechanisms[-1] for c in tried if c.bic - best.bic < separable)
        if dbic >= 0:
            steps.append(SelectionStep(tried, None, dbic, close))
            break
        steps.append(SelectionStep(tried, best.mechanisms[-1], dbic, close))
        chosen, current = best.mechanisms, best
    labels = names or [str(i) for i in range(len(dv))]
    return SelectionResult(chosen, current, tuple(steps), n, float(dw @ dw),
                           features=[labels[i] for i in np.flatnonzero(ok)], start=first)
