import os
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


#: the suite's compress-stage settings (see fast_compress)
FAST_COMPRESS = {"gain": 8.0, "max_rate": 8.0}


def fast_compress(**kw):
    """The suite's isotropic compression: the default servo law (rate = gain (σ − σt)/σt, capped)
    with gain 8 /s and cap 8 /s instead of 2 and 1.  The cloud, which has no contact network
    (σ ≈ 0), then closes at 8 /s instead of 1 /s: a 250-sphere compression takes 9,000-25,000
    steps instead of 60,000-112,000 (70-80 % of a test run's steps); e0 moves by -0.014 to +0.022,
    about a small sample's seed scatter.  Programs keep the default protocol."""
    from lammps_triax.model.specs import Compress
    return Compress(**(FAST_COMPRESS | kw))


def with_fast_compress(program: str) -> str:
    """A TOML program's text with the suite's settings in each compress stage (fast_compress)."""
    keys = "\n".join(f"{k} = {v!r}" for k, v in FAST_COMPRESS.items())
    return program.replace('kind = "compress"', f'kind = "compress"\n{keys}')


def tiny_program(name: str = "tiny", n: int = 150, eps_a_end: float = 0.01) -> str:
    """A TOML program of one small run: compress (the suite's settings) and a short drained shear."""
    return with_fast_compress(f"""
name = "{name}"
[sample]
n = {n}
mu_prep = 0.3
[[stages]]
kind = "compress"
[[stages]]
kind = "drained"
rate = 0.5
eps_a_end = {eps_a_end}
""")


def small_spec(name="t", n=250, mu_prep=0.3, stages=None, seed=1, **kw):
    """A small periodic sample for tests (a few hundred spheres)."""
    from lammps_triax.model.specs import Drained, Equilibrate, Output, RunSpec, Sample
    stages = stages if stages is not None else (fast_compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=0.03))
    sample = kw.pop("sample", None) or Sample(n=n, mu_prep=mu_prep, seed=seed)
    return RunSpec(name=name, sample=sample, stages=tuple(stages), output=kw.pop("output", Output(history_every=500)), **kw)


@pytest.fixture(scope="session")
def quick_runs(tmp_path_factory):
    """A loose and a dense small drained run, shared by several tests (runs once per session)."""
    from lammps_triax.runs.runner import run_spec
    base = tmp_path_factory.mktemp("quick")
    out = {}
    for label, mu in (("loose", 0.51), ("dense", 0.0)):
        from lammps_triax.model.specs import Drained, Equilibrate
        spec = small_spec(label, n=300, mu_prep=mu,
                          stages=(fast_compress(), Equilibrate(), Drained(rate=0.5, eps_a_end=0.05)))
        run_spec(spec, base / label, progress=False)
        out[label] = base / label
    return out


@pytest.fixture(scope="session")
def analysis_runs(tmp_path_factory):
    """analysis_runs(kind) → a small run with dumps at every history row (tests/analysis_runs.py),
    kind one of drained, undrained, cyclic, walls; each made once per session, when first asked for."""
    from analysis_runs import RunCache
    return RunCache(tmp_path_factory.mktemp("analysis"))


def execute_notebook(name: str, env: dict, timeout: int = 300):
    """Run ``analysis/<name>`` in a fresh kernel with ``env`` set (its parameter cell reads it);
    returns the executed notebook."""
    import nbclient
    import nbformat
    analysis = Path(__file__).resolve().parents[1] / "analysis"
    nb = nbformat.read(analysis / name, as_version=4)
    old = {k: os.environ.get(k) for k in env}
    os.environ.update({k: str(v) for k, v in env.items()})
    try:
        nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                resources={"metadata": {"path": str(analysis)}}).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return nb


#: test files that take the longest (the two halves of the hidden-effect cases: most of the suite's
#: time), collected first so that with ``-n 2 --dist loadfile`` each worker starts one of them
#: (xdist gives each worker one file, then a second to queue behind it: the third and fourth
#: files wait for them, so these are short ones) and both end near the same time, instead of
#: one worker running them in a row while the other idles
LONGEST_FIRST = ("test_hidden_effect.py", "test_hidden_effect_contact_law.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(Path(str(it.fspath)).name, len(rank)))   # stable: others keep their order
