"""The app on every screen an operator carries, with touch: phones upright and sideways, a
tablet upright, a tablet or laptop sideways.

On each: the map is most of the screen and nothing covers the field; there is no horizontal
scrolling and every control is a fingertip tall; a two-finger pinch zooms and a two-finger
drag pans without drawing; one finger draws, and Deploy makes that the rover's target where
the finger went; STOP ALL (two taps) stops the rover and RESUME resumes it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest
from playwright.sync_api import Browser, Page, expect

from rover_agent.testing import wait_for

from .conftest import Live, Shots, app_page, at_field, canvas_at, field_box
from .helpers import INK_EMPTY, finger_paths, grid_of, set_brush, touch, zigzag

SCREENS = {  # name: (size, a phone)
    "phone-upright": ((390, 844), True),
    "phone-sideways": ((844, 390), True),
    "tablet-upright": ((820, 1180), False),
    "tablet-sideways": ((1280, 800), False),
}
MIN_CONTROL_PX = 44

SMALL_CONTROLS = """() => [...document.querySelectorAll(
    'button, select, input[type=range], input[type=password], label:has(input[type=checkbox])')]
  .filter((el) => { const r = el.getBoundingClientRect(); return r.width > 0 && r.height > 0; })
  .filter((el) => el.getBoundingClientRect().height < %d)
  .map((el) => el.id || el.textContent.trim())""" % MIN_CONTROL_PX

# The share of the screen the map shows: the map's box, less what bars over it cover.
MAP_SHARE = """() => {
  const area = (r) => Math.max(0, r.width) * Math.max(0, r.height);
  const cut = (a, b) => area({ width: Math.min(a.right, b.right) - Math.max(a.left, b.left),
                               height: Math.min(a.bottom, b.bottom) - Math.max(a.top, b.top) });
  const screen = { left: 0, top: 0, right: innerWidth, bottom: innerHeight };
  const map = document.getElementById('map').getBoundingClientRect();
  let free = cut(map, screen);
  for (const id of ['top', 'toolbar', 'deploy-result']) {
    const el = document.getElementById(id);
    if (getComputedStyle(el).position === 'fixed') free -= cut(map, el.getBoundingClientRect());
  }
  return free / (innerWidth * innerHeight);
}"""

# What lies on top at points across the field: it must be the map, not a bar or a button.
COVERED = """(pts) => pts.filter(([x, y]) => {
  const el = document.elementFromPoint(x, y);
  return !el || !el.closest('#stage') || el.closest('.on-map, .leaflet-control');
})"""


def on_top(page: Page, selector: str) -> bool:
    """Whether the element is what a finger at its centre touches (not hidden under a sheet)."""
    return bool(page.evaluate("""(sel) => { const el = document.querySelector(sel), r = el.getBoundingClientRect();
        const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
        return r.width > 0 && !!hit && (hit === el || el.contains(hit)); }""", selector))


def pinch(cdp: Any, centre: tuple[float, float], d0: float, d1: float, steps: int = 10) -> None:
    """Two fingers either side of centre, their spacing going from d0 to d1 pixels."""
    cx, cy = centre
    touch(cdp, "touchStart", [(cx - d0 / 2, cy), (cx + d0 / 2, cy)])
    for i in range(1, steps + 1):
        d = d0 + (d1 - d0) * i / steps
        touch(cdp, "touchMove", [(cx - d / 2, cy), (cx + d / 2, cy)])
    touch(cdp, "touchEnd", [])


def two_finger_drag(cdp: Any, start: tuple[float, float], delta: tuple[float, float], apart: float = 60,
                    steps: int = 10) -> None:
    x, y = start
    for i in range(steps + 1):
        f = i / steps
        pts = [(x - apart / 2 + delta[0] * f, y + delta[1] * f), (x + apart / 2 + delta[0] * f, y + delta[1] * f)]
        touch(cdp, "touchStart" if i == 0 else "touchMove", pts)
    touch(cdp, "touchEnd", [])


def settle(page: Page) -> None:
    """Chromium's gesture detector makes no click of a tap within about a second of a
    multi-finger gesture; a person's hand needs that long to reach a button anyway."""
    page.wait_for_timeout(1200)


