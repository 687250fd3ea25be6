"""Every rover of a gossiping swarm shows on the map of the one the operator reaches."""

from __future__ import annotations

from playwright.sync_api import Browser, expect

from rover_agent.testing import wait_for

from .conftest import AUTH, Live, Shots, app_page, canvas_at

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
