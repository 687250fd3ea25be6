"""The operator app drives a real rover: strokes, deploys, refusals, STOP ALL, touch, eyes-up."""

from __future__ import annotations

import json
import shutil
from typing import Any

import numpy as np
from playwright.sync_api import Browser, Page, expect

from rover_agent.testing import wait_for

from .conftest import AUTH, SHOTS, TOKEN, Live, Shots, app_page
from .helpers import INK_EMPTY, box, finger_paths, grid_of, set_brush, zigzag


def mouse_stroke(page: Page, pts: list[tuple[float, float]]) -> None:
    b = box(page)
    xy = [(b["x"] + u * b["width"], b["y"] + v * b["height"]) for u, v in pts]
    page.mouse.move(*xy[0])
    page.mouse.down()
    for p in xy[1:]:
        page.mouse.move(*p, steps=8)
    page.mouse.up()


def deploy(page: Page) -> str:
    page.click("#deploy")
    expect(page.locator("#deploy-result")).to_contain_text("target version", timeout=10000)
    return page.locator("#deploy-result").inner_text()


def quarter_mass(grid: np.ndarray) -> float:
    h, w = grid.shape
    return float(grid[: h // 2, : w // 2].sum())


def test_attract_stroke_over_the_nw_quarter_becomes_the_target(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        shots(page, "connected", keep=True)
        set_brush(page, 10)
        mouse_stroke(page, zigzag(0.05, 0.45, 0.075, 0.425, 7))
        shots(page, "drawn")
        before = live.target()["version"]
        text = deploy(page)
        shots(page, "deployed", keep=True)
        doc = live.target()
        assert doc["version"] > before and f"target version {doc['version']}" in text
        assert doc["kind"] == "drawing" and doc["origin"] == "r1"
        grid = grid_of(doc)
        assert quarter_mass(grid) > 0.9
        # The field's aspect ratio, row 0 north: the NW corner cell is drawn, the SE one not.
        h, w = grid.shape
        assert abs(w / h - 200 / 120) < 0.05
        assert grid[1, 1] > 100 * grid[-2, -2]
        # The drawing stays on screen after the deploy; the overlay shows the rover's target.
        page.check("#show-target")
        shots(page, "overlay", keep=True)

        # Repel too: undrawn cells become 0.5 against the attract cells' 1, repel cells 0.
        page.click("[data-mode=repel]")
        set_brush(page, 8)
        mouse_stroke(page, zigzag(0.6, 0.9, 0.6, 0.9, 5))
        deploy(page)
        shots(page, "attract-and-repel", keep=True)
        grid = grid_of(live.target())
        peak = grid.max()
        h, w = grid.shape
        background = grid[h // 2 - 2 : h // 2 + 2, int(w * 0.5) : int(w * 0.55)]
        assert np.allclose(background / peak, 0.5, atol=1e-6)
        assert grid[int(h * 0.75), int(w * 0.75)] == 0.0
        assert quarter_mass(grid) > 0.4


def test_a_refused_deploy_shows_the_error_and_keeps_the_target(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live, token="wrong-token-0000000000") as page:
        expect(page.locator("#banner")).to_contain_text("token was refused", timeout=10000)
        mouse_stroke(page, zigzag(0.55, 0.9, 0.1, 0.4, 4))
        before = live.target()
        page.click("#deploy")
        expect(page.locator("#deploy-result")).to_contain_text("refused", timeout=10000)
        assert "token" in page.locator("#deploy-result").inner_text()
        shots(page, "refused", keep=True)
        after = live.target()
        assert (after["version"], after["digest"]) == (before["version"], before["digest"])
        # The drawing is still there to deploy once the right token is entered.
        assert not page.evaluate(INK_EMPTY)


def test_stop_all_needs_a_second_tap_and_resume_undoes_it(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        page.click("#stop-all")
        shots(page, "stop-armed", keep=True)
        assert live.status()["command"] == "run"
        page.click("#stop-all")
        wait_for(lambda: live.status()["command"] == "stop", 5, "the rover to stop")
        expect(page.locator("#command-state")).to_have_text("STOPPED", timeout=5000)
        shots(page, "stopped", keep=True)
        page.click("#resume")
        wait_for(lambda: live.status()["command"] == "run", 5, "the rover to resume")


def test_two_fingers_draw_at_once_with_touch(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live, touch=True, size=(1280, 800)) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        page.tap("#clear")
        page.tap("[data-mode=attract]")
        set_brush(page, 10)
        cdp = page.context.new_cdp_session(page)
        # One finger in the NE quarter, one in the SW quarter, at the same time.
        finger_paths(cdp, page, [zigzag(0.6, 0.9, 0.1, 0.4, 4), zigzag(0.1, 0.4, 0.6, 0.9, 4)])
        shots(page, "two-fingers", keep=True)
        # Lift the fingers, then reach for the button: Chromium's gesture detector makes no
        # click of a tap that follows a two-finger gesture within about a second.
        page.wait_for_timeout(1500)
        page.tap("#deploy")
        expect(page.locator("#deploy-result")).to_contain_text("target version", timeout=10000)
        grid = grid_of(live.target())
        h, w = grid.shape
        ne, sw = grid[: h // 2, w // 2 :].sum(), grid[h // 2 :, : w // 2].sum()
        assert ne > 0.4 and sw > 0.4 and ne + sw > 0.95
        assert page.evaluate("scrollX === 0 && scrollY === 0 && visualViewport.scale === 1")


def test_eyes_up_double_tap_region_deploys(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live, touch=True, size=(800, 1280)) as page:  # a tablet held upright
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        page.tap("#clear")
        page.tap("[data-mode=eyesup]")
        set_brush(page, 12)
        expect(page.locator("#eyesup-state")).to_contain_text("Double-tap to start")
        b = box(page)
        sx, sy = b["x"] + 0.25 * b["width"], b["y"] + 0.75 * b["height"]
        before = live.target()["version"]
        page.touchscreen.tap(sx, sy)
        page.touchscreen.tap(sx, sy)
        expect(page.locator("#eyesup-state")).to_contain_text("Shading")
        cdp = page.context.new_cdp_session(page)
        finger_paths(cdp, page, [zigzag(0.06, 0.44, 0.58, 0.92, 6)])
        shots(page, "shading", keep=True)
        assert live.target()["version"] == before  # nothing goes out before the closing double-tap
        page.touchscreen.tap(sx, sy)
        page.touchscreen.tap(sx, sy)
        expect(page.locator("#deploy-result")).to_contain_text("target version", timeout=10000)
        shots(page, "eyes-up-deployed", keep=True)
        grid = grid_of(live.target())
        h, w = grid.shape
        assert grid[h // 2 :, : w // 2].sum() > 0.9  # the SW quarter


def test_markers_tap_drag_long_press(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        page.click("[data-mode=markers]")
        page.click("[data-kind=dd]")
        b = box(page)
        page.mouse.click(b["x"] + 0.5 * b["width"], b["y"] + 0.5 * b["height"])
        markers = wait_for(lambda: live.http.get("/api/markers").json()["markers"], 5, "a marker")
        assert len(markers) == 1 and markers[0]["kind"] == "dd"
        assert abs(markers[0]["x"] - 100) < 3 and abs(markers[0]["y"] - 60) < 3
        # Drag it to the NE quarter.
        page.wait_for_timeout(800)  # the next snapshot (5 a second) carries the marker
        page.mouse.move(b["x"] + 0.5 * b["width"], b["y"] + 0.5 * b["height"])
        page.mouse.down()
        page.mouse.move(b["x"] + 0.75 * b["width"], b["y"] + 0.25 * b["height"], steps=10)
        page.mouse.up()
        wait_for(lambda: live.http.get("/api/markers").json()["markers"][0]["x"] > 140, 5, "the marker to move")
        page.wait_for_timeout(400)
        shots(page, "marker-moved", keep=True)
        m = live.http.get("/api/markers").json()["markers"][0]
        assert abs(m["x"] - 150) < 3 and abs(m["y"] - 90) < 3
        page.wait_for_timeout(400)
        page.mouse.move(b["x"] + 0.75 * b["width"], b["y"] + 0.25 * b["height"])
        page.mouse.down()
        # Held well past the app's long press (650 ms): a busy renderer may run its timer late,
        # and would handle the release first.
        page.wait_for_timeout(2000)
        page.mouse.up()
        wait_for(lambda: not live.http.get("/api/markers").json()["markers"], 5, "the marker to go")


def test_save_load_and_export(browser: Browser, live: Live, shots: Shots, tmp_path: Any) -> None:
    with app_page(browser, live) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        page.click("[data-mode=attract]")
        mouse_stroke(page, zigzag(0.1, 0.4, 0.1, 0.4, 3))
        page.click("[data-mode=repel]")
        mouse_stroke(page, zigzag(0.6, 0.9, 0.6, 0.9, 3))
        with page.expect_download() as dl:
            page.click("#save")
        saved = tmp_path / "drawing.json"
        dl.value.save_as(saved)
        doc = json.loads(saved.read_text())
        assert doc["format"] == "rover-agent-drawing"
        assert [s["mode"] for s in doc["strokes"]] == ["attract", "repel"]
        page.click("#clear")
        assert page.evaluate(INK_EMPTY)
        page.set_input_files("#load-file", str(saved))
        expect(page.locator("#deploy-result")).to_contain_text("2 strokes")
        assert not page.evaluate(INK_EMPTY)
        deploy(page)
        page.check("#show-target")
        page.check("#show-coverage")
        page.wait_for_timeout(300)
        shots(page, "loaded-deployed-overlays", keep=True)
        with page.expect_download() as dl:
            page.click("#export")
        png = tmp_path / "export.png"
        dl.value.save_as(png)
        version = live.target()["version"]
        assert dl.value.suggested_filename == f"target-v{version}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        shutil.copy(png, SHOTS / "export-target.png")
        page.click("#undo")  # undo the load: the drawing before it comes back (empty here)
        assert page.evaluate(INK_EMPTY)


def test_missing_token_is_asked_for_and_stored(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live, token=None) as page:
        expect(page.locator("#banner")).to_contain_text("No operator token", timeout=10000)
        expect(page.locator("#rovers tbody tr")).to_have_count(1)  # the map is live read-only
        shots(page, "no-token", keep=True)
        page.fill("#token-input", TOKEN)
        page.click("#token-form button")
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        expect(page.locator("#banner")).to_be_hidden()
        assert page.evaluate("localStorage.getItem('rover-agent.token')") == TOKEN


def test_detections_panel_lists_reports(live: Live, browser: Browser, shots: Shots) -> None:
    with app_page(browser, live) as page:
        r = live.http.post("/api/detections", headers=AUTH,
                           json={"tag_id": 17, "kind": "hvt", "x": 30.0, "y": 20.0, "detector": "r1"})
        assert r.status_code == 201, r.text
        row = page.locator("#detections tbody tr").first
        expect(row).to_contain_text("17", timeout=8000)
        expect(row).to_contain_text("hvt")
        expect(row).to_contain_text("30.0, 20.0 m")


def test_deploys_carry_the_chosen_team(browser: Browser, live: Live, shots: Shots) -> None:
    with app_page(browser, live, url_query="?team=red") as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        expect(page.locator("#team")).to_have_value("red")
        mouse_stroke(page, zigzag(0.1, 0.4, 0.1, 0.4, 3))
        before = live.target()
        page.click("#deploy")
        expect(page.locator("#deploy-result")).to_contain_text("refused", timeout=10000)
        assert "team 'red'" in page.locator("#deploy-result").inner_text()
        shots(page, "other-team", keep=True)
        assert live.target()["version"] == before["version"]
        page.select_option("#team", "blue")
        deploy(page)
        assert live.target()["team"] == "blue"
