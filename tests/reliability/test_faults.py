"""Faults on a real swarm: 12 ``rover-agent run`` daemons, each alone in a network namespace.

The scenarios of the reliability issue, each on real processes and a real (virtual) network:
kill -9 a random third mid-run; partition 6 + 6, then heal; kill a rover in the middle of a
target change and restart it; kill and restart a rover's MAVLink vehicle simulator; lose 30 %
of all packets (and delay them, where the kernel has netem). What is asserted is behaviour:
survivors keep ticking, the dead are marked lost only after the dropout time, each side of a
partition keeps a target, a healed team runs the newest target within 5 s, nobody leaves the
geofence, a restarted rover resumes its saved target and its mission log has no gap beyond its
downtime. How long things took goes to the printed figures (``pytest -s``), not to asserts,
so a loaded machine slows the figures without failing the run.

Bounded mode (the default) uses short faults; ``--soak`` uses the issue's full durations and
more rounds. The 12-rover swarm is shared by the tests of this module (starting it is the
costly part); each test begins by healing the network and restarting whoever is down. The
tests that need no such swarm come first, so they never run beside it.
"""

from __future__ import annotations

import random
import shutil
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rover_agent.config import RoverConfig
from rover_agent.rover import Rover, make_driver
from rover_agent.state import RoverState, StateStore, parse_target
from tests.netns import netns_unavailable

from .faults_harness import (
    CONTROL_HZ,
    DROPOUT_S,
    Figures,
    NetSwarm,
    choose,
    drawing,
    netem_unavailable,
    version_key,
    wait_for,
)

N = 12
HEARTBEAT_S = 0.5 * 1.2  # the longest gap between two heartbeats (2 Hz, +- 20 % jitter)
# The earliest a peer silenced at t may be marked lost: the dropout time after its last heartbeat,
# which went out up to a heartbeat gap before t, and later than due when twelve daemons share
# two cores (another 0.6 s allowed). A peer marked lost on its first missed heartbeats fails it.
EARLIEST_LOST_S = DROPOUT_S - HEARTBEAT_S - 0.6
CONVERGE_S = 5.0  # the bound: after a heal, the whole team runs the newest target
CORNERS = ("ne", "sw", "nw", "se")
# The mission log samples the trajectory once a second: a running rover's rows are a period
# apart, and a gap over this (as for a survivor) means its log stopped while it ran.
LOG_GAP_S = 2.5
# When, after a target is dropped in a rover's inbox (polled every 0.2 s), the rover is killed.
KILL_BANDS_S = ((0.0, 0.02), (0.02, 0.2), (0.2, 0.4))


def _skip_reason() -> str | None:
    reason = netns_unavailable()
    if reason is not None:
        return f"network-namespace test skipped: {reason}"
    if shutil.which("nft") is None:
        return "nftables ('nft') is not installed: no way to drop packets between hosts"
    return None


@pytest.fixture(scope="module")
def swarm12(tmp_path_factory: pytest.TempPathFactory) -> Iterator[NetSwarm]:
    """Twelve rovers, one per namespace, all running one target; always torn down."""
    reason = _skip_reason()
    if reason is not None:
        pytest.skip(reason)
    s = NetSwarm(tmp_path_factory.mktemp("faults"), N)
    try:
        s.start_all(timeout=180.0)
        s.wait_formed(timeout=60.0)
        first = s.give_target(0, "first", "ne")
        t_first = s.rover(0).adopted_at(first)
        assert t_first is not None
        s.adoption_times(first, range(N), t_first, 20.0)
        yield s
    finally:
        s.close()


@pytest.fixture
def swarm(swarm12: NetSwarm) -> NetSwarm:
    """The shared swarm, healed and whole again whatever the previous test left."""
    swarm12.heal()
    down = [i for i, r in enumerate(swarm12.rovers) if r is None or not r.alive()]
    for i in down:
        swarm12.start(i)
    swarm12.wait_up(down)
    swarm12.wait_formed(timeout=30.0)
    return swarm12


