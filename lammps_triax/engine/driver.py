"""The Python-driven run: renders the templates and feeds them to the ``lammps`` module.

Each stage is its template's ``begin`` block, a chunked run (``run n start S stop E``, the
first chunk with ``pre yes``, the rest ``pre no post no``; with start/stop spanning the
stage the result is bitwise identical to one long run), and the ``end`` block.  Between
chunks the driver evaluates the stage's ``done`` variable (defined in the template, so the
exported deck uses the very same criterion), applies run-time guards and shows progress.
Everything executed is appended to ``input.lmp`` in the run folder.
"""
from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .._mpi import lammps_module, mpi_rank_size
from .plan import RunPlan, StagePlan, write_cloud_data
from .render import render_after_chunk, render_save_stage, render_setup, render_stage_begin, render_stage_end


class RunFailed(RuntimeError):
    """A stage stopped: lost atoms, NaN, a servo that never converged, a blown-up contact."""

    def __init__(self, stage: Optional[StagePlan], reason: str):
        self.stage = stage
        self.reason = reason
        where = f"stage {stage.index} ({stage.label})" if stage else "setup"
        super().__init__(f"{where} failed: {reason}")


@contextlib.contextmanager
def working_directory(path: Path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


STATE_VARS = ("eps_a", "eps_v", "e", "p", "q", "sxx", "syy", "szz", "Z", "Zm", "ub")


@dataclass
class StageResult:
    index: int
    label: str
    steps: int
    wall_s: float
    state: dict = field(default_factory=dict)


class LammpsSession:
    """One LAMMPS instance running one plan in a run folder (the folder is the cwd while it runs)."""

    def __init__(self, plan: RunPlan, run_dir: Path, log_name: str = "log.lammps"):
        self.plan = plan
        self.run_dir = Path(run_dir)
        self.ctx = plan.context()
        self.ctx["restart_each_stage"] = plan.spec.output.restart_each_stage
        self.max_overlap = plan.spec.numerics.max_overlap
        self.ke_jump = plan.spec.numerics.ke_jump
        self.rank, self.size = mpi_rank_size()
        lm = lammps_module()
        with working_directory(self.run_dir):
            self.lmp = lm.lammps(cmdargs=["-log", log_name, "-screen", "none", "-nocite"])
        self._input = self.run_dir / "input.lmp"

    # -- low level -------------------------------------------------------------------
    def execute(self, text: str) -> None:
        """Run LAMMPS commands (and keep them in input.lmp)."""
        if self.rank == 0:
            with open(self._input, "a") as f:
                f.write(text if text.endswith("\n") else text + "\n")
        with working_directory(self.run_dir):
            self.lmp.commands_string(text)

    def var(self, name: str) -> float:
        return float(self.lmp.extract_variable(name))

    def step(self) -> int:
        return int(self.lmp.get_thermo("step"))

    def state(self) -> dict:
        return {k: self.var(k) for k in STATE_VARS}

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.lmp.close()

    # -- setup and stages ----------------------------------------------------------------
    def setup(self, data_file: str = "cloud.data") -> None:
        if self.rank == 0:
            write_cloud_data(self.run_dir / data_file, self.plan)
            self._input.write_text("")
        self.execute(render_setup(self.plan, self.ctx))
        n = self.lmp.get_natoms()
        if n != self.plan.n:
            raise RunFailed(None, f"only {n} of {self.plan.n} particles were read")

    def run_stage(self, stage: StagePlan, progress: Optional[Callable[[StagePlan, int, dict], None]] = None) -> StageResult:
        t0 = time.perf_counter()
        self.execute(render_stage_begin(stage, self.ctx))
        s0 = self.step()
        s1 = s0 + stage.budget
        first = True
        ke_ref = None
        after = render_after_chunk(stage, self.ctx).strip()
        while True:
            n = min(stage.chunk, s1 - self.step())
            if n <= 0:
                break
            opts = "post no" if first else "pre no post no"
            try:
                self.execute(f"run {n} start {s0} stop {s1} {opts}")
            except Exception as exc:  # LAMMPS errors (fix halt, lost atoms, ...) arrive as exceptions
                raise RunFailed(stage, _lammps_message(exc)) from None
            first = False
            if after:
                self.execute(after)
            ke_ref = self._guards(stage, ke_ref)
            done = self.var("done") > 0.5
            if progress:
                progress(stage, self.step() - s0, {"eps_a": self.var("eps_a"), "p": self.var("p")})
            if done:
                break
        if self.var("done") <= 0.5:
            st = self.state()
            raise RunFailed(stage, f"did not reach its end criterion within {stage.budget} steps "
                                   f"(servo never converged? sxx, syy, szz = {st['sxx']:.4g}, {st['syy']:.4g}, "
                                   f"{st['szz']:.4g} Pa, unbalanced force {st['ub']:.3g})")
        state = self.state()
        steps = self.step() - s0
        self.execute(render_stage_end(stage, self.ctx))
        self.execute(render_save_stage(stage, self.ctx))
        return StageResult(stage.index, stage.label, steps, time.perf_counter() - t0, state)

    def _guards(self, stage: StagePlan, ke_ref: Optional[float]) -> Optional[float]:
        """Checks the deck cannot make cheaply: overlap size and kinetic-energy jumps."""
        p = self.var("p")
        if not math.isfinite(p):
            raise RunFailed(stage, f"mean stress is {p}")
        ov = self.max_overlap_ratio()
        if ov > self.max_overlap:
            raise RunFailed(stage, f"largest overlap is {ov:.3g} of the smaller radius of its contact (limit {self.max_overlap}): "
                                   "the time step or the loading is too large")
        ke = self.var("ke")
        if ke_ref is not None and ke_ref > 0 and ke > self.ke_jump * ke_ref and ke > 1e-12:
            raise RunFailed(stage, f"kinetic energy jumped from {ke_ref:.3g} J to {ke:.3g} J in one chunk")
        return ke if ke_ref is None else max(ke_ref, ke)

    def max_overlap_ratio(self) -> float:
        """max over contacts of the overlap over the smaller radius, (r1 + r2 − |x1 − x2|) / min(r1, r2)."""
        lm = lammps_module()
        rows = self.lmp.extract_compute("ovd", lm.LMP_STYLE_LOCAL, lm.LMP_SIZE_ROWS)
        if not rows:
            return 0.0
        dist = np.array(self.lmp.numpy.extract_compute("ovd", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_VECTOR), copy=True)
        ids = np.array(self.lmp.numpy.extract_compute("ovp", lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY), copy=True)
        nloc = self.lmp.extract_setting("nlocal")
        tags = self.lmp.numpy.extract_atom("id")[:nloc]
        rad = self.lmp.numpy.extract_atom("radius")[:nloc]
        lookup = np.full(2 * int(self.plan.n) + 2, np.nan)
        lookup[tags] = rad
        ids = ids.astype(int).reshape(-1, 2)
        r1, r2 = lookup[ids[:, 0]], lookup[ids[:, 1]]
        ok = np.isfinite(r1) & np.isfinite(r2)
        if not ok.any():
            return 0.0
        return float(np.max((r1[ok] + r2[ok] - dist[ok]) / np.minimum(r1[ok], r2[ok])))


def _lammps_message(exc: Exception) -> str:
    msg = str(exc).strip()
    return msg.replace("\n", " ")
