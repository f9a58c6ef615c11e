"""How an ArduCopter GUIDED vehicle follows a target it cannot keep up with, and one left to expire
(SPEC §7.2), observed over MAVLink the same way for real ArduCopter SITL and for vehicle-sim.

:func:`probe` connects with pymavlink as a ground station to an ArduPilot-family vehicle, arms it in
GUIDED (retrying until its estimator allows it), takes off to 5 m, and then, pacing itself on the
vehicle's own ``time_boot_ms`` (one target per LOCAL_POSITION_NED, asked for at 50 Hz):

1. streams position + velocity + acceleration targets (type_mask 3072) of a rest-to-rest quintic of
   3 m north with a 3 m/s^2 peak (13 m/s^3 of jerk: beyond ArduCopter's default PSC_JERK_XY, 5),
   then holds its end for 6 s: the lag of LOCAL_POSITION_NED behind the last target sent;
2. sends one target at the vehicle's position moving north at 1 m/s and nothing more for 8 s: what
   POSITION_TARGET_LOCAL_NED reports and where the vehicle is, 1 to 8 s later (GUID_TIMEOUT is 3 s).

Times are simulated seconds; every wait is bounded; the caller owns the vehicle's process.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

TYPE_MASK_PVA = 3072  # position, velocity, acceleration; yaw and yaw rate ignored
MOVE_M = 3.0
MOVE_ACCEL_PEAK_MPS2 = 3.0
ALT_M = 5.0
EXPIRE_SAMPLES_S = (1.0, 2.0, 3.0, 4.0, 6.0, 8.0)
MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM = 22, 176, 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
GUIDED = 4


@dataclass
class ShapingProbe:
    """What :func:`probe` saw (m, s; north offsets from where each phase began)."""

    move_duration_s: float
    move_jerk_peak_mps3: float
    max_lag_m: float = math.nan
    """Largest |last target sent - LOCAL_POSITION_NED| (north) from the move's start to 6 s after its end."""
    rms_lag_move_m: float = math.nan
    """RMS of that lag over the move itself."""
    expire: dict[float, dict[str, float]] = field(default_factory=dict)
    """Seconds after the single velocity target -> reported target north and north speed, the vehicle's
    north, and the report's type_mask."""


def _quintic(t_s: float, duration_s: float) -> tuple[float, float, float]:
    tau = min(max(t_s / duration_s, 0.0), 1.0)
    inside = 0.0 < t_s < duration_s
    return (
        MOVE_M * (10 * tau**3 - 15 * tau**4 + 6 * tau**5),
        MOVE_M * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration_s if inside else 0.0,
        MOVE_M * (60 * tau - 180 * tau**2 + 120 * tau**3) / duration_s**2 if inside else 0.0,
    )


class _Link:
    def __init__(self, url: str, deadline: float) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="ardupilotmega")
        self.deadline = deadline
        self.local = None
        self.rows: list[tuple] = []  # ("lp", boot_ms, x) / ("pt", boot_ms, x, vx, type_mask)
        self.acks: list[tuple[int, int]] = []
        self._last_hb = 0.0
        if self.conn.wait_heartbeat(timeout=max(1.0, deadline - time.monotonic())) is None:
            raise TimeoutError(f"no heartbeat from {url}")
        self.sysid = self.conn.target_system

    def pump(self, block_s: float = 0.02) -> None:
        if time.monotonic() > self.deadline:
            raise TimeoutError("shaping probe: deadline passed")
        if time.monotonic() - self._last_hb > 0.5:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS
            self._last_hb = time.monotonic()
        msg = self.conn.recv_match(blocking=True, timeout=block_s)
        while msg is not None:
            if msg.get_srcSystem() == self.sysid:
                kind = msg.get_type()
                if kind == "LOCAL_POSITION_NED":
                    self.local = msg
                    self.rows.append(("lp", msg.time_boot_ms, msg.x))
                elif kind == "POSITION_TARGET_LOCAL_NED":
                    self.rows.append(("pt", msg.time_boot_ms, msg.x, msg.vx, msg.type_mask))
                elif kind == "COMMAND_ACK":
                    self.acks.append((msg.command, msg.result))
            msg = self.conn.recv_match(blocking=False)

    def command(self, cmd: int, *params: float, wait_s: float = 3.0) -> int | None:
        self.acks.clear()
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            self.pump()
            for c, result in self.acks:
                if c == cmd:
                    return result
        return None

    def sim_s(self) -> float:
        return self.local.time_boot_ms * 1e-3

    def wait_sim(self, seconds: float) -> None:
        t0 = self.sim_s()
        while self.sim_s() - t0 < seconds:
            self.pump()

    def target(self, boot_ms: int, north_m: float, east_m: float, vn_mps: float, an_mps2: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            boot_ms,
            self.sysid,
            1,
            1,
            TYPE_MASK_PVA,
            north_m,
            east_m,
            -ALT_M,
            vn_mps,
            0.0,
            0.0,
            an_mps2,
            0.0,
            0.0,
            0.0,
            0.0,
        )


