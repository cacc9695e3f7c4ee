"""The runs of a diagnosis as one typed table: a :class:`Run` per (purpose, test, seed), the
shear curve, the prepared void ratio and the features of each completed run.

Purposes: ``base`` (the baseline), ``sig-<mechanism>`` and ``sig-density`` (signature sweeps),
``cal<i>`` (calibration evaluation i), ``after`` (the calibrated model on the held-out tests).
"""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import pandas as pd

from lammps_triax.model.specs import RunSpec


@dataclass(frozen=True, eq=False)
class Run:
    """One completed simulation of a measured test."""

    purpose: str            # base, sig-<mechanism>, sig-density, cal<i>, after
    test_id: str
    seed: int
    spec: RunSpec
    folder: Path
    curve: pd.DataFrame     # the shear stage in the common schema (strains from its start)
    e_prep: float           # void ratio of the prepared specimen (end of the compress stage)
    features: dict          # :func:`~.curves.curve_features` of the curve cut at the test's strain


class RunTable:
    """Every completed run of a study; a later run of the same (purpose, test, seed) replaces the earlier."""

    def __init__(self) -> None:
        self._rows: dict[tuple[str, str, int], Run] = {}

    def add(self, run: Run) -> None:
        self._rows[(run.purpose, run.test_id, run.seed)] = run

    def get(self, purpose: str, test_id: str, seed: int) -> Optional[Run]:
        return self._rows.get((purpose, test_id, seed))

    def has(self, purpose: str, test_id: str, seed: int) -> bool:
        return (purpose, test_id, seed) in self._rows

    def __getitem__(self, key: tuple[str, str, int]) -> Run:
        return self._rows[key]

    def __len__(self) -> int:
        return len(self._rows)

    def __iter__(self) -> Iterator[Run]:
        return iter(self._rows.values())

    def rows(self, purpose: Optional[str] = None, test_id: Optional[str] = None) -> list[Run]:
        return [r for r in self._rows.values() if (purpose is None or r.purpose == purpose)
                and (test_id is None or r.test_id == test_id)]

    def purposes(self) -> list[str]:
        return list(dict.fromkeys(r.purpose for r in self._rows.values()))

    def seeds(self, purpose: str, test_id: str, seeds: Sequence[int]) -> list[int]:
        """The seeds among ``seeds`` whose run (purpose, test) completed, in that order."""
        return [s for s in seeds if (purpose, test_id, s) in self._rows]

    def curves(self, purpose: str, test_id: str, seeds: Sequence[int]) -> list[pd.DataFrame]:
        return [self._rows[(purpose, test_id, s)].curve for s in self.seeds(purpose, test_id, seeds)]

    def features(self, purpose: str, test_id: str, seed: int) -> dict:
        return self._rows[(purpose, test_id, seed)].features

    def e_prep(self, purpose: str, test_id: str, seed: int) -> float:
        return self._rows[(purpose, test_id, seed)].e_prep
