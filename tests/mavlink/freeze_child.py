"""A stand-in control loop for the freeze test, run as its own process.

It connects a MavsdkDriver, renews a velocity command at 10 Hz like the daemon does, and then
freezes: either by blocking its own event loop with ``time.sleep`` (``--freeze sleep``; MAVSDK's
C++ threads keep running, which is the dangerous case) or by waiting for the test to SIGSTOP it
(``--freeze sigstop``). Events go to stdout as JSON lines stamped with ``time.monotonic()``,
which every process on the machine shares.

``--via offboard-plugin`` drives through MAVSDK's Offboard plugin instead of the driver, to
show what the driver's design avoids: the plugin keeps resending from its own threads.
"""

from __future__ import annotations

import argparse
import asyncio
import faulthandler
import json
import sys
import time
from collections.abc import Awaitable, Callable


def emit(event: str, **extra: object) -> None:
    sys.stdout.write(json.dumps({"event": event, "t": time.monotonic(), **extra}) + "\n")
    sys.stdout.flush()


async def with_driver(args: argparse.Namespace) -> None:
    from rover_agent.drivers.mavsdk_driver import MavsdkDriver

    driver = MavsdkDriver(args.url, connect_timeout_s=20)
    await driver.connect()
    emit("connected")
    try:
        for cycle in range(args.cycles):
            # Wait until the vehicle follows again (after a freeze its failsafe put it in hold).
            while True:
                await driver.set_velocity(args.speed, 0.0)
                t = driver.telemetry()
                if t is not None and t.link == "up" and t.armed and t.mode == "offboard":
                    break
                await asyncio.sleep(0.1)
            emit("following", cycle=cycle)
            end = time.monotonic() + args.drive_s
            while time.monotonic() < end:
                await driver.set_velocity(args.speed, 0.0)
                await asyncio.sleep(0.1)
            await freeze(args, cycle, lambda: driver.set_velocity(args.speed, 0.0))
        await driver.hold()
    finally:
        emit("closing")
        await driver.close()
    emit("done")


async def with_offboard_plugin(args: argparse.Namespace) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(args.url)
    system = await mavsdk.first_autopilot(timeout_s=20)
    assert system is not None
    action, offboard = ActionAsync(system), OffboardAsync(system)
    await action.arm()
    await offboard.set_velocity_ned(VelocityNedYaw(0.0, args.speed, 0.0, 90.0))
    await offboard.start()
    emit("connected")
    end = time.monotonic() + args.drive_s
    while time.monotonic() < end:
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, args.speed, 0.0, 90.0))
        await asyncio.sleep(0.1)
    await freeze(args, 0, lambda: offboard.set_velocity_ned(VelocityNedYaw(0.0, args.speed, 0.0, 90.0)))
    await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
    await asyncio.sleep(0.3)
    mavsdk.destroy()
    emit("done")


async def freeze(args: argparse.Namespace, cycle: int, command: Callable[[], Awaitable[None]]) -> None:
    if args.freeze == "sleep":
        emit("freeze", cycle=cycle)
        time.sleep(args.freeze_s)  # blocks the event loop on purpose
        emit("thaw", cycle=cycle)
        return
    # The test SIGSTOPs this process after "stop_me" and continues it freeze_s later; keep the
    # command fresh until well after that.
    emit("stop_me", cycle=cycle)
    end = time.monotonic() + args.freeze_s + 3.0
    while time.monotonic() < end:
        await command()
        await asyncio.sleep(0.1)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--cycles", type=int, default=1)
    p.add_argument("--speed", type=float, default=0.5)
    p.add_argument("--drive-s", type=float, default=2.0)
    p.add_argument("--freeze-s", type=float, default=3.0)
    p.add_argument("--freeze", choices=("sleep", "sigstop"), default="sleep")
    p.add_argument("--via", choices=("driver", "offboard-plugin"), default="driver")
    p.add_argument("--dump-after-s", type=float, default=0.0, help="print every thread's stack after this long (0: never)")
    args = p.parse_args()
    import logging

    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s %(name)s: %(message)s")
    if args.dump_after_s > 0:
        # A run that hangs prints where every thread stands before the test gives up on it.
        faulthandler.dump_traceback_later(args.dump_after_s, repeat=True, file=sys.stderr)
    asyncio.run(with_driver(args) if args.via == "driver" else with_offboard_plugin(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
