"""The one reader of target grids: text, NPY, PNG or JSON in, a validated (H, W) density out.

Every way a grid reaches the product goes through here: ``PUT /api/target`` with a CSV body,
``rover-agent target put FILE``, a scenario's ``grid_csv``, the rover's inbox and
``--target-file``. So a file one of them takes, all of them take, with the same one-line error
when it is wrong.

Formats, told apart by their content (a file name's suffix is not needed):

- text: one grid row per line, row 0 the field's NORTH edge; cells separated by commas,
  semicolons, whitespace or a mix, in any float notation (``1e-3``, ``2.5E+00``); ``#`` starts a
  comment. A spreadsheet's CSV, ``numpy.savetxt`` with any delimiter, and the paper tablet's
  files (225 rows x 450 columns, space-separated, scientific notation) all read.
- NPY: a 2-D array of integers or floats (``numpy.save``), row 0 north.
- PNG: the picture's brightness is the density, its top row north (an image of the map).
- JSON: a ``PUT /api/target`` body with a ``grid`` ({"width", "height", "data"} row-major).
  A ``drawing`` body is a target but not a density: ``read_target`` takes it whole.

A density is finite, non-negative and somewhere positive; each side is 1..``MAX_GRID_SIDE``
cells. The grid is returned as given (the rover normalises it).
"""

from __future__ import annotations

import io
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .vocabulary import MAX_GRID_SIDE

FloatArray = NDArray[np.float64]
_SPLIT = re.compile(r"[,;\s]+")
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_NPY_MAGIC = b"\x93NUMPY"
MAX_FILE_BYTES = 64 * 1024 * 1024


class GridFileError(ValueError):
    """A grid that cannot be read or is not a density; the message is one line naming where."""


def validate_grid(values: Any, source: str = "grid", *, max_side: int = MAX_GRID_SIDE) -> FloatArray:
    """A 2-D array-like -> float64 (H, W), or GridFileError naming the first bad cell."""
    grid = np.asarray(values)
    if grid.dtype.kind not in "iuf":
        raise GridFileError(f"{source}: values of type {grid.dtype} are not densities (numbers expected)")
    grid = grid.astype(np.float64, copy=False)
    if grid.ndim != 2:
        raise GridFileError(f"{source}: expected a 2-D grid (rows x columns), got shape {grid.shape}")
    h, w = grid.shape
    if not (1 <= h <= max_side and 1 <= w <= max_side):
        raise GridFileError(f"{source}: {h} rows x {w} columns; each side must be 1..{max_side} cells")
    bad = ~np.isfinite(grid)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise GridFileError(f"{source} row {r} column {c}: NaN or infinite value")
    if np.any(grid < 0):
        r, c = np.argwhere(grid < 0)[0]
        raise GridFileError(f"{source} row {r} column {c}: negative density {grid[r, c]:g}")
    if not np.any(grid > 0):
        raise GridFileError(f"{source}: grid is all zero; a target needs some positive density")
    return grid


def parse_text(text: str, source: str = "csv", *, max_side: int = MAX_GRID_SIDE) -> FloatArray:
    """Rows of numbers (commas, semicolons and/or whitespace between cells) -> (H, W)."""
    rows: list[list[float]] = []
    width: int | None = None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip().strip(",;")
        if not line:
            continue
        cells = [c for c in _SPLIT.split(line) if c]
        try:
            values = [float(c) for c in cells]
        except ValueError:
            bad = next(c for c in cells if not _is_number(c))
            raise GridFileError(f"{source} line {lineno}: {bad[:20]!r} is not a number") from None
        if width is None:
            width = len(values)
            if width > max_side:
                raise GridFileError(f"{source} line {lineno}: {width} columns exceed the cap of {max_side}")
        elif len(values) != width:
            raise GridFileError(f"{source} line {lineno}: {len(values)} values, the first row has {width}")
        rows.append(values)
        if len(rows) > max_side:
            raise GridFileError(f"{source}: more than {max_side} rows")
    if not rows:
        raise GridFileError(f"{source}: no grid rows")
    return validate_grid(rows, source, max_side=max_side)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def grid_of_body(doc: Any, source: str = "json", *, max_side: int = MAX_GRID_SIDE) -> FloatArray:
    """The ``grid`` of a ``PUT /api/target`` body -> (H, W), numbers checked as strictly as the
    API checks them (``true`` and ``"1"`` are not densities)."""
    if not isinstance(doc, dict):
        raise GridFileError(f"{source}: expected a JSON object with 'grid', got {type(doc).__name__}")
    if "grid" not in doc:
        what = "a drawing (attract/repel strokes), not a density grid" if "drawing" in doc else "no 'grid'"
        raise GridFileError(f"{source}: {what}")
    g = doc["grid"]
    if not isinstance(g, dict):
        raise GridFileError(f"{source}: 'grid' must be an object with width, height and data")
    for key in ("width", "height"):
        v = g.get(key)
        if type(v) is not int or not 1 <= v <= max_side:
            raise GridFileError(f"{source}: grid.{key} must be an integer in 1..{max_side}, got {v!r}")
    data = g.get("data")
    if not isinstance(data, list):
        raise GridFileError(f"{source}: grid.data must be a list of numbers")
    w, h = g["width"], g["height"]
    if len(data) != w * h:
        raise GridFileError(f"{source}: grid.data has {len(data)} values; width x height = {w} x {h} needs {w * h}")
    for i, v in enumerate(data):
        if type(v) not in (int, float):
            raise GridFileError(f"{source}: grid.data.{i}: {v!r} is not a number")
    return validate_grid(np.asarray(data, dtype=np.float64).reshape(h, w), source, max_side=max_side)


