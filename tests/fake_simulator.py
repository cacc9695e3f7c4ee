"""A closed-form stand-in for LAMMPS, for testing the diagnosis study's logic in seconds.

:func:`fake_run_specs` has the signature of :func:`lammps_triax.workflows.sweep.run_specs`
(specs, out folder, jobs) and returns :class:`~lammps_triax.workflows.sweep.SweepResult`
objects whose histories come from a closed-form model of a granular specimen:

* preparation: e0 between the limit void ratios e_min(p′0), e_max(p′0), rising with μ_prep
  (e0 = e_min + (e_max − e_min) (μ_prep/0.51)^0.6), plus a seeded specimen scatter; the shear's
  density index is the relative density against the material's own limits;
* drained shear: q = p′0 M(ε) ε / (ε + ε_r), a hyperbola whose strength M rises with the
  interparticle friction, the rolling resistance (η √(β/0.05)) and the density, whose stiffness E0 (ε_r = M p′0/E0)
  scales with Ec^0.7 and p′0^0.5 (Hertz: p′0^(1/3) more, matched at hertz_p_ref), with a peak
  that decays with strain; ε_v contracts over ε_r and then dilates at a rate rising with density;
* undrained shear: the same q, with p′ = p′0 (1 − c ε/(ε + 0.01)) + q/3 (c falls with density);
* cohesion (surface energy) adds strength at low pressure and packs looser (``ADHESION_E``: both
  limit void ratios rise, and a given μ_prep gives a lower relative density); the contact dashpot
  does nothing.

Each specimen (seed, p′0, μ_prep) has its own seeded scatter of e0, stiffness and strength,
the same for every material (paired seeds, as the DEM specimens of one seed share a packing).
The prepared void ratio goes into run.json as the first stage's ``e``, as the runner writes it.
"""
from __future__ import annotations

import math
import zlib
from pathlib import Path

import numpy as np
import pandas as pd

from lammps_triax.model.record import RunRecord
from lammps_triax.workflows.sweep import SweepResult

MU_LOOSE = 0.51


#: adhesion packs looser: e_min rises by ADHESION_E[0] and e_max by ADHESION_E[1] per J/m² of
#: surface energy, and an intermediate preparation friction packs relatively looser too (the
#: exponent of e0(μ_prep) falls as 1/(1 + ADHESION_E[2] γ)), so the extended model's relative
#: density at a given μ_prep differs from the baseline's
ADHESION_E = (0.001, 0.002, 0.02)


def limits(p0_kPa: float, gamma: float = 0.0) -> tuple[float, float]:
    """(e_min, e_max) of the fake material at p′0 (surface energy γ: looser)."""
    lp = math.log(p0_kPa / 100.0)
    return 0.55 - 0.012 * lp + ADHESION_E[0] * gamma, 0.78 - 0.02 * lp + ADHESION_E[1] * gamma


def _scatter(seed: int, p0_kPa: float, mu_prep: float) -> np.ndarray:
    key = f"{int(seed)}:{round(p0_kPa, 3)}:{round(mu_prep, 4)}".encode()
    return np.random.default_rng(zlib.crc32(key)).standard_normal(4)


def prepared_e(p0_kPa: float, mu_prep: float, seed: int, gamma: float = 0.0) -> float:
    e_min, e_max = limits(p0_kPa, gamma)
    f = (max(mu_prep, 0.0) / MU_LOOSE) ** (0.6 / (1.0 + ADHESION_E[2] * gamma))
    return float(e_min + (e_max - e_min) * f + 0.003 * _scatter(seed, p0_kPa, mu_prep)[0])


