"""Run folders: one run of a spec, its outputs, status, lock and resume.

A run folder holds ``run.json`` (spec, versions, numerics, status, stage summaries),
``history.csv`` (one row per output interval, stages separated by ``#`` comment lines),
``input.lmp`` (everything LAMMPS executed), ``cloud.data`` (the initial cloud),
``log.lammps``, one restart file per completed stage and the dumps.

Status is ``running`` / ``complete`` / ``failed`` (with the reason).  A second process
writing into the same folder is refused (lock file); a complete run is never overwritten
without ``force``; ``resume`` continues a failed or interrupted run from its last
completed stage (restart file), truncating the history to that stage's end.
"""
from __future__ import annotations

import datetime as _dt
import importlib.metadata as md
import os
import platform
import shutil
import subprocess
import time
from dataclasses import asdict
from pathlib import Path
from typing import Optional

from .. import __version__
from .._mpi import mpi_rank_size
from ..io import atomic_write_json, atomic_write_text, read_json
from ..specs import RunSpec
from .driver import LammpsSession, RunFailed
from .plan import RunPlan, build_plan, prep_friction


class RunFolderError(RuntimeError):
    pass


class RunLock:
    """Exclusive lock on a run folder (``.lock`` created with O_EXCL; stale locks of dead pids are taken over)."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / ".lock"
        self.held = False

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                self.held = True
                return
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or "0")
                except (OSError, ValueError):
                    pid = 0
                if pid and _pid_alive(pid):
                    raise RunFolderError(f"{self.path.parent} is in use by process {pid} (remove {self.path} "
                                         "if that process is gone)") from None
                self.path.unlink(missing_ok=True)
        raise RunFolderError(f"could not lock {self.path.parent}")

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def git_hash() -> Optional[str]:
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=5).stdout.strip()
            return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def versions(lmp=None) -> dict:
    pk = {}
    for name in ("lammps", "mpich", "numpy", "pandas", "jinja2", "MDAnalysis", "matplotlib", "scipy"):
        try:
            pk[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    out = {"lammps_triax": __version__, "lammps_triax_git": git_hash(), "python": platform.python_version(),
           "packages": pk, "host": platform.node(), "machine": platform.machine()}
    if lmp is not None:
        out["lammps_version"] = lmp.version()
        out["lammps_packages"] = list(lmp.installed_packages)
    return out


def plan_record(plan: RunPlan) -> dict:
    c = plan.classes
    return {
        "n": plan.n, "cloud_side_m": plan.side, "cloud_solid_fraction": c.solid_volume() / plan.side**3,
        "size_classes": {"diameter_m": c.diameters.tolist(), "count": c.counts.tolist(), "basis": plan.spec.grading.basis},
        "d50_dem_m": plan.d50, "solid_volume_m3": c.solid_volume(),
        "dt_s": plan.dt, "dt_scale_s": plan.dt_scale, "dt_over_scale": plan.dt / plan.dt_scale,
        "friction_prep": prep_friction(plan.spec),
        "stages": [{"index": s.index, "kind": s.kind, "label": s.label, "budget_steps": s.budget,
                    "rate": s.rate, **{k: v for k, v in s.params.items()}} for s in plan.stages],
        "warnings": plan.warnings,
    }


def _friction_after(plan: RunPlan, stage_index: int) -> float:
    mu = prep_friction(plan.spec)
    for s in plan.stages[:stage_index]:
        if s.params.get("friction") is not None:
            mu = s.params["friction"]
    return mu


def truncate_history(path: Path, last_step: int) -> None:
    """Keep the header, comment lines and rows with step ≤ last_step (for resume)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        head = line.split(",", 1)[0]
        if line.startswith("#") or not head.strip().lstrip("-").isdigit() or int(head) <= last_step:
            keep.append(line)
    atomic_write_text(path, "\n".join(keep) + "\n")


