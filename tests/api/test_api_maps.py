"""The field's map: files refused at start with one line, and served by the API as configured.

Real rovers serve real files (an image written with Pillow, archives written by sqlite3 and by
the PMTiles reference writer); the start-up refusals go through the ``rover-agent run`` CLI.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from rover_agent import maps
from rover_agent.config import ConfigError
from rover_agent.config_file import load_config
from tests.api.conftest import Live
from tests.conftest import field_corners
from tests.map_files import quarters_image, tile_xy, write_mbtiles, write_pmtiles

CORNERS = field_corners(60, 40)
BOUNDS = (CORNERS["sw_lon"], CORNERS["sw_lat"], CORNERS["ne_lon"], CORNERS["ne_lat"])
ZOOMS = range(15, 19)


# ----------------------------------------------------------------------------- checking files


def test_read_image_knows_png_and_jpeg(tmp_path: Path) -> None:
    png = maps.read_image(quarters_image(tmp_path / "f.png"))
    assert (png.media_type, png.width, png.height) == ("image/png", 400, 240)
    jpg = maps.read_image(quarters_image(tmp_path / "f.jpg", 64, 32, fmt="JPEG"))
    assert (jpg.media_type, jpg.width, jpg.height) == ("image/jpeg", 64, 32)
    assert jpg.path.is_absolute()


@pytest.mark.parametrize(("make", "expect"), [
    (lambda p: p, "no such file"),
    (lambda p: (p.write_text("not an image"), p)[1], "not a PNG or JPEG image"),
    (lambda p: (p.write_bytes(b""), p)[1], "empty"),
    (lambda p: (p.mkdir(), p)[1], "not a regular file"),
    (lambda p: quarters_image(p, 8, 8, fmt="GIF"), "a GIF image"),
    (lambda p: quarters_image(p, 16385, 2), "at most 16384 px a side"),
    (lambda p: (p.write_bytes(quarters_image(p.with_suffix(".x"), 8, 8).read_bytes()[:40]), p)[1], "not a PNG or JPEG"),
])
def test_read_image_refuses(tmp_path: Path, make, expect: str) -> None:  # type: ignore[no-untyped-def]
    path = make(tmp_path / "map.png")
    with pytest.raises(ValueError, match=expect):
        maps.read_image(path)


def test_a_map_larger_than_its_cap_is_refused(tmp_path: Path) -> None:
    big = tmp_path / "big.png"
    with open(big, "wb") as f:  # sparse: costs no disk
        f.write(b"\x89PNG\r\n\x1a\n")
        f.truncate(maps.MAP_IMAGE_MAX_BYTES + 1)
    with pytest.raises(ValueError, match="larger than the 32 MiB a map image may be"):
        maps.read_image(big)
    archive = tmp_path / "big.mbtiles"
    with open(archive, "wb") as f:
        f.write(maps.SQLITE_MAGIC)
        f.truncate(maps.MAP_TILES_MAX_BYTES + 1)
    with pytest.raises(ValueError, match="larger than the 4096 MiB a tile archive may be"):
        maps.open_tiles(archive)


def test_tile_archives_are_read_in_the_xyz_scheme(tmp_path: Path) -> None:
    held = write_mbtiles(tmp_path / "f.mbtiles", BOUNDS, ZOOMS)
    held_pm = write_pmtiles(tmp_path / "f.pmtiles", BOUNDS, ZOOMS)
    assert held == held_pm
    for path in (tmp_path / "f.mbtiles", tmp_path / "f.pmtiles"):
        archive = maps.open_tiles(path)
        try:
            assert (archive.format, archive.minzoom, archive.maxzoom) == ("png", 15, 18)
            assert archive.bounds is not None and all(abs(a - b) < 1e-6 for a, b in zip(archive.bounds, BOUNDS))
            for (z, x, y), data in held.items():
                assert archive.tile(z, x, y) == data
            z, x, y = next(iter(held))
            for bad in ((z, x + 50, y), (z, x, y + 50), (z + 5, x, y), (z, -1, y), (z, x, -1), (40, 0, 0),
                        (3, 8, 0), (3, 0, 8)):
                assert archive.tile(*bad) is None, bad
        finally:
            archive.close()


def test_vector_and_damaged_archives_are_refused(tmp_path: Path) -> None:
    write_mbtiles(tmp_path / "v.mbtiles", BOUNDS, range(15, 16), fmt="pbf")
    with pytest.raises(ValueError, match="vector tiles"):
        maps.open_tiles(tmp_path / "v.mbtiles")
    empty = tmp_path / "e.mbtiles"
    write_mbtiles(empty, BOUNDS, range(15, 15))
    with pytest.raises(ValueError, match="holds no tiles"):
        maps.open_tiles(empty)
    bare = tmp_path / "bare.mbtiles"
    import sqlite3
    sqlite3.connect(bare).execute("CREATE TABLE t (a)").connection.commit()
    with pytest.raises(ValueError, match="not an MBTiles archive"):
        maps.open_tiles(bare)
    pm = tmp_path / "cut.pmtiles"
    write_pmtiles(pm, BOUNDS, ZOOMS)
    pm.write_bytes(pm.read_bytes()[:60])
    with pytest.raises(ValueError, match="not a PMTiles v3 archive"):
        maps.open_tiles(pm)
    png = quarters_image(tmp_path / "f.png", 8, 8)
    with pytest.raises(ValueError, match="not an MBTiles or PMTiles archive"):
        maps.open_tiles(png)


def test_config_checks_the_map_settings(tmp_path: Path) -> None:
    image = quarters_image(tmp_path / "f.png")
    write_mbtiles(tmp_path / "f.mbtiles", BOUNDS, ZOOMS)
    cfg = load_config(None, {"map_image": str(image), "map_tiles": str(tmp_path / "f.mbtiles")})
    assert cfg.map_image == image.resolve() and cfg.map_tiles == (tmp_path / "f.mbtiles").resolve()
    assert load_config(None, {"map_image": ""}).map_image is None
    with pytest.raises(ConfigError, match=r"^invalid config: map_tiles \(from --map-tiles\): .*f.png: not an MBTiles"):
        load_config(None, {"map_tiles": str(image)})


@pytest.mark.parametrize(("flag", "make", "expect"), [
    ("--map-image", lambda d: d / "missing.png", "map_image (from --map-image): "),
    ("--map-image", lambda d: (d / "t.png", (d / "t.png").write_text("text"))[0], "not a PNG or JPEG image"),
    ("--map-tiles", lambda d: quarters_image(d / "f.png", 8, 8), "map_tiles (from --map-tiles): "),
])
def test_a_bad_map_stops_the_start_with_one_line(tmp_path: Path, flag: str, make, expect: str) -> None:  # type: ignore[no-untyped-def]
    path = make(tmp_path)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROVER_AGENT_")}
    res = subprocess.run([sys.executable, "-m", "rover_agent.cli", "run", flag, str(path), "--state-dir",
                          str(tmp_path / "st")], capture_output=True, text=True, env=env, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], res.stderr
    assert not (tmp_path / "st").exists()


# ----------------------------------------------------------------------------- serving them


@pytest.fixture(scope="module")
def mapped(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Live, dict[tuple[int, int, int], bytes]]]:
    d = tmp_path_factory.mktemp("maps")
    image = quarters_image(d / "field.png")
    held = write_mbtiles(d / "field.mbtiles", BOUNDS, ZOOMS)
    (d / "secret.txt").write_text("not for the map routes")
    server = Live(tmp_path_factory.mktemp("rover"), map_image=image, map_tiles=d / "field.mbtiles").start()
    try:
        yield server, held
    finally:
        server.stop()


def test_the_rover_says_which_maps_it_serves(mapped: tuple[Live, dict]) -> None:  # type: ignore[type-arg]
    live, _ = mapped
    doc = httpx.get(f"{live.url}/api/map").json()
    assert doc["image"] == {"url": "/api/map/image", "media_type": "image/png", "width": 400, "height": 240,
                            "bytes": Path(live.rover.config.map_image).stat().st_size}
    t = doc["tiles"]
    assert t["url"] == "/api/map/tiles/{z}/{x}/{y}"
    assert (t["kind"], t["format"], t["minzoom"], t["maxzoom"], t["attribution"]) == ("mbtiles", "png", 15, 18, "test tiles")
    r = httpx.get(f"{live.url}/api/map/image")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert r.content == Path(live.rover.config.map_image).read_bytes()


def test_tiles_are_served_and_a_tile_outside_answers_404(mapped: tuple[Live, dict]) -> None:  # type: ignore[type-arg]
    live, held = mapped
    with httpx.Client(base_url=live.url) as http:
        x, y = tile_xy(CORNERS["sw_lat"], CORNERS["sw_lon"], 17)
        r = http.get(f"/api/map/tiles/17/{x}/{y}")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert r.content == held[(17, x, y)]
        for path in (f"/api/map/tiles/17/{x + 40}/{y}", f"/api/map/tiles/17/{x}/{y + 40}", f"/api/map/tiles/12/{x}/{y}",
                     "/api/map/tiles/3/8/0", "/api/map/tiles/30/0/0"):
            assert http.get(path).status_code == 404, path
        for path in ("/api/map/tiles/-1/0/0", "/api/map/tiles/31/0/0", "/api/map/tiles/17/x/0",
                     f"/api/map/tiles/17/{x}/{y}.png", "/api/map/tiles/17/0/99999999999999999999999"):
            assert http.get(path).status_code in (404, 422), path


def test_nothing_but_the_named_files_can_be_read(mapped: tuple[Live, dict]) -> None:  # type: ignore[type-arg]
    live, _ = mapped
    secret = "not for the map routes"
    with httpx.Client(base_url=live.url) as http:
        for path in ("/api/map/secret.txt", "/api/map/image/../secret.txt", "/api/map/image/secret.txt",
                     "/api/map/image?path=secret.txt", "/api/map/tiles/..%2F..%2Fsecret.txt",
                     "/api/map/tiles/17/0/..%2Fsecret.txt", "/api/map/field.mbtiles", "/api/map/../../etc/passwd"):
            r = http.get(path)
            assert secret not in r.text and "root:" not in r.text, path
            assert r.status_code in (200, 404, 405, 422), (path, r.status_code)
            if r.status_code == 200:  # only the image itself answers, whatever follows it
                assert r.content == Path(live.rover.config.map_image).read_bytes(), path


def test_without_a_map_there_is_none(tmp_path: Path) -> None:
    live = Live(tmp_path).start()
    try:
        assert httpx.get(f"{live.url}/api/map").json() == {"image": None, "tiles": None}
        assert httpx.get(f"{live.url}/api/map/image").status_code == 404
        assert httpx.get(f"{live.url}/api/map/tiles/17/0/0").status_code == 404
    finally:
        live.stop()


def test_a_pmtiles_archive_is_served_alike(tmp_path: Path) -> None:
    held = write_pmtiles(tmp_path / "f.pmtiles", BOUNDS, ZOOMS)
    (tmp_path / "rover").mkdir()
    live = Live(tmp_path / "rover", map_tiles=tmp_path / "f.pmtiles").start()
    try:
        doc = httpx.get(f"{live.url}/api/map").json()
        assert doc["image"] is None and doc["tiles"]["kind"] == "pmtiles"
        (z, x, y), data = next(iter(held.items()))
        assert httpx.get(f"{live.url}/api/map/tiles/{z}/{x}/{y}").content == data
        assert httpx.get(f"{live.url}/api/map/tiles/{z}/{x + 99}/{y}").status_code == 404
    finally:
        live.stop()
