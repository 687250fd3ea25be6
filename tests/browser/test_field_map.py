"""The field's own map under the drawing: an image spanning the corners (``--map-image``) and
offline tiles (``--map-tiles``), each served by the rover and checked in screenshot pixels.

The rovers are held still (STOP) so no trail crosses the pixels read; the target overlay is
switched off as an operator would, through the app, so only map and ink are on screen.
"""

from __future__ import annotations

import io
import statistics
from collections.abc import Iterator

import pytest
from PIL import Image
from playwright.sync_api import Browser, Page, expect

from rover_agent.config import DEFAULT_FIELD
from rover_agent.testing import wait_for
from tests.map_files import QUARTERS, quarters_image, write_mbtiles, zoom_colour

from .conftest import AUTH, Live, Shots, app_page, at_field, field_box
from .helpers import finger_paths, set_brush
from .test_screens import SCREENS, pinch, settle

INK_RGB = (31, 111, 224)  # the attract stroke colour, drawn at 55 % opacity
INK_ALPHA = 0.55
TILE_ZOOMS = range(15, 21)


def screen_rgb(page: Page, u: float, v: float, shot: Image.Image | None = None) -> tuple[int, int, int]:
    """The median colour on screen of a 7 x 7 CSS-pixel patch at field point (u, v)."""
    img = shot or Image.open(io.BytesIO(page.screenshot())).convert("RGB")
    scale = img.width / page.viewport_size["width"]  # type: ignore[index]
    x, y = at_field(page, u, v)
    pts = [img.getpixel((round((x + dx) * scale), round((y + dy) * scale))) for dx in range(-3, 4) for dy in range(-3, 4)]
    return tuple(int(statistics.median(p[i] for p in pts)) for i in range(3))  # type: ignore[return-value]


def near(a: tuple[int, ...], b: tuple[float, ...], tol: float) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def tile_requests(page: Page) -> list[tuple[int, int]]:
    """(zoom, HTTP status) of every tile the page has fetched, from its resource timings."""
    entries = page.evaluate("performance.getEntriesByType('resource').filter((e) => e.name.includes('/api/map/tiles/'))"
                            ".map((e) => [e.name, e.responseStatus])")
    return [(int(name.split("/api/map/tiles/")[1].split("/")[0]), int(status)) for name, status in entries]


def target_overlay_off(page: Page) -> None:
    """Untick 'Target overlay' in the panels (a sheet to open first on a phone)."""
    phone = page.locator("#panel-toggle").is_visible()
    if phone:
        page.tap("#panel-toggle")
    page.locator("#show-target").uncheck()
    if phone:
        page.tap("#panel-close")


def held(server: Live) -> Live:
    assert server.http.post("/api/commands/stop", headers=AUTH).json()["applied"]
    wait_for(lambda: server.status()["command"] == "stop", 10, "the rover to stop")
    return server


