"""MavsdkDriver: one rover behind a MAVLink autopilot, reached through MAVSDK 4.x (``mavsdk.asyncio``).

What it does
------------
``connect()`` adds the connection URL, waits for an autopilot and a position fix, arms, sends a
first velocity setpoint, switches the vehicle to offboard and returns. From then on the driver
keeps the link by itself in background tasks:

- every velocity the caller gives (``set_velocity``, ``hold``) goes out at once as a setpoint
  (SET_POSITION_TARGET_LOCAL_NED, velocity only, vx = north, vy = east), and a streamer sends
  the current one whenever the caller has given none for 1.5 periods of ``stream_hz`` (default
  10 Hz; PX4 wants more than 2 Hz): a rover whose control loop commands at the stream rate
  sends one setpoint per tick, the tick's own, and one held or driving home still hears
  ``stream_hz``. (A control rate above ``stream_hz`` sends setpoints at the control rate, as
  the telemetry is asked for at it.) The streamer and the link watch wake on the rover's wakeup grid
  (``wake_on_grid``), in the control tick's wakeups;
- a supervisor watches telemetry. No position for ``link_timeout_s`` (1 s) marks the link down;
  ``telemetry().link`` says so at once. Fresh telemetry again marks it up, and only then is the
  vehicle re-armed and put back into offboard ("resume only with fresh telemetry"). If the
  vehicle stays silent for ``rebuild_after_s`` (5 s) the whole MAVSDK instance is torn down and
  rebuilt with exponential backoff, which is what a serial or TCP link needs after the far
  side restarted; over UDP, MAVSDK already picks up a restarted vehicle on the same instance.
- when the vehicle leaves offboard on its own (its failsafe after a stall, a mode change) while
  the link is up, the driver puts it back after a grace of 2 s (``reengage=True``). Set
  ``reengage=False`` where a human with an RC transmitter must be able to take a vehicle away
  from the driver for good.

While the link is down the driver streams zero velocity whatever is asked, keeps the last
command, and raises no error: the daemon reads the link state from ``telemetry()`` and holds.

Why setpoints are sent by hand, not through MAVSDK's Offboard plugin
-------------------------------------------------------------------
The Offboard plugin resends the last setpoint at 20 Hz from MAVSDK's own C++ threads. If the
Python event loop freezes (a blocking call, a stuck handler, a long GC pause) while the process
lives on, those threads keep telling the vehicle to drive at the old velocity and the vehicle's
offboard-loss failsafe never fires. A watchdog OS thread could notice the frozen loop and
overwrite the setpoint with zero, but that is a second control path with its own failure modes
(shared state with the loop, a misfire stopping a healthy rover, one more thing that must be
alive for the rover to be safe). Instead every setpoint here is one MAVLink message (MavlinkDirect) that a
coroutine on the event loop hands to the session's setpoint thread, which sends that message and
nothing else (``mavsdk_messages.SetpointSender``, on the session's ordered thread). It is not waited for (waiting would wake the
loop again to hear it was sent); one due while the last is still going out is dropped (the next
turn sends the velocity current then), and one the thread reaches more than a stream period
after it was handed is dropped rather than sent late. A frozen loop therefore sends at most the
one setpoint it handed just before, and then nothing, and the vehicle's own offboard-loss
failsafe stops it: the safety rests on the autopilot, which is the part that keeps running.
Offboard mode itself is entered with a plain DO_SET_MODE command, so the Offboard plugin is
never started. The stream also stops driving when only the *caller* stalls
and the loop is alive: a velocity not renewed within ``command_timeout_s`` (0.5 s) is replaced
by zero. ``tests/mavlink/test_freeze.py`` freezes a driving process for 3 s and checks that
``rover-agent vehicle-sim`` (0.5 s failsafe) is told to stop within 1 s.

Telemetry rates
---------------
Once the vehicle is found the driver asks it (MAV_CMD_SET_MESSAGE_INTERVAL, through MAVSDK's
``set_rate_*``) for GLOBAL_POSITION_INT at ``telemetry_hz`` (``rover-agent run`` passes the
control rate) and for ATTITUDE, LOCAL_POSITION_NED, VFR_HUD, SYS_STATUS, GPS_RAW_INT and
EXTENDED_SYS_STATE, which it does not read, at 1 Hz. Against ``rover-agent vehicle-sim``
the first four cut a rover's CPU, driver and vehicle together, by about a sixth.
``telemetry_hz=None`` (``mavlink_set_rates = false``) leaves the autopilot's rates alone, for
a link other programs read too.

Where the parts live
--------------------
This module is the driver: the Driver interface, the link watch, the supervisor that opens and
rebuilds sessions, and what to stream. ``mavsdk_session`` holds one MAVSDK instance, its
plugins and its teardown, ``mavsdk_threads`` the Python states of MAVSDK's threads kept
between callbacks, ``mavsdk_telemetry`` the telemetry callbacks writing the latest values (on
MAVSDK's thread: telemetry wakes nothing on the loop), ``mavsdk_messages`` the setpoint and
mode-change messages sent by hand, ``mavsdk_engagement`` whether the vehicle is armed and in
offboard for the driver and when to engage it again, ``mavsdk_intent`` what the caller wants
and the velocity that means.

Pointing it at PX4 SITL
-----------------------
Start a PX4 SITL with a rover airframe (on recent PX4, ``make px4_sitl gz_rover_differential``).
PX4 sends its API/offboard MAVLink stream to UDP port 14540 on localhost, so the driver listens
with ``mavlink_url="udpin://0.0.0.0:14540"`` (the default of ``rover-agent run --driver mavsdk``).
For a SITL on another machine, make PX4 send that stream to this host (the partner address
``-t`` of its ``mavlink start`` line, or the ``MAV_x_BROADCAST`` parameter). PX4 leaves offboard
when setpoints stop (it wants more than 2 Hz) and then, after ``COM_OF_LOSS_T``, applies
``COM_OBL_ACT`` / ``COM_OBL_RC_ACT``: check both on the vehicle and choose hold for a rover;
together they bound how fast a PX4 rover stops after a frozen loop. ``return_mode="rtl"`` uses
PX4's return mode; the default ``"goto"`` drives to the given point through the same setpoint
stream, so it too stops when the loop freezes.

ArduPilot Rover
---------------
The mode for external velocity control is GUIDED (custom mode 15), not offboard; RTL is 11 and
HOLD 4. The driver picks these when the heartbeat reports an ArduPilot autopilot. ArduPilot
Rover keeps executing the last velocity setpoint for about 3 s before it stops on its own, so
after a frozen loop an ArduPilot rover drives on for up to 3 s, not 0.5 s; keep that distance
(3 s at top speed) inside the geofence margin. ArduPilot streams telemetry at the rates of its
``SRx_*`` parameters: set ``SRx_POSITION`` to 5 Hz or more, or the 1 s link-loss timeout here
will flap (the rates the driver asks for, below, are requests a vehicle may refuse). A SITL
(``sim_vehicle.py -v Rover``) is reached at ``tcp://127.0.0.1:5760`` or, through MAVProxy,
``udpin://0.0.0.0:14550``. The ArduPilot mode numbers are wired in but have not been exercised
against an ArduPilot SITL.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal

from rover_agent.drivers.base import Driver, DriverError, LinkState, Telemetry
from rover_agent.drivers.mavsdk_engagement import Engagement
from rover_agent.drivers.mavsdk_intent import Intent
from rover_agent.drivers.mavsdk_messages import SetpointSender, set_mode
from rover_agent.drivers.mavsdk_session import Session, route_mavsdk_logs
from rover_agent.drivers.mavsdk_telemetry import Latest, request_rates, subscribe
from rover_agent.pulse import sleep_on_grid

log = logging.getLogger("rover_agent.drivers.mavsdk")


@dataclass
class MavsdkOptions:
    """Tuning of MavsdkDriver; every field can be passed as a keyword to the constructor."""

    stream_hz: float = 10.0  # setpoint rate; >= 5 Hz
    # Ask the vehicle for positions at this rate (the control rate) and to slow the streams
    # the driver does not read (``mavsdk_telemetry.request_rates``); None keeps its own rates,
    # for a link shared with programs that need them.
    telemetry_hz: float | None = 10.0
    link_timeout_s: float = 1.0  # no position this long -> link down
    command_timeout_s: float = 0.5  # a velocity not renewed this long is replaced by zero
    connect_timeout_s: float = 30.0  # connect() gives up after this
    rebuild_after_s: float = 5.0  # silent this long -> tear the MAVSDK instance down, rebuild
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 8.0
    reengage: bool = True  # put the vehicle back into offboard when it left it by itself
    reengage_grace_s: float = 2.0  # heartbeats report the mode at 1 Hz; do not chase stale ones
    return_mode: Literal["goto", "rtl"] = "goto"  # drive to the point, or the autopilot's RTL
    return_speed: float = 1.5  # m/s when driving home itself
    arrive_radius_m: float = 1.0
    command_ack_timeout_s: float = 3.0


class MavsdkDriver(Driver):
    """base.Driver over MAVSDK; see the module docstring for the link and safety behaviour."""

    # set_velocity and hold hand their setpoint to the sender thread and return.
    commands_never_wait: ClassVar[bool] = True

    def __init__(self, mavlink_url: str, **options: Any) -> None:
        known = {f.name for f in fields(MavsdkOptions)}
        unknown = sorted(set(options) - known)
        if unknown:
            log.warning("MavsdkDriver: ignoring unknown options %s", ", ".join(unknown))
        self.url = mavlink_url
        self.options = MavsdkOptions(**{k: v for k, v in options.items() if k in known})
        if self.options.stream_hz < 5.0:
            raise ValueError("stream_hz must be at least 5 (vehicles drop out of offboard below ~2 Hz)")
        self._latest = Latest()
        self._session: Session | None = None
        self._supervisor: asyncio.Task[None] | None = None
        self._closed = False
        self._link: LinkState = "down"
        o = self.options
        self._intent = Intent(o.command_timeout_s, o.return_speed, o.arrive_radius_m)  # what the caller wants
        self.link_changes: deque[tuple[float, LinkState]] = deque(maxlen=64)  # (monotonic time, new state)
        self.sessions_opened = 0
        self._phase = 0.0  # of the rover's wakeup grid (``wake_on_grid``)
        self._sender = SetpointSender(stale_after_s=1.0 / self.options.stream_hz)
        self._engagement = Engagement(self._sender, reengage=o.reengage, grace_s=o.reengage_grace_s,
                                      ack_timeout_s=o.command_ack_timeout_s)
        self._caller_sent_at = -math.inf  # when set_velocity or hold last sent a setpoint

    # -- the Driver interface --------------------------------------------------------------------

    async def connect(self) -> None:
        """Return once the vehicle is armed and in offboard for the first time.

        On a timeout the background supervisor keeps trying, so calling connect() again just
        waits further; only close() stops it.
        """
        if self._closed:
            raise DriverError("driver is closed")
        if self._supervisor is None or self._supervisor.done():
            route_mavsdk_logs()
            self._supervisor = asyncio.create_task(self._supervise(), name="mavsdk-supervisor")
        supervisor = self._supervisor
        ready = asyncio.create_task(self._engagement.ready.wait())
        try:
            await asyncio.wait({ready, supervisor}, timeout=self.options.connect_timeout_s,
                               return_when=asyncio.FIRST_COMPLETED)
        finally:
            ready.cancel()
        if self._engagement.ready.is_set():
            return
        if supervisor.done():
            exc = None if supervisor.cancelled() else supervisor.exception()
            raise DriverError(f"MAVLink supervisor stopped: {exc!r}")
        raise DriverError(
            f"no armed vehicle in offboard on {self.url} within {self.options.connect_timeout_s:.0f} s; still trying"
        )

    async def close(self) -> None:
        """Stop the vehicle and drop the link; quick (the daemon allows 0.5 s) and idempotent."""
        if self._closed:
            return
        self._closed = True
        self._intent.hold()
        try:
            session = self._session
            if session is not None and self._link_fresh():
                with contextlib.suppress(Exception):
                    async with asyncio.timeout(0.2):
                        await self._sender.send(session, 0.0, 0.0)
                    # Ending the stream alone hands the vehicle to its offboard-loss action,
                    # which on a real autopilot may be RTL or land: ask for hold explicitly.
                    async with asyncio.timeout(0.3):
                        await set_mode(session, "hold")
        finally:
            supervisor, self._supervisor = self._supervisor, None
            try:
                if supervisor is not None:
                    supervisor.cancel()
                    # Waited for without taking on its end (cancelled, or an error it died of):
                    # only a cancellation of this close itself goes on up to the caller, whose
                    # timeout it is (the daemon's shutdown step), instead of being swallowed here.
                    await asyncio.wait([supervisor])
                    if not supervisor.cancelled():
                        supervisor.exception()  # retrieved, so that it is not reported as never seen
                if self._session is not None:
                    await self._end_session(self._session)
            finally:
                self._set_link("down")

    def telemetry(self) -> Telemetry | None:
        t = self._latest
        fix = t.fix
        if fix is None:
            return None
        self._refresh_link()
        battery = t.battery if math.isfinite(t.battery) else 1.0
        v_north, v_east = t.velocity
        return Telemetry(
            lat=fix.lat,
            lon=fix.lon,
            heading_deg=t.heading_deg,
            v_east=v_east,
            v_north=v_north,
            battery=battery,
            armed=t.armed,
            mode=t.mode,
            link=self._link,
            stamp=fix.stamp,
        )

    async def set_velocity(self, v_east: float, v_north: float) -> None:
        if not (math.isfinite(v_east) and math.isfinite(v_north)):
            raise DriverError(f"velocity must be finite, got ({v_east}, {v_north})")
        if self._intent.returning:
            self._engagement.release()  # leave the autopilot's return for offboard at once
        self._intent.velocity(v_east, v_north, time.monotonic())
        self._send_for_caller()

    async def hold(self) -> None:
        if self._intent.returning:
            self._engagement.release()
        self._intent.hold()
        self._send_for_caller()

    def wake_on_grid(self, phase: float) -> None:
        self._phase = phase

    async def return_home(self, lat: float, lon: float) -> None:
        if not (math.isfinite(lat) and math.isfinite(lon)):
            raise DriverError(f"home must be finite, got ({lat}, {lon})")
        if self.options.return_mode == "rtl":
            session = self._session
            if session is None or not self._link_fresh():
                raise DriverError("link down: cannot ask the autopilot to return")
            await set_mode(session, "return")
            self._intent.autopilot_return()
            return
        self._intent.go_to(lat, lon)

    # -- link state --------------------------------------------------------------------------------

    def _link_fresh(self) -> bool:
        return time.monotonic() - self._latest.position_stamp < self.options.link_timeout_s

    def _refresh_link(self) -> None:
        if self._link == "up" and not self._link_fresh():
            self._set_link("down")

    def _set_link(self, state: LinkState) -> None:
        if state != self._link:
            self._link = state
            self.link_changes.append((time.monotonic(), state))
            if state == "down":
                self._engagement.release()
                if self._closed:
                    log.info("MAVLink link closed")
                else:
                    log.warning("MAVLink link down: no position for %.1f s", self.options.link_timeout_s)
            else:
                self._engagement.forget_refusals()
                log.info("MAVLink link up")

    # -- what to send ------------------------------------------------------------------------------

    def _desired_velocity(self, now: float) -> tuple[float, float] | None:
        """(east, north) to stream now, or None to send nothing (``mavsdk_intent``)."""
        return self._intent.desired(now, self._link_fresh(), self._latest.fix)

    # -- background tasks --------------------------------------------------------------------------

    async def _supervise(self) -> None:
        """Own the sessions: open one, run it until the vehicle is gone for long, rebuild."""
        backoff = self.options.backoff_initial_s
        while not self._closed:
            session = Session()
            try:
                await self._open_session(session)
                self._session = session
                backoff = self.options.backoff_initial_s
                await self._run_session(session)
            except asyncio.CancelledError:
                await self._end_session(session)
                raise
            except Exception as exc:  # noqa: BLE001 - any failure means: rebuild the link
                log.warning("MAVLink session on %s failed: %s", self.url, exc)
            self._set_link("down")
            await self._end_session(session)
            if self._closed:
                return
            log.info("reconnecting to %s in %.1f s", self.url, backoff)
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2.0, self.options.backoff_max_s)

    async def _open_session(self, s: Session) -> None:
        self.sessions_opened += 1
        await s.open(self.url)
        subscribe(s.feed, self._latest)
        s.tasks = [asyncio.create_task(self._stream(s), name="mavsdk-stream")]
        if self.options.telemetry_hz is not None:
            # In the background: a vehicle slow to answer must not hold up the session.
            s.tasks.append(asyncio.create_task(request_rates(s, self.options.telemetry_hz), name="mavsdk-rates"))
        log.info("autopilot found on %s (%s)", self.url, s.autopilot)

    async def _end_session(self, s: Session) -> None:
        """Take the session out of use, so that no setpoint is handed to it, then close it
        (which lets what is in flight end before the destruction of its plugins)."""
        if self._session is s:
            self._session = None
        await s.close()

    async def _stream(self, s: Session) -> None:
        """Send the wanted setpoint at stream_hz while the caller sends none (see the module
        docstring), at the rover's wakeup-grid times: after a stall, at the next one, with
        no burst to catch up."""
        period = 1.0 / self.options.stream_hz
        while True:
            await sleep_on_grid(period, self._phase)
            # A control tick due at the same grid time goes first (its turn is already queued
            # with this one), so that its own setpoint is the one sent and this look skips.
            await asyncio.sleep(0)
            now = time.monotonic()
            if now - self._caller_sent_at < 1.5 * period:
                continue  # the caller's own setpoints are the stream
            v = self._desired_velocity(now)
            if v is not None:
                self._sender.hand(s, *v)

    async def _run_session(self, s: Session) -> None:
        """Watch the link; (re-)engage the vehicle when it is fresh; return when it is gone."""
        period = 1.0 / self.options.stream_hz
        opened = time.monotonic()
        while True:
            await sleep_on_grid(period, self._phase)
            for task in s.tasks:
                if task.done() and not task.cancelled() and task.exception() is not None:
                    raise DriverError(f"{task.get_name()} stopped: {task.exception()!r}")
            now = time.monotonic()
            heard = self._latest.position_stamp
            silent = now - heard
            if silent >= self.options.link_timeout_s:
                self._set_link("down")
                # Silent for this session as long as it has been open: a session just rebuilt
                # is not judged by its predecessor's silence before its first position can come.
                if math.isfinite(heard) and now - max(heard, opened) >= self.options.rebuild_after_s:
                    log.warning("vehicle silent for %.1f s: rebuilding the MAVLink connection", silent)
                    return
                continue
            self._set_link("up")
            if self._engagement.due(now, self._latest, self._intent.returning):
                await self._engagement.attempt(s, lambda: self._desired_velocity(time.monotonic()) or (0.0, 0.0))

    # -- MAVLink messages (mavsdk_messages) ---------------------------------------------------------

    def _send_for_caller(self) -> None:
        """The setpoint a caller's command makes, sent now: its tick's own, not the next stream's.

        Refused while the last one is still going out (a slow link): the caller's next command
        tries again, and the streamer still stands aside while the caller commands."""
        session = self._session
        if session is None or self._closed:
            return
        now = time.monotonic()
        v = self._desired_velocity(now)
        if v is not None:
            self._sender.hand(session, *v)
            self._caller_sent_at = now

    @property
    def setpoints_sent(self) -> int:
        """Setpoints MAVSDK took, counted by the sender thread."""
        return self._sender.sent