def tick_counts(swarm: NetSwarm, which: list[int]) -> dict[int, tuple[float, int]]:
    """(status uptime, ticks) per rover, to check later that their control loops kept going."""
    out = {}
    for i in which:
        st = wait_for(lambda i=i: swarm.rover(i).status(), 5.0, f"{swarm.ids[i]} status")
        out[i] = (float(st["uptime_s"]), int(st["loop"]["ticks"]))
    return out


def assert_kept_ticking(swarm: NetSwarm, before: dict[int, tuple[float, int]], what: str) -> list[float]:
    """Each rover's loop ran at least half its rate since ``before`` (a loaded machine may
    slow it; a stalled or dead one fails); returns the achieved tick rates."""
    rates = []
    for i, (up0, ticks0) in before.items():
        r = swarm.rover(i)
        assert r.alive(), f"{r.id} died during {what}:\n{r.tail()}"
        s = r.status()
        assert s is not None
        up, ticks = float(s["uptime_s"]), int(s["loop"]["ticks"])
        assert up > up0 + 1.0, f"{r.id}: status.json stopped updating during {what}"
        rate = (ticks - ticks0) / (up - up0)
        assert rate >= 0.5 * CONTROL_HZ, f"{r.id}: {rate:.1f} ticks/s during {what} (loop {s['loop']})"
        assert s["loop"]["errors"] == 0, f"{r.id}: control errors during {what}: {s['loop']}"
        rates.append(rate)
    return rates


def tick_p99(swarm: NetSwarm, which: list[int], start: float, end: float) -> list[float]:
    """Every per-second tick p99 (ms) the rovers logged in a window, pooled."""
    return [v for i in which for v in swarm.tick_p99s(i, start, end)]


def restarted_log_excess(swarm: NetSwarm, i: int, t_kill: float, t_up: float) -> float:
    """Rover i's mission log went on after its restart: rows from its new process, never more
    than ``LOG_GAP_S`` apart -> how much longer than its downtime (kill to up) the gap over the
    kill was.

    That excess is printed, not asserted: it holds the rows sampled but not yet committed when
    the process died (up to a period, longer while its log's writer is busy with the change it
    was making) and the restarted process's way to its first tick with a position, both slower
    on a loaded machine. Near 1 s (a period either side) on a quiet one."""
    def rows_after() -> bool:
        return any(start + gap > t_up for start, gap in swarm.trajectory_gaps(i, t_kill - 5.0))

    wait_for(rows_after, 10.0, f"{swarm.ids[i]} logging after its restart\n{swarm.rover(i).tail()}")
    gaps = swarm.trajectory_gaps(i, t_kill - 5.0)
    after = [g for start, g in gaps if start >= t_up]
    assert max(after, default=0.0) <= LOG_GAP_S, f"{swarm.ids[i]}: a {max(after):.1f} s gap in its log after its restart"
    return max((g for _, g in gaps), default=0.0) - (t_up - t_kill)


def assert_in_fence(swarm: NetSwarm) -> None:
    bad = swarm.geofence_violations()
    assert not bad, f"rovers outside the geofence: {bad[:10]}"


# ----------------------------------------------------------------------------- vehicle-sim


def _mavsdk_unusable() -> str | None:
    """None if MAVSDK's native library starts here, else why not (then the test skips)."""
    probe = ("from mavsdk.asyncio import Mavsdk, Configuration, ComponentType\n"
             "m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))\nm.destroy()\n")
    try:
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot start a MAVSDK probe: {exc}"
    return None if done.returncode == 0 else f"MAVSDK's native library cannot run here: {done.stderr.strip()[-200:]}"


@pytest.fixture
def mav_swarm(tmp_path: Path) -> Iterator[NetSwarm]:
    """Three rovers, each driving its own MAVLink vehicle simulator inside its namespace."""
    reason = _skip_reason() or _mavsdk_unusable()
    if reason is not None:
        pytest.skip(reason)
    s = NetSwarm(tmp_path, 3, driver="mavsdk")
    try:
        for i in range(3):
            s.start_vehicle(i)
        s.start_all(timeout=120.0)
        s.wait_formed(timeout=60.0)
        yield s
    finally:
        s.close()


def _driving(s: dict[str, Any] | None) -> bool:
    return bool(s and s["link"] == "up" and s["mode"] == "offboard" and s["safety"]["action"] == "drive"
                and (s["speed"] or 0.0) > 0.3)


