"""lammps_triax.workflows.sweep: a run whose first stage a complete run of the sweep's folder has computed
starts after it, and ends bit for bit where the same run computed alone ends."""
import dataclasses
import json

from conftest import fast_compress, small_spec
from lammps_triax.model.record import resolve_record_path
from lammps_triax.runs.runner import run_spec
from lammps_triax.model.specs import Drained, Equilibrate, Output
from lammps_triax.workflows.sweep import run_folder, run_specs


def _spec(name, **material):
    spec = small_spec(name, n=150, mu_prep=0.3, output=Output(history_every=200),
                      stages=(fast_compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=0.01)))
    return spec.replace(material=dataclasses.replace(spec.material, **material)) if material else spec


def test_run_with_the_same_first_stage_starts_after_it(tmp_path):
    out = tmp_path / "runs"
    base = _spec("base")
    (b,) = run_specs([base], out, jobs=1)
    assert b.status == "complete"
    # the shearing friction is set after the compression (equilibrate stage): same first stage;
    # the contact stiffness changes the compression: computed from the cloud
    rough, stiff = _spec("rough", friction=0.5), _spec("stiff", Ec=400e6)
    res = run_specs([rough, stiff], out, jobs=1)
    assert [r.status for r in res] == ["complete", "complete"]
    rec = json.loads((res[0].folder / "run.json").read_text())
    # the source named relative to the runs folder (no machine path), and read back to it
    assert rec["first_stage_from"] == {"folder": b.folder.name, "used": True,
                                       "wall_s": json.loads((b.folder / "run.json").read_text())["stages"][0]["wall_s"]}
    assert resolve_record_path(rec["first_stage_from"]["folder"], res[0].folder).resolve() == b.folder.resolve()
    assert "first_stage_from" not in json.loads((res[1].folder / "run.json").read_text())
    # independent: the same spec run alone, from its cloud
    alone = tmp_path / "alone"
    run_spec(rough, alone, progress=False)
    assert (res[0].folder / "history.csv").read_bytes() == (alone / "history.csv").read_bytes()
    # what was copied of the three-stage source is its stage 1: one title line per stage, and
    # the source's own equilibrate (with its friction 0.34) is not in the input
    hist = (res[0].folder / "history.csv").read_text()
    assert [hist.count(f"# stage {i}:") for i in (1, 2, 3)] == [1, 1, 1]
    inp = (res[0].folder / "input.lmp").read_text()
    size = rec["stage1_sizes"]["input.lmp"]
    assert inp.encode()[:size] == (b.folder / "input.lmp").read_bytes()[:size]
    assert inp.count("# ---- stage 2:") == 1 and " 0.5 rolling" in inp and inp.count(" 0.34 rolling") == 0
    # run again: reused, nothing recomputed
    assert [r.status for r in run_specs([rough], out, jobs=1)] == ["reused"]
    assert run_folder(rough, out) == res[0].folder


def test_two_studies_sharing_a_runs_folder_wait_for_each_other(tmp_path):
    """A run that another process is computing in the same folder is waited for and reused, not
    failed (two studies, or two test workers, sharing a runs folder)."""
    import subprocess
    import sys
    import time
    out = tmp_path / "runs"
    spec = _spec("shared")
    code = ("import sys, pickle; from lammps_triax.workflows.sweep import run_specs; "
            "spec = pickle.loads(bytes.fromhex(sys.argv[1])); "
            "print(run_specs([spec], sys.argv[2], jobs=1)[0].status)")
    import pickle
    other = subprocess.Popen([sys.executable, "-c", code, pickle.dumps(spec).hex(), str(out)],
                             stdout=subprocess.PIPE, text=True)
    folder = run_folder(spec, out)
    t0 = time.monotonic()
    while not (folder / ".lock").exists() and time.monotonic() - t0 < 60:    # the other one has started
        time.sleep(0.05)
    (mine,) = run_specs([spec], out, jobs=1)
    theirs = other.communicate(timeout=300)[0].strip().splitlines()[-1]
    assert {mine.status, theirs} == {"complete", "reused"}, (mine.status, mine.error, theirs)
    assert mine.ok and mine.history is not None and len(mine.history) > 3


def test_a_folder_busy_past_the_bound_fails_that_run_only(tmp_path, monkeypatch):
    """A process that hangs holding a run folder's lock does not hold the sweep up for ever: past
    the bound the run fails, its reason naming the folder and the wait; the other runs go on."""
    import time
    from lammps_triax.runs.lock import RunLock
    from lammps_triax.workflows import sweep
    monkeypatch.setenv("LAMMPS_TRIAX_BUSY_WAIT_S", "0.6")
    monkeypatch.setattr(sweep, "BUSY_POLL_S", 0.1)
    out = tmp_path / "runs"
    hung, other = _spec("hung"), _spec("other", friction=0.5)
    held = RunLock(run_folder(hung, out))   # the hung holder (flock: another open file, so held against us too)
    held.acquire()
    try:
        t0 = time.monotonic()
        res = run_specs([hung, other], out, jobs=1)
        took = time.monotonic() - t0
    finally:
        held.release()
    assert res[0].status == "failed" and not res[0].ok
    assert str(res[0].folder) in res[0].error and "busy" in res[0].error and "0.6 s" in res[0].error, res[0].error
    assert res[1].status == "complete"
    assert took < 120


def test_a_bad_busy_wait_is_one_clear_error(tmp_path, monkeypatch):
    import pytest
    from lammps_triax.workflows import sweep
    monkeypatch.setenv("LAMMPS_TRIAX_BUSY_WAIT_S", "soon")
    with pytest.raises(ValueError, match="LAMMPS_TRIAX_BUSY_WAIT_S='soon' is not a time in seconds"):
        run_specs([_spec("x")], tmp_path / "runs", jobs=1)
