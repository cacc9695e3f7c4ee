"""Readers of the Karlsruhe fine sand database, checked against the real kfsdb files.

The data are not in the repository: they are read from ``$LAMMPS_TRIAX_KFSDB`` or
``../shared/kfsdb`` relative to the repository root; the tests skip when neither exists.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lammps_triax.lab import (EMAX, EMIN, ENV_VAR, LabDatabase, LabDataMissing,
                              default_kfsdb_path, read_dat, relative_density, void_ratio)


@pytest.fixture(scope="module")
def db() -> LabDatabase:
    try:
        return LabDatabase()
    except LabDataMissing as exc:
        pytest.skip(f"KFS lab data not available: {exc}")


# ------------------------------------------------------------------ helpers without data
def test_relative_density_limits_and_inverse():
    assert relative_density(EMIN) == pytest.approx(1.0)
    assert relative_density(EMAX) == pytest.approx(0.0)
    e = np.array([0.7, 0.8589, 1.0])
    np.testing.assert_allclose(void_ratio(relative_density(e)), e)
    assert isinstance(relative_density(0.8), float)


def test_missing_folder_names_path_and_how_to_fix(tmp_path):
    missing = tmp_path / "nowhere"
    with pytest.raises(LabDataMissing) as err:
        LabDatabase(missing)
    msg = str(err.value)
    assert str(missing) in msg and ENV_VAR in msg
    assert isinstance(err.value, FileNotFoundError)


def test_env_var_selects_folder(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "elsewhere"))
    assert default_kfsdb_path() == tmp_path / "elsewhere"
    with pytest.raises(LabDataMissing, match="elsewhere"):
        LabDatabase()


def test_default_path_is_relative_to_repo(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    repo = Path(__file__).resolve().parents[1]
    assert default_kfsdb_path().resolve() == (repo / ".." / "shared" / "kfsdb").resolve()


def test_read_dat_missing_file(tmp_path):
    with pytest.raises(LabDataMissing):
        read_dat(tmp_path / "TMD1.dat")


# ------------------------------------------------------------------ tidy CSV reader
def test_tests_table(db):
    t = db.tests()
    assert len(t) == 61
    assert t.groupby("type").size().to_dict() == {"OE": 12, "TMD": 25, "TMU": 12, "TMU-AP": 3,
                                                  "TMU-MT": 9}
    assert db.ids("TMD")[:3] == ["TMD1", "TMD2", "TMD3"]


def test_tmd8_metadata_and_schema(db):
    t = db.load("TMD8")
    assert (t.id, t.type, t.drainage, t.loading) == ("TMD8", "TMD", "drained", "triaxial compression")
    assert t.e0 == pytest.approx(0.8589, abs=1e-4)
    assert t.ID0 == pytest.approx(0.517, abs=5e-4)
    assert t.p0_kPa == pytest.approx(200.1, abs=0.05)
    c = t.curve
    assert list(c.columns) == ["eps_a", "eps_v", "q_kPa", "p_kPa", "u_kPa", "e"]
    raw = pd.read_csv(db.path / "TMD" / "TMD8.csv")
    np.testing.assert_allclose(c["eps_a"], raw["eps1_pct"] / 100)   # percent -> fraction
    np.testing.assert_allclose(c["eps_v"], raw["epsv_pct"] / 100)
    # sign convention: e = e0 - (1 + e0) eps_v, eps_v > 0 contraction
    np.testing.assert_allclose(c["e"], t.e0 - (1 + t.e0) * c["eps_v"], atol=1e-9)
    assert c["u_kPa"].isna().all()


def test_thesis_tests_against_readme_table(db):
    expect = {"TMD13": (0.8178, 0.627, 200.4), "TMD23": (0.7065, 0.922, 200.5)}
    for tid, (e0, ID0, p0) in expect.items():
        t = db.load(tid)
        assert t.e0 == pytest.approx(e0, abs=1e-4)
        assert t.ID0 == pytest.approx(ID0, abs=5e-4)
        assert t.p0_kPa == pytest.approx(p0, abs=0.05)


def test_tmu2_rows_and_undrained_schema(db):
    meta = db.tests().set_index("test_id").loc["TMU2"]
    t = db.load("TMU2")
    assert len(t.curve) == int(meta["n_rows"]) == 4917
    assert t.drainage == "undrained" and t.kind == "undrained"
    assert t.e0 == pytest.approx(0.814) and t.ID0 == pytest.approx(0.6366, abs=1e-4)
    assert t.p0_kPa == pytest.approx(198.4, abs=0.05)
    assert t.curve["eps_v"].isna().all()
    assert t.curve["u_kPa"].iloc[0] == pytest.approx(198.81)


def test_every_test_loads_with_its_row_count(db):
    for _, r in db.tests().iterrows():
        t = db.load(r["test_id"])
        assert len(t.curve) == r["n_rows"], r["test_id"]
        if t.type != "OE":
            assert t.p0_kPa == pytest.approx(r["p0_kPa"], rel=1e-5)
            assert t.curve["eps_a"].iloc[-1] == pytest.approx(r["eps1_end_pct"] / 100, rel=1e-5)


def test_extension_tests_are_negative(db):
    for tid in ("TMU7", "TMU8", "TMU12"):
        t = db.load(tid)
        assert t.loading == "triaxial extension"
        assert t.curve["eps_a"].iloc[-1] < 0 and t.curve["q_kPa"].iloc[-1] < 0


def test_unknown_id(db):
    with pytest.raises(KeyError, match="TMD99"):
        db.load("TMD99")


def test_undrained_e0_unknown_is_nan(db):
    t = db.load("TMU-MT1")
    assert np.isnan(t.e0) and np.isnan(t.ID0) and t.type == "TMU-MT"


# ------------------------------------------------------------------ .dat reader round trips
def _write_dat(path: Path, csv: Path, columns: list[str], header: list[str] | None) -> None:
    """Write a .dat like the database originals: header lines, blank, tab-separated rows
    with the CSV's number strings unchanged, CR LF line ends."""
    raw = pd.read_csv(csv, dtype=str)
    lines = list(header or []) + ([""] if header else [])
    lines += ["\t".join(row) for row in raw[columns].itertuples(index=False)]
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("latin-1"))


