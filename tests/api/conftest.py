"""Fixtures of the API tests: one live rover with its API per module (see ``api_helpers``)."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from api_helpers import Live


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    server = Live(tmp_path_factory.mktemp("rover")).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def http(live: Live) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=live.url, timeout=10) as client:
        yield client
