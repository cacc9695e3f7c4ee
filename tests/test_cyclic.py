"""Undrained cyclic triaxial on a small loose periodic sample: reversal at q_amp, pore-pressure
build-up, liquefaction (or 'not reached'), the reversal budget, and the same reversals from the
exported deck.

Independent references: the amplitude the reversals must hit (q_amp, halt check every 10 steps),
the criterion definitions recomputed here from history.csv (p′ ≤ 0.05 p′0), conservation of
the volume, and the plain-LAMMPS deck, which has no Python in the loop.
"""
import json

import numpy as np
import pandas as pd
import pytest

from conftest import fast_compress, small_spec
from lammps_triax.lammps.driver import RunFailed
from lammps_triax.runs.runner import run_spec
from lammps_triax.postprocess.history import read_history
from lammps_triax.model.specs import Cyclic, Equilibrate, Output

#: with the default (affine) cell kinematics the loose 250-sphere sample liquefies in about 5
#: cycles at 40 kPa (with remap x already at 30 kPa)
Q_AMP = 40e3
LOOSE = 0.51


def cyclic_spec(name, **kw):
    st = dict(rate=0.2, q_amp=Q_AMP, max_cycles=10, halt_every=10) | kw
    return small_spec(name, n=250, mu_prep=LOOSE, output=Output(history_every=200),
                      stages=(fast_compress(), Equilibrate(), Cyclic(**st)))


@pytest.fixture(scope="module")
def liquefied(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cyclic") / "loose"
    run_spec(cyclic_spec("loose"), folder, progress=False)
    return folder


def _rev(folder):
    return pd.read_csv(folder / "stage3_reversals.csv")


def _stage(folder):
    h = read_history(folder)
    return h[h.stage == "cyclic"].reset_index(drop=True)


def test_reversals_at_the_amplitude(liquefied):
    rev = _rev(liquefied)
    assert len(rev) >= 3
    ratio = rev.q_kPa.abs() / (Q_AMP / 1e3)
    assert ((ratio >= 1.0) & (ratio <= 1.05)).all(), ratio.tolist()
    # compression first, then alternating; q at each reversal has the sign of its leg
    assert rev.direction.tolist() == [(-1) ** k for k in range(len(rev))]
    assert (np.sign(rev.q_kPa) == rev.direction).all()
    # and between reversals |q| never runs past the amplitude (history rows, every 200 steps)
    u = _stage(liquefied)
    assert (u.q_kPa.abs() <= 1.05 * Q_AMP / 1e3).all()


def test_mean_stress_falls_cycle_by_cycle(liquefied):
    rev = _rev(liquefied)
    p = rev.p_kPa.to_numpy()
    assert (np.diff(p[0::2]) < 0).all() and (np.diff(p[1::2]) < 0).all(), p
    cyc = pd.read_csv(liquefied / "cycles.csv")
    assert (np.diff(cyc.p_min_kPa) < 0).all()
    assert (np.diff(cyc.p_at_max_rev_kPa.dropna()) < 0).all()


def test_stops_on_liquefaction_with_n_liq(liquefied):
    rec = json.loads((liquefied / "run.json").read_text())
    assert rec["status"] == "complete"
    (s,) = rec["summary"]["cyclic"]
    assert s["liquefied"] and s["stopped_by"] in ("p_drop", "eps_da")
    # recompute the stopping criterion from the history: the last row has p′ ≤ 0.05 p′0
    u = _stage(liquefied)
    p0 = u.p_kPa.iloc[0]
    if s["stopped_by"] == "p_drop":
        assert u.p_kPa.iloc[-1] <= 0.05 * p0
        first = u[u.p_kPa <= 0.05 * p0].iloc[0]
        assert s["N_liq"]["p_drop"]["step"] == int(first.step)
        # the cycle it happened in: reversals before it, two per cycle
        nrev = int((_rev(liquefied).step < first.step).sum())
        assert s["N_liq"]["p_drop"]["cycle"] == nrev // 2 + 1
    assert s["N_liq"]["eps_da"] == "not reached" or s["N_liq"]["eps_da"]["cycle"] >= 1
    assert s["reversals"] == len(_rev(liquefied))
    cyc = pd.read_csv(liquefied / "cycles.csv")
    assert cyc.cycle.tolist() == list(range(1, len(cyc) + 1))
    assert len(cyc) == s["reversals"] // 2 + 1          # the last cycle is the unfinished one
    assert not cyc.complete.iloc[-1] and cyc.complete.iloc[:-1].all()
    for col in ("q_max_kPa", "q_min_kPa", "overshoot_max", "p_at_max_rev_kPa", "eps_a_da", "Z_min", "Z_max"):
        assert col in cyc


def test_constant_volume_on_every_row(liquefied):
    u = _stage(liquefied)
    assert np.abs(u.eps_v).max() <= 1e-9
    assert np.abs(u.e / u.e.iloc[0] - 1).max() <= 1e-9


def test_not_reached_after_max_cycles(tmp_path):
    rec = run_spec(cyclic_spec("one", max_cycles=1), tmp_path / "one", progress=False)
    (s,) = rec["summary"]["cyclic"]
    assert s["reversals"] == 2 and s["cycles_complete"] == 1
    assert not s["liquefied"] and s["stopped_by"] == "max_cycles"
    assert all(v == "not reached" for v in s["N_liq"].values()), s["N_liq"]
    assert len(pd.read_csv(tmp_path / "one" / "cycles.csv")) == 1


def test_leg_on_its_budget_is_an_error(tmp_path):
    """A leg that strains leg_max_strain without reaching q_amp stops the run with a clear reason."""
    spec = cyclic_spec("stuck", q_amp=60e3, leg_max_strain=0.001, stop_on=("p_drop",))
    with pytest.raises(RunFailed, match="reversal budget"):
        run_spec(spec, tmp_path / "stuck", progress=False)
    rec = json.loads((tmp_path / "stuck" / "run.json").read_text())
    assert rec["status"] == "failed" and "cy_leg_budget" in rec["reason"]


def test_exported_deck_reverses_at_the_same_steps(liquefied, tmp_path):
    """The deck's label/jump loop runs the same rendered reversal as the Python driver."""
    from lammps_triax.runs.export import collect, export_run, run_deck
    deck = tmp_path / "deck"
    export_run(cyclic_spec("loose"), deck)
    res = run_deck(deck, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    pd.testing.assert_frame_equal(pd.read_csv(deck / "stage3_reversals.csv"), _rev(liquefied))
    collect(deck)
    a = json.loads((deck / "run.json").read_text())["summary"]["cyclic"]
    b = json.loads((liquefied / "run.json").read_text())["summary"]["cyclic"]
    assert a == b
