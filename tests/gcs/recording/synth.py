"""Synthetic flight logs with known tracking errors (test helper)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from gcs.recording.foxglove import LogLevel
from gcs.recording.recorder import Direction, FlightRecorder, LinkCounts
from geoframes.frames import quat_from_euler_wxyz

T0_NS = 1_760_000_000_000_000_000
RATE_HZ = 25
DT_MS = 1000 // RATE_HZ
SETPOINT_START_S = 1.0
LANDING_START_S = 16.0
DURATION_S = 18.0

# Known errors inside the window (reference minus actual, thesis frames).
E_X_M = 0.01  # constant offset on X (east)
E_Z_M = 0.02  # constant offset on Z (up)
ROLL_AMPLITUDE_RAD = 0.004  # e_phi = A sin(2 pi 1Hz t): RMS A / sqrt(2) over whole periods
E_YAW_RAD = 0.003  # constant yaw error (sign flips NED -> ENU, RMS does not)


@dataclass
class SynthLog:
    path: object
    recorded_rx: int
    recorded_tx: int
    frames: list  # (direction value, bytes, log_time_ns) in recording order
    sysids: tuple


def expected_rms() -> dict[str, float]:
    return {"phi": ROLL_AMPLITUDE_RAD / np.sqrt(2.0), "theta": 0.0, "psi": E_YAW_RAD, "x": E_X_M, "y": 0.0, "z": E_Z_M}


def _rx(link: mav.MAVLink, msg):
    """Pack as the vehicle would, then decode as the ground station does."""
    return link.decode(bytearray(msg.pack(link)))


def write_synthetic_log(path, sysids=(1, 2), link_counts: bool = True, nan_fields: bool = True) -> SynthLog:
    vehicle_links = {s: mav.MAVLink(None, srcSystem=s, srcComponent=1) for s in sysids}
    gcs_link = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    frames = []
    rx = tx = 0
    n = int(DURATION_S * RATE_HZ)
    with FlightRecorder(path, background_flush=False, metadata={"mission": "synthetic"}) as rec:
        for k in range(n):
            t_s = k / RATE_HZ
            boot_ms = k * DT_MS + 1000
            log_ns = T0_NS + k * DT_MS * 1_000_000
            in_window = SETPOINT_START_S <= t_s < LANDING_START_S
            junk = 0.0 if in_window else 0.5  # large errors outside the window must not count
            poses, refs = [], []
            for i, s in enumerate(sysids):
                link = vehicle_links[s]
                # Reference attitude (NED/FRD) and actual = reference - error.
                ref_rpy = np.array([0.05 * np.sin(0.3 * t_s), 0.02, 0.5 + 0.01 * t_s])
                err = np.array([ROLL_AMPLITUDE_RAD * np.sin(2 * np.pi * t_s), 0.0, -E_YAW_RAD]) + junk
                act_rpy = ref_rpy - err
                q = quat_from_euler_wxyz(*ref_rpy)
                # Reference position NED; actual = reference - error (NED): east err -> y_ned, up err -> -z_ned.
                ref_ned = np.array([5.0 + i, -3.0 + 0.1 * t_s, -5.0])
                act_ned = ref_ned - np.array([0.0, E_X_M + junk, -(E_Z_M + junk)])
                msgs = [
                    mav.MAVLink_attitude_message(boot_ms, *act_rpy, 0.0, 0.0, float("nan") if nan_fields else 0.0),
                    mav.MAVLink_attitude_target_message(boot_ms, 0, list(q), 0.0, 0.0, 0.0, 0.5),
                    mav.MAVLink_local_position_ned_message(boot_ms, *act_ned, 0.0, 0.1, 0.0),
                ]
                if t_s >= SETPOINT_START_S:
                    msgs.append(
                        mav.MAVLink_position_target_local_ned_message(
                            boot_ms, 1, 2048, *ref_ned, 0, 0.1, 0, 0, 0, 0, 0, 0
                        )
                    )
                if k % RATE_HZ == 0:
                    landed = 4 if t_s >= LANDING_START_S else 2
                    msgs.append(mav.MAVLink_extended_sys_state_message(0, landed))
                    msgs.append(mav.MAVLink_heartbeat_message(2, 12, 157, 6 << 16, 4, 3))
                if k == 10:
                    msgs.append(mav.MAVLink_statustext_message(6, b"PreArm: Need Position Estimate", 0, 0))
                for m in msgs:
                    d = _rx(link, m)
                    rec.record_mavlink(Direction.RX, s, d, log_ns)
                    frames.append(("rx", bytes(d.get_msgbuf()), log_ns))
                    rx += 1
                if k % 5 == 0:
                    sp = mav.MAVLink_set_position_target_local_ned_message(
                        boot_ms, s, 1, 1, 2048, *ref_ned, 0, 0.1, 0, 0, 0, 0, 0, 0
                    )
                    sp.pack(gcs_link)
                    rec.record_mavlink(Direction.TX, s, sp, log_ns + 1000)
                    frames.append(("tx", bytes(sp.get_msgbuf()), log_ns + 1000))
                    tx += 1
                enu = np.array([ref_ned[1], ref_ned[0], -ref_ned[2]])
                refs.append(enu)
                poses.append(enu - np.array([E_X_M, 0.0, E_Z_M]))
            quats = np.tile([1.0, 0.0, 0.0, 0.0], (len(sysids), 1))
            rec.record_vehicle_poses(log_ns, sysids, np.array(poses), quats)
            rec.record_references(log_ns, sysids, np.array(refs), quats)
            if k % 10 == 0:
                for i, s in enumerate(sysids):
                    rec.record_location(log_ns, s, 47.0 + 1e-6 * i, 8.0, 500.0)
                rec.record_scene(
                    log_ns,
                    sysids,
                    np.array(poses),
                    quats,
                    virtual_mass_enu_m=np.array(refs),
                    springs=[(0, 1)] if len(sysids) > 1 else [],
                    target_enu_m=(0.0, 0.0, 5.0),
                    circle_center_enu_m=(0.0, 0.0, 5.0),
                    circle_radius_m=5.0,
                )
                stage = "LAND" if t_s >= LANDING_START_S else "FORMATION"
                rec.record_coordinator_state(log_ns, stage, 0.8, sysids, np.full(len(sysids), 0.1))
            if k == 10:
                rec.record_log(log_ns, LogLevel.WARNING, "PreArm: Need Position Estimate", "vehicle1")
        rec.close(LinkCounts(rx=rx, tx=tx) if link_counts else None)
    return SynthLog(path, rx, tx, frames, tuple(sysids))