def shear_curve(spec, kind: str, eps_end: float, n: int = 161) -> pd.DataFrame:
    """The shear stage's rows (strains from 0) of the fake model for ``spec``."""
    m, s = spec.contact_material(), spec.sample    # (the rough-contact modulus at p′0, as the engine's)
    p0 = s.p0 / 1e3
    mu_prep = s.mu_prep if s.mu_prep is not None else m.friction
    z = _scatter(s.seed, p0, mu_prep)
    e0 = prepared_e(p0, mu_prep, s.seed, m.surface_energy)
    e_min, e_max = limits(p0, m.surface_energy)    # the density index D: against the material's own limits
    D = (e_max - e0) / (e_max - e_min)
    rr = m.eta * math.sqrt(m.beta / 0.05)                   # rolling: the mobilised share grows with β
    Mcs = 0.75 + 0.9 * m.friction + 0.12 * rr
    dM = 0.45 * max(D, 0.0) + 0.1 * rr
    coh = 2.0 * m.surface_energy / p0                        # adhesion: relatively stronger at low p′0
    E0 = 120e3 * (m.Ec / 200e6) ** 0.7 * (p0 / 100.0) ** 0.5 * (1 + 0.6 * D)     # kPa
    if m.normal_model == "hertz":
        E0 *= (p0 * 1e3 / m.hertz_p_ref) ** (1 / 3)
    E0 *= 1 + 0.03 * z[1]
    Mcs *= 1 + 0.01 * z[2]
    ea = np.linspace(0.0, eps_end, n)
    M = Mcs + coh + dM * np.exp(-ea / 0.03)
    eps_r = (Mcs + coh + dM) * p0 / E0
    q = p0 * M * ea / (ea + eps_r)
    if kind == "drained":
        rate_dil = 0.15 + 0.9 * D + 0.4 * (m.friction - 0.34) + 0.01 * z[3]
        ev = 0.8 * eps_r * (1 - np.exp(-ea / eps_r)) * (1.2 - D) - rate_dil * np.maximum(ea - eps_r, 0) ** 1.2 * 3
        p = p0 + q / 3.0
    else:
        c = (0.5 - 0.4 * D) * (1 + 0.02 * z[3])
        ev = np.zeros(n)
        q = q * (1 - c * 0.5)
        p = p0 * (1 - c * ea / (ea + 0.01)) + q / 3.0
    e = e0 - (1 + e0) * ev
    return pd.DataFrame({"eps_a": ea, "eps_v": ev, "q_kPa": q, "p_kPa": p, "e": e}), e0


def history(spec) -> tuple[pd.DataFrame, float]:
    s = spec.sample
    p0 = s.p0 / 1e3
    mu_prep = s.mu_prep if s.mu_prep is not None else spec.material.friction
    e0 = prepared_e(p0, mu_prep, s.seed, spec.material.surface_energy)
    rows = []
    step = 0
    for k in range(5):                     # compress: the void ratio falls to e0
        rows.append({"stage": "compress", "step": step, "eps_a": 0.0, "eps_v": 0.0, "q_kPa": 0.0,
                     "p_kPa": p0 * (k + 1) / 5, "e": e0 + 0.05 * (4 - k) / 4})
        step += 10
    rows.append({"stage": "equilibrate", "step": step, "eps_a": 0.0, "eps_v": 0.0, "q_kPa": 0.0, "p_kPa": p0, "e": e0})
    step += 10
    df = pd.DataFrame(rows)
    shear = next((st for st in spec.stages if st.kind in ("drained", "undrained")), None)
    if shear is not None:
        c, _ = shear_curve(spec, shear.kind, shear.eps_a_end)
        c["stage"] = shear.kind
        c["step"] = step + 10 * np.arange(len(c))
        df = pd.concat([df, c[["stage", "step", "eps_a", "eps_v", "q_kPa", "p_kPa", "e"]]], ignore_index=True)
    return df, e0


def fake_run_specs(specs, out, jobs: int = 2, **_):
    """The fake simulator: one SweepResult per spec (run.json written, the history in memory)."""
    out = Path(out)
    res = []
    for spec in specs:
        folder = out / spec.name
        folder.mkdir(parents=True, exist_ok=True)
        h, e0 = history(spec)
        RunRecord(name=spec.name, status="complete", stages=[{"e": e0}]).write(folder)
        res.append(SweepResult(spec, folder, "complete", 0.0, "", h))
    return res


def measured_tests(model, defs, rng: np.random.Generator, specimens: int = 3, q_noise: float = 0.3,
                   eps_v_noise: float = 1e-5) -> list:
    """"Measured" tests of the fake model ``model`` (the true material): per definition
    (id, kind, p′0 kPa, μ_prep, strain), the mean curve of ``specimens`` specimens plus measurement
    noise, e0 their mean, RD against the fake material's own limits at 100 kPa (as a lab reports
    RD against its sand's limits) — :class:`~lammps_triax.discrepancy.synthetic.SyntheticTest` s."""
    import dataclasses
    from lammps_triax.discrepancy.synthetic import Noise, SyntheticTest, with_noise
    e_min, e_max = limits(100.0, model.material.surface_energy)
    out = []
    for i, (tid, kind, p0, mu, eps) in enumerate(defs):
        cs, es = [], []
        for k in range(specimens):
            spec = dataclasses.replace(model, sample=dataclasses.replace(model.sample, p0=p0 * 1e3, mu_prep=mu,
                                                                         seed=100 + specimens * i + k))
            c, e0 = shear_curve(spec, kind, eps)
            cs.append(c)
            es.append(e0)
        c = cs[0].copy()
        for col in ("eps_v", "q_kPa", "p_kPa", "e"):
            c[col] = np.mean([x[col].to_numpy() for x in cs], axis=0)
        c["u_kPa"] = np.nan
        e0 = float(np.mean(es))
        out.append(SyntheticTest(tid, kind, with_noise(c, kind, rng, Noise(q_kPa=q_noise, eps_v=eps_v_noise)), e0,
                                 (e_max - e0) / (e_max - e_min), meta={"specimens": specimens}))
    return out
