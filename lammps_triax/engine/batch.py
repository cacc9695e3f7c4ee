"""Running a whole program: every run in its own folder, optionally several at once."""
from __future__ import annotations

import concurrent.futures as cf
import sys
import traceback
import warnings
from pathlib import Path

from ..program import load_program
from ..specs import RunSpec
from .driver import RunFailed
from .runner import RunFolderError, run_spec


def _one(spec: RunSpec, folder: Path, force: bool, resume: bool, progress: bool) -> tuple[str, str, str]:
    try:
        rec = run_spec(spec, folder, force=force, resume=resume, progress=progress)
        return spec.name, rec["status"], ""
    except (RunFailed, RunFolderError) as exc:
        return spec.name, "failed", str(exc)
    except Exception as exc:  # noqa: BLE001 - a sweep reports and goes on
        return spec.name, "failed", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"


def run_program(program_path, out, force: bool = False, resume: bool = False, jobs: int = 1,
                only=None, progress: bool = True) -> int:
    """Run a program's runs into ``out/<program name>/<run name>``; returns 0 if all complete."""
    from ..engine.plan import build_plan
    prog = load_program(program_path)
    runs = [r for r in prog.runs if not only or r.name in only]
    if only and len(runs) != len(set(only)):
        missing = set(only) - {r.name for r in runs}
        raise RunFolderError(f"no run named {', '.join(sorted(missing))} in {program_path}")
    for spec in runs:  # every spec is checked before anything runs
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            build_plan(spec)
    base = Path(out) / prog.name
    results = []
    if jobs <= 1 or len(runs) == 1:
        for spec in runs:
            results.append(_one(spec, base / spec.name, force, resume, progress))
            print(_line(results[-1]), flush=True)
    else:
        from tqdm.auto import tqdm
        with cf.ProcessPoolExecutor(max_workers=jobs) as ex, tqdm(total=len(runs), desc=prog.name, unit="run",
                                                                  disable=None) as bar:
            futs = [ex.submit(_one, spec, base / spec.name, force, resume, False) for spec in runs]
            for f in cf.as_completed(futs):
                results.append(f.result())
                bar.write(_line(results[-1]))
                bar.update()
    failed = [r for r in results if r[1] != "complete"]
    print(f"{len(results) - len(failed)} of {len(results)} runs complete in {base}", flush=True)
    return 1 if failed else 0


def _line(r) -> str:
    name, status, msg = r
    return f"{name}: {status}" + (f" — {msg.splitlines()[0]}" if msg else "")
