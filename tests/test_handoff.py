"""One write in flight at a time, not waited for, its failure raised at the next turn (``handoff``)."""

from __future__ import annotations

from concurrent.futures import Future

import pytest

from rover_agent.handoff import Handoff


def test_a_write_in_flight_holds_the_next_and_a_failed_one_raises_once() -> None:
    handoff = Handoff()
    assert handoff.ready()
    slow: Future[int] = Future()
    handoff.hand(slow)
    assert not handoff.ready()  # a slow disk: the next write is not queued behind it
    slow.set_result(3)
    assert handoff.ready()
    failed: Future[int] = Future()
    handoff.hand(failed)
    failed.set_exception(OSError("disk full"))
    with pytest.raises(OSError, match="disk full"):
        handoff.ready()
    assert handoff.ready()  # raised once; the task that caught it may go on
