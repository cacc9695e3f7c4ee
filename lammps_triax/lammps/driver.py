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

from lammps_triax.lammps.mpi import lammps_module, mpi_rank_size
from lammps_triax.lammps import kinematics, signals
from lammps_triax.lammps.plan import STATE_VARS, RunPlan, StagePlan, write_cloud_data
from lammps_triax.lammps.render import render_after_chunk, render_save_stage, render_setup, render_stage_begin, render_stage_end


class RunFailed(RuntimeError):
    """A stage stopped: lost atoms, NaN, a servo that never converged, a blown-up contact."""

    def __init__(self, stage: Optional[StagePlan], reason: str, step: Optional[int] = None):
        self.stage = stage
        self.reason = reason
        self.step = step      # the step the failure was detected at (None: unknown)
        where = f"stage {stage.index} ({stage.label})" if stage else "setup"
        at = f" at step {step}" if step is not None else ""
        super().__init__(f"{where} failed{at}: {reason}")


@contextlib.contextmanager
def working_directory(path: Path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)




@dataclass
class StageResult:
    index: int
    label: str
    steps: int
    wall_s: float
    state: dict = field(default_factory=dict)


class LammpsSession:
    """One LAMMPS instance running one plan in a run folder (the folder is the cwd while it runs)."""

    def __init__(self, plan: RunPlan, run_dir: Path, log_name: str = "log.lammps", log_append: bool = False):
        self.plan = plan
        self.run_dir = Path(run_dir)
        self.ctx = plan.context()
        self.ctx["restart_each_stage"] = plan.spec.output.restart_each_stage
        self.max_overlap = plan.spec.numerics.max_overlap
        self.ke_jump = plan.spec.numerics.ke_jump
        self.rank, self.size = mpi_rank_size()
        lm = lammps_module()
        with working_directory(self.run_dir):
            # a resumed run appends to the log of the interrupted one instead of overwriting it
            self.lmp = lm.lammps(cmdargs=["-log", "none" if log_append else log_name, "-screen", "none", "-nocite"])
            if log_append:
                self.lmp.command(f"log {log_name} append")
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
        self._stage_execute(stage, render_stage_begin(stage, self.ctx))
        # remap = affine: the stage's per-atom kinematics forces come from a Python callback
        self._kinematics = kinematics.attach(self.lmp, self.ctx)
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
                raise RunFailed(stage, _lammps_message(exc), self._step_or_none()) from None
            self._callback_error(stage)
            signals.check()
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
            raise RunFailed(stage, f"did not reach its end criterion within its budget of {stage.budget} steps "
                                   f"(stages[{stage.index - 1}].max_steps; servo never converged? sxx, syy, szz = "
                                   f"{st['sxx']:.4g}, {st['syy']:.4g}, {st['szz']:.4g} Pa, unbalanced force "
                                   f"{st['ub']:.3g})", self.step())
        state = self.state()
        steps = self.step() - s0
        self._stage_execute(stage, render_stage_end(stage, self.ctx))
        self._stage_execute(stage, render_save_stage(stage, self.ctx))
        return StageResult(stage.index, stage.label, steps, time.perf_counter() - t0, state)

    def _callback_error(self, stage: StagePlan) -> None:
        """Re-raise what the kinematics callback caught during the chunk (SIGTERM as itself)."""
        err = self._kinematics.error if self._kinematics is not None else None
        if err is None:
            return
        self._kinematics.error = None
        if isinstance(err, (SystemExit, KeyboardInterrupt)):
            raise err
        raise RunFailed(stage, f"the affine-kinematics callback failed: {type(err).__name__}: {err}", self.step()) from err

    def _step_or_none(self) -> Optional[int]:
        """The current step, also after a LAMMPS error (None if LAMMPS cannot tell)."""
        with contextlib.suppress(Exception):
            return self.step()
        return None

    def _stage_execute(self, stage: StagePlan, text: str) -> None:
        try:
            self.execute(text)
        except Exception as exc:  # noqa: BLE001 - a LAMMPS error in a stage's begin/end blocks
            raise RunFailed(stage, _lammps_message(exc), self._step_or_none()) from None

    def _guards(self, stage: StagePlan, ke_ref: Optional[float]) -> Optional[float]:
        """Checks the deck cannot make cheaply: NaN, lost atoms, overlap size and kinetic-energy jumps."""
        step = self.step()
        for name in ("p", "q", "e", "ke"):
            v = self.var(name)
            if not math.isfinite(v):
                raise RunFailed(stage, f"{name} is {v}: the state blew up (time step or loading too large?)", step)
        natoms = self.lmp.get_natoms()
        if natoms != self.plan.n:  # thermo_modify lost error catches this on thermo steps too
            raise RunFailed(stage, f"lost atoms: {natoms} of {self.plan.n} left", step)
        # the overlap check reads this rank's atoms only; under MPI every rank must take the same
        # decision, so it runs in serial runs only (the NaN and kinetic-energy checks are global)
        ov = self.max_overlap_ratio() if self.size == 1 else 0.0
        if ov > self.max_overlap:
            raise RunFailed(stage, f"largest overlap is {ov:.3g} of the smaller radius of its contact (limit "
                                   f"numerics.max_overlap = {self.max_overlap}): the time step or the loading is too large",
                            step)
        ke = self.var("ke")
        if ke_ref is not None and ke_ref > 0 and ke > self.ke_jump * ke_ref and ke > 1e-12:
            raise RunFailed(stage, f"kinetic energy jumped from {ke_ref:.3g} J to {ke:.3g} J in one chunk (more than "
                                   f"numerics.ke_jump = {self.ke_jump:g} times its largest value so far)", step)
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


#: what a LAMMPS error usually means in a DEM triaxial run (appended to its message)
_LAMMPS_HINTS = {
    "Lost atoms": "particles flew out of the cell: the time step or the loading rate is too large",
    "Final box dimension": "the cell collapsed: the loading rate or the stage length is too large",
    "Out of range atoms": "the state blew up: the time step or the loading rate is too large",
    "Non-numeric variable value": "a measured value is NaN: the state blew up (time step or loading rate too large?)",
    "fix-id guard ": "a stress or the kinetic energy is NaN: the state blew up (time step or loading rate too large?)",
    # templates/cycling.j2
    "cy_leg_budget": "a cyclic loading leg used its whole reversal budget (leg_max_strain) without the load "
                     "reaching the amplitude: the sample cannot carry it any more; add the strain criterion to "
                     "stop_on, or raise leg_max_strain, or lower the amplitude",
}


def _lammps_message(exc: Exception) -> str:
    msg = str(exc).strip().replace("\n", " ")
    for key, hint in _LAMMPS_HINTS.items():
        if key in msg:
            return f"{msg} ({hint})"
    return msg