def _same(a, b):
    pd.testing.assert_frame_equal(a.curve, b.curve, check_exact=False, rtol=1e-12)
    assert (a.id, a.type, a.drainage, a.loading) == (b.id, b.type, b.drainage, b.loading)
    np.testing.assert_allclose([a.p0_kPa, a.e0, a.ID0], [b.p0_kPa, b.e0, b.ID0], equal_nan=True)


TMD_ORDER = ["eps1_pct", "epsv_pct", "eps3_pct", "epsq_pct", "e", "q_kPa", "p_kPa", "eta"]
TMU_ORDER = ["eps1_pct", "u_kPa", "sigma3_kPa", "sigma3_eff_kPa", "sigma1_kPa", "sigma1_eff_kPa",
             "p_kPa", "q_kPa"]
MT_ORDER = ["eps1_pct", "sigma3_kPa", "sigma3_eff_kPa", "sigma1_kPa", "sigma1_eff_kPa", "u_kPa",
            "p_kPa", "q_kPa"]


def test_read_dat_tmd_round_trip(db, tmp_path):
    f = tmp_path / "TMD8.dat"
    _write_dat(f, db.path / "TMD" / "TMD8.csv", TMD_ORDER,
               ["eps1    epsv    eps3    epsq    Void ratio    q    p    eta=q/p",
                "[%]     [%]     [%]     [%]     [%]           [kPa] [kPa] [-]"])
    _same(read_dat(f), db.load("TMD8"))


def test_read_dat_porenzahl_header(db, tmp_path):
    f = tmp_path / "TMD10.dat"
    _write_dat(f, db.path / "TMD" / "TMD10.csv", TMD_ORDER,
               ["** eps1 epsv eps3 epsq Porenzahl q p eta=q/p **"])
    _same(read_dat(f), db.load("TMD10"))


def test_read_dat_tmu_mt_column_order(db, tmp_path):
    f = tmp_path / "TMU-MT1.dat"
    _write_dat(f, db.path / "TMU-MT-AP" / "TMU-MT1.csv", MT_ORDER,
               ["eps1   sigma3   sigma3'   sigma1   sigma1'   u       p       q",
                "[%]    [kPa]    [kPa]     [kPa]    [kPa]     [kPa]   [kPa]   [kPa]"])
    t = read_dat(f)
    _same(t, db.load("TMU-MT1"))
    assert t.curve["u_kPa"].iloc[0] == pytest.approx(500.742)


def test_read_dat_without_header_uses_type_order(db, tmp_path):
    f = tmp_path / "TMU-AP2.dat"
    _write_dat(f, db.path / "TMU-MT-AP" / "TMU-AP2.csv", MT_ORDER, None)
    _same(read_dat(f), db.load("TMU-AP2"))
    g = tmp_path / "some_name.dat"
    _write_dat(g, db.path / "TMU" / "TMU2.csv", TMU_ORDER, None)
    t = read_dat(g, test_type="TMU", test_id="TMU2", e0=0.814)
    _same(t, db.load("TMU2"))


def test_read_dat_oe(db, tmp_path):
    f = tmp_path / "OE4.dat"
    _write_dat(f, db.path / "OE" / "OE4.csv", ["sigma1_kPa", "eps1_pct", "e"],
               ["sigma1 eps1 e", "[kPa] [%] [-]"])
    t = read_dat(f)
    _same(t, db.load("OE4"))
    assert t.kind == "oedometric" and "sigma_a_kPa" in t.curve


def test_read_dat_rejects_wrong_columns(tmp_path):
    f = tmp_path / "TMD1.dat"
    f.write_text("eps1 q\n0 1\n0.1 2\n")
    with pytest.raises(ValueError):
        read_dat(f)
