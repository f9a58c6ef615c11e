"""Fleets of real autopilots (and vehicle-sim) flown by a real ``gcs fly`` process, for the interop tests.

Every process runs in its own process group and is killed when its fleet is left; every wait is bounded.
The autopilots fly their default parameters; :data:`PX4_TUNED` and :data:`RAISE_LIMITS` are the tuned
variants docs/real-autopilots.md also gives the tracking figures for.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tests.interop import autopilots as ap

ROOT = Path(__file__).resolve().parents[2]
THESIS = ROOT / "missions" / "thesis_3quad.toml"
GCS = [sys.executable, "-m", "gcs"]

# PX4 SIH tuned: EKF2's IMU noise set to what SIH simulates (its defaults trust the IMU more than SIH's noisy
# one deserves, and the estimate wanders tens of cm while SIH's GPS is good to ~3 cm), stiffer horizontal
# position and velocity loops, and no take-off velocity ramp (its 3 s ramp lags the climbing reference by
# up to 1-2 m). The tests fly PX4's defaults; one variant flies these for the tuned figures.
PX4_TUNED = {
    "EKF2_ACC_NOISE": 1.0,
    "EKF2_GYR_NOISE": 0.1,
    "MPC_XY_P": 1.8,
    "MPC_XY_VEL_P_ACC": 3.0,
    "MPC_XY_VEL_I_ACC": 1.0,
    "MPC_TKO_RAMP_T": 0.1,
}
# The mission line that has the ground station raise ArduCopter's GUIDED shaping limits (WPNAV_*, PSC_JERK_*)
# to its plan's needs instead of planning within them (the default, "respect").
RAISE_LIMITS = {"setpoints.vehicle_limits": '"raise"'}
# The heading ArduCopter holds in GUIDED without a yaw target: the mission's yaw (ENU 0 = east).
ARDUPILOT_HEADING_DEG = 90.0

FLY_TIMEOUT_S = 420.0


@dataclass
class FlyResult:
    returncode: int
    stdout: str
    stderr: str
    log: Path

    @property
    def output(self) -> str:
        return self.stdout + self.stderr

    def tail(self, chars: int = 4000) -> str:
        return self.output[-chars:]


def field_thesis(tmp_path: Path, field: Sequence[float], replace: dict[str, str] | None = None) -> Path:
    """The thesis 3-vehicle mission with its origin at ``field`` (lat, lon, alt)."""
    return ap.field_mission(THESIS, tmp_path / "thesis_3quad.toml", field, replace)


def start_px4_fleet(
    binary: Path, tmp_path: Path, starts: Sequence[Sequence[float]], params: dict | None = None
) -> list[ap.SitlInstance]:
    instances = ap.free_px4_instances(len(starts))
    return [
        ap.start_px4(binary, n, tmp_path / f"px4-{n}", start, params, sysid=k + 1)
        for k, (n, start) in enumerate(zip(instances, starts))
    ]


def start_ardupilot_fleet(
    binary: Path,
    defaults: Path,
    tmp_path: Path,
    starts: Sequence[Sequence[float]],
    params: dict | None = None,
    sysids: Sequence[int] | None = None,
) -> list[ap.SitlInstance]:
    instances = ap.free_ardupilot_instances(len(starts))
    sysids = list(sysids) if sysids is not None else [k + 1 for k in range(len(starts))]
    return [
        ap.start_ardupilot(
            binary,
            defaults,
            n,
            tmp_path / f"arducopter-{n}",
            start,
            sysid=sysid,
            heading_deg=ARDUPILOT_HEADING_DEG,
            params=params,
        )
        for n, start, sysid in zip(instances, starts, sysids)
    ]


def start_vehicle_sim(tmp_path: Path, sysid: int, profile: str, start: Sequence[float]) -> ap.SitlInstance:
    """One ``vehicle-sim run`` at ``start`` (lat, lon, alt) on its own loopback UDP port."""
    from tests.vehicle_sim.mavlink.procs import free_udp_port

    return start_vehicle_sim_at_port(tmp_path, sysid, profile, start, free_udp_port())


def start_vehicle_sim_at_port(
    tmp_path: Path, sysid: int, profile: str, start: Sequence[float], port: int
) -> ap.SitlInstance:
    """:func:`start_vehicle_sim` sending to 127.0.0.1:``port`` (where the ground station listens)."""
    exe = Path(sys.executable).with_name("vehicle-sim")
    workdir = (tmp_path / f"vehicle-sim-{sysid}").resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    log_path = workdir / "vehicle-sim.log"
    home = ",".join(f"{x:.9f}" for x in start[:2]) + f",{start[2]:.3f},{ARDUPILOT_HEADING_DEG:g}"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [
                str(exe) if exe.exists() else "vehicle-sim",
                "run",
                "--sysid",
                str(sysid),
                "--profile",
                profile,
                "--mavlink",
                f"udpout:127.0.0.1:{port}",
                f"--home={home}",
            ],
            cwd=workdir,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    return ap.SitlInstance(f"vehicle-sim-{sysid}", proc, f"udpin:127.0.0.1:{port}", sysid, workdir, log_path)


@contextlib.contextmanager
def running(instances: list[ap.SitlInstance]) -> Iterator[list[ap.SitlInstance]]:
    with ap.fleet(instances):
        yield instances


def gcs_fly(mission: Path, urls: Sequence[str], log: Path, timeout_s: float = FLY_TIMEOUT_S) -> FlyResult:
    """``gcs fly MISSION --vehicle URL ... --log LOG``, killed (its whole group) after ``timeout_s``; every
    progress line is kept (the tolerance statement at the formation's start among them)."""
    cmd = GCS + ["fly", str(mission)] + [a for url in urls for a in ("--vehicle", url)] + ["--log", str(log)]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate(timeout=30)
        err += f"\n[test] gcs fly killed after {timeout_s:.0f} s"
    return FlyResult(proc.returncode, out, err, log)


def fly_until_formation_then_kill(
    mission: Path, urls: Sequence[str], log: Path, after_s: float = 8.0, timeout_s: float = 300.0
) -> tuple[bool, str]:
    """Run ``gcs fly`` until its formation phase has run ``after_s`` wall seconds, then SIGKILL its group.

    Returns (whether the formation phase was reached, what the ground station printed).
    """
    import threading

    cmd = GCS + ["fly", str(mission)] + [a for url in urls for a in ("--vehicle", url)] + ["--log", str(log)]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    lines: list[str] = []
    formation = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if "phase: formation" in line:
                formation.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reached = False
    try:
        if formation.wait(timeout_s) and proc.poll() is None:
            time.sleep(after_s)
            reached = proc.poll() is None
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        reader.join(timeout=10)
    return reached, "".join(lines)


def gcs_report(log: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        GCS + ["report", str(log), "--out", str(out), "--no-figures"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def formation_figures(text: str) -> dict[str, float]:
    """The radius and spacing errors ``gcs fly`` ends with (``formation converged: radius error ...``)."""
    figures = {}
    for key in ("radius error", "spacing error", "min separation"):
        m = re.search(rf"{key} ([0-9.]+) m", text)
        if m:
            figures[key] = float(m.group(1))
    return figures


def stated_tracking_tolerance(text: str) -> float | None:
    """The tracking tolerance the ground station states at the formation's start (``... every vehicle
    within X m of its reference``), m, or None if it stated none."""
    m = re.search(
        r"the formation is judged in the vehicles' own position estimates: .*?every vehicle within "
        r"([0-9.]+) m of its reference",
        text,
    )
    return float(m.group(1)) if m else None


def formation_summary(text: str, prefix: str) -> str | None:
    """The formation figures after ``prefix`` (``gcs fly``'s "mission completed, formation converged: ",
    ``gcs report``'s "formation converged: ") on a line of ``text``, or None."""
    for line in text.splitlines():
        if line.startswith(prefix):
            return line[len(prefix) :].strip()
    return None


def log_start_ns(log: Path) -> int:
    """Log time of the log's first message, ns (what ``gcs report`` counts its windows from)."""
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        return make_reader(f).get_summary().statistics.message_start_time


def position_rms_from_log(log: Path, sysid: int, window_s: Sequence[float]) -> np.ndarray:
    """(3,) RMS of LOCAL_POSITION_NED minus the latest POSITION_TARGET_LOCAL_NED (north, east, down), m,
    over ``window_s`` (s from the log's first message), computed here from the log's raw messages."""
    from gcs.recording.logread import iter_json

    t0 = log_start_ns(log)
    start, end = (t0 + int(w * 1e9) for w in window_s)
    targets = [
        (t, (d["x"], d["y"], d["z"])) for _, t, d in iter_json(log, [f"/mavlink/{sysid}/rx/POSITION_TARGET_LOCAL_NED"])
    ]
    target_t = np.array([t for t, _ in targets])
    target = np.array([p for _, p in targets], dtype=float)
    errors = []
    for _, t, d in iter_json(log, [f"/mavlink/{sysid}/rx/LOCAL_POSITION_NED"]):
        if not start <= t <= end:
            continue
        k = np.searchsorted(target_t, t) - 1
        if k >= 0 and np.isfinite(target[k]).all():
            errors.append(np.array((d["x"], d["y"], d["z"])) - target[k])
    return np.sqrt(np.mean(np.square(errors), axis=0))


def wait_alive(instances: Sequence[ap.SitlInstance], seconds: float) -> list[str]:
    """Sleep up to ``seconds``; the names of instances that died meanwhile (with their logs' tails)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        dead = [i for i in instances if not i.alive()]
        if dead:
            return [f"{i.name} exited {i.process.returncode}:\n{i.log_tail()}" for i in dead]
        time.sleep(0.5)
    return []
