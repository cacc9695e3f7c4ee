"""Sample preparation: exact sub-volume void ratio, DEM limit void ratios, target relative density."""
import json
import textwrap

import numpy as np
import pytest

from lammps_triax.workflows import preparation as prep
from lammps_triax.model.specs import Output, RunSpec, Sample
from lammps_triax.postprocess.subvolume import (slab_fraction, slab_product_volume, sphere_box_volume, sphere_box_volume_one,
                                    sphere_volume, void_ratio_in_box)
from conftest import fast_compress, with_fast_compress

# -- exact sphere volume inside a box -------------------------------------------------------------


@pytest.mark.parametrize("centre, fraction", [((0, 0, 0), 1 / 8), ((0, 0, 2), 1 / 4), ((0, 2, 2), 1 / 2),
                                              ((2, 2, 2), 1.0), ((-1, 2, 2), 0.0)])
def test_sphere_on_a_corner_edge_face(centre, fraction):
    assert sphere_box_volume_one(centre, 1.0, [0, 0, 0], [5, 5, 5]) == pytest.approx(fraction * sphere_volume(1.0),
                                                                                   rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("d", [-0.7, -0.2, 0.0, 0.35, 0.9])
def test_sphere_cut_by_one_plane_is_one_minus_a_cap(d):
    """Cap of height h = r − d: V = π h² (3r − h)/3 (r = 1.3)."""
    r = 1.3
    h = r - d
    expected = sphere_volume(r) - np.pi * h * h * (3 * r - h) / 3
    assert sphere_box_volume_one([d, 2, 2], r, [0, 0, 0], [5, 5, 5]) == pytest.approx(expected, rel=1e-11)
    assert slab_fraction(d / r) * sphere_volume(r) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("radius", [1.0, 0.8, 0.55])
def test_simple_cubic_lattice_in_an_offset_box(radius):
    """Spheres of radius R on a cubic lattice of spacing a = 2: any box of n×n×n periods holds
    n³ (4/3)π R³ of solid, wherever it sits, so e = a³/((4/3)π R³) − 1 (spheres cut on faces,
    edges and corners alike)."""
    a, n = 2.0, 3
    g = np.arange(-1, n + 2) * a
    centres = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    lo = np.array([0.37, 0.81, 1.23])
    e = void_ratio_in_box(centres, radius, lo, lo + n * a)
    assert e == pytest.approx(a**3 / sphere_volume(radius) - 1, rel=1e-11)


def test_exact_volume_against_fine_voxels_where_the_slab_product_is_off():
    """A sphere over a box corner, off-centre: the exact volume matches a 240³ voxel count (as
    YADE's voxelPorosity) to 2e-4, and the LAMMPS slab product misses it by about 2 %."""
    r, c = 1.0, np.array([0.5, 0.3, -0.2])
    lo, hi = np.zeros(3), np.full(3, 5.0)
    exact = sphere_box_volume_one(c, r, lo, hi)
    m = 240
    g = (np.arange(m) + 0.5) / m * 2 * r - r
    X, Y, Z = np.meshgrid(g + c[0], g + c[1], g + c[2], indexing="ij")
    inside = ((X - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2 <= r * r) & (X >= 0) & (Y >= 0) & (Z >= 0)
    voxels = inside.sum() * (2 * r / m) ** 3
    assert exact == pytest.approx(voxels, rel=2e-4)
    approx = slab_product_volume(c[None], [r], lo, hi)[0]
    assert abs(approx / exact - 1) > 0.01


def test_random_spheres_against_voxels():
    """A random non-overlapping cloud cut by a box: exact sum against a 100³ voxel count."""
    from lammps_triax.model.cloud import random_cloud
    rng = np.random.default_rng(3)
    d = rng.uniform(0.4, 1.6, 40)
    c = random_cloud(d, 5.0, seed=3, periodic=False)
    r = d / 2
    lo, hi = np.array([0.3, 0.0, 0.5]), np.array([3.7, 4.0, 3.5])
    exact = sphere_box_volume(c, r, lo, hi).sum()
    m = 100
    axes = [(np.arange(m) + 0.5) / m * (hi[i] - lo[i]) + lo[i] for i in range(3)]
    P = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    solid = np.zeros(len(P), bool)
    for ci, ri in zip(c, r):
        solid |= ((P - ci) ** 2).sum(1) <= ri * ri
    voxels = solid.sum() * np.prod(hi - lo) / m**3
    assert exact == pytest.approx(voxels, rel=5e-3)
    assert 0.2 * np.prod(hi - lo) < exact < sphere_volume(r).sum()


# -- the calibration search (a stand-in for e0(μ), no LAMMPS) ----------------------------------------


def _fake(monkeypatch, e_of_mu, e_min=0.55, e_max=0.87):
    calls = []

    def e0_at(spec, mu, p, store, say=lambda s: None):
        calls.append(mu)
        return e_of_mu(mu)

    monkeypatch.setattr(prep, "e0_at", e0_at)
    monkeypatch.setattr(prep, "limits", lambda spec, settings, cache_dir, say=None: prep.Limits(
        "periodic", 200, 100e3, e_min, e_max, 0.0, 0.51))
    return calls


@pytest.mark.parametrize("rd", [0.1, 0.35, 0.62, 0.94])
def test_search_finds_mu_prep_within_tolerance(monkeypatch, tmp_path, rd):
    e = lambda mu: 0.55 + 0.9 * mu - 0.6 * mu * mu   # monotone on [0, 0.51], as e0(μ_prep) is
    calls = _fake(monkeypatch, e)
    cal = prep.calibrate(RunSpec(), target_rd=rd, cache_dir=tmp_path)
    assert abs(cal.rd - rd) <= 0.02
    assert cal.e0 == pytest.approx(e(cal.mu_prep))
    assert len(set(calls)) <= 8


# the study's periodic μ_prep → RD table (Table 3.11 and the drained set): an independent e0(μ) shape
STUDY_MU = (0.0, 0.035, 0.08, 0.105, 0.15, 0.2, 0.3, 0.51)
STUDY_RD = (0.94, 0.85, 0.68, 0.62, 0.55, 0.47, 0.32, 0.05)


@pytest.mark.parametrize("rd", [0.32, 0.47, 0.55, 0.62, 0.68, 0.85])
def test_search_on_the_study_shape_needs_at_most_two_compressions_past_the_ends(monkeypatch, tmp_path, rd):
    """Secant steps in t(μ) (preparation.MU_SCALE): on the study's e0(μ) shape every target is met
    within ±0.02 RD with the two ends plus at most two compressions (steps in μ needed three on
    average, up to four, on the same curve)."""
    e = lambda mu: float(np.interp(mu, STUDY_MU, 0.87 - np.array(STUDY_RD) * 0.32))
    calls = _fake(monkeypatch, e)
    cal = prep.calibrate(RunSpec(), target_rd=rd, cache_dir=tmp_path)
    assert abs(cal.rd - rd) <= 0.02
    assert len(set(calls)) <= 4


def test_unreachable_target_fails_with_the_range(monkeypatch, tmp_path):
    _fake(monkeypatch, lambda mu: 0.60 + 0.4 * mu)
    with pytest.raises(prep.PreparationError, match=r"outside what mu_prep in \[0, 0.51\] reaches.*RD"):
        prep.calibrate(RunSpec(), target_rd=1.2, cache_dir=tmp_path)
    with pytest.raises(prep.PreparationError, match="outside"):
        prep.calibrate(RunSpec(), target_e0=1.5, cache_dir=tmp_path)


def test_cache_key_ignores_name_and_density_but_not_the_sample():
    a = RunSpec(name="a", sample=Sample(n=200, mu_prep=0.1, p0=100e3))
    b = RunSpec(name="b", sample=Sample(n=200, target_rd=0.5, p0=200e3))
    c = RunSpec(name="c", sample=Sample(n=200, seed=2))
    d = RunSpec(name="d", sample=Sample(n=200), output=Output(history_every=700))
    assert prep.cache_key(a)[0] == prep.cache_key(b)[0]
    assert len({prep.cache_key(x)[0] for x in (a, c, d)}) == 3


# -- real compressions: limits, target RD, the command ---------------------------------------------------

N = 200
BASE = dict(n=N, p0=100e3)


def spec_for(boundary, **sample):
    return RunSpec(name=f"lim_{boundary}", sample=Sample(boundary=boundary, **{**BASE, **sample}),
                   stages=(fast_compress(),), output=Output(history_every=500))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("prep_cache")


CURVE = prep.LimitSettings(curve=(100e3, 150e3))


@pytest.fixture(scope="module")
def limits_both(cache):
    """e_min, e_max of the same 200-sphere cloud in both boundaries (the periodic one with a
    two-point compression curve, which the command test reads back from the cache)."""
    return {"periodic": prep.limits(spec_for("periodic"), CURVE, cache_dir=cache, curves=True),
            "walls": prep.limits(spec_for("walls"), cache_dir=cache)}


def test_limit_void_ratios_ordered_and_walls_looser(limits_both):
    per, wal = limits_both["periodic"], limits_both["walls"]
    for lim in (per, wal):
        assert lim.e_min < lim.e_max - 0.1
    assert wal.e_min > per.e_min + 0.02 and wal.e_max > per.e_max + 0.02   # the wall effect
    # independent bounds for the periodic cell: frictionless compression ends near random close
    # packing (solid fraction 0.64, e = 0.56, for equal spheres; a little denser for this narrow
    # grading), μ = 0.51 near random loose packing (about 0.55, e = 0.82)
    assert 0.50 < per.e_min < 0.60
    assert 0.75 < per.e_max < 0.95


def rd_program(tmp_path, cache, name: str, rd: float):
    """A compress-only program with target_rd, and an output folder whose preparation cache holds
    the limits computed above (so no limit compression runs again), with their run folders."""
    prog = tmp_path / f"{name}.toml"
    prog.write_text(with_fast_compress(textwrap.dedent(f"""
        name = "{name}"
        [sample]
        n = {N}
        p0 = 100e3
        target_rd = {rd}
        [output]
        history_every = 500
        [[stages]]
        kind = "compress"
    """)))
    out = tmp_path / "out"
    out.mkdir()
    import shutil
    shutil.copytree(cache, out / "_preparation")
    return prog, out


SHORT_SHEAR = """
    [[stages]]
    kind = "drained"
    rate = 0.5
    eps_a_end = 0.002
"""


def test_target_rd_run_reaches_its_rd(limits_both, cache, tmp_path):
    """A program with target_rd: the calibration picks μ_prep, the run's e0 gives that RD ±0.02.

    Run as ``lammps-triax run FOLDER --jobs 2`` beside a second program without a target: the
    calibration runs in the shared worker pool (the μ-range ends first, then the search), and its
    μ_prep is the one the serial search finds from the same cache (checked at the end).
    The targeted run starts after the calibration's last compression, which the cache holds: its
    history equals, byte for byte, that of the same run computed from its cloud in a folder
    without a cache."""
    from lammps_triax.workflows.batch import run_program
    from lammps_triax.runs.runner import run_spec
    from lammps_triax.model.specs import run_spec_from_dict
    lim = limits_both["periodic"]
    prog, out = rd_program(tmp_path, cache, "rd", 0.5)
    prog.write_text(prog.read_text() + textwrap.dedent(SHORT_SHEAR))
    (tmp_path / "plain.toml").write_text(prog.read_text().replace('name = "rd"', 'name = "plain"')
                                         .replace("target_rd = 0.5", "mu_prep = 0.2"))
    # a third program with the same run under another name: run once, copied
    (tmp_path / "twin.toml").write_text((tmp_path / "plain.toml").read_text().replace('name = "plain"', 'name = "twin"'))
    assert run_program(tmp_path, out, progress=False, jobs=2) == 0
    plain = json.loads((out / "plain" / "plain" / "run.json").read_text())
    assert plain["status"] == "complete" and plain["spec"]["sample"]["mu_prep"] == 0.2
    assert "first_stage_from" not in plain   # (the cache has no compression with μ_prep 0.2)
    twin = json.loads((out / "twin" / "twin" / "run.json").read_text())
    assert twin["copied_from"] == "../plain/plain" and twin["spec"]["name"] == "twin"   # (no machine path)
    assert twin["stages"] == plain["stages"]
    assert (out / "twin" / "twin" / "history.csv").read_bytes() == (out / "plain" / "plain" / "history.csv").read_bytes()
    rec = json.loads((out / "rd" / "rd" / "run.json").read_text())
    assert rec["first_stage_from"]["used"] and [s["label"] for s in rec["stages"]] == ["compress", "drained"]
    alone = tmp_path / "alone"
    with pytest.warns(UserWarning):   # (the short shear is at the preparation friction)
        run_spec(run_spec_from_dict(rec["spec"]), alone, progress=False)
    assert (alone / "history.csv").read_text() == (out / "rd" / "rd" / "history.csv").read_text()
    e0 = rec["stages"][0]["e"]
    assert abs(lim.rd(e0) - 0.5) <= 0.02
    mu = rec["spec"]["sample"]["mu_prep"]
    assert 0 < mu < 0.51 and "target RD 0.5" in rec["spec"]["notes"]
    # cached: a second calibration runs no compression
    store = prep.Store(spec_for("periodic"), out / "_preparation")
    n_series = len(store.data["series"])
    cal = prep.calibrate(spec_for("periodic"), target_rd=0.5, cache_dir=out / "_preparation")
    assert cal.mu_prep == mu and len(prep.Store(spec_for("periodic"), out / "_preparation").data["series"]) == n_series


def test_first_stage_from_another_compression_is_not_used(limits_both, cache):
    """A cached compression with another μ_prep (or from another cloud) is not taken for a run's
    first stage, whatever folder is offered."""
    from lammps_triax.lammps.plan import build_plan
    from lammps_triax.runs.reuse import first_stage_source
    dense = prep.Store(spec_for("walls"), cache).run_dir(0.0, [100e3])
    assert (dense / "run.json").exists()
    same, _ = first_stage_source(build_plan(spec_for("walls", mu_prep=0.0)), dense)
    assert same is not None and same["label"] == "compress"
    for other in (spec_for("walls", mu_prep=0.51), spec_for("walls", mu_prep=0.0, seed=2),
                  spec_for("periodic", mu_prep=0.0)):
        src, why = first_stage_source(build_plan(other), dense)
        assert src is None and "another first stage" in why
    # a compression curve (two stages) starts with the same compression: taken, its stage 1 only
    curve = prep.Store(spec_for("periodic"), cache).run_dir(0.0, [100e3, 150e3])
    plan = build_plan(spec_for("periodic", mu_prep=0.0))
    src, why = first_stage_source(plan, curve)
    rec = json.loads((curve / "run.json").read_text())
    assert src == rec["stages"][0] and len(rec["stages"]) == 2 and rec["stage1_sizes"]["history.csv"] < (
        curve / "history.csv").stat().st_size
    # ... but not without the sizes of its files after stage 1 (what to copy of them)
    rec.pop("stage1_sizes")
    nosizes = curve.parent / "nosizes"
    nosizes.mkdir(exist_ok=True)
    (nosizes / "run.json").write_text(json.dumps(rec))
    for name in ("cloud.data", "stage1_compress.restart"):
        (nosizes / name).write_bytes((curve / name).read_bytes())
    src, why = first_stage_source(plan, nosizes)
    assert src is None and "sizes" in why


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_unreachable_target_fails_clearly(limits_both, cache, tmp_path, capsys, jobs):
    from lammps_triax.cli import main
    prog, out = rd_program(tmp_path, cache, "bad", 1.4)
    # beside a program without a target (two runs: with --jobs 2 the worker pool), nothing runs either
    (tmp_path / "plain.toml").write_text(prog.read_text().replace('name = "bad"', 'name = "plain"')
                                         .replace("target_rd = 1.4", "mu_prep = 0.2"))
    assert main(["run", str(tmp_path), "--out", str(out), "--quiet", "--jobs", jobs]) == 2
    assert not (out / "plain").exists()
    err = capsys.readouterr().err
    assert "target RD 1.4" in err and "outside what mu_prep in [0, 0.51] reaches" in err
    assert not (out / "bad" / "bad").exists()   # nothing ran


def test_limits_command_writes_table_and_figure(limits_both, cache, tmp_path, capsys):
    from lammps_triax.cli import main
    out = tmp_path / "lim"
    prog = tmp_path / "lim.toml"   # the sample of limits_both, through a program
    prog.write_text(with_fast_compress(textwrap.dedent(f"""
        name = "lim"
        [sample]
        n = {N}
        [output]
        history_every = 500
        [[stages]]
        kind = "compress"
    """)))
    assert main(["limits", str(prog), "--curve", "100e3", "150e3", "--out", str(out), "--cache", str(cache)]) == 0
    import pandas as pd
    t = pd.read_csv(out / "limits.csv")
    assert list(t.columns) == list(prep.TABLE_COLUMNS)
    first = t[t.limit.isin(["e_min", "e_max"])].set_index("limit")
    assert first.e["e_min"] == pytest.approx(limits_both["periodic"].e_min, rel=1e-12)   # the same compression
    for mu, g in t.groupby("mu_prep"):
        assert (np.diff(g.e) < 0).all()   # compression curves: e falls as p′ rises
    assert (out / "compression_curves.png").stat().st_size > 5000
    assert "compressing" not in capsys.readouterr().out   # all from the cache
