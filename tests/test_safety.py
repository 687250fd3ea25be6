"""The safety layer's rules, one by one (pure functions, no processes)."""

from __future__ import annotations

import math

import pytest

from rover_agent.safety import (
    CommandState,
    Inputs,
    Limits,
    apply_command,
    clip_to_fence,
    decide,
    limit_speed,
)

LIMITS = Limits(lengths=(100.0, 50.0), home=(50.0, 25.0), max_speed=2.0, telemetry_timeout_s=1.0,
                proposal_timeout_s=0.5, fence_lookahead_s=2.0, home_tolerance_m=1.5)


def inputs(**kw: object) -> Inputs:
    base: dict[str, object] = dict(position=(50.0, 25.0), telemetry_age_s=0.05, command=CommandState(),
                                   has_target=True, target_age_s=1.0, proposal=(1.0, 0.5), proposal_age_s=0.0)
    base.update(kw)
    return Inputs(**base)  # type: ignore[arg-type]


def test_follows_the_controller_inside_the_field() -> None:
    d = decide(LIMITS, inputs())
    assert (d.action, d.v_east, d.v_north) == ("drive", 1.0, 0.5)


def test_speed_limit_keeps_direction() -> None:
    d = decide(LIMITS, inputs(proposal=(30.0, 40.0)))
    assert math.hypot(d.v_east, d.v_north) == pytest.approx(2.0)
    assert d.v_north / d.v_east == pytest.approx(40 / 30)
    assert limit_speed((0.3, 0.4), 2.0) == (0.3, 0.4)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (dict(position=None, telemetry_age_s=None), "no telemetry"),
        (dict(telemetry_age_s=1.5), "telemetry stale"),
        (dict(position=(math.nan, 3.0)), "telemetry position not finite"),
        (dict(has_target=False), "no target"),
        (dict(proposal=None, proposal_age_s=None), "no control proposal"),
        (dict(proposal_age_s=0.8), "control proposal stale"),
        (dict(proposal=(math.inf, 0.0)), "control proposal not finite"),
        (dict(command=CommandState("stop", 3)), "stopped by operator"),
        (dict(fault="driver"), "fault: driver"),
    ],
)
def test_holds(change: dict[str, object], reason: str) -> None:
    d = decide(LIMITS, inputs(**change))
    assert (d.action, d.v_east, d.v_north, d.reason) == ("hold", 0.0, 0.0, reason)


def test_stale_target_only_with_a_ttl() -> None:
    assert decide(LIMITS, inputs(target_age_s=1e6)).action == "drive"
    with_ttl = Limits(**{**LIMITS.__dict__, "target_ttl_s": 10.0})
    assert decide(with_ttl, inputs(target_age_s=11.0)).reason == "target stale"
    assert decide(with_ttl, inputs(target_age_s=9.0)).action == "drive"


def test_stale_telemetry_beats_recall() -> None:
    d = decide(LIMITS, inputs(command=CommandState("recall", 2), telemetry_age_s=5.0))
    assert d.action == "hold"


def test_recall_drives_home_then_holds() -> None:
    d = decide(LIMITS, inputs(position=(10.0, 25.0), command=CommandState("recall", 1), has_target=False))
    assert d.action == "drive" and d.v_east == pytest.approx(2.0) and d.v_north == pytest.approx(0.0)
    near = decide(LIMITS, inputs(position=(48.0, 25.0), command=CommandState("recall", 1)))
    assert near.action == "drive" and 0 < near.v_east < 2.0  # slowing down on the approach
    at = decide(LIMITS, inputs(position=(50.5, 25.5), command=CommandState("recall", 1)))
    assert at.action == "hold" and at.reason == "recalled: at home"


def test_outward_motion_clipped_at_the_wall() -> None:
    # 1 m from the east wall, asked to go east at 2 m/s: at most 1 m / 2 s = 0.5 m/s outward.
    d = decide(LIMITS, inputs(position=(99.0, 25.0), proposal=(2.0, 0.0)))
    assert d.v_east == pytest.approx(0.5)
    # Along the wall and inward motion are untouched.
    d = decide(LIMITS, inputs(position=(99.0, 25.0), proposal=(-1.0, 1.0)))
    assert (d.v_east, d.v_north) == (-1.0, 1.0)
    # On the wall: no outward component at all, even on two walls at once.
    assert clip_to_fence((100.0, 0.0), (1.0, -1.0), (100.0, 50.0), 2.0) == (0.0, -0.0)


def test_rover_found_outside_is_brought_back() -> None:
    d = decide(LIMITS, inputs(position=(105.0, 60.0), proposal=(2.0, 2.0)))
    assert d.action == "drive" and d.v_east < 0 and d.v_north < 0
    assert math.hypot(d.v_east, d.v_north) <= 2.0 + 1e-9
    # Slightly outside (GPS noise) is still inside: the controller keeps control, clipped.
    d = decide(LIMITS, inputs(position=(100.1, 25.0), proposal=(2.0, 0.0)))
    assert d.reason == "following the controller" and d.v_east == 0.0


def test_commands_and_versions() -> None:
    s = CommandState()
    stop = apply_command(s, "stop", 1, "op")
    assert stop == CommandState("stop", 1, "op")
    assert apply_command(stop, "resume", 1) is None  # same version: a replay
    recall = apply_command(stop, "recall", 5)
    assert recall is not None and recall.kind == "recall"
    assert apply_command(recall, "resume", 4) is None  # older: superseded
    resumed = apply_command(recall, "resume", 6)
    assert resumed is not None and resumed.kind == "run"
    with pytest.raises(ValueError, match="unknown command"):
        apply_command(s, "dance", 1)
    with pytest.raises(ValueError, match="positive integer"):
        apply_command(s, "stop", 0)
