"""run.json's typed record (lammps_triax.model.record.RunRecord): the README's key table matches
its fields, a record round-trips, the committed version-0 records read unchanged, and a damaged
or unknown file is one clear error.  No simulation."""
import json
import re
from pathlib import Path

import pytest

from lammps_triax.runs.lock import RunFolderError
from lammps_triax.model.record import (SCHEMA_VERSION, UNSET, VERSION_KEY, RunRecord, RunRecordError, read_record,
                                       record_path, resolve_record_path)
from lammps_triax.runs.folder import folder_status

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = sorted((ROOT / "analysis" / "results").glob("**/run.json"))


def readme_keys() -> list[str]:
    """First-column keys of the README table that follows the "`run.json` keys" paragraph."""
    lines = (ROOT / "README.md").read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("`run.json` keys"))
    head = next(i for i in range(start, len(lines)) if lines[i].startswith("| key |"))
    keys = []
    for ln in lines[head + 2:]:
        if not ln.startswith("|"):
            break
        m = re.match(r"\|\s*`([^`]+)`\s*\|", ln)
        assert m, f"README run.json table row without a `key`: {ln}"
        keys.append(m.group(1))
    return keys


def test_readme_table_lists_every_field_and_nothing_else():
    keys = readme_keys()
    fields = RunRecord.field_names() + [VERSION_KEY]
    assert len(keys) == len(set(keys)), "a key listed twice in the README table"
    assert not set(fields) - set(keys), f"RunRecord fields missing from the README table: {sorted(set(fields) - set(keys))}"
    assert not set(keys) - set(fields), f"README table keys that RunRecord lacks: {sorted(set(keys) - set(fields))}"


def test_record_round_trips(tmp_path):
    rec = RunRecord(name="r", status="failed", reason="Lost atoms", started="2026-01-01T00:00:00",
                    spec={"name": "r", "sample": {"seed": 3}}, seed=3, plan={"dt_s": 1e-7, "stages": []},
                    stages=[{"index": 1, "label": "compress", "complete": True, "e": 0.61234567890123}],
                    resumes=[], failed_stage=None, failed_step=1234, wall_s=1.5)
    d = rec.to_dict()
    assert d[VERSION_KEY] == SCHEMA_VERSION and list(d)[0] == VERSION_KEY
    assert "summary" not in d and "code" not in d          # unset fields are not written
    assert d["failed_stage"] is None and "failed_stage" in d  # None is written as null
    assert RunRecord.from_dict(d) == rec
    path = rec.write(tmp_path)
    assert path == tmp_path / "run.json" and sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]
    assert json.loads(path.read_text()) == d
    back = RunRecord.from_directory(tmp_path)
    assert back == rec and back.to_dict() == d
    assert back.get("summary", "none") == "none" and back.summary is UNSET and not back.is_set("summary")
    assert folder_status(tmp_path) == "failed"


def test_yade_harness_record_is_a_run_record(tmp_path):
    """The cross-check's shear runs write the same record, with their engine named (``code``)."""
    rec = RunRecord(key={"spec": {"name": "s"}, "restart": "/x/stage2_equilibrate.restart"}, code="lammps",
                    remap="x", dt=2e-7, steps=100, wall_s=0.5, end_state={"q": 1.0}, history_every=10)
    rec.write(tmp_path)
    d = json.loads((tmp_path / "run.json").read_text())
    assert set(d) == {VERSION_KEY, "key", "code", "remap", "dt", "steps", "wall_s", "end_state", "history_every"}
    assert read_record(tmp_path) == rec and read_record(tmp_path / "none") is None


@pytest.mark.skipif(not COMMITTED, reason="no committed run folders")
def test_committed_version0_records_read_unchanged():
    """analysis/results/**/run.json predate record_version (version 0): every one reads, and
    writing it again changes nothing but the added version key."""
    assert len(COMMITTED) >= 10
    for path in COMMITTED:
        raw = json.loads(path.read_text())
        assert VERSION_KEY not in raw, f"{path}: expected a version-0 record"
        rec = RunRecord.read(path)
        out = rec.to_dict()
        assert out.pop(VERSION_KEY) == SCHEMA_VERSION
        assert out == raw, path
        assert rec.status == "complete" and rec.stages and rec.spec["name"] == rec.name
    assert folder_status(COMMITTED[0].parent) == "complete"


