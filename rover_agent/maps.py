"""The field's own map, read from the files a rover's config names.

Rovers work where there is no internet, so the map an operator steers over comes from the
rover itself: an aerial image georeferenced to the field's corners (``map_image``, PNG or
JPEG), or an offline archive of raster map tiles (``map_tiles``, MBTiles or PMTiles). Gossip
does not carry either; every rover's config names its own file.

Each file is checked when the config is loaded, so a rover with a map it cannot serve never
starts: missing, not an image or an archive, of a kind the app cannot draw (vector tiles), or
larger than the caps below, it is refused with one line saying which. The API then reads
only these files, by the path checked here; nothing a request carries becomes a path.
"""

from __future__ import annotations

import gzip
import json
import mmap
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

# Pillow and sqlite3 are imported where a map file is read, not here: most rovers have no
# map file, and this module's limits are read by every daemon's config (3 MB resident saved).

MiB = 1024 * 1024
MAP_IMAGE_MAX_BYTES = 32 * MiB
MAP_IMAGE_MAX_SIDE = 16384  # browsers decode larger images slowly or not at all on phones
MAP_TILES_MAX_BYTES = 4096 * MiB
MAX_ZOOM = 30  # x and y then still fit sqlite's 64-bit integers and PMTiles' tile ids

IMAGE_TYPES = {"PNG": "image/png", "JPEG": "image/jpeg"}
TILE_TYPES = {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg", "webp": "image/webp"}
SQLITE_MAGIC = b"SQLite format 3\x00"
PMTILES_MAGIC = b"PMTiles"


@dataclass(frozen=True)
class MapImage:
    """A checked map image: where it is, what it is, its size in pixels and bytes."""

    path: Path
    media_type: str
    width: int
    height: int
    size: int


def _regular_file(path: Path | str, cap: int, what: str) -> tuple[Path, int]:
    """The resolved path and size of a readable regular file no larger than ``cap``."""
    p = Path(path).expanduser()
    try:
        p = p.resolve(strict=True)
        st = p.stat()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if not p.is_file():
        raise ValueError(f"{path}: not a regular file")
    if st.st_size > cap:
        raise ValueError(f"{path}: {st.st_size / MiB:.1f} MiB is larger than the {cap // MiB} MiB a {what} may be")
    if st.st_size == 0:
        raise ValueError(f"{path}: the file is empty")
    return p, st.st_size


def read_image(path: Path | str) -> MapImage:
    """Check a map image (PNG or JPEG, at most ``MAP_IMAGE_MAX_BYTES`` and
    ``MAP_IMAGE_MAX_SIDE`` pixels a side); ValueError saying what is wrong.

    Pillow reads the header and checks the chunk structure without decoding the pixels, so
    a large image costs nothing at start.
    """
    from PIL import Image, UnidentifiedImageError

    p, size = _regular_file(path, MAP_IMAGE_MAX_BYTES, "map image")
    try:
        with Image.open(p) as img:
            kind = img.format
            width, height = img.size
            img.verify()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError):
        raise ValueError(f"{path}: not a PNG or JPEG image") from None
    if kind not in IMAGE_TYPES:
        raise ValueError(f"{path}: a {kind} image; the map must be a PNG or JPEG")
    if max(width, height) > MAP_IMAGE_MAX_SIDE:
        raise ValueError(f"{path}: {width} x {height} px; at most {MAP_IMAGE_MAX_SIDE} px a side")
    return MapImage(p, IMAGE_TYPES[kind], width, height, size)


# ----------------------------------------------------------------------------- tile archives


