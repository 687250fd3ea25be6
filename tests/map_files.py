"""Map files made by the tests: a field image, and MBTiles / PMTiles archives of plain tiles.

The images are written with Pillow, the MBTiles archive with sqlite3 as the MBTiles 1.3
specification lays it out (TMS rows, a ``metadata`` table), and the PMTiles archive with the
format's reference writer, so the rover's readers are checked against files they did not
write themselves.
"""

from __future__ import annotations

import io
import json
import math
import sqlite3
from collections.abc import Iterator
from pathlib import Path

from PIL import Image

RGB = tuple[int, int, int]
# The field image's quarters, chosen far from the app's own ink, overlay and grid colours.
QUARTERS: dict[str, RGB] = {"nw": (230, 40, 30), "ne": (250, 210, 20), "sw": (20, 190, 230), "se": (120, 60, 20)}


def png_bytes(width: int, height: int, rgb: RGB) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (width, height), rgb).save(buf, format="PNG")
    return buf.getvalue()


def quarters_image(path: Path, width: int = 400, height: int = 240, fmt: str = "PNG") -> Path:
    """An image of four plain quarters (``QUARTERS``): north-west, north-east, south-west, south-east."""
    img = Image.new("RGB", (width, height))
    for name, rgb in QUARTERS.items():
        x0 = 0 if name[1] == "w" else width // 2
        y0 = 0 if name[0] == "n" else height // 2
        img.paste(rgb, (x0, y0, x0 + width // 2 + 1, y0 + height // 2 + 1))
    img.save(path, format=fmt)
    return path


def tile_xy(lat: float, lon: float, z: int) -> tuple[int, int]:
    """The XYZ tile (y from the north) holding a point, Web Mercator."""
    n = 1 << z
    x = int((lon + 180.0) / 360.0 * n)
    lat_r = math.radians(lat)
    y = int((1.0 - math.asinh(math.tan(lat_r)) / math.pi) / 2.0 * n)
    return x, y


def tiles_over(bounds: tuple[float, float, float, float], zooms: range) -> Iterator[tuple[int, int, int]]:
    """Every XYZ tile (z, x, y) touching bounds (west, south, east, north), zoom by zoom."""
    west, south, east, north = bounds
    for z in zooms:
        x0, y0 = tile_xy(north, west, z)
        x1, y1 = tile_xy(south, east, z)
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                yield z, x, y


def zoom_colour(z: int) -> RGB:
    """A distinct plain colour for each zoom level's tiles."""
    return ((40 * z) % 256, 200 - (9 * z) % 120, (90 + 50 * z) % 256)


def write_mbtiles(path: Path, bounds: tuple[float, float, float, float], zooms: range,
                  fmt: str = "png", with_bounds: bool = True) -> dict[tuple[int, int, int], bytes]:
    """An MBTiles archive of plain tiles (``zoom_colour``) over bounds; returns what it holds by XYZ."""
    held: dict[tuple[int, int, int], bytes] = {}
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
    db.execute("CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB)")
    meta = {"name": "test field", "format": fmt, "minzoom": str(zooms.start), "maxzoom": str(zooms.stop - 1),
            "attribution": "test tiles"}
    if with_bounds:
        meta["bounds"] = ",".join(str(v) for v in bounds)
    db.executemany("INSERT INTO metadata VALUES (?, ?)", meta.items())
    for z, x, y in tiles_over(bounds, zooms):
        data = png_bytes(256, 256, zoom_colour(z))
        held[(z, x, y)] = data
        db.execute("INSERT INTO tiles VALUES (?, ?, ?, ?)", (z, x, (1 << z) - 1 - y, data))
    db.commit()
    db.close()
    return held


def write_pmtiles(path: Path, bounds: tuple[float, float, float, float], zooms: range) -> dict[tuple[int, int, int], bytes]:
    """A PMTiles v3 archive of the same plain tiles, written by the ``pmtiles`` package."""
    from pmtiles.tile import Compression, TileType, zxy_to_tileid
    from pmtiles.writer import write

    held = {t: png_bytes(256, 256, zoom_colour(t[0])) for t in tiles_over(bounds, zooms)}
    west, south, east, north = bounds
    with write(str(path)) as w:
        for (z, x, y), data in sorted(held.items(), key=lambda kv: zxy_to_tileid(*kv[0])):
            w.write_tile(zxy_to_tileid(z, x, y), data)
        w.finalize({
            "tile_type": TileType.PNG, "tile_compression": Compression.NONE,
            "min_lon_e7": int(west * 1e7), "min_lat_e7": int(south * 1e7),
            "max_lon_e7": int(east * 1e7), "max_lat_e7": int(north * 1e7),
            "center_zoom": zooms.start, "center_lon_e7": int((west + east) / 2 * 1e7),
            "center_lat_e7": int((south + north) / 2 * 1e7),
        }, {"attribution": json.dumps("test tiles")[1:-1]})
    return held
