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


# Rovers in a row 12 px apart, names 50 px wide: the spacing of a swarm gathered on a small
# drawing seen on a phone. Placed by the app's own code, in the browser.
CROWDED_NAMES = """async () => {
  const { placeLabels, LABEL_HEIGHT } = await import('./js/swarm.js');
  const items = [];
  for (let i = 0; i < 25; i++) {
    items.push({ id: `mate-${i}`, x: 40 + 12 * i, y: 400, radius: 10, width: 50, rank: i === 12 ? 0 : 1 });
  }
  const lone = { id: 'east-1', x: 384, y: 200, radius: 10, width: 45, rank: 0 };
  return { items, lone, height: LABEL_HEIGHT, row: [...placeLabels(items, 390, 844)],
           east: [...placeLabels([lone], 390, 844)] };
}"""


def test_crowded_rovers_names_never_run_into_each_other(browser: Browser, tmp_path: Path, shots: Shots) -> None:
    """Rovers a few metres apart used to have every name drawn beside every dot, one
    unreadable line of letters; now a name is drawn only where it covers no other name and
    no other rover's dot and stays on the canvas, the serving rover's always."""
    rover = Live(tmp_path, id="crowd-0", **home_at(100.0, 60.0)).start()
    try:
        assert rover.http.post("/api/commands/stop", headers=AUTH).json()["applied"]
        with app_page(browser, rover, size=(390, 844), touch=True, mobile=True, scale=2) as page:
            pos = rover.status()["position"]

            async def teammates() -> None:
                for i in range(1, 25):
                    rover.rover.peer_update(f"mate-{i}", team=rover.rover.config.team, ck=None,
                                            target_version=rover.rover.state.target_version,
                                            position=(pos["x"] + 3.0 * (i % 6), pos["y"] + 3.0 * (i // 6)))

            rover.call(teammates())
            expect(page.locator("#rovers tbody tr")).to_have_count(25, timeout=10000)
            page.wait_for_timeout(1000)
            shots(page, "crowded-names", keep=True)
            out = page.evaluate(CROWDED_NAMES)
    finally:
        rover.stop()
    height, items = out["height"], {r["id"]: r for r in out["items"]}

    def box(rid: str, at: dict[str, float], width: float) -> tuple[float, float, float, float]:
        x0 = at["x"] if at["align"] == "left" else at["x"] - width
        return x0, at["y"] + 3 - height, x0 + width, at["y"] + 3

    def overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
        return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]

    row = {rid: box(rid, at, items[rid]["width"]) for rid, at in out["row"]}
    assert "mate-12" in row, "the serving rover's name is always drawn"
    assert 3 <= len(row) < 25, sorted(row)
    boxes = list(row.items())
    for i, (rid, b) in enumerate(boxes):
        assert 0 <= b[0] and b[2] <= 390 and 0 <= b[1] and b[3] <= 844, (rid, b)
        assert not any(overlap(b, other) for _, other in boxes[i + 1:]), f"{rid}'s name covers another"
        for did, d in items.items():
            if did != rid:
                dot = (d["x"] - d["radius"], d["y"] - d["radius"], d["x"] + d["radius"], d["y"] + d["radius"])
                assert not overlap(b, dot), f"{rid}'s name covers {did}'s dot"
    # A rover at the east edge of a phone's map has its name to the left of its dot.
    (rid, at), = out["east"]
    assert rid == "east-1" and at["align"] == "right" and at["x"] < out["lone"]["x"]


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
