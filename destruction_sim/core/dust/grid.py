"""Regular cubic-cell grid for the dust fluid (DustGrid.msg geometry)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Grid:
    """Cell (i, j, k) spans origin + [i, i+1) x [j, j+1) x [k, k+1) times cell_size.

    origin: (3,) m, world min corner; cell_size: m; dims: (nx, ny, nz).
    Flat index of a cell: i + nx * (j + ny * k) (x fastest).
    """

    origin: np.ndarray
    cell_size: float
    dims: tuple

    def __post_init__(self):
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.cell_size = float(self.cell_size)
        self.dims = tuple(int(d) for d in self.dims)
        if self.cell_size <= 0 or min(self.dims) < 2:
            raise ValueError("grid needs cell_size > 0 and at least 2 cells per axis")

    @property
    def shape_zyx(self):
        """Shape of the C-ordered internal arrays (nz, ny, nx)."""
        nx, ny, nz = self.dims
        return (nz, ny, nx)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.dims))

    @property
    def cell_volume(self) -> float:
        return self.cell_size ** 3

    @property
    def lo(self) -> np.ndarray:
        return self.origin.copy()

    @property
    def hi(self) -> np.ndarray:
        return self.origin + self.cell_size * np.asarray(self.dims, dtype=np.float64)

    def cell_of(self, points) -> np.ndarray:
        """(K, 3) int (i, j, k) of the cell containing (nearest to) each point, clamped to the grid."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        ijk = np.floor((p - self.origin) / self.cell_size).astype(np.int64)
        return np.clip(ijk, 0, np.asarray(self.dims) - 1)

    def flat_index(self, ijk) -> np.ndarray:
        ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
        nx, ny, _ = self.dims
        return ijk[:, 0] + nx * (ijk[:, 1] + ny * ijk[:, 2])

    def cell_centres(self, ijk) -> np.ndarray:
        return self.origin + (np.asarray(ijk, dtype=np.float64) + 0.5) * self.cell_size

    @staticmethod
    def fit_to_scene(lo, hi, resolution: int = 64, margin: float = 0.1, cubic: bool = True,
                     floor_z=None) -> "Grid":
        """Grid around the box [lo, hi] (m).

        margin: fraction of the largest extent added on every side.  cubic=True
        gives resolution^3 cells (the paper's 64^3); cubic=False keeps cubic cells
        and gives the longest axis ``resolution`` cells.  floor_z: if given, the
        grid's bottom face is put on the floor (z = floor_z), where the dust
        solver applies its free-slip floor.
        """
        lo = np.asarray(lo, dtype=np.float64).reshape(3).copy()
        hi = np.asarray(hi, dtype=np.float64).reshape(3).copy()
        if np.any(hi < lo):
            raise ValueError("fit_to_scene: hi < lo")
        ext = hi - lo
        big = max(float(ext.max()), 1e-6)
        lo -= margin * big
        hi += margin * big
        if floor_z is not None:
            lo[2] = float(floor_z)
        ext = hi - lo
        size = float(ext.max())
        h = size / resolution
        centre = 0.5 * (lo + hi)
        if cubic:
            dims = (resolution,) * 3
        else:
            dims = tuple(int(max(2, np.ceil(e / h - 1e-9))) for e in ext)
        origin = centre - 0.5 * h * np.asarray(dims, dtype=np.float64)
        if floor_z is not None:
            origin[2] = float(floor_z)
        return Grid(origin=origin, cell_size=h, dims=dims)
