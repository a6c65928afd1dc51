"""MAVSDK (4.1, the ctypes wrapper) accepts the mock as a PX4 vehicle and flies it.

MAVSDK is a real, independent MAVLink client: if it connects, arms, takes off, runs offboard and
lands, the mock speaks MAVLink the way PX4 does where MAVSDK can tell. Positions are asserted on
the mock's ground truth.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

import pytest

from sitl_mock import MockConfig, MockVehicle

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    OffboardAsync,
    OffboardError,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

pytestmark = pytest.mark.integration

SPEED = 2.0  # sim-time speed-up; MAVSDK's own timeouts stay wall-clock


async def first_item(
    agen_factory: Callable[[], object], predicate: Callable[[object], bool], timeout_s: float
) -> object:
    """Return the first item of a MAVSDK subscription that matches ``predicate``."""
    async with asyncio.timeout(timeout_s):
        async for item in agen_factory():  # type: ignore[attr-defined]
            if predicate(item):
                return item
    raise AssertionError("unreachable")


@pytest.mark.asyncio
async def test_mavsdk_connects_arms_takes_off_flies_offboard_ned_and_body_and_lands(
    udp_port: Callable[[], int],
) -> None:
    port = udp_port()
    cfg = MockConfig(
        autopilot="px4",
        udp_listen=("127.0.0.1", 0),
        udp_targets=(("127.0.0.1", port),),
        speed_factor=SPEED,
    )
    async with (
        MockVehicle(cfg) as vehicle,
        Mavsdk(
            Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        ) as mavsdk,
    ):
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        telemetry, action, offboard = (
            TelemetryAsync(system),
            ActionAsync(system),
            OffboardAsync(system),
        )

        # Telemetry: position from GLOBAL_POSITION_INT, home, landed state.
        pos = await first_item(
            telemetry.subscribe_position, lambda p: not math.isnan(p.latitude_deg), 5.0
        )
        assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-6)  # type: ignore[attr-defined]
        assert await first_item(telemetry.subscribe_in_air, lambda in_air: not in_air, 5.0) is False

        # Offboard before any setpoint is refused by MAVSDK itself.
        with pytest.raises(OffboardError):
            await offboard.start()

        await action.arm()
        await first_item(telemetry.subscribe_armed, bool, 5.0)
        await action.takeoff()
        await vehicle.wait_for(lambda v: v.mode_name == "AUTO.LOITER", 15.0)
        assert vehicle.truth().pos_ned_m[2] == pytest.approx(-2.5, abs=0.3)
        assert await first_item(telemetry.subscribe_in_air, bool, 5.0) is True

        await offboard.set_velocity_ned(VelocityNedYaw(1.5, 0.0, 0.0, 0.0))
        await offboard.start()
        await vehicle.wait_for(lambda v: v.mode_name == "OFFBOARD", 3.0)
        start = vehicle.truth().pos_ned_m.copy()
        await vehicle.wait_for(lambda v: v.truth().pos_ned_m[0] - start[0] > 3.0, 10.0)
        moved = vehicle.truth().pos_ned_m - start
        assert abs(moved[1]) < 0.05 and abs(moved[2]) < 0.15

        # Body frame: with heading North, "right" is East.
        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 1.5, 0.0, 0.0))
        start = vehicle.truth().pos_ned_m.copy()
        await vehicle.wait_for(lambda v: v.truth().pos_ned_m[1] - start[1] > 3.0, 10.0)
        # The forward speed from the NED leg decays meanwhile: East must dominate. A first-order
        # lag coasts v tau after the command changes (PX4 personality: 1.5 m/s x 1.1 s), plus
        # what the command delay adds.
        moved = vehicle.truth().pos_ned_m - start
        dyn = cfg.dynamics
        coast = 1.5 * (dyn.tau_s + dyn.delay_s)
        assert moved[1] > 3.0 and moved[0] < coast + 0.2

        # Telemetry agrees with the truth.
        lpn = await first_item(telemetry.subscribe_position_velocity_ned, lambda _: True, 3.0)
        assert lpn.position.east_m == pytest.approx(vehicle.truth().pos_ned_m[1], abs=0.5)  # type: ignore[attr-defined]

        await offboard.stop()
        await vehicle.wait_for(lambda v: v.mode_name != "OFFBOARD", 3.0)
        await action.land()
        await vehicle.wait_for(lambda v: not v.armed, 25.0)
        assert vehicle.truth().on_ground
        report = vehicle.report()
        assert {"AUTO.TAKEOFF", "AUTO.LOITER", "OFFBOARD", "AUTO.LAND"} <= set(
            report["modes_visited"]
        )
        assert report["counters"]["rx.SET_POSITION_TARGET_LOCAL_NED"] > 20  # MAVSDK's 20 Hz resend


# Opt-in: the MAVSDK backend is PX4-only; pymavlink flies this personality by default.
@pytest.mark.slow
@pytest.mark.asyncio
async def test_mavsdk_flies_the_ardupilot_personality_through_guided(
    udp_port: Callable[[], int],
) -> None:
    port = udp_port()
    cfg = MockConfig(
        autopilot="ardupilot", udp_listen=("127.0.0.1", 0), udp_targets=(("127.0.0.1", port),),
        speed_factor=SPEED,
    )  # fmt: skip
    async with (
        MockVehicle(cfg) as vehicle,
        Mavsdk(
            Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        ) as mavsdk,
    ):
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        action, offboard = ActionAsync(system), OffboardAsync(system)
        await action.arm()
        await action.set_takeoff_altitude(3.0)  # MAVSDK sends it as param7 to ArduPilot
        await action.takeoff()  # MAVSDK switches to GUIDED first, as ArduCopter requires
        # Wait for the climb to end: a velocity target would replace the takeoff mid-climb.
        await vehicle.wait_for(
            lambda v: v.truth().pos_ned_m[2] < -2.9 and abs(v.truth().vel_ned_m_s[2]) < 0.05, 15.0
        )
        assert vehicle.mode_name == "GUIDED"
        await offboard.set_velocity_ned(VelocityNedYaw(1.5, 0.0, 0.0, 0.0))
        await offboard.start()
        start = vehicle.truth().pos_ned_m.copy()
        await vehicle.wait_for(lambda v: v.truth().pos_ned_m[0] - start[0] > 3.0, 10.0)
        assert abs(vehicle.truth().pos_ned_m[2] + 3.0) < 0.15
        await action.land()
        await vehicle.wait_for(lambda v: not v.armed, 30.0)
        assert vehicle.truth().on_ground and vehicle.mode_name == "LAND"