class TileArchive:
    """Raster tiles by (z, x, y) in the XYZ scheme (y from the north), from one file.

    ``tile`` answers None for a tile the archive does not hold, whatever the numbers (a
    negative or out-of-range x or y included). Safe to call from several threads.
    """

    path: Path
    kind: str  # "mbtiles" or "pmtiles"
    format: str  # png, jpg or webp
    minzoom: int
    maxzoom: int
    bounds: tuple[float, float, float, float] | None  # west, south, east, north in degrees
    attribution: str | None
    content_encoding: str | None = None  # "gzip" when the archive stores its tiles gzipped

    @property
    def media_type(self) -> str:
        return TILE_TYPES[self.format]

    def tile(self, z: int, x: int, y: int) -> bytes | None:
        raise NotImplementedError

    def close(self) -> None:
        """Release the file (the API holds an archive for the life of the process)."""

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "format": self.format, "minzoom": self.minzoom, "maxzoom": self.maxzoom,
                "bounds": list(self.bounds) if self.bounds else None, "attribution": self.attribution}


def _in_range(z: int, x: int, y: int) -> bool:
    return 0 <= z <= MAX_ZOOM and 0 <= x < (1 << z) and 0 <= y < (1 << z)


def _bounds(west: float, south: float, east: float, north: float) -> tuple[float, float, float, float] | None:
    """Bounds when they are a real box on the globe, else None (the app then asks for any tile)."""
    if -180 <= west < east <= 180 and -90 <= south < north <= 90:
        return (west, south, east, north)
    return None


def _sniff(data: bytes) -> str | None:
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if data.startswith(b"\xff\xd8\xff"):
        return "jpg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    return None


class MBTiles(TileArchive):
    """An MBTiles archive: SQLite, tiles in the TMS scheme (row 0 in the south)."""

    kind = "mbtiles"

    def __init__(self, path: Path) -> None:
        import sqlite3

        self.path = path
        self._lock = threading.Lock()
        try:
            self._db = sqlite3.connect(f"{path.as_uri()}?mode=ro&immutable=1", uri=True, check_same_thread=False)
            meta = dict(self._db.execute("SELECT name, value FROM metadata").fetchall())
            first = self._db.execute("SELECT zoom_level, tile_data FROM tiles LIMIT 1").fetchone()
            zooms = self._db.execute("SELECT min(zoom_level), max(zoom_level) FROM tiles").fetchone()
        except sqlite3.Error as exc:
            raise ValueError(f"{path}: not an MBTiles archive ({exc})") from None
        if first is None:
            raise ValueError(f"{path}: the MBTiles archive holds no tiles")
        fmt = str(meta.get("format") or _sniff(bytes(first[1])) or "").lower()
        if fmt in ("pbf", "mvt"):
            raise ValueError(f"{path}: vector tiles ({fmt}); the app draws raster tiles (png, jpg or webp)")
        if fmt not in TILE_TYPES:
            raise ValueError(f"{path}: tile format {fmt or 'unknown'!r}; expected png, jpg or webp")
        self.format = "jpg" if fmt == "jpeg" else fmt
        self.minzoom = _meta_int(meta, "minzoom", zooms[0])
        self.maxzoom = _meta_int(meta, "maxzoom", zooms[1])
        self.attribution = meta.get("attribution") or None
        self.bounds = None
        try:
            parts = [float(v) for v in str(meta.get("bounds", "")).split(",")]
            if len(parts) == 4:
                self.bounds = _bounds(*parts)
        except ValueError:
            pass

    def tile(self, z: int, x: int, y: int) -> bytes | None:
        if not _in_range(z, x, y):
            return None
        with self._lock:
            row = self._db.execute(
                "SELECT tile_data FROM tiles WHERE zoom_level = ? AND tile_column = ? AND tile_row = ?",
                (z, x, (1 << z) - 1 - y)).fetchone()
        return bytes(row[0]) if row is not None and row[0] is not None else None

    def close(self) -> None:
        self._db.close()


def _meta_int(meta: dict[str, Any], key: str, fallback: Any) -> int:
    try:
        return int(meta[key])
    except (KeyError, TypeError, ValueError):
        return int(fallback)