def probe(url: str, deadline_s: float = 300.0) -> ShapingProbe:
    """Fly the two phases above on the vehicle at ``url``; blocks up to ``deadline_s`` wall seconds
    (TimeoutError beyond)."""
    link = _Link(url, time.monotonic() + deadline_s)
    try:
        for msg_id in (32, 85):  # LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED at 50 Hz
            link.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 20_000)
        while True:  # GUIDED and arm, retried until the estimator allows it
            link.command(MAV_CMD_DO_SET_MODE, 1, GUIDED)
            if link.command(MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0:
                break
            for _ in range(50):
                link.pump()
        if link.command(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT_M) != 0:
            raise RuntimeError("take-off refused")
        while link.local is None or link.local.z > -(ALT_M - 0.1):
            link.pump()
        link.wait_sim(4.0)
        duration_s = math.sqrt(5.7735 * MOVE_M / MOVE_ACCEL_PEAK_MPS2)  # quintic: a_peak = 5.7735 d / T^2
        out = ShapingProbe(duration_s, 60.0 * MOVE_M / duration_s**3)
        north0, east0 = link.local.x, link.local.y
        sent: list[tuple[int, float]] = []
        t0 = link.sim_s()
        last_ms = None
        while link.sim_s() - t0 < duration_s + 6.0:
            link.pump(0.005)
            boot_ms = link.local.time_boot_ms
            if boot_ms != last_ms:  # one target per LOCAL_POSITION_NED: 50 Hz of the vehicle's time
                last_ms = boot_ms
                x, v, a = _quintic(link.sim_s() - t0, duration_s)
                link.target(boot_ms, north0 + x, east0, v, a)
                sent.append((boot_ms, north0 + x))
        lags, lags_move = [], []
        for row in link.rows:
            if row[0] != "lp" or row[1] < sent[0][0]:
                continue
            k = max(i for i, (ms, _) in enumerate(sent) if ms <= row[1])
            lags.append(sent[k][1] - row[2])
            if row[1] <= sent[0][0] + duration_s * 1e3:
                lags_move.append(lags[-1])
        out.max_lag_m = max(abs(x) for x in lags)
        out.rms_lag_move_m = math.sqrt(sum(x * x for x in lags_move) / len(lags_move))
        start = link.local
        first_row = len(link.rows)
        link.target(start.time_boot_ms, start.x, start.y, 1.0, 0.0)  # once, then silence
        link.wait_sim(max(EXPIRE_SAMPLES_S) + 0.5)
        rows = link.rows[first_row:]
        for s in EXPIRE_SAMPLES_S:

            def near(kind: str):
                return min((r for r in rows if r[0] == kind), key=lambda r: abs((r[1] - start.time_boot_ms) * 1e-3 - s))

            pt, lp = near("pt"), near("lp")
            out.expire[s] = {
                "target_north_m": pt[2] - start.x,
                "target_vn_mps": pt[3],
                "type_mask": pt[4],
                "north_m": lp[2] - start.x,
            }
        return out
    finally:
        link.conn.close()
