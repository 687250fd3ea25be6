"""The paper tablet's grid file into a live rover, both ways a user sends one: a CSV body to
``PUT /api/target`` and ``rover-agent target put FILE``. Same reader (``rover_agent.gridfile``),
same result, row 0 north."""

from __future__ import annotations

import argparse
from pathlib import Path

import httpx
import numpy as np

from rover_agent.api import ctl
from tests.api.conftest import AUTH, TOKEN, Live
from tests.tablet_grid import COLS, ROWS, write_tablet_file


def active(http: httpx.Client) -> np.ndarray:
    g = http.get("/api/target").json()["grid"]
    return np.asarray(g["data"]).reshape(g["height"], g["width"])


def test_the_tablet_file_as_a_csv_body_and_through_target_put(live: Live, http: httpx.Client, tmp_path: Path) -> None:
    path = tmp_path / "tablet.txt"
    grid = write_tablet_file(path)
    expect = grid / grid.sum()

    r = http.put("/api/target", content=path.read_bytes(), headers={**AUTH, "content-type": "text/csv"})
    assert r.status_code == 200, r.text[:300]
    by_body = active(http)
    assert by_body.shape == (ROWS, COLS)
    np.testing.assert_allclose(by_body, expect, rtol=1e-9, atol=1e-15)
    version = r.json()["version"]

    parser = argparse.ArgumentParser()
    ctl.add_arguments(parser)
    assert ctl.main(parser.parse_args(["--url", live.url, "--token", TOKEN, "target", "put", str(path)])) == 0
    assert live.rover.state.target_version.counter > version
    np.testing.assert_allclose(active(http), by_body, rtol=1e-9, atol=1e-15)
    # North is row 0: the tablet's blob is in the north-west of the active target.
    r0, c0 = np.unravel_index(np.argmax(by_body), by_body.shape)
    assert r0 < ROWS // 2 and c0 < COLS // 2