def kind_of(data: bytes) -> str:
    """``png``, ``npy``, ``json`` or ``text``, from the content."""
    if data.startswith(_PNG_MAGIC):
        return "png"
    if data.startswith(_NPY_MAGIC):
        return "npy"
    if data.lstrip()[:1] == b"{":
        return "json"
    return "text"


def parse_bytes(data: bytes, source: str = "grid", *, max_side: int = MAX_GRID_SIDE) -> FloatArray:
    """Any supported format's bytes -> (H, W) density; GridFileError otherwise."""
    kind = kind_of(data)
    if kind == "png":
        try:
            import matplotlib.image

            img = np.asarray(matplotlib.image.imread(io.BytesIO(data), format="png"), dtype=np.float64)
        except Exception as exc:  # noqa: BLE001 - any decoder failure is "not a readable PNG"
            raise GridFileError(f"{source}: not a readable PNG ({exc})") from None
        grid = img[..., :3].mean(axis=-1) if img.ndim == 3 else img  # brightness is density
        return validate_grid(grid, source, max_side=max_side)
    if kind == "npy":
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise GridFileError(f"{source}: not a readable NPY array ({exc})") from None
        return validate_grid(arr, source, max_side=max_side)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise GridFileError(f"{source}: not UTF-8 text, PNG, NPY or JSON") from None
    if kind == "json":
        return grid_of_body(_json(text, source), source, max_side=max_side)
    return parse_text(text, source, max_side=max_side)


def _json(text: str, source: str) -> Any:
    try:
        return json.loads(text)
    except ValueError as exc:
        raise GridFileError(f"{source}: malformed JSON ({exc})") from None
    except RecursionError:
        raise GridFileError(f"{source}: malformed JSON (nested too deeply)") from None


def _read(path: Path) -> bytes:
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise GridFileError(f"{path}: {size} bytes; a grid file is at most {MAX_FILE_BYTES}")
        return path.read_bytes()
    except OSError as exc:
        raise GridFileError(f"{path}: cannot read it ({exc.strerror or exc})") from None


def read_grid(path: str | Path, *, max_side: int = MAX_GRID_SIDE) -> FloatArray:
    """A grid file of any supported format -> (H, W) density, row 0 north."""
    p = Path(path)
    return parse_bytes(_read(p), str(p), max_side=max_side)


def grid_body(grid: FloatArray, team: str | None = None) -> dict[str, Any]:
    """A ``PUT /api/target`` body for a density grid."""
    h, w = grid.shape
    body: dict[str, Any] = {"grid": {"width": int(w), "height": int(h), "data": grid.ravel().tolist()}}
    if team is not None:
        body["team"] = team
    return body


def target_of_bytes(data: bytes, source: str = "target", *, max_side: int = MAX_GRID_SIDE) -> dict[str, Any]:
    """Any supported format -> a ``PUT /api/target`` body. JSON is taken as the body it is (a
    drawing included; a grid in it is checked here), every other format as a density grid."""
    if kind_of(data) == "json":
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError:
            raise GridFileError(f"{source}: not UTF-8 text") from None
        doc = _json(text, source)
        if isinstance(doc, dict) and "drawing" in doc and "grid" not in doc:
            return doc
        grid_of_body(doc, source, max_side=max_side)
        return doc  # type: ignore[no-any-return]
    return grid_body(parse_bytes(data, source, max_side=max_side))


def read_target(path: str | Path, *, max_side: int = MAX_GRID_SIDE) -> dict[str, Any]:
    """A target file of any supported format -> a ``PUT /api/target`` body (see target_of_bytes)."""
    p = Path(path)
    return target_of_bytes(_read(p), str(p), max_side=max_side)
