"""Random non-overlapping cloud of spheres in a periodic or walled cube.

Random sequential addition, largest spheres first (they are hardest to place), with a
cell list so each trial checks only nearby spheres.  Unlike ``create_atoms random ...
overlap``, which silently inserts fewer atoms than asked, this either places every
particle or raises :class:`CloudError`.
"""
from __future__ import annotations

import numpy as np


class CloudError(RuntimeError):
    pass


def random_cloud(diameters: np.ndarray, side: float, seed: int, periodic: bool = True,
                 max_tries: int = 2000) -> np.ndarray:
    """Centres (N×3, in [0, side)) of non-overlapping spheres with the given diameters.

    Returned in the order of ``diameters``.  Walls (``periodic=False``) keep every sphere
    fully inside the cube.
    """
    d = np.asarray(diameters, float)
    n = len(d)
    rng = np.random.default_rng(seed)
    order = np.argsort(-d, kind="stable")
    dmax = float(d.max())
    ncell = max(1, int(side // dmax))
    csize = side / ncell
    cells: dict[tuple[int, int, int], list[int]] = {}
    pos = np.zeros((n, 3))
    placed = np.zeros(n, bool)
    for idx in order:
        r = 0.5 * d[idx]
        lo, hi = (0.0, side) if periodic else (r, side - r)
        for _ in range(max_tries):
            x = lo + rng.random(3) * (hi - lo)
            c = (x // csize).astype(int) % ncell
            neigh = []
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        key = ((c[0] + dx) % ncell, (c[1] + dy) % ncell, (c[2] + dz) % ncell)
                        neigh.extend(cells.get(key, ()))
            if neigh:
                nb = np.fromiter(set(neigh), int)
                dv = pos[nb] - x
                if periodic:
                    dv -= side * np.round(dv / side)
                gap = np.sqrt((dv**2).sum(1)) - 0.5 * (d[nb] + d[idx])
                if (gap < 0).any():
                    continue
            pos[idx] = x % side if periodic else x
            placed[idx] = True
            cells.setdefault(tuple(c), []).append(idx)
            break
        else:
            raise CloudError(
                f"could only place {placed.sum()} of {n} particles in a {side:.4g} m cube after "
                f"{max_tries} tries for one sphere: lower the cloud solid fraction (larger side or fewer particles)")
    return pos
