"""Small runs with a dump at every history row, for tests/test_analysis.py and tests/test_notebooks.py.

Made on demand, once per session (``analysis_runs`` fixture in conftest.py).  Strain-controlled
stages are sized to a whole number of history intervals, so that every stage starts on a
history row: the first frame of a stage is where dumps and rows see the same configuration
(lammps_triax.postprocess.run explains why later frames are one deformation step ahead).
"""
from __future__ import annotations

from pathlib import Path

from conftest import fast_compress, small_spec

EVERY = 500          # history_every = dump_every
RATE = 0.5           # 1/s
N = 200


def time_step() -> float:
    """Δt of the samples below (it depends on the particles only)."""
    from lammps_triax.lammps.plan import build_plan
    return build_plan(small_spec("dt", n=N, mu_prep=0.3)).dt


def spec(kind: str):
    from lammps_triax.model.specs import Cyclic, Drained, Equilibrate, Numerics, Output, Sample, Undrained
    out = Output(history_every=EVERY, dump_every=EVERY)
    prep = (fast_compress(), Equilibrate())
    if kind in ("drained", "undrained"):
        cls = Drained if kind == "drained" else Undrained
        st = cls(rate=RATE, eps_a_end=10 * EVERY * RATE * time_step())   # 10 history intervals
        # two shear stages: the second starts on a sheared state, where the check is exact again;
        # the drained run remaps the particles with the cell (remap x), the others do not
        numerics = Numerics(remap="x") if kind == "drained" else Numerics()
        return small_spec(kind, n=N, mu_prep=0.3, stages=prep + (st, st), output=out, numerics=numerics)
    if kind == "cyclic":
        return small_spec(kind, n=N, mu_prep=0.3, output=out,
                          stages=prep + (Cyclic(q_amp=30e3, rate=RATE, max_cycles=4),))
    if kind == "walls":
        # rows and dumps every 125 steps: the fast compression is 9,000 steps, and the test wants
        # 100 frames, half of them with particles in the inner box
        return small_spec(kind, n=N, output=Output(history_every=125, dump_every=125),
                          sample=Sample(n=N, boundary="walls", mu_prep=0.3),
                          stages=(fast_compress(), Drained(rate=RATE, eps_a_end=0.01)))
    raise KeyError(kind)


class RunCache:
    """run(kind) → folder of a finished small run of that kind, made at the first request."""

    def __init__(self, base: Path):
        self.base = Path(base)
        self._done: dict[str, Path] = {}

    def __call__(self, kind: str) -> Path:
        if kind not in self._done:
            from lammps_triax.runs.runner import run_spec
            folder = self.base / kind
            run_spec(spec(kind), folder, progress=False)
            self._done[kind] = folder
        return self._done[kind]