def test_vehicle_sim_killed_and_restarted(mav_swarm: NetSwarm, soak: bool) -> None:
    swarm = mav_swarm
    fig = Figures("kill -9 and restart a rover's vehicle-sim")
    v = swarm.give_target(0, "go", "ne")
    t_given = swarm.rover(0).adopted_at(v)
    assert t_given is not None
    swarm.adoption_times(v, range(3), t_given, CONVERGE_S)
    for i in range(3):
        wait_for(lambda i=i: _driving(swarm.rover(i).status()), 40.0, f"{swarm.ids[i]} driving its vehicle\n"
                 f"{swarm.rover(i).tail()}")
    rounds = 3 if soak else 1
    r = swarm.rover(0)
    down_s: list[float] = []
    again_s: list[float] = []
    gaps: list[float] = []
    for _ in range(rounds):
        before = tick_counts(swarm, [0, 1, 2])
        t_kill = swarm.kill_vehicle(0)
        wait_for(lambda: (s := r.status()) and s["link"] == "down", 5.0, "link down after the vehicle died")
        down_s.append(time.time() - t_kill)
        time.sleep(2.0)
        # The daemon lives on without its vehicle: it ticks, holds, and the swarm still hears it.
        s = r.status()
        assert r.alive() and s is not None and s["safety"]["action"] == "hold", s and s["safety"]
        for j in (1, 2):
            assert swarm.lists_all(j), f"{swarm.ids[j]} lost r0 while only its vehicle was down"
        t_restart = time.time()
        swarm.start_vehicle(0)
        wait_for(lambda: _driving(r.status()), 40.0, f"r0 driving the new vehicle\n{r.tail()}")
        again_s.append(time.time() - t_restart)
        assert_kept_ticking(swarm, before, "the vehicle restart")
        gap = max((g for _, g in swarm.trajectory_gaps(0, t_kill - 5.0)), default=0.0)
        gaps.append(gap)
        assert gap <= (time.time() - t_kill) + LOG_GAP_S
    assert_in_fence(swarm)
    fig.spread("vehicle kill -> status.json link down", down_s)
    fig.spread("vehicle restart -> driving again (incl. its process start)", again_s)
    fig.spread("longest mission-log gap while the vehicle was down", gaps)
    fig.print()


# ----------------------------------------------------------------------------- restore path


def test_a_target_saved_but_never_logged_is_logged_at_restart(tmp_path: Path) -> None:
    """The window the kill above hits by chance, made certain: a change is saved to
    ``state.json`` and the process dies before its mission-log row commits. The restarted
    rover runs that target, so its mission log must have it; and only once, however often
    the rover restarts."""
    rec = parse_target(drawing("ne"), version=7, origin="r0", source="inbox")
    StateStore(tmp_path).save(RoverState(target=rec, target_version=rec.lamport))
    config = RoverConfig(id="r0", state_dir=tmp_path, gossip="off")
    for _ in range(2):
        rover = Rover(config, make_driver(config), tmp_path)
        assert rover.state.target is not None and rover.state.target.lamport == rec.lamport
        rover.log.close()
    con = sqlite3.connect(tmp_path / "mission.sqlite")
    try:
        rows = con.execute("SELECT version, origin, digest, applied FROM targets").fetchall()
    finally:
        con.close()
    assert rows == [(7, "r0", rec.digest, 1)]


# ----------------------------------------------------------------------------- kill a third


