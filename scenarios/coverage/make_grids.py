"""Writes the two grid targets of the coverage suite: ``blobs.txt`` and ``tablet.txt``.

Run from anywhere: ``python scenarios/coverage/make_grids.py``. Both files are whitespace-
separated rows of numbers in scientific notation, row 0 at the field's north edge, as the
operator tablet of the original system saved its drawings; the output is deterministic.

- ``blobs.txt`` (100 x 100): smooth random blobs, a sum of twelve Gaussians of random place,
  width and weight over a faint floor.
- ``tablet.txt`` (225 rows x 450 columns): an operator's attraction strokes as the tablet
  records them, 1 where a finger touched and noise in [0, 0.001) elsewhere: a wavy stroke
  along the field, a filled patch, and a stroke that runs out to the east edge.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def blobs(size: int = 100, count: int = 12, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    c = (np.arange(size) + 0.5) / size
    X, Y = np.meshgrid(c, c)
    grid = np.full((size, size), 0.02)
    for _ in range(count):
        mx, my = rng.uniform(0.1, 0.9, 2)
        s = rng.uniform(0.04, 0.12)
        grid += rng.uniform(0.3, 1.0) * np.exp(-((X - mx) ** 2 + (Y - my) ** 2) / (2 * s * s))
    return grid


def _stroke(mask: np.ndarray, xs: np.ndarray, ys: np.ndarray, radius: float) -> None:
    """Mark every cell within ``radius`` cells of the polyline through (xs, ys) (column, row)."""
    H, W = mask.shape
    R, C = np.mgrid[0:H, 0:W]
    for x, y in zip(xs, ys):
        mask |= (C - x) ** 2 + (R - y) ** 2 <= radius * radius


def tablet(height: int = 225, width: int = 450, seed: int = 9) -> np.ndarray:
    rng = np.random.default_rng(seed)
    touched = np.zeros((height, width), dtype=bool)
    t = np.linspace(0.0, 1.0, 200)
    _stroke(touched, 40 + 260 * t, 150 + 35 * np.sin(2 * np.pi * 1.5 * t), 9)  # wavy stroke
    _stroke(touched, 300 + 150 * t, 60 + 10 * t, 7)  # out to the east edge
    touched[30:90, 60:130] = True  # a filled patch
    return np.where(touched, 1.0, rng.uniform(0.0, 0.001, touched.shape))


if __name__ == "__main__":
    np.savetxt(HERE / "blobs.txt", blobs(), fmt="%.6e")
    np.savetxt(HERE / "tablet.txt", tablet(), fmt="%.6e")
    print(f"wrote {HERE / 'blobs.txt'} and {HERE / 'tablet.txt'}")