@pytest.mark.parametrize("text, match", [
    ('{"name": "r", "status": "compl', r"is not valid JSON \(.*line 1\): a damaged run record"),
    ('[1, 2]', r"is not a run record \(a JSON list, not an object\)"),
    ('{"name": "r", "colour": "red"}', r"unknown keys: colour"),
    (f'{{"{VERSION_KEY}": {SCHEMA_VERSION + 1}, "name": "r"}}', r"newer than this lammps_triax"),
    (f'{{"{VERSION_KEY}": "one"}}', r"bad record_version"),
    ('{"status": "done"}', r"unknown status 'done'"),
    ('{"stages": {"1": {}}}', r"stages is not a JSON array"),
])
def test_damaged_or_unknown_file_is_one_clear_error(tmp_path, text, match):
    (tmp_path / "run.json").write_text(text)
    with pytest.raises(RunRecordError, match=match) as err:
        RunRecord.from_directory(tmp_path)
    msg = str(err.value)
    assert "\n" not in msg and str(tmp_path / "run.json") in msg
    assert isinstance(err.value, RunFolderError)       # the CLI prints it as one line, exit 1
    assert folder_status(tmp_path) == "empty"


def test_report_of_damaged_record_is_one_line(tmp_path):
    from lammps_triax.report.runs import ReportError, read_run
    (tmp_path / "run.json").write_text("{")
    with pytest.raises(ReportError, match="not valid JSON") as err:
        read_run(tmp_path)
    assert "\n" not in str(err.value)


@pytest.mark.skipif(not COMMITTED, reason="no committed run folders")
def test_reuse_keys_keep_the_values_committed_runs_recorded():
    """first_stage_key and same_run_key give the values the committed runs were matched by, so
    existing run folders and caches stay valid (the keys' values must never change silently)."""
    import warnings
    from lammps_triax.lammps.plan import build_plan
    from lammps_triax.model.specs import run_spec_from_dict
    from lammps_triax.runs.reuse import first_stage_key, same_run_key
    rec = RunRecord.read(COMMITTED[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert first_stage_key(build_plan(run_spec_from_dict(rec.spec))) == rec.first_stage_key
    copies = [(p, RunRecord.read(p)) for p in COMMITTED if RunRecord.read(p).is_set("copied_from")]
    assert copies, "no copied run among the committed ones"
    for path, copy in copies:
        src = resolve_record_path(copy.copied_from, path.parent)   # (relative: the source is committed beside it)
        assert not Path(copy.copied_from).is_absolute() and (src / "run.json").exists(), path
        assert same_run_key(RunRecord.from_directory(src).spec) == same_run_key(copy.spec), path
        assert same_run_key(copy.spec) != same_run_key(dict(copy.spec, sample={**copy.spec["sample"], "seed": -1}))


def test_one_lock_primitive_for_run_folders_and_the_cache(tmp_path):
    from lammps_triax.runs.lock import FileLock, RunLock
    with FileLock(tmp_path / "cache.lock").held_for_block() as held:
        assert held.held and FileLock(tmp_path / "cache.lock").is_locked()
        assert FileLock(tmp_path / "cache.lock").acquire(wait=False) is False
        assert "process" in FileLock(tmp_path / "cache.lock").holder()
    assert not FileLock(tmp_path / "cache.lock").is_locked()
    with RunLock(tmp_path):
        with pytest.raises(RunFolderError, match="in use by process"):
            RunLock(tmp_path).acquire()
    assert not RunLock(tmp_path).is_locked()


def test_other_run_folders_are_recorded_relative_to_the_runs_folder(tmp_path):
    """first_stage_from.folder and copied_from name no machine path: relative to the folder that
    holds the run's folder, read back against it; an absolute one (older records) stays absolute."""
    from conftest import small_spec
    from lammps_triax.runs.reuse import copy_run
    runs = tmp_path / "runs"
    assert record_path(runs / "base-1", runs / "rough-2") == "base-1"
    assert record_path(runs / "_preparation" / "runs" / "k" / "mu", runs / "g" / "r") == "../_preparation/runs/k/mu"
    assert resolve_record_path("../_preparation/runs/k/mu", runs / "g" / "r") == runs / "g" / ".." / "_preparation" / "runs" / "k" / "mu"
    assert resolve_record_path("/elsewhere/g/r", runs / "g" / "r") == Path("/elsewhere/g/r")
    # copy_run, on a complete record of the same spec (no simulation needed)
    spec = small_spec("plain", n=150)
    src = runs / "plain" / "plain"
    src.mkdir(parents=True)
    RunRecord(name="plain", status="complete", spec=spec.to_dict(), stages=[]).write(src)
    (src / "history.csv").write_text("step\n0\n")
    rec = copy_run(src, spec.replace(name="twin"), runs / "twin" / "twin")
    assert rec["copied_from"] == "../plain/plain"
    assert resolve_record_path(rec["copied_from"], runs / "twin" / "twin").resolve() == src.resolve()
    assert str(tmp_path) not in (runs / "twin" / "twin" / "run.json").read_text()
