"""The operator app and buildings: a configured one is drawn, one drawn in the app reaches the
rover's obstacle set, and a long press removes it again."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pymap3d
import pytest
from playwright.sync_api import Browser, Page, expect

from rover_agent.config import DEFAULT_FIELD
from rover_agent.testing import wait_for

from .conftest import Live, Shots, app_page, at_field, canvas_at

L1, L2 = 200.0, 120.0  # the embedded default field, in metres (close enough for pixels)
BUILDING_RGB = (185, 169, 138)  # field.js fills buildings with #b9a98a


def geo(x: float, y: float) -> list[float]:
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, DEFAULT_FIELD["sw_lat"], DEFAULT_FIELD["sw_lon"], 0.0)
    return [float(lat), float(lon)]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    hangar = [geo(120, 30), geo(150, 30), geo(150, 60), geo(120, 60)]
    server = Live(tmp_path_factory.mktemp("rover"), obstacles=[{"id": "hangar", "polygon": hangar}]).start()
    try:
        yield server
    finally:
        server.stop()


def screen(page: Page, x: float, y: float) -> tuple[float, float]:
    """Page pixels of field metres (x east, y north)."""
    return at_field(page, x / L1, 1 - y / L2)


def base_pixel(page: Page, x: float, y: float) -> tuple[int, int, int]:
    r, g, b, _ = canvas_at(page, "base", x / L1, 1 - y / L2)[0]
    return int(r), int(g), int(b)


def is_building(rgb: tuple[int, int, int]) -> bool:
    return all(abs(a - b) <= 6 for a, b in zip(rgb, BUILDING_RGB))


def obstacles(live: Live) -> list[dict[str, Any]]:
    return live.http.get("/api/obstacles").json()["obstacles"]  # type: ignore[no-any-return]


def test_the_app_draws_a_configured_building_adds_one_and_long_press_removes_it(
        browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        assert is_building(base_pixel(page, 135, 45)), base_pixel(page, 135, 45)
        assert not is_building(base_pixel(page, 40, 90))
        shots(page, "configured", keep=True)

        page.click("button[data-mode='obstacles']")
        corners = [(30.0, 80.0), (55.0, 80.0), (55.0, 100.0), (30.0, 100.0)]
        for x, y in corners:
            page.mouse.click(*screen(page, x, y))
            page.wait_for_timeout(120)
        shots(page, "outline")
        page.mouse.click(*screen(page, *corners[0]))  # the first corner again closes it
        expect(page.locator("#deploy-result")).to_contain_text("added", timeout=10000)
        added = wait_for(lambda: [o for o in obstacles(live) if o["id"] != "hangar"], 10, "the new building")
        (shed,) = added
        assert len(shed["polygon"]) == 4
        for (x, y), (ex, ey) in zip(shed["polygon"], corners):
            assert abs(x - ex) < 2.0 and abs(y - ey) < 2.0
        # The rover's planner has it, and the map shows it once the rover's snapshot does.
        assert live.rover.control.steering.raw.n_polygons == 2
        wait_for(lambda: is_building(base_pixel(page, 42, 90)), 10, "the new building on the map")
        shots(page, "added", keep=True)

        x, y = screen(page, 42, 90)
        page.mouse.move(x, y)
        page.mouse.down()
        page.wait_for_timeout(2000)  # well past the long press (650 ms), for a busy renderer's timer
        page.mouse.up()
        wait_for(lambda: [o["id"] for o in obstacles(live)] == ["hangar"], 10, "the building removed")
        wait_for(lambda: not is_building(base_pixel(page, 42, 90)), 10, "the building gone from the map")
        assert is_building(base_pixel(page, 135, 45))
        shots(page, "removed")
