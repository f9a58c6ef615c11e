"""Tracking figures of a real-autopilot flight from its log, as docs/real-autopilots.md tabulates them.

Tracking error = LOCAL_POSITION_NED minus the last position setpoint the ground station sent before it
(SET_POSITION_TARGET_LOCAL_NED on ``/mavlink/<sysid>/tx``), both the vehicle's local NED, on log time,
within the window ``gcs report`` uses (first echoed setpoint to the landing start). A sample is
**motion** while that setpoint moves faster than :data:`MOVING_MPS` (its velocity field), **hover**
once the setpoint has been still for :data:`STILL_S` after it first moved (the ground before take-off
is neither). Per-axis RMS (north, east, down), the horizontal RMS ``h`` (of the north-east norm), and
the hover's 3-D error (95th percentile and maximum).

``python -m tests.interop.tracking LOG...`` prints one line per vehicle and the formation's convergence
time and tracking tolerance (``gcs report`` is run on each log into a temporary directory).
"""

from __future__ import annotations

import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MOVING_MPS = 0.05
STILL_S = 5.0


@dataclass(frozen=True)
class Tracking:
    """One vehicle's tracking figures, m (NaN where a class has no sample)."""

    motion_rms_ned_m: tuple[float, float, float]
    motion_h_m: float
    hover_rms_ned_m: tuple[float, float, float]
    hover_p95_m: float
    hover_max_m: float
    motion_samples: int
    hover_samples: int

    def line(self) -> str:
        n, e, d = self.hover_rms_ned_m
        return (
            f"motion h {self.motion_h_m:.3f} z {self.motion_rms_ned_m[2]:.3f}; hover n/e/d "
            f"{n:.3f}/{e:.3f}/{d:.3f}, 3-D p95 {self.hover_p95_m:.3f} max {self.hover_max_m:.3f} "
            f"({self.motion_samples} motion, {self.hover_samples} hover samples)"
        )


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(x), axis=0)) if len(x) else np.full(x.shape[1:], np.nan)


def tracking(
    t_pos: np.ndarray,
    pos_ned: np.ndarray,
    t_sp: np.ndarray,
    sp_pos_ned: np.ndarray,
    sp_vel_ned: np.ndarray,
    window: tuple[float, float],
) -> Tracking:
    """The figures of one vehicle (pure): positions ``(n, 3)`` at times ``t_pos`` (s), setpoints ``(m, 3)``
    position and velocity at ``t_sp`` (s, increasing), within ``window`` (s, s)."""
    t_pos, pos_ned = np.asarray(t_pos, float), np.asarray(pos_ned, float).reshape(-1, 3)
    t_sp, sp_pos_ned = np.asarray(t_sp, float), np.asarray(sp_pos_ned, float).reshape(-1, 3)
    speed = np.linalg.norm(np.asarray(sp_vel_ned, float).reshape(-1, 3), axis=1)
    moving = np.nan_to_num(speed, nan=0.0) > MOVING_MPS
    # when each setpoint's stillness began: the time of the latest moving setpoint before it (NaN: none yet)
    last_moving_t = np.where(moving, t_sp, np.nan)
    last_moving_t = np.fmax.accumulate(last_moving_t) if len(last_moving_t) else last_moving_t
    k = np.searchsorted(t_sp, t_pos, side="right") - 1
    keep = (k >= 0) & (t_pos >= window[0]) & (t_pos <= window[1])
    k, t, p = k[keep], t_pos[keep], pos_ned[keep]
    err = p - sp_pos_ned[k]
    ok = np.isfinite(err).all(axis=1)
    err, t, k = err[ok], t[ok], k[ok]
    in_motion = moving[k]
    since = last_moving_t[k]
    in_hover = ~in_motion & np.isfinite(since) & (t - since >= STILL_S)
    motion, hover = err[in_motion], err[in_hover]
    hover_3d = np.linalg.norm(hover, axis=1)
    return Tracking(
        motion_rms_ned_m=tuple(float(v) for v in _rms(motion)),
        motion_h_m=float(np.sqrt(np.mean(np.sum(np.square(motion[:, :2]), axis=1)))) if len(motion) else np.nan,
        hover_rms_ned_m=tuple(float(v) for v in _rms(hover)),
        hover_p95_m=float(np.percentile(hover_3d, 95)) if len(hover) else np.nan,
        hover_max_m=float(hover_3d.max()) if len(hover) else np.nan,
        motion_samples=int(len(motion)),
        hover_samples=int(len(hover)),
    )


def tracking_from_log(log: Path, sysid: int, window_s: tuple[float, float]) -> Tracking:
    """:func:`tracking` of vehicle ``sysid`` in ``log``; ``window_s`` s from the log's first message
    (report.json ``vehicles.<sysid>.window_s``)."""
    from gcs.recording.logread import iter_json
    from tests.interop.flying import log_start_ns

    t0 = log_start_ns(log)
    sp = [
        (t, (d["x"], d["y"], d["z"]), (d["vx"], d["vy"], d["vz"]))
        for _, t, d in iter_json(log, [f"/mavlink/{sysid}/tx/SET_POSITION_TARGET_LOCAL_NED"])
    ]
    pos = [(t, (d["x"], d["y"], d["z"])) for _, t, d in iter_json(log, [f"/mavlink/{sysid}/rx/LOCAL_POSITION_NED"])]
    sp.sort(key=lambda row: row[0])

    def seconds(rows):
        return (np.array([r[0] for r in rows], dtype=np.int64) - t0) * 1e-9

    return tracking(
        seconds(pos),
        np.array([r[1] for r in pos], float),
        seconds(sp),
        np.array([r[1] for r in sp], float),
        np.array([r[2] for r in sp], float),
        tuple(window_s),
    )


def main(argv: list[str]) -> int:
    from tests.interop.flying import gcs_report

    for arg in argv:
        log = Path(arg)
        with tempfile.TemporaryDirectory() as out:
            proc = gcs_report(log, Path(out))
            if proc.returncode != 0:
                print(f"{log}: gcs report failed:\n{proc.stderr[-2000:]}")
                continue
            report = json.loads((Path(out) / "report.json").read_text())
        formation = report.get("formation") or {}
        tol = (formation.get("tolerances") or {}).get("tracking_m")
        print(
            f"{log}: {formation.get('convergence')}, time to converge {formation.get('time_to_converge_s')} s, "
            f"tracking tolerance {tol} m"
        )
        for sysid, v in sorted(report["vehicles"].items(), key=lambda kv: int(kv[0])):
            print(f"  vehicle {sysid}: {tracking_from_log(log, int(sysid), v['window_s']).line()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
