"""Programs: TOML files describing one or many runs.

A program has a base (tables ``material``, ``grading``, ``sample``, ``numerics``,
``output`` and the ``stages`` array) and an optional ``runs`` array; each run table is
merged over the base (nested tables merge key by key, ``stages`` replaces the list
unless the run gives ``stage_overrides``, a table of ``{index = {key = value}}``)::

    name = "quick"
    [sample]
    n = 300
    [[stages]]
    kind = "compress"
    [[stages]]
    kind = "drained"
    eps_a_end = 0.10
    [[runs]]
    name = "loose"
    sample = { mu_prep = 0.51 }     # the loosest preparation (model.constants.MU_LOOSE)

``seeds = [1, 2, 3]`` in the base or a run repeats it once per seed (names get ``_s<seed>``).
"""
from __future__ import annotations

import copy
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lammps_triax.model.specs import RunSpec, check_rate_or_inertial_number, run_spec_from_dict
from lammps_triax.model.validation import SpecError, unknown_key_error

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PROGRAM_KEYS = {"name", "description", "material", "grading", "sample", "stages", "numerics", "output", "runs",
                "seeds", "compare_with", "notes"}
RUN_KEYS = PROGRAM_KEYS - {"runs", "description"} | {"stage_overrides"}


@dataclass
class Program:
    name: str
    description: str
    runs: list[RunSpec]
    source: str = ""
    raw: dict = field(default_factory=dict)


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _expand_seeds(d: dict, key: str) -> list[dict]:
    seeds = d.pop("seeds", None)
    if seeds is None:
        return [d]
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise SpecError(f"{key}.seeds: expected a non-empty list of integers, got {seeds!r}")
    out = []
    for s in seeds:
        r = copy.deepcopy(d)
        r.setdefault("sample", {})["seed"] = s
        r["name"] = f"{r.get('name', 'run')}_s{s}"
        out.append(r)
    return out


def program_from_dict(data: dict, source: str = "") -> Program:
    for k in data:
        if k not in PROGRAM_KEYS:
            raise unknown_key_error("program", k, PROGRAM_KEYS)
    base = {k: v for k, v in data.items() if k not in ("runs", "description")}
    name = str(data.get("name", Path(source).stem or "program"))
    base.setdefault("name", name)
    runs_raw = data.get("runs")
    if runs_raw is None:
        run_dicts = [base]
    else:
        if not isinstance(runs_raw, list) or not runs_raw:
            raise SpecError("program.runs: expected a non-empty array of run tables ([[runs]])")
        run_dicts = []
        for i, r in enumerate(runs_raw):
            if not isinstance(r, dict):
                raise SpecError(f"runs[{i}]: expected a table")
            for k in r:
                if k not in RUN_KEYS:
                    raise unknown_key_error(f"runs[{i}]", k, RUN_KEYS)
            if "name" not in r:
                raise SpecError(f"runs[{i}].name: every run needs a name")
            r = dict(r)
            overrides = r.pop("stage_overrides", None)
            merged = _merge(base, r)
            if overrides:
                stages = copy.deepcopy(merged.get("stages", []))
                if not isinstance(overrides, dict):
                    raise SpecError(f"runs[{i}].stage_overrides: expected a table of {{index = {{key = value}}}}, "
                                    f"got {overrides!r}")
                for idx, changes in overrides.items():
                    if not str(idx).strip().lstrip("-").isdigit():
                        raise SpecError(f"runs[{i}].stage_overrides: key {idx!r} is not a stage index (0, 1, ...)")
                    if not isinstance(changes, dict):
                        raise SpecError(f"runs[{i}].stage_overrides.{idx}: expected a table of stage keys, got {changes!r}")
                    j = int(idx)
                    if not 0 <= j < len(stages):
                        raise SpecError(f"runs[{i}].stage_overrides: no stage {j} (there are {len(stages)})")
                    stages[j].update(changes)
                merged["stages"] = stages
            run_dicts.append(merged)
    expanded: list[tuple[str, dict]] = []
    for i, r in enumerate(run_dicts):
        key = f"runs[{i}]" if runs_raw is not None else "program"
        for rr in _expand_seeds(dict(r), key):
            expanded.append((key, rr))
    specs = []
    for key, r in expanded:
        r = {k: v for k, v in r.items() if k != "stage_overrides"}
        for j, st in enumerate(r.get("stages") or []):
            check_rate_or_inertial_number(st, f"{key + '.' if key != 'program' else ''}stages[{j}]")
        specs.append(run_spec_from_dict(r, prefix=key if key != "program" else ""))
    names = [s.name for s in specs]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise SpecError(f"program: run names must be unique, repeated: {', '.join(sorted(dup))}")
    return Program(name=name, description=str(data.get("description", "")), runs=specs, source=source, raw=data)


def load_program(path) -> Program:
    path = Path(path)
    if not path.exists():
        raise SpecError(f"program file not found: {path}")
    if not path.is_file():
        raise SpecError(f"{path} is a folder, not a program file (TOML)")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(f"{path}: not a text program (TOML must be UTF-8; byte {exc.start} is not)") from None
    except OSError as exc:
        raise SpecError(f"{path}: cannot read the program: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from None
    if not data:
        raise SpecError(f"{path}: the program is empty (give at least its [[stages]]; programs/quick.toml is an example)")
    return program_from_dict(data, source=str(path))