def test_kill_a_random_third_mid_run(swarm: NetSwarm, soak: bool) -> None:
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    fig = Figures(f"kill -9 a random third of {N} (seed {seed})")
    rounds = 3 if soak else 1
    pooled: dict[str, list[float]] = {k: [] for k in ("lost", "prop", "rate", "p99", "resumed", "caught", "excess")}
    for rnd in range(rounds):
        if rnd:
            swarm.wait_formed(timeout=30.0)
        victims = choose(rng, range(N), N // 3)
        survivors = [i for i in range(N) if i not in victims]
        before = tick_counts(swarm, survivors)
        t_start = time.time()
        time.sleep(1.0)

        killed = {i: swarm.kill(i) for i in victims}
        saved = {i: swarm.rover(i).saved_target() for i in victims}

        # The survivors mark every dead one lost, after (never before) the dropout time.
        delays = []
        for s in survivors:
            for v in victims:
                t = wait_for(lambda s=s, v=v: swarm.rover(s).lost_at(swarm.ids[v], killed[v] - HEARTBEAT_S),
                             DROPOUT_S + 10.0, f"{swarm.ids[s]} marking {swarm.ids[v]} lost")
                delays.append(t - killed[v])
        assert min(delays) >= EARLIEST_LOST_S, f"a peer marked lost before the dropout time: {min(delays):.2f} s"
        pooled["lost"] += delays
        wait_for(lambda: all(swarm.rover(i).status()["team_size"] == len(survivors) for i in survivors), 10.0,
                 "survivors fusing without the dead")

        # The survivors still work as a swarm: a new target reaches all of them.
        origin = rng.choice(survivors)
        version = swarm.give_target(origin, f"k{rnd}", CORNERS[rnd % 4])
        t_given = swarm.rover(origin).adopted_at(version)
        assert t_given is not None
        prop = swarm.adoption_times(version, survivors, t_given, CONVERGE_S)
        pooled["prop"] += [v for k, v in prop.items() if k != swarm.ids[origin]]
        time.sleep(2.0)
        t_fault_end = time.time()
        rates = assert_kept_ticking(swarm, before, "the kill")
        pooled["rate"] += rates
        pooled["p99"] += tick_p99(swarm, survivors, t_start, t_fault_end)

        # Restart the dead: each resumes the target it had saved, then catches up.
        t_restart = time.time()
        for v in victims:
            swarm.start(v)
        swarm.wait_up(victims)
        ups = {}
        for v in victims:
            r = swarm.rover(v)
            ups[v] = r.log()[0]["t"]
            wait_for(r.restored, 10.0, f"{r.id} restoring its target\n{r.tail()}")
            assert r.restored() == saved[v], f"{r.id} restored {r.restored()}, had saved {saved[v]}"
        caught = swarm.adoption_times(version, victims, t_restart, 30.0)
        pooled["resumed"] += [swarm.rover(v).log_time_of_restored() - t_restart for v in victims]
        pooled["caught"] += list(caught.values())
        for s in survivors:
            for v in victims:
                wait_for(lambda s=s, v=v: swarm.rover(s).back_at(swarm.ids[v], t_restart), 15.0,
                         f"{swarm.ids[s]} hearing {swarm.ids[v]} back")

        # Mission logs: the restarted go on after their downtime; survivors have no gap at all.
        time.sleep(2.0)
        worst = [restarted_log_excess(swarm, v, killed[v], swarm.rover(v).first_status_time()) for v in victims]
        for s in survivors:
            gap = max((g for _, g in swarm.trajectory_gaps(s, t_start)), default=0.0)
            assert gap <= LOG_GAP_S, f"{swarm.ids[s]}: {gap:.1f} s gap in a survivor's mission log"
        pooled["excess"] += worst
    assert_in_fence(swarm)
    fig.spread("kill -> marked lost by each survivor", pooled["lost"])
    fig.spread("target among survivors (origin -> each)", pooled["prop"])
    fig.add("survivors' tick rate during the fault (min)", min(pooled["rate"]), "Hz")
    fig.spread("survivors' per-second tick p99 during the fault", pooled["p99"], "ms")
    fig.spread("restart -> resumed saved target (log line)", pooled["resumed"])
    fig.spread("restart -> running the newest target", pooled["caught"])
    fig.add("restarted: mission-log gap minus downtime (max)", max(pooled["excess"]), "s")
    fig.print()


# ----------------------------------------------------------------------------- partition


def test_partition_six_and_six_then_heal(swarm: NetSwarm, soak: bool) -> None:
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    partition_s = 60.0 if soak else 12.0
    fig = Figures(f"partition {N // 2} + {N // 2} for {partition_s:g} s, then heal (seed {seed})")
    a = choose(rng, range(N), N // 2)
    b = [i for i in range(N) if i not in a]
    before = tick_counts(swarm, list(range(N)))
    t_cut = swarm.partition(a, b)

    # Each side loses the other after the dropout time, and only the other.
    noticed = []
    for side, other in ((a, b), (b, a)):
        for s in side:
            for o in other:
                t = wait_for(lambda s=s, o=o: swarm.rover(s).lost_at(swarm.ids[o], t_cut - HEARTBEAT_S),
                             DROPOUT_S + 10.0, f"{swarm.ids[s]} losing {swarm.ids[o]} across the partition")
                noticed.append(t - t_cut)
    assert min(noticed) >= EARLIEST_LOST_S
    fig.spread("cut -> other side marked lost", noticed)
    for side in (a, b):
        for s in side:
            wait_for(lambda s=s, side=side: swarm.lists_all(s, side), 5.0, f"{swarm.ids[s]} keeping its own side")

    # Each side gets a target of its own and keeps it for the rest of the partition.
    va = swarm.give_target(a[0], "side-a", "sw")
    vb = swarm.give_target(b[0], "side-b", "nw")
    for side, v in ((a, va), (b, vb)):
        t0 = swarm.rover(side[0]).adopted_at(v)
        assert t0 is not None
        prop = swarm.adoption_times(v, side, t0, CONVERGE_S)
        fig.spread(f"target within side {'A' if side is a else 'B'}", [x for k, x in prop.items() if x > 0])
    time.sleep(max(0.0, t_cut + partition_s - time.time()))
    for side, v, w in ((a, va, vb), (b, vb, va)):
        for s in side:
            r = swarm.rover(s)
            wait_for(lambda r=r, v=v: r.target() == v, 3.0, f"{r.id} running its side's {v}")
            assert r.adopted_at(w) is None, f"{r.id} adopted the other side's {w} through the partition"
    p99 = tick_p99(swarm, list(range(N)), t_cut, time.time())
    rates = assert_kept_ticking(swarm, before, "the partition")

    # Heal: every rover runs the newest of the two within 5 s.
    newest = max(va, vb, key=version_key)
    t_heal = swarm.heal()
    conv = swarm.adoption_times(newest, range(N), t_heal, CONVERGE_S + 5.0)
    slow = {k: round(v, 2) for k, v in conv.items() if v > CONVERGE_S}
    assert not slow, f"after the heal, rovers took longer than {CONVERGE_S} s to run {newest}: {slow}"
    fig.add("heal -> newest target on every rover (max)", max(conv.values()), "s")
    fig.spread("heal -> newest target (rovers that had the older one)", [v for v in conv.values() if v > 0])
    relisted = []
    for s in range(N):
        wait_for(lambda s=s: swarm.lists_all(s), 10.0, f"{swarm.ids[s]} listing everyone after the heal")
        other = b if s in a else a
        relisted += [t - t_heal for o in other if (t := swarm.rover(s).back_at(swarm.ids[o], t_heal)) is not None]
    fig.spread("heal -> other side heard again", relisted)
    fig.add("tick rate during the partition (min)", min(rates), "Hz")
    fig.spread("per-second tick p99 during the partition", p99, "ms")
    assert_in_fence(swarm)
    fig.print()


# ----------------------------------------------------------------------------- restart mid-change


def test_restart_during_a_target_change(swarm: NetSwarm, soak: bool) -> None:
    """A target handed to a rover that is killed while taking it is never lost: after the
    restart the rover resumes what it had saved, the change is in force on it (taken before
    the kill, or from its inbox after), and the whole swarm runs it within 5 s."""
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    rounds = 10 if soak else 3
    fig = Figures(f"kill -9 during a target change, {rounds} rounds (seed {seed})")
    resumed, spread_s, kill_after, excess = [], [], [], []
    windows: Counter[str] = Counter()  # where in the change each kill landed
    for rnd in range(rounds):
        victim = rng.randrange(N)
        r = swarm.rover(victim)
        body = drawing(CORNERS[rnd % 4], width=16 + rnd, height=10)  # a digest of its own each round
        # Kill at once, within the inbox's poll and the change's work, or after: each round
        # in a band of its own, so even three rounds hit "not yet saved" and "saved".
        delay = rng.uniform(*KILL_BANDS_S[rnd % len(KILL_BANDS_S)])
        r.drop(f"change{rnd}", body)
        time.sleep(delay)
        t_kill = swarm.kill(victim)
        kill_after.append(delay)
        saved = r.saved_target()

        t_restart = time.time()
        r2 = swarm.start(victim)
        swarm.wait_up([victim])
        restored = wait_for(r2.restored, 10.0, f"{r2.id} restoring\n{r2.tail()}")
        assert restored == saved, f"{r2.id} restored {restored}, its state file said {saved}"
        resumed.append(r2.log_time_of_restored() - t_restart)

        # The change is in force on the victim: a version of its own, made from this body
        # (saved before the kill and restored, or taken from its inbox after the restart),
        # and it is in the mission log, as is whatever target the restart resumed.
        wait_for(lambda: not list((r2.state_dir / "inbox").glob("*.json")), 10.0, f"{r2.id} draining its inbox")
        mine = (r2.inbox_adoptions() or [restored])[-1]
        assert mine is not None and mine.endswith(f"@{r2.id}"), f"{r2.id} runs {mine}, not the change it was given"
        digest = parse_target(body, version=1, origin=r2.id).digest
        digests = {}
        for v in {mine, restored} - {None}:
            counter, origin = version_key(v)
            rows = r2.mission("SELECT digest FROM targets WHERE version = ? AND origin = ? AND applied = 1",
                              (counter, origin))
            assert rows, f"round {rnd}: {r2.id} runs (or ran) {v} but its mission log does not have it"
            digests[v] = rows[0][0]
        assert digests[mine] == digest, f"{r2.id}'s {mine} is not the drawing it was given"
        saved_it = restored is not None and digests.get(restored) == digest
        windows["saved, inbox file gone" if saved_it and not r2.inbox_adoptions() else
                "saved, inbox file still there (applied again)" if saved_it else "not yet saved"] += 1
        t_up = r2.first_status_time()
        conv = swarm.adoption_times(mine, range(N), t_up, CONVERGE_S + 5.0)
        slow = {k: round(v, 2) for k, v in conv.items() if v > CONVERGE_S}
        assert not slow, f"round {rnd}: {mine} from the restarted {r2.id} slower than {CONVERGE_S} s: {slow}"
        spread_s.append(max(conv.values()))
        excess.append(restarted_log_excess(swarm, victim, t_kill, t_up))
        swarm.wait_formed(timeout=30.0)
    fig.spread("kill this long after handing the target", kill_after)
    fig.spread("restart -> saved target resumed (log line)", resumed)
    fig.spread("restarted rover up -> its change on every rover", spread_s)
    fig.add("kills by where they landed in the change", dict(windows))
    fig.spread("restarted: mission-log gap minus downtime", excess)
    assert_in_fence(swarm)
    fig.print()


# ----------------------------------------------------------------------------- packet loss


def _lossy_run(swarm: NetSwarm, soak: bool, *, netem: bool) -> None:
    """30 % of packets lost (by the bridge's drop rule, or by netem on every host with a
    40 +- 20 ms delay on top) while targets keep coming from random rovers: each reaches the
    whole swarm within 5 s, everyone keeps ticking, nothing faults in gossip."""
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    duration = 120.0 if soak else 20.0
    how = "netem: loss 30 %, delay 40 +- 20 ms on every host" if netem else "bridge drop rule: 30 % of frames"
    fig = Figures(f"{how}, for {duration:g} s (seed {seed})")
    before = tick_counts(swarm, list(range(N)))
    t0 = time.time()
    if netem:
        swarm.netem("loss", "30%", "delay", "40ms", "20ms")
    else:
        swarm.loss(30)

    props: list[float] = []
    n_targets = max(2, int(duration // 8))
    for k in range(n_targets):
        origin = rng.randrange(N)
        v = swarm.give_target(origin, f"lossy{k}", CORNERS[k % 4])
        t_given = swarm.rover(origin).adopted_at(v)
        assert t_given is not None
        conv = swarm.adoption_times(v, range(N), t_given, CONVERGE_S + 5.0)
        slow = {k2: round(x, 2) for k2, x in conv.items() if x > CONVERGE_S}
        assert not slow, f"under 30 % loss {v} took longer than {CONVERGE_S} s to reach: {slow}"
        props += [x for k2, x in conv.items() if k2 != swarm.ids[origin]]
        time.sleep(max(0.0, t0 + (k + 1) * duration / n_targets - time.time()))
    t_end = time.time()
    rates = assert_kept_ticking(swarm, before, "the packet loss")
    p99 = tick_p99(swarm, list(range(N)), t0, t_end)
    flaps = [e for i in range(N) for e in swarm.rover(i).lost_events(t0)]
    for i in range(N):
        s = swarm.rover(i).status()
        assert s is not None and s["gossip"]["host_errors"] == 0, s and s["gossip"]
    swarm.heal()
    swarm.wait_formed(timeout=DROPOUT_S + 10.0)
    fig.spread("target propagation under loss (origin -> each)", props)
    fig.add("peers marked lost while alive (events, all rovers)", len(flaps))
    fig.add("tick rate under loss (min)", min(rates), "Hz")
    fig.spread("per-second tick p99 under loss", p99, "ms")
    assert_in_fence(swarm)
    fig.print()


def test_thirty_percent_packet_loss(swarm: NetSwarm, soak: bool) -> None:
    _lossy_run(swarm, soak, netem=False)


def _netem_skip() -> str | None:
    return _skip_reason() or netem_unavailable()


_NO_NETEM = _netem_skip()


@pytest.mark.skipif(_NO_NETEM is not None, reason=f"packet delay needs netem: {_NO_NETEM}")
def test_thirty_percent_packet_loss_and_delay_netem(swarm: NetSwarm, soak: bool) -> None:
    _lossy_run(swarm, soak, netem=True)


# ----------------------------------------------------------------------------- fault storm


@pytest.mark.soak
@pytest.mark.timeout(1200)
def test_fault_storm(swarm: NetSwarm) -> None:
    """Faults on top of faults, round after round: a random 6 + 6 partition (every other round
    with 30 % loss on top), a target given on each side, a rover killed just after its side's
    change and restarted while still cut off; then heal. After every heal: the whole swarm
    runs the newest target within 5 s, everyone kept ticking, nobody left the fence."""
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    rounds, cut_s = 8, 25.0
    fig = Figures(f"fault storm, {rounds} rounds of {cut_s:g} s partitions (seed {seed})")
    converge: list[float] = []
    for rnd in range(rounds):
        a = choose(rng, range(N), N // 2)
        b = [i for i in range(N) if i not in a]
        t_cut = swarm.partition(a, b)
        if rnd % 2:
            swarm.loss(30)
        time.sleep(DROPOUT_S + 1.0)
        before = tick_counts(swarm, list(range(N)))
        va = swarm.give_target(a[0], f"storm-a{rnd}", CORNERS[rnd % 4])
        victim = rng.choice(a[1:])
        time.sleep(rng.uniform(0.0, 0.3))
        swarm.kill(victim)
        saved = swarm.rover(victim).saved_target()
        vb = swarm.give_target(b[0], f"storm-b{rnd}", CORNERS[(rnd + 1) % 4])
        time.sleep(2.0)
        swarm.start(victim)
        swarm.wait_up([victim])
        restored = wait_for(swarm.rover(victim).restored, 10.0, f"{swarm.ids[victim]} restoring")
        assert restored == saved, f"round {rnd}: {swarm.ids[victim]} restored {restored}, had saved {saved}"
        del before[victim]
        time.sleep(max(0.0, t_cut + cut_s - time.time()))
        for side, v in ((a, va), (b, vb)):
            for s in side:
                wait_for(lambda s=s, v=v: swarm.rover(s).target() == v, 10.0,
                         f"round {rnd}: {swarm.ids[s]} running its side's {v}")
        assert_kept_ticking(swarm, before, f"storm round {rnd}")

        newest = max(va, vb, key=version_key)
        t_heal = swarm.heal()
        conv = swarm.adoption_times(newest, range(N), t_heal, CONVERGE_S + 5.0)
        slow = {k: round(x, 2) for k, x in conv.items() if x > CONVERGE_S}
        assert not slow, f"round {rnd}: after the heal {newest} took longer than {CONVERGE_S} s: {slow}"
        converge.append(max(conv.values()))
        swarm.wait_formed(timeout=DROPOUT_S + 15.0)
        assert_in_fence(swarm)
    fig.spread("heal -> newest target on every rover (max per round)", converge)
    fig.print()
