"""The paper tablet's grid file format, generated: 225 rows x 450 columns of densities,
space-separated, in scientific notation (what ``numpy.savetxt`` writes by default), row 0 the
field's north edge. The tests read it through every path a grid takes into the product."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

ROWS, COLS = 225, 450


def tablet_grid() -> NDArray[np.float64]:
    """A blob in the north-west quarter over a faint background, so orientation shows."""
    r, c = np.mgrid[0:ROWS, 0:COLS]
    blob = np.exp(-(((r - 40) / 25.0) ** 2 + ((c - 90) / 40.0) ** 2))
    rng = np.random.default_rng(7)
    return blob + 1e-4 * rng.random((ROWS, COLS))


def write_tablet_file(path: Path) -> NDArray[np.float64]:
    """Write the file as the tablet does; the grid it holds."""
    grid = tablet_grid()
    np.savetxt(path, grid)  # "%.18e", one space between cells
    return grid