@pytest.fixture(scope="module")
def imaged(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    image = quarters_image(tmp_path_factory.mktemp("map") / "field.png")
    server = Live(tmp_path_factory.mktemp("rover"), map_image=image).start()
    try:
        yield held(server)
    finally:
        server.stop()


@pytest.fixture(scope="module")
def tiled(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    d = tmp_path_factory.mktemp("map")
    f = DEFAULT_FIELD  # the browser tests' rovers use the embedded field
    write_mbtiles(d / "field.mbtiles", (f["sw_lon"], f["sw_lat"], f["ne_lon"], f["ne_lat"]), TILE_ZOOMS)
    server = Live(tmp_path_factory.mktemp("rover"), map_tiles=d / "field.mbtiles").start()
    try:
        yield held(server)
    finally:
        server.stop()


@pytest.mark.parametrize("screen", ["phone-upright", "tablet-sideways"])
def test_the_map_image_lies_under_the_drawing(browser: Browser, imaged: Live, shots: Shots, screen: str) -> None:
    (w, h), phone = SCREENS[screen]
    with app_page(browser, imaged, touch=True, mobile=phone, size=(w, h), scale=2 if phone else 1) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        img = page.locator("img.leaflet-image-layer")
        expect(img).to_have_count(1)
        wait_for(lambda: page.evaluate("document.querySelector('img.leaflet-image-layer').complete"), 10,
                 "the map image to load")
        b, f = img.bounding_box(), field_box(page)
        assert b is not None and all(abs(b[k] - f[k]) <= 1.5 for k in ("x", "y", "width", "height")), (b, f)
        target_overlay_off(page)
        set_brush(page, 8)
        cdp = page.context.new_cdp_session(page)
        finger_paths(cdp, page, [[(0.06, 0.2), (0.44, 0.2)]], steps=12)  # along the NW quarter
        settle(page)
        shot = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
        shots(page, "image", keep=True)
        for name, (u, v) in {"nw": (0.25, 0.38), "ne": (0.75, 0.25), "sw": (0.25, 0.75), "se": (0.75, 0.75)}.items():
            rgb = screen_rgb(page, u, v, shot)
            assert near(rgb, QUARTERS[name], 12), f"{name} quarter shows {rgb}, the image has {QUARTERS[name]}"
        under = screen_rgb(page, 0.25, 0.2, shot)
        expect_rgb = tuple(INK_ALPHA * i + (1 - INK_ALPHA) * m for i, m in zip(INK_RGB, QUARTERS["nw"]))
        assert near(under, expect_rgb, 20), f"under the stroke {under}, ink over the image would be {expect_rgb}"

        # Zoomed in, the image still spans the field exactly.
        pinch(cdp, at_field(page, 0.3, 0.3), 60, 180)
        b, zoomed = img.bounding_box(), field_box(page)
        assert zoomed["width"] > 2 * f["width"], (f, zoomed)
        assert b is not None and all(abs(b[k] - zoomed[k]) <= 1.5 for k in ("x", "y", "width", "height")), (b, zoomed)
        shots(page, "image-zoomed", keep=True)


def test_tiles_are_requested_and_drawn(browser: Browser, tiled: Live, shots: Shots) -> None:
    (w, h), _ = SCREENS["phone-sideways"]
    with app_page(browser, tiled, touch=True, mobile=True, size=(w, h), scale=2) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        wait_for(lambda: page.locator("img.leaflet-tile-loaded").count() >= 4, 10, "tiles to load")
        responses = tile_requests(page)
        assert responses and all(status == 200 for _, status in responses), responses
        zooms = {z for z, _ in responses}
        target_overlay_off(page)
        page.wait_for_timeout(300)
        shot = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
        shots(page, "tiles", keep=True)
        for u, v in ((0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)):
            rgb = screen_rgb(page, u, v, shot)
            assert any(near(rgb, zoom_colour(z), 12) for z in zooms), f"{rgb} at ({u}, {v}) is no tile of zoom {zooms}"

        # Zooming in asks for the next zoom level's tiles, and they are drawn.
        cdp = page.context.new_cdp_session(page)
        pinch(cdp, at_field(page, 0.5, 0.5), 60, 260)
        wait_for(lambda: max(z for z, _ in tile_requests(page)) > max(zooms), 10, "tiles of a deeper zoom")
        deeper = max(z for z, _ in tile_requests(page))
        # Status 0: a tile the browser itself cancelled mid-zoom (Leaflet drops loads it no
        # longer needs); every tile the server answered was served.
        assert all(status in (0, 200) for _, status in tile_requests(page)), tile_requests(page)
        assert any(z == deeper and status == 200 for z, status in tile_requests(page))
        wait_for(lambda: near(screen_rgb(page, 0.5, 0.45), zoom_colour(deeper), 12), 10,
                 "the deeper zoom's tile drawn (after the zoom animation and the tile's fade)")
        shots(page, "tiles-zoomed", keep=True)


def test_without_a_map_the_field_is_the_plain_grid(browser: Browser, live: Live) -> None:
    with app_page(browser, live) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        assert page.locator("img.leaflet-image-layer, img.leaflet-tile").count() == 0
        target_overlay_off(page)
        page.wait_for_timeout(300)
        assert near(screen_rgb(page, 0.3, 0.3), (0xEE, 0xF0, 0xE8), 6)
