"""Regenerate the golden deck(s) after a reviewed template change:

    python3 tests/golden/update.py && git diff tests/golden
"""
from pathlib import Path

from lammps_triax.runs.export import export_program

HERE = Path(__file__).resolve().parent


def render(program: Path, out: Path) -> str:
    export_program(program, out)
    return (out / "golden" / "golden" / "in.lmp").read_text()


if __name__ == "__main__":
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        text = render(HERE / "small_drained.toml", Path(d))
    (HERE / "small_drained.in.lmp").write_text(text)
    print("wrote", HERE / "small_drained.in.lmp")
