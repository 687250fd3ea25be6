"""What the browser tests do with the app: strokes, fingers, reading the target back."""

from __future__ import annotations

from typing import Any

import numpy as np
from playwright.sync_api import Page

from .conftest import field_box

INK_EMPTY = ("(() => { const c = document.querySelector('#ink'); return !c.getContext('2d')"
             ".getImageData(0, 0, c.width, c.height).data.some((v, i) => i % 4 === 3 && v > 0); })()")


def grid_of(doc: dict[str, Any]) -> np.ndarray:
    g = doc["grid"]
    return np.asarray(g["data"], dtype=float).reshape(g["height"], g["width"])


def box(page: Page) -> dict[str, float]:
    return field_box(page)


def set_brush(page: Page, value: int) -> None:
    page.eval_on_selector("#brush", "(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", value)


def zigzag(u0: float, u1: float, v0: float, v1: float, rows: int) -> list[tuple[float, float]]:
    """A back-and-forth path covering a box of normalized field coordinates (v from north)."""
    pts: list[tuple[float, float]] = []
    for i in range(rows):
        v = v0 + (v1 - v0) * i / max(1, rows - 1)
        pts += [(u0, v), (u1, v)] if i % 2 == 0 else [(u1, v), (u0, v)]
    return pts


def touch(cdp: Any, kind: str, points: list[tuple[float, float]]) -> None:
    cdp.send("Input.dispatchTouchEvent", {
        "type": kind, "touchPoints": [{"x": x, "y": y, "id": i, "radiusX": 4, "radiusY": 4} for i, (x, y) in
                                      enumerate(points)]})


def finger_paths(cdp: Any, page: Page, paths: list[list[tuple[float, float]]], steps: int = 6) -> None:
    """Several fingers at once, each along its own path of normalized field points."""
    b = box(page)

    def at(u: float, v: float) -> tuple[float, float]:
        return b["x"] + u * b["width"], b["y"] + v * b["height"]

    touch(cdp, "touchStart", [at(*p[0]) for p in paths])
    for seg in range(1, len(paths[0])):
        for s in range(1, steps + 1):
            f = s / steps
            pts = []
            for p in paths:
                (u0, v0), (u1, v1) = p[seg - 1], p[seg]
                pts.append(at(u0 + (u1 - u0) * f, v0 + (v1 - v0) * f))
            touch(cdp, "touchMove", pts)
    touch(cdp, "touchEnd", [])
