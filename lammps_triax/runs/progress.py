"""The terminal progress bar of a run (tqdm): one bar per stage, in % axial strain or steps."""
from __future__ import annotations

from lammps_triax.lammps.plan import RunPlan


class ProgressBar:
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