def run_spec(spec: RunSpec, folder, force: bool = False, resume: bool = False, progress: bool = True,
             plan: Optional[RunPlan] = None) -> dict:
    """Run one spec in ``folder``; returns the run record (also in run.json).

    Raises RunFailed (after recording status 'failed' and keeping every file) when a stage fails.
    """
    folder = Path(folder)
    rank, _ = mpi_rank_size()
    plan = plan or build_plan(spec)
    record_path = folder / "run.json"
    previous = read_json(record_path) if record_path.exists() else None
    if previous and previous.get("status") == "complete" and not force:
        if resume:
            return previous
        raise RunFolderError(f"{folder} holds a complete run; use --force to overwrite or --resume to skip it")
    lock = RunLock(folder) if rank == 0 else None
    if lock:
        lock.acquire()
    try:
        start_stage = 1
        done_stages: list[dict] = []
        if resume and previous and previous.get("spec") == spec.to_dict():
            done_stages = [s for s in previous.get("stages", []) if s.get("complete")]
            while done_stages and not (folder / done_stages[-1]["restart"]).exists():
                done_stages.pop()
            start_stage = len(done_stages) + 1
        elif previous and not force and not resume:
            raise RunFolderError(f"{folder} holds a {previous.get('status')} run; use --resume to continue it "
                                 "or --force to start again")
        if start_stage == 1 and rank == 0:
            _clean(folder)
        folder.mkdir(parents=True, exist_ok=True)
        record = {
            "name": spec.name, "status": "running", "reason": None,
            "started": _dt.datetime.now().isoformat(timespec="seconds"),
            "spec": spec.to_dict(), "seed": spec.sample.seed, "plan": plan_record(plan),
            "mpi_ranks": mpi_rank_size()[1], "stages": done_stages, "resumed_from_stage": start_stage if start_stage > 1 else None,
        }
        t0 = time.perf_counter()
        session = LammpsSession(plan, folder)
        record["versions"] = versions(session.lmp)
        write = (lambda: atomic_write_json(record_path, record)) if rank == 0 else (lambda: None)
        write()
        bar = _ProgressBar(plan, enabled=progress and rank == 0)
        try:
            if start_stage == 1:
                session.setup()
            else:
                last = done_stages[-1]
                truncate_history(folder / "history.csv", int(last["end_step"]))
                session.ctx["restart_file"] = last["restart"]
                session.ctx["friction_prep"] = _friction_after(plan, start_stage - 1)
                session.execute(_render_restart_setup(plan, session.ctx))
            for stage in plan.stages[start_stage - 1:]:
                res = session.run_stage(stage, progress=bar.update)
                bar.close_stage()
                summary = {"index": res.index, "label": res.label, "kind": stage.kind, "steps": res.steps,
                           "end_step": session.step(), "wall_s": res.wall_s, "complete": True,
                           "restart": f"stage{stage.index}_{stage.label}.restart", **res.state}
                record["stages"].append(summary)
                write()
            record["status"] = "complete"
        except RunFailed as exc:
            record["status"] = "failed"
            record["reason"] = str(exc)
            raise
        except KeyboardInterrupt:
            record["status"] = "failed"
            record["reason"] = "interrupted"
            raise
        finally:
            bar.close_stage()
            record["wall_s"] = time.perf_counter() - t0 + sum(0.0 for _ in ())
            record["finished"] = _dt.datetime.now().isoformat(timespec="seconds")
            write()
            session.close()
        if rank == 0:
            record["summary"] = summarise(folder, record)
            write()
        return record
    finally:
        if lock:
            lock.release()


def _render_restart_setup(plan: RunPlan, ctx: dict) -> str:
    from .render import render_setup
    return render_setup(plan, ctx)


def _clean(folder: Path) -> None:
    """Remove outputs of an earlier (forced) run, keeping unrelated files."""
    if not folder.exists():
        return
    for p in folder.iterdir():
        if p.name in ("run.json", "history.csv", "input.lmp", "cloud.data", "log.lammps", "cycles.csv") or \
                p.suffix == ".restart" or p.name.startswith("dump."):
            p.unlink()


def summarise(folder: Path, record: dict) -> dict:
    """Headline numbers of a finished run (from history.csv and the stage records)."""
    from ..history import read_history
    out: dict = {}
    st = {s["label"]: s for s in record.get("stages", [])}
    for prep in ("equilibrate", "compress"):
        if prep in st:
            out["after_compression"] = {k: st[prep][k] for k in ("e", "p", "Z", "Zm", "sxx", "syy", "szz")}
            break
    try:
        h = read_history(folder / "history.csv")
    except (OSError, ValueError):
        return out
    for label in ("drained", "undrained"):
        sh = h[h.stage == label]
        if len(sh):
            i = sh.q_kPa.idxmax()
            out[label] = {"q_peak_kPa": float(sh.q_kPa[i]), "eps_a_at_peak": float(sh.eps_a[i]),
                          "eps_a_end": float(sh.eps_a.iloc[-1]), "eps_v_end": float(sh.eps_v.iloc[-1]),
                          "p_end_kPa": float(sh.p_kPa.iloc[-1]), "q_end_kPa": float(sh.q_kPa.iloc[-1]),
                          "I_max": float(sh.I.max())}
    return out


class _ProgressBar:
    def __init__(self, plan: RunPlan, enabled: bool):
        self.plan = plan
        self.enabled = enabled
        self.bar = None
        self.stage = None

    def update(self, stage, steps_done: int, info: dict) -> None:
        if not self.enabled:
            return
        if self.stage is not stage:
            self.close_stage()
            from tqdm.auto import tqdm
            strain = "eps_a_end" in stage.params
            total = stage.params["eps_a_end"] * 100 if strain else None
            self.bar = tqdm(total=total, desc=f"{self.plan.spec.name}: {stage.label}", leave=False,
                            unit="%" if strain else " steps", disable=None, mininterval=1.0)
            self.stage = stage
            self._last = 0.0
        if "eps_a_end" in stage.params:
            val = info["eps_a"] * 100
            self.bar.update(max(val - self._last, 0))
            self._last = val
        else:
            self.bar.update(steps_done - self._last)
            self._last = steps_done
        self.bar.set_postfix(p_kPa=f"{info['p'] / 1e3:.1f}")

    def close_stage(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
            self.stage = None
