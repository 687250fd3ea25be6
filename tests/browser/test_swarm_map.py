"""Every rover of a gossiping swarm shows on the map of the one the operator reaches."""

from __future__ import annotations

from pathlib import Path

from playwright.sync_api import Browser, expect

from rover_agent.testing import wait_for

from .conftest import AUTH, Live, Shots, app_page, canvas_at, field_box, home_at

FIELD_M = (200.0, 120.0)  # the daemon's embedded field, which these rovers use


def test_three_rovers_on_the_map_and_a_lost_one_greyed(browser: Browser, swarm3: list[Live], shots: Shots) -> None:
    a, b, c = swarm3
    ids = {r.rover.config.id for r in swarm3}
    wait_for(lambda: {p["id"] for p in a.status()["peers"]} >= ids - {"sa"}, 15, "sa to hear sb and sc")
    # Hold everyone still so the places read from each rover match what the map shows.
    assert a.http.post("/api/commands/stop", headers=AUTH).json()["applied"]
    for r in swarm3:
        wait_for(lambda r=r: r.status()["command"] == "stop", 10, f"{r.rover.config.id} to stop")
    with app_page(browser, a) as page:
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        expect(page.locator("#rovers tbody tr")).to_have_count(3, timeout=10000)
        page.wait_for_timeout(1500)  # a few snapshots: stopped rovers have settled
        shots(page, "three-rovers", keep=True)
        for r in swarm3:
            pos = r.status()["position"]
            u, v = pos["x"] / FIELD_M[0], 1 - pos["y"] / FIELD_M[1]
            alpha = max(px[3] for px in canvas_at(page, "live", u, v, half=3))
            assert alpha > 200, f"no rover drawn at {r.rover.config.id}'s place {pos}"
        for rid in ids:
            expect(page.locator(f"#rovers tr[data-rover='{rid}']")).to_be_visible()
        # A rover that falls silent is greyed once it is past the dropout time.
        c.stop()
        expect(page.locator("#rovers tr[data-rover='sc']")).to_have_class("lost ", timeout=10000)
        shots(page, "sc-lost", keep=True)
        assert a.http.post("/api/commands/resume", headers=AUTH).json()["applied"]


def test_a_rover_at_the_east_wall_keeps_its_name_on_a_phone(browser: Browser, tmp_path: Path, shots: Shots) -> None:
    """On a phone the field fills the screen's width, so a rover working along the east wall
    would have its name drawn off the canvas: it goes to the left of the dot instead."""
    rover = Live(tmp_path, id="east-1", **home_at(FIELD_M[0] - 2.0, 60.0)).start()
    try:
        assert rover.http.post("/api/commands/stop", headers=AUTH).json()["applied"]
        wait_for(lambda: rover.status()["command"] == "stop", 10, "the rover to stop")
        with app_page(browser, rover, size=(390, 844), touch=True, mobile=True, scale=2) as page:
            page.wait_for_timeout(1500)
            shots(page, "east-wall-label", keep=True)
            pos = rover.status()["position"]
            u, v = pos["x"] / FIELD_M[0], 1 - pos["y"] / FIELD_M[1]
            width = field_box(page)["width"]
            # The name's band: 14-60 CSS px left of the dot's centre, 8-22 px below it.
            band = [px for du in range(14, 61, 4) for px in canvas_at(page, "live", u - du / width, v + 15 / (width * FIELD_M[1] / FIELD_M[0]), half=6)]
            dark = [p for p in band if p[3] > 200 and max(p[:3]) < 90]
            assert len(dark) > 20, f"no name drawn left of the rover at {pos}"
    finally:
        rover.stop()


def test_a_team_too_large_for_its_basis_is_told_under_the_metric(browser: Browser, tmp_path: Path, shots: Shots) -> None:
    """A mission may set fewer modes than the rovers' 16 to save traffic; 25 rovers can hide a
    lattice of visits from K = 10, and the operator reads what K the team needs under the
    metric's plot."""
    rover = Live(tmp_path, id="big-1", K=10).start()
    try:
        assert rover.http.put("/api/target", headers=AUTH, json={"drawing": {
            "width": 2, "height": 1, "attract": [1, 0], "repel": [0, 0]}}).status_code == 200
        wait_for(lambda: rover.rover.control.own_ck() is not None, 10, "own coverage")
        with app_page(browser, rover) as page:
            note = page.locator("#basis-note")
            expect(note).to_be_hidden()

            async def teammates(count: int) -> None:
                ck, version = rover.rover.control.own_ck(), rover.rover.state.target_version
                for i in range(count):
                    rover.rover.peer_update(f"mate-{i}", team=rover.rover.config.team, ck=ck, target_version=version,
                                            position=(20.0 + 5 * i, 60.0))

            rover.call(teammates(24))
            wait_for(lambda: rover.status()["team_size"] == 25, 10, "a team of 25")
            expect(note).to_be_visible(timeout=8000)
            expect(note).to_contain_text("A team of 25 needs K = 12 on every rover (they use 10)")
            shots(page, "basis-note", keep=True)
            rover.call(teammates(63))  # 64 in all: past what a message carries, the team must be split
            wait_for(lambda: rover.status()["team_size"] == 64, 10, "a team of 64")
            expect(note).to_contain_text("A team of 64 needs K = 18, more than a rover's messages carry (16): "
                                         "run it as teams of at most 63", timeout=8000)
    finally:
        rover.stop()
