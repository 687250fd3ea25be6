"""Grids as text and pictures: CSV in and out, and the target drawn over a field map.

CSV is what a spreadsheet or ``numpy.savetxt`` writes: one row per line, row 0 the field's
NORTH edge. Cells may be separated by commas, whitespace or both, so either a
``savetxt(delimiter=",")`` file or a plain whitespace matrix works; ``#`` starts a comment.
Reading is ``rover_agent.gridfile``'s, the one grid reader of the product.

The PNG is for situational awareness, not analysis: the density in a colour ramp, a light
grid every 10 m, the field's outline, markers and rovers on top. It is encoded here with
zlib alone, so answering it needs no imaging library and no figure machinery.
"""

from __future__ import annotations

import io
import json
import math
import struct
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rover_agent import gridfile

from ..vocabulary import MAX_GRID_SIDE

FloatArray = NDArray[np.float64]


def parse_csv(text: str, *, max_side: int = MAX_GRID_SIDE) -> FloatArray:
    """A CSV/whitespace grid -> (H, W) floats; ValueError naming the line that is wrong.

    The product's one text-grid reader, ``rover_agent.gridfile``, which the CLI, the scenario
    files and the rover's own target files use too.
    """
    return gridfile.parse_text(text, "csv", max_side=max_side)


def json_with_grid(doc: dict[str, Any], grid: FloatArray | None, key: str | None = None, *,
                   chunk: int = 16384) -> bytes:
    """``doc`` as JSON, with the grid's values (row-major) as ``"data"`` of ``doc[key]``
    (of ``doc`` itself when ``key`` is None); ``"data": null`` when there is no grid.

    Meant to run in a worker thread: one ``json.dumps`` of a million floats holds the GIL
    for half a second, which would stall the control loop; encoding in chunks lets the
    interpreter switch threads between them.
    """
    holder = doc if key is None else doc.get(key)
    if holder is None:
        return json.dumps(doc, allow_nan=False).encode()
    if grid is None:
        inner0 = {**holder, "data": None}
        return json.dumps(inner0 if key is None else {**doc, key: inner0}, allow_nan=False).encode()
    placeholder = "\x00grid-data\x00"
    inner = {**holder, "data": placeholder}
    head = json.dumps(inner if key is None else {**doc, key: inner}, allow_nan=False)
    flat = np.asarray(grid, dtype=np.float64).ravel()
    parts = [json.dumps(flat[i:i + chunk].tolist(), allow_nan=False)[1:-1] for i in range(0, flat.size, chunk)]
    quoted = json.dumps(placeholder)
    return head.replace(quoted, "[" + ",".join(parts) + "]", 1).encode()


def to_csv(grid: FloatArray) -> str:
    """(H, W) -> comma-separated rows, row 0 first (north), full float precision."""
    out = io.StringIO()
    np.savetxt(out, np.asarray(grid, dtype=np.float64), delimiter=",", fmt="%.10g")
    return out.getvalue()


# ----------------------------------------------------------------------------- PNG

# A perceptually ordered ramp (dark blue -> teal -> yellow), linearly interpolated.
_RAMP = np.array([
    [0.267, 0.005, 0.329], [0.230, 0.322, 0.546], [0.128, 0.567, 0.551],
    [0.369, 0.789, 0.383], [0.993, 0.906, 0.144],
])


def _colour(v: FloatArray) -> NDArray[np.uint8]:
    x = np.clip(v, 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(x.astype(int), len(_RAMP) - 2)
    f = (x - i)[..., None]
    rgb = _RAMP[i] * (1 - f) + _RAMP[i + 1] * f
    return (rgb * 255).astype(np.uint8)


def _png(rgb: NDArray[np.uint8]) -> bytes:
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[r].tobytes() for r in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def _dot(img: NDArray[np.uint8], px: float, py: float, radius: int, colour: Sequence[int], ring: bool = False) -> None:
    h, w, _ = img.shape
    yy, xx = np.ogrid[:h, :w]
    d2 = (xx - px) ** 2 + (yy - py) ** 2
    mask = (d2 <= radius**2) & ((d2 >= (radius - 2) ** 2) if ring else True)
    img[mask] = colour


def render_png(
    grid: FloatArray,
    lengths: tuple[float, float],
    *,
    markers: Sequence[dict[str, Any]] = (),
    rovers: Sequence[tuple[float, float]] = (),
    size: int = 480,
    grid_step_m: float = 10.0,
) -> bytes:
    """The target (H, W, row 0 north) over a plain map of the field, ``size`` px on its long side."""
    L1, L2 = (float(v) for v in lengths)
    size = max(32, min(int(size), 2048))
    if L1 >= L2:
        W, H = size, max(8, round(size * L2 / L1))
    else:
        W, H = max(8, round(size * L1 / L2)), size
    g = np.asarray(grid, dtype=np.float64)
    rows = (np.arange(H) * g.shape[0] // H).clip(0, g.shape[0] - 1)
    cols = (np.arange(W) * g.shape[1] // W).clip(0, g.shape[1] - 1)
    cells = g[rows][:, cols]
    top = cells.max()
    img = _colour(cells / top if top > 0 else cells)
    # Map grid: a faint line every grid_step_m metres, the outline solid.
    light = np.array([255, 255, 255], dtype=np.float64)
    for m in np.arange(grid_step_m, L1, grid_step_m):
        c = int(m / L1 * W)
        img[:, c] = (0.7 * img[:, c] + 0.3 * light).astype(np.uint8)
    for m in np.arange(grid_step_m, L2, grid_step_m):
        r = H - 1 - int(m / L2 * H)
        img[r, :] = (0.7 * img[r, :] + 0.3 * light).astype(np.uint8)
    img[[0, -1], :] = 255
    img[:, [0, -1]] = 255

    def px(x: float, y: float) -> tuple[float, float]:
        return x / L1 * (W - 1), (1.0 - y / L2) * (H - 1)

    for m in markers:
        if not (math.isfinite(m["x"]) and math.isfinite(m["y"])):
            continue
        colour = (40, 200, 60) if m["kind"] == "ee" else (220, 40, 40)
        _dot(img, *px(m["x"], m["y"]), radius=max(4, size // 60), colour=colour, ring=True)
    for x, y in rovers:
        _dot(img, *px(x, y), radius=max(3, size // 80), colour=(255, 255, 255))
    return _png(img)
