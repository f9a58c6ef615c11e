"""End-to-end with third-party ground stations: MAVSDK (native binding) and MAVProxy."""

from __future__ import annotations

import math
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.vehicle_sim.mavlink.procs import free_udp_port, vehicle

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]


def _poll(predicate, timeout_s: float, period_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return False


def test_mavsdk_arms_takes_off_flies_offboard_lands_and_disarms():
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action, ActionError
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import Telemetry

    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        with vehicle("--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", "4", "--estimator-delay", "2"):
            system = sdk.first_autopilot(30.0)
            assert system is not None
            telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
            assert _poll(lambda: telemetry.health().is_armable, 30.0), "never armable"
            pos = telemetry.position()
            assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-6)
            assert pos.absolute_altitude_m == pytest.approx(488.0, abs=0.5)
            action.set_takeoff_altitude(3.0)
            assert action.get_takeoff_altitude() == pytest.approx(3.0)

            def try_arm() -> bool:
                try:
                    action.arm()
                    return True
                except ActionError:
                    return False

            assert _poll(try_arm, 20.0, 0.5)
            action.takeoff()
            assert _poll(lambda: telemetry.in_air() and telemetry.position().relative_altitude_m > 2.8, 30.0)
            start = telemetry.position_velocity_ned().position
            offboard.set_position_ned(PositionNedYaw(start.north_m, start.east_m, -3.0, 0.0))
            offboard.start()
            assert offboard.is_active()
            target = (start.north_m + 3.0, start.east_m, -3.0)
            offboard.set_position_ned(PositionNedYaw(*target, 0.0))

            def settled() -> bool:
                p = telemetry.position_velocity_ned().position
                return math.dist((p.north_m, p.east_m, p.down_m), target) < 0.1

            assert _poll(settled, 30.0), f"did not reach {target}"
            time.sleep(0.5)
            assert settled()
            offboard.stop()
            action.land()
            assert _poll(lambda: not telemetry.armed(), 40.0), "did not land and disarm"
            assert not telemetry.in_air()
    finally:
        sdk.destroy()


@pytest.mark.parametrize("profile, speedup", [("px4", "2"), ("ardupilot", "8")])
def test_mavsdk_arms_at_once_when_health_says_global_and_home_position_ok(profile, speedup):
    """MAVSDK's own take-off example: wait for ``health.is_global_position_ok and
    is_home_position_ok``, then arm -- accepted at the first try, with the personality's default
    estimator start-up (PX4 8 s, ArduPilot 42 s of simulated time)."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    port = free_udp_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        with vehicle("--profile", profile, "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", speedup):
            system = sdk.first_autopilot(30.0)
            assert system is not None
            telemetry, action = Telemetry(system), Action(system)
            assert not telemetry.health().is_home_position_ok  # the estimator is still starting

            def position_ok() -> bool:
                health = telemetry.health()
                return health.is_global_position_ok and health.is_home_position_ok

            assert _poll(position_ok, 60.0, 0.02), "health never said global and home position ok"
            action.arm()  # at once; a refusal (COMMAND_DENIED, TEMPORARILY_REJECTED) raises ActionError
            assert _poll(telemetry.armed, 10.0), "armed never reported"
    finally:
        sdk.destroy()


def _read_until(proc: subprocess.Popen, needle: str, timeout_s: float, sink: list[str]) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if needle in "".join(sink):
            return True
        r, _, _ = select.select([proc.stdout], [], [], 0.2)
        if r:
            data = os.read(proc.stdout.fileno(), 65536).decode(errors="replace")
            if not data:
                break
            sink.append(data)
    return needle in "".join(sink)


def test_mavproxy_fetches_parameters_sets_one_and_changes_mode(tmp_path: Path):
    port = free_udp_port()
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    with vehicle(
        "--profile", "ardupilot", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", "3", "--estimator-delay", "0"
    ):
        proc = subprocess.Popen(
            [
                sys.executable,
                str(mavproxy),
                f"--master=udpin:127.0.0.1:{port}",
                "--default-modules=cmdlong,mode,param,signing",
                "--state-basedir",
                str(tmp_path),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            cwd=tmp_path,
            bufsize=0,
            start_new_session=True,
        )
        out: list[str] = []
        try:
            assert _read_until(proc, "online system 1", 30.0, out), "".join(out)
            proc.stdin.write(b"param fetch\n")
            assert _read_until(proc, "Received ", 30.0, out), "".join(out)
            count = int("".join(out).split("Received ")[-1].split()[0])
            assert count >= 50
            proc.stdin.write(b"param set WPNAV_SPEED 750\n")
            for _ in range(10):  # "param show" prints MAVProxy's cache: ask until the vehicle's echo is in
                proc.stdin.write(b"param show WPNAV_SPEED\n")
                if _read_until(proc, "WPNAV_SPEED      750", 1.5, out):
                    break
            assert "WPNAV_SPEED      750" in "".join(out), "".join(out)
            proc.stdin.write(b"mode GUIDED\n")
            assert _read_until(proc, "Mode GUIDED", 15.0, out), "".join(out)
            assert "DO_SET_MODE: ACCEPTED" in "".join(out)
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