def tap_until(page: Page, selector: str, done: Callable[[], bool], attempts: int = 5) -> None:
    """Tap until ``done()``: on a loaded machine the gesture detector may still swallow the
    first tap after a multi-finger gesture, however long ``settle`` waited."""
    for _ in range(attempts):
        page.tap(selector)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            if done():
                return
            page.wait_for_timeout(100)
    raise AssertionError(f"tapping {selector} {attempts} times did nothing")


def close(a: dict[str, float], b: dict[str, float], tol: float = 1.5) -> bool:
    return all(abs(a[k] - b[k]) <= tol for k in ("x", "y", "width", "height"))


@pytest.mark.parametrize("screen", list(SCREENS))
def test_the_app_on_every_screen(browser: Browser, live: Live, shots: Shots, screen: str) -> None:
    (w, h), phone = SCREENS[screen]
    with app_page(browser, live, touch=True, mobile=phone, size=(w, h), scale=2 if phone else 1) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        page.wait_for_timeout(300)
        share = page.evaluate(MAP_SHARE)
        assert share >= 0.5, f"the map shows on {share:.0%} of the screen"
        field = field_box(page)
        grid = [at_field(page, u, v) for u in (0.02, 0.5, 0.98) for v in (0.02, 0.5, 0.98)]
        assert page.evaluate(COVERED, grid) == [], "something covers the field"
        assert page.evaluate("document.documentElement.scrollWidth <= innerWidth && scrollX === 0")
        assert page.evaluate(SMALL_CONTROLS) == []
        shots(page, "map", keep=True)

        # Two fingers pinching zoom the map and draw nothing.
        page.tap("#clear")
        cdp = page.context.new_cdp_session(page)
        before = live.target()["version"]
        pinch(cdp, at_field(page, 0.5, 0.5), 60, 200)
        zoomed = field_box(page)
        assert zoomed["width"] > 2.2 * field["width"], (field, zoomed)
        assert abs(zoomed["width"] / zoomed["height"] - field["width"] / field["height"]) < 0.02
        assert page.evaluate(INK_EMPTY), "the pinch drew"
        shots(page, "pinched", keep=True)
        # Two fingers close together moving together pan it.
        two_finger_drag(cdp, (w * 0.5, h * 0.5), (60, -40))
        panned = field_box(page)
        assert abs(panned["x"] - zoomed["x"] - 60) < 3 and abs(panned["y"] - zoomed["y"] + 40) < 3, (zoomed, panned)
        assert abs(panned["width"] - zoomed["width"]) < 1
        assert page.evaluate(INK_EMPTY), "the pan drew"
        settle(page)
        tap_until(page, "#zoom-fit", lambda: close(field_box(page), field))
        assert live.target()["version"] == before

        # One finger draws over the NE quarter, and Deploy makes that the rover's target.
        set_brush(page, 10)
        finger_paths(cdp, page, [zigzag(0.58, 0.92, 0.08, 0.42, 6)])
        assert close(field_box(page), field), "one finger moved the map"
        assert not page.evaluate(INK_EMPTY)
        settle(page)
        tap_until(page, "#deploy", lambda: "target version" in (page.locator("#deploy-result").text_content() or ""))
        shots(page, "deployed", keep=True)
        doc = live.target()
        assert doc["version"] > before and doc["kind"] == "drawing"
        g = grid_of(doc)
        gh, gw = g.shape
        assert g[: gh // 2, gw // 2 :].sum() > 0.9, "the target is not where the finger drew"

        # STOP ALL: armed by the first tap, sent by the second.
        assert on_top(page, "#stop-all")
        page.tap("#stop-all")
        expect(page.locator("#stop-all")).to_have_class("danger big armed")
        assert live.status()["command"] == "run"
        page.tap("#stop-all")
        wait_for(lambda: live.status()["command"] == "stop", 5, "the rover to stop")
        expect(page.locator("#command-state")).to_have_text("STOPPED", timeout=5000)
        shots(page, "stopped", keep=True)
        page.tap("#resume")
        wait_for(lambda: live.status()["command"] == "run", 5, "the rover to resume")


@pytest.mark.parametrize("screen", ["phone-upright", "phone-sideways"])
def test_phones_open_tools_and_panels_over_the_map(browser: Browser, live: Live, shots: Shots, screen: str) -> None:
    (w, h), _ = SCREENS[screen]
    with app_page(browser, live, touch=True, mobile=True, size=(w, h), scale=2) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        expect(page.locator("#modes")).to_be_hidden()
        expect(page.locator("#side")).to_be_hidden()
        page.tap("#tools-toggle")
        expect(page.locator("[data-mode=repel]")).to_be_visible()
        assert page.evaluate(SMALL_CONTROLS) == []
        shots(page, "tools", keep=True)
        page.tap("[data-mode=repel]")
        expect(page.locator("#modes")).to_be_hidden()
        expect(page.locator("#tools-toggle")).to_have_text("Repel")
        page.tap("#panel-toggle")
        expect(page.locator("#rovers tbody tr")).to_have_count(1)
        expect(page.locator("#rovers tbody tr").first).to_be_visible()
        assert on_top(page, "#stop-all"), "the panels cover STOP ALL"
        assert page.evaluate("document.documentElement.scrollWidth <= innerWidth && "
                             "document.getElementById('rovers').getBoundingClientRect().right <= innerWidth")
        assert page.evaluate(SMALL_CONTROLS) == []
        shots(page, "panels", keep=True)
        page.tap("#panel-close")
        expect(page.locator("#side")).to_be_hidden()


def test_a_phone_asks_for_the_token_over_the_map(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live, token=None, touch=True, mobile=True, size=(390, 844), scale=2) as page:
        expect(page.locator("#banner")).to_contain_text("No operator token", timeout=10000)
        page.wait_for_timeout(300)
        assert page.evaluate(MAP_SHARE) >= 0.5
        grid = [at_field(page, u, v) for u in (0.02, 0.5, 0.98) for v in (0.02, 0.5, 0.98)]
        assert page.evaluate(COVERED, grid) == [], "the banner covers the field"
        shots(page, "token", keep=True)
        page.tap("#token-input")
        page.fill("#token-input", "browser-token-0123456789")
        page.tap("#token-form button")
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        expect(page.locator("#banner")).to_be_hidden()


def test_a_mouse_wheel_zooms_a_right_drag_pans_and_a_left_drag_draws(browser: Browser, live: Live) -> None:
    with app_page(browser, live, size=(1280, 800)) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        page.click("#clear")
        field = field_box(page)
        page.mouse.move(*at_field(page, 0.25, 0.25))
        page.mouse.wheel(0, -300)
        wait_for(lambda: field_box(page)["width"] > 1.5 * field["width"], 5, "the wheel to zoom in")
        zoomed = field_box(page)
        page.wait_for_timeout(200)
        x, y = at_field(page, 0.3, 0.3)
        page.mouse.move(x, y)
        page.mouse.down(button="right")
        page.mouse.move(x + 120, y + 50, steps=8)
        page.mouse.up(button="right")
        panned = field_box(page)
        assert abs(panned["x"] - zoomed["x"] - 120) < 3 and abs(panned["y"] - zoomed["y"] - 50) < 3, (zoomed, panned)
        assert page.evaluate(INK_EMPTY), "the right drag drew"
        # The left button draws, and where it went is where the stroke is in field terms.
        page.mouse.move(*at_field(page, 0.3, 0.3))
        page.mouse.down()
        page.mouse.move(*at_field(page, 0.4, 0.3), steps=8)
        page.mouse.up()
        assert not page.evaluate(INK_EMPTY)
        page.click("#zoom-fit")
        assert close(field_box(page), field)
        ink = canvas_at(page, "ink", 0.35, 0.3)[0]
        assert ink[3] > 0, "the stroke is not where it was drawn once the map is fitted again"
        assert canvas_at(page, "ink", 0.35, 0.6)[0][3] == 0
