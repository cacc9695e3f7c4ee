"""Jinja2 rendering of the LAMMPS inputs in ``templates/``.

The Python driver and the exported deck render the same pieces: ``setup.lmp.j2`` and, for
each stage, the ``begin``/``end`` macros of its stage template.  Only the loop that runs a
stage in chunks differs: the driver runs it from Python (to show progress and apply
guards), the deck uses the ``chunk_loop`` macro (``label``/``jump``).
"""
from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import jinja2

from lammps_triax.lammps.plan import RunPlan, StagePlan


def templates_dir() -> Path:
    """``$LAMMPS_TRIAX_TEMPLATES``, else the copy an installed wheel carries (``lammps_triax/_templates``,
    setup.py), else the checkout's top-level ``templates/`` (editable install, source tree)."""
    env = os.environ.get("LAMMPS_TRIAX_TEMPLATES")
    if env:
        return Path(env)
    package = Path(__file__).resolve().parents[1]
    installed = package / "_templates"
    return installed if installed.is_dir() else package.parent / "templates"


def _g(x) -> str:
    """Number for LAMMPS input: full precision, no trailing noise."""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    return f"{float(x):.12g}"


@lru_cache(maxsize=None)
def environment() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir())), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
                             autoescape=False)
    env.filters["g"] = _g
    return env


def _module(name: str, ctx: dict):
    return environment().get_template(name).make_module({"ctx": ctx})


def render_setup(plan: RunPlan, ctx: dict) -> str:
    return environment().get_template("setup.lmp.j2").render(ctx=ctx)


def render_stage_begin(stage: StagePlan, ctx: dict) -> str:
    return str(_module(stage.template, ctx).begin(stage))


def render_stage_end(stage: StagePlan, ctx: dict) -> str:
    return str(_module(stage.template, ctx).end(stage))


def render_after_chunk(stage: StagePlan, ctx: dict) -> str:
    return str(_module(stage.template, ctx).after_chunk(stage))


def render_save_stage(stage: StagePlan, ctx: dict) -> str:
    return str(_module("macros.j2", ctx).save_stage(stage))


def render_deck(plan: RunPlan, ctx: dict, stages=None) -> str:
    """The whole run (or ``stages`` of it) as one plain LAMMPS input (for ``lmp -in``).

    With ``ctx["restart_file"]`` set the deck continues from that restart, as the driver's
    ``runner.continue_from_restart`` does (export's serial-preparation split)."""
    ctx = {**ctx, "affine_forces": "variables"}  # no Python callback in a plain deck (templates/kinematics.j2)
    return environment().get_template("deck.lmp.j2").render(ctx=ctx, plan=plan,
                                                            stages=plan.stages if stages is None else stages)
