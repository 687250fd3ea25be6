"""The app says plainly when the rover is gone and reconnects by itself when it is back."""

from __future__ import annotations

from pathlib import Path

from playwright.sync_api import Browser, expect

from .conftest import Live, Shots, free_port, open_app


def test_disconnected_banner_and_reconnect(browser: Browser, tmp_path: Path, shots: Shots) -> None:
    port = free_port()
    state = tmp_path / "rover"
    state.mkdir()
    rover = Live(state, port=port).start()
    ctx = None
    try:
        ctx, page = open_app(browser, rover)
        expect(page.locator("#link-state")).to_have_text("connected", timeout=10000)
        rover.stop()
        expect(page.locator("#banner")).to_contain_text("Disconnected", timeout=10000)
        expect(page.locator("#link-state")).to_have_text("disconnected")
        expect(page.locator("body")).to_have_attribute("data-stale", "true", timeout=5000)
        shots(page, "disconnected", keep=True)
        rover = Live(state, port=port).start()
        expect(page.locator("#link-state")).to_have_text("connected", timeout=15000)
        expect(page.locator("#banner")).to_be_hidden()
    finally:
        if ctx is not None:
            ctx.close()
        rover.stop()
