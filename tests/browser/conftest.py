"""The operator app in a real browser against real rovers (sim driver) serving the real API.

Each rover and its API run in a background thread's event loop, wired as the daemon wires
them; Debian's Chromium is driven headless by Playwright. The rovers use the daemon's
embedded demonstration field. Screenshots of every step land in the test's tmp dir, and
the ones a person should look at are copied to ``SHOTS`` as well.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pymap3d
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
SHOTS = Path(os.environ.get("BROWSER_SHOTS", "/tmp/browser-shots"))
TOKEN = "browser-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}

try:
    from playwright.sync_api import Browser, BrowserContext, Page, sync_playwright
except ImportError:  # pragma: no cover - depends on the machine
    sync_playwright = None

if sync_playwright is None:
    pytest.skip("browser tests need the PyPI package 'playwright' (pip install playwright)", allow_module_level=True)
if not CHROMIUM.exists():
    pytest.skip(f"browser tests need Debian's Chromium at {CHROMIUM} (apt-get install chromium)",
                allow_module_level=True)

from rover_agent.config import DEFAULT_FIELD  # noqa: E402
from tests.live_rover import LiveRover, free_port  # noqa: E402


def home_at(x: float, y: float) -> dict[str, float]:
    """home_lat/home_lon (where a sim rover starts) x m east, y m north of the field's SW corner."""
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, DEFAULT_FIELD["sw_lat"], DEFAULT_FIELD["sw_lon"], 0.0)
    return {"home_lat": float(lat), "home_lon": float(lon)}


class Live(LiveRover):
    """The browser tests' rover: the daemon's default field, its sim in real time."""

    defaults = dict(control_rate_hz=10, sim_time_scale=1.0)

    def __init__(self, state_dir: Path, *, port: int | None = None, **overrides: Any) -> None:
        super().__init__(state_dir, token=TOKEN, port=port, **overrides)
        self.http = httpx.Client(base_url=self.url, timeout=10)

    def stop(self) -> None:
        self.http.close()
        super().stop()

    def status(self) -> dict[str, Any]:
        return self.http.get("/api/status").json()  # type: ignore[no-any-return]

    def target(self) -> dict[str, Any]:
        return self.http.get("/api/target").json()  # type: ignore[no-any-return]


@pytest.fixture(scope="package")
def browser() -> Iterator[Browser]:
    assert sync_playwright is not None
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    server = Live(tmp_path_factory.mktemp("rover")).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def swarm3(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[Live]]:
    port = free_port()
    key = secrets.token_hex(32)
    common = dict(gossip="on", gossip_interface="127.0.0.1", gossip_port=port, swarm_key=key, gossip_rate_hz=5.0,
                  dropout_s=3.0)
    rovers = []
    try:
        for rid, home in (("sa", (40.0, 30.0)), ("sb", (150.0, 90.0)), ("sc", (110.0, 20.0))):
            rovers.append(Live(tmp_path_factory.mktemp(rid), id=rid, **home_at(*home), **common).start())
        yield rovers
    finally:
        for r in rovers:
            r.stop()


def open_app(browser: Browser, live: Live, *, token: str | None = TOKEN, touch: bool = False,
             size: tuple[int, int] = (1280, 800), url_query: str = "", mobile: bool = False,
             scale: float = 1) -> tuple[BrowserContext, Page]:
    """A fresh browser context on the rover's app, token stored as the app stores it."""
    ctx = browser.new_context(viewport={"width": size[0], "height": size[1]}, has_touch=touch,
                              is_mobile=mobile, device_scale_factor=scale)
    if token is not None:
        ctx.add_init_script(f"localStorage.setItem('rover-agent.token', {token!r})")
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors  # type: ignore[attr-defined]
    page.goto(live.url + "/" + url_query)
    page.wait_for_selector("body[data-ready='1']", timeout=10000)
    return ctx, page


@contextmanager
def app_page(browser: Browser, live: Live, **kw: Any) -> Iterator[Page]:
    """``open_app``'s page, closed afterwards; the app must have raised no script error."""
    ctx, page = open_app(browser, live, **kw)
    try:
        yield page
        assert not page.errors, f"script errors in the app: {page.errors}"  # type: ignore[attr-defined]
    finally:
        ctx.close()


def field_box(page: Page) -> dict[str, float]:
    """Where the field is on the page now (the app keeps ``#field`` over it at every zoom)."""
    b = page.locator("#field").bounding_box()
    assert b is not None and b["width"] > 0 and b["height"] > 0, b
    return b


def at_field(page: Page, u: float, v: float) -> tuple[float, float]:
    """Page pixels of normalized field coordinates (u east from the west edge, v south from the north)."""
    b = field_box(page)
    return b["x"] + u * b["width"], b["y"] + v * b["height"]


CANVAS_AT = """([id, u, v, half]) => {
  const c = document.getElementById(id), cr = c.getBoundingClientRect();
  const f = document.getElementById('field').getBoundingClientRect();
  const s = c.width / cr.width;
  const x = Math.round((f.left - cr.left + u * f.width) * s), y = Math.round((f.top - cr.top + v * f.height) * s);
  return Array.from(c.getContext('2d').getImageData(x - half, y - half, 2 * half + 1, 2 * half + 1).data);
}"""


def canvas_at(page: Page, canvas: str, u: float, v: float, half: int = 0) -> list[tuple[int, int, int, int]]:
    """RGBA pixels of one of the app's canvases (``base``, ``ink``, ``live``) around field point (u, v)."""
    data = page.evaluate(CANVAS_AT, [canvas, u, v, half])
    return [tuple(data[i:i + 4]) for i in range(0, len(data), 4)]  # type: ignore[misc]


class Shots:
    """Numbered screenshots in the test's tmp dir; ``keep`` ones also go to ``SHOTS``."""

    def __init__(self, tmp_path: Path, name: str) -> None:
        self.dir = tmp_path / "shots"
        self.dir.mkdir(exist_ok=True)
        self.name = name
        self.n = 0

    def __call__(self, page: Page, step: str, keep: bool = False) -> Path:
        self.n += 1
        path = self.dir / f"{self.n:02d}-{step}.png"
        page.screenshot(path=str(path))
        if keep:
            SHOTS.mkdir(parents=True, exist_ok=True)
            shutil.copy(path, SHOTS / f"{self.name}-{self.n:02d}-{step}.png")
        return path


@pytest.fixture
def shots(request: pytest.FixtureRequest, tmp_path: Path) -> Shots:
    return Shots(tmp_path, request.node.name.removeprefix("test_"))