class PMTiles(TileArchive):
    """A PMTiles v3 archive: one file, directories of Hilbert-ordered tile ids.

    The format's own reference library (``pmtiles``) decodes the header and directories;
    the file is memory-mapped, so a tile costs a directory lookup and a slice.
    """

    kind = "pmtiles"

    def __init__(self, path: Path) -> None:
        from pmtiles.tile import Compression, TileType, deserialize_header

        self.path = path
        with open(path, "rb") as f:
            try:
                self._map = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            except (OSError, ValueError) as exc:
                raise ValueError(f"{path}: cannot map the archive ({exc})") from None
        try:
            h = deserialize_header(self._map[:127])
        except Exception:  # noqa: BLE001 - the library raises its own types for each defect
            raise ValueError(f"{path}: not a PMTiles v3 archive") from None
        self._h = h
        tile_type = h["tile_type"]
        types = {TileType.PNG: "png", TileType.JPEG: "jpg", TileType.WEBP: "webp"}
        if tile_type == TileType.MVT:
            raise ValueError(f"{path}: vector tiles (mvt); the app draws raster tiles (png, jpg or webp)")
        if tile_type not in types:
            raise ValueError(f"{path}: tile type {tile_type.name}; expected png, jpg or webp")
        if h["internal_compression"] != Compression.GZIP:
            raise ValueError(f"{path}: directories compressed as {h['internal_compression'].name.lower()}; only gzip is read")
        if h["tile_compression"] not in (Compression.NONE, Compression.UNKNOWN, Compression.GZIP):
            raise ValueError(f"{path}: tiles compressed as {h['tile_compression'].name.lower()}; expected none or gzip")
        self.format = types[tile_type]
        self.content_encoding = "gzip" if h["tile_compression"] == Compression.GZIP else None
        self.minzoom, self.maxzoom = int(h["min_zoom"]), int(h["max_zoom"])
        self.bounds = _bounds(h["min_lon_e7"] / 1e7, h["min_lat_e7"] / 1e7, h["max_lon_e7"] / 1e7, h["max_lat_e7"] / 1e7)
        self.attribution = None
        try:
            raw = self._map[h["metadata_offset"]:h["metadata_offset"] + h["metadata_length"]]
            meta = json.loads(gzip.decompress(raw)) if raw else {}
            self.attribution = meta.get("attribution") if isinstance(meta, dict) else None
            self._directory(h["root_offset"], h["root_length"])
        except Exception:  # noqa: BLE001
            raise ValueError(f"{path}: the PMTiles directory or metadata is damaged") from None

    @lru_cache(maxsize=256)  # noqa: B019 - one archive per process, kept for its life
    def _directory(self, offset: int, length: int) -> list[Any]:
        from pmtiles.tile import deserialize_directory

        return deserialize_directory(self._map[offset:offset + length])

    def tile(self, z: int, x: int, y: int) -> bytes | None:
        from pmtiles.tile import find_tile, zxy_to_tileid

        if not _in_range(z, x, y):
            return None
        h = self._h
        tile_id = zxy_to_tileid(z, x, y)
        offset, length = h["root_offset"], h["root_length"]
        for _ in range(4):  # the format nests directories at most this deep
            try:
                entry = find_tile(self._directory(offset, length), tile_id)
            except Exception:  # noqa: BLE001 - a damaged leaf is a missing tile, not a server error
                return None
            if entry is None:
                return None
            if entry.run_length == 0:
                offset, length = h["leaf_directory_offset"] + entry.offset, entry.length
                continue
            start = h["tile_data_offset"] + entry.offset
            return bytes(self._map[start:start + entry.length])
        return None

    def close(self) -> None:
        self._map.close()


def open_tiles(path: Path | str) -> TileArchive:
    """Open a tile archive (MBTiles or PMTiles, told by its first bytes); ValueError if not."""
    p, _ = _regular_file(path, MAP_TILES_MAX_BYTES, "tile archive")
    with open(p, "rb") as f:
        head = f.read(16)
    if head.startswith(SQLITE_MAGIC):
        return MBTiles(p)
    if head.startswith(PMTILES_MAGIC):
        return PMTiles(p)
    raise ValueError(f"{path}: not an MBTiles or PMTiles archive")


def check_tiles(path: Path | str) -> Path:
    """The resolved path of a tile archive the API can serve; ValueError if it cannot."""
    archive = open_tiles(path)
    archive.close()
    return archive.path
