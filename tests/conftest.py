"""Suite-wide options: ``--soak`` turns the bounded reliability runs into their long form.

The README's test command runs every test in its bounded mode (minutes). ``--soak`` also runs
the tests marked ``soak`` and gives the ``soak`` fixture ``True``, which tests use to choose
their long durations and counts (e.g. a 60 s partition instead of a short one).
"""

from __future__ import annotations

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--soak", action="store_true", default=False,
                     help="also run the long soaks (tests marked soak) and use long durations")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--soak"):
        return
    skip = pytest.mark.skip(reason="a long soak: run with --soak")
    for item in items:
        if "soak" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def soak(request: pytest.FixtureRequest) -> bool:
    """Whether this run is the long soak (``--soak``) rather than the bounded mode."""
    return bool(request.config.getoption("--soak"))
