"""Start and stop real autopilot SITL instances (PX4 with SIH, ArduCopter) for interoperability tests.

The binaries are found through ``PX4_SITL`` / ``ARDUPILOT_SITL`` (paths to the ``px4`` and ``arducopter``
executables) or at their documented default paths; :func:`px4_binary` and :func:`ardupilot_binary` give
``None`` with the reason when they are absent, or when the variable is set empty (a machine that has the
binaries can switch the tests off), for ``pytest.skip``. Every instance runs in its own process
group and working directory, and :meth:`SitlInstance.stop` kills the whole group (SIGTERM, then SIGKILL).
Nothing here waits without a bound in time.

Neither autopilot is part of the project: they are test peers, like MAVSDK or MAVProxy.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

PX4_DEFAULT = Path("/opt/px4-sitl/src/build/px4_sitl_default/bin/px4")
ARDUPILOT_DEFAULT = Path("/opt/arducopter-sitl/src/build/sitl/bin/arducopter")

# Each autopilot's default field, where its SITL starts unless told otherwise: (lat, lon, alt AMSL m).
PX4_FIELD = (47.397742, 8.545594, 488.0)
ARDUPILOT_FIELD = (-35.363261, 149.165230, 584.0)

# PX4 instance N: offboard link from local 14580+N to 127.0.0.1:14540+N, GCS link from local 18570+N.
PX4_OFFBOARD_REMOTE_BASE = 14540
PX4_LOCAL_PORT_BASES = (14580, 18570, 14280, 13030, 19450)
# ArduCopter instance N: SERIAL0 on tcp:127.0.0.1:5760+10N (and 5762+10N, 5763+10N, the SITL's 9002+10N).
ARDUPILOT_TCP_BASE = 5760


def _binary(env_name: str, default: Path) -> tuple[Path | None, str]:
    value = os.environ.get(env_name)
    if value == "":
        return None, f"{env_name} is set empty: these tests are switched off"
    path = Path(value) if value else default
    if path.is_file() and os.access(path, os.X_OK):
        return path, ""
    where = f"{env_name}={value}" if value else f"{env_name} unset and {default}"
    return None, f"no executable at {where}: set {env_name} to the path of the binary"


def px4_binary() -> tuple[Path | None, str]:
    """(path of the px4 SITL binary, "") or (None, why not)."""
    return _binary("PX4_SITL", PX4_DEFAULT)


def ardupilot_binary() -> tuple[Path | None, str]:
    """(path of the arducopter SITL binary and its defaults file, "") or (None, why not)."""
    return _binary("ARDUPILOT_SITL", ARDUPILOT_DEFAULT)


def ardupilot_defaults(binary: Path) -> tuple[Path | None, str]:
    """ArduCopter's SITL defaults file: ``ARDUPILOT_SITL_DEFAULTS``, or copter.parm in the source tree
    the binary was built in (``<src>/build/sitl/bin/arducopter`` -> ``<src>/Tools/autotest/default_params``)."""
    value = os.environ.get("ARDUPILOT_SITL_DEFAULTS")
    if value:
        path = Path(value)
    else:
        path = binary.resolve().parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"
    if path.is_file():
        return path, ""
    return None, f"no ArduCopter defaults file at {path}: set ARDUPILOT_SITL_DEFAULTS to copter.parm"


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_px4_instances(count: int, first: int = 0, last: int = 9) -> list[int]:
    """``count`` consecutive PX4 instance numbers in [first, last] whose UDP ports are all free.

    PX4 instances above 9 share one offboard port, so only 0-9 are usable side by side.
    """
    for base in range(first, last - count + 2):
        ports = [b + n for n in range(base, base + count) for b in (PX4_OFFBOARD_REMOTE_BASE, *PX4_LOCAL_PORT_BASES)]
        if all(_udp_free(p) for p in ports):
            return list(range(base, base + count))
    raise RuntimeError(f"no {count} consecutive PX4 instances with free ports in {first}..{last}")


def free_ardupilot_instances(count: int, first: int = 0, last: int = 30) -> list[int]:
    """``count`` consecutive ArduCopter instance numbers whose TCP ports are free."""
    for base in range(first, last - count + 2):
        ports = [ARDUPILOT_TCP_BASE + 10 * n + k for n in range(base, base + count) for k in (0, 2, 3)]
        if all(_tcp_free(p) for p in ports):
            return list(range(base, base + count))
    raise RuntimeError(f"no {count} consecutive ArduCopter instances with free ports in {first}..{last}")


@dataclass
class SitlInstance:
    """One running autopilot process (its own process group)."""

    name: str
    process: subprocess.Popen
    url: str
    """pymavlink URL a ground station uses for it."""
    sysid: int
    workdir: Path
    log_path: Path
    extra: dict = field(default_factory=dict)

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout_s: float = 10.0) -> None:
        """Kill the instance's process group: SIGTERM, then SIGKILL after ``timeout_s``."""
        if self.process.poll() is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.process.pid, signal.SIGKILL)  # children it may have left
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signal.SIGTERM)
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pass
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=timeout_s)

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def start_px4(
    binary: Path,
    instance: int,
    workdir: Path,
    home: Sequence[float],
    params: dict[str, float] | None = None,
    model: str = "sihsim_quadx",
    sysid: int | None = None,
) -> SitlInstance:
    """PX4 SITL instance ``instance`` with SIH physics at ``home`` (lat, lon, alt m; SIH takes the altitude
    as both AMSL and ellipsoid height), its parameters and logs kept in ``workdir``.

    ``params`` go in as PX4's startup overrides (``PX4_PARAM_<NAME>`` environment variables, read by its
    rcS after the airframe), so they are in force before the first MAVLink message. The ground station's
    link is ``udpin:0.0.0.0:14540+N``. Its system id is ``sysid`` (PX4's own choice is N+1: a mission's
    sysids need not match the free instance numbers).
    """
    sysid = instance + 1 if sysid is None else sysid
    params = dict(params or {}, MAV_SYS_ID=sysid)
    workdir = workdir.resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    build = binary.resolve().parents[1]
    env = dict(
        os.environ,
        PX4_SIM_MODEL=model,
        PX4_HOME_LAT=repr(float(home[0])),
        PX4_HOME_LON=repr(float(home[1])),
        PX4_HOME_ALT=repr(float(home[2])),
    )
    env.update({f"PX4_PARAM_{k}": str(v) for k, v in (params or {}).items()})
    log_path = workdir / "px4.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [str(binary), "-i", str(instance), "-d", "-w", str(workdir), str(build / "etc")],
            cwd=workdir,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    return SitlInstance(
        f"px4-{instance}",
        proc,
        f"udpin:0.0.0.0:{PX4_OFFBOARD_REMOTE_BASE + instance}",
        sysid,
        workdir,
        log_path,
        {"instance": instance, "params": params},
    )


def start_ardupilot(
    binary: Path,
    defaults: Path,
    instance: int,
    workdir: Path,
    home: Sequence[float],
    sysid: int | None = None,
    heading_deg: float = 0.0,
    params: dict[str, float] | None = None,
    speedup: float = 1.0,
) -> SitlInstance:
    """ArduCopter SITL instance ``instance`` (its ``--home`` altitude is AMSL) in ``workdir``, wiped.

    ``params`` are appended as a second defaults file, in force from boot. The ground station's link is
    ``tcp:127.0.0.1:5760+10N``.
    """
    workdir = workdir.resolve()  # the process runs in it: every path it is given must be absolute
    workdir.mkdir(parents=True, exist_ok=True)
    sysid = instance + 1 if sysid is None else sysid
    defaults_arg = str(defaults)
    if params:
        extra = workdir / "extra.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
        defaults_arg += f",{extra}"
    home_arg = ",".join(repr(float(x)) for x in (*home[:3], heading_deg))
    log_path = workdir / "arducopter.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [
                str(binary),
                "--model",
                "+",
                "--speedup",
                repr(float(speedup)),
                "--defaults",
                defaults_arg,
                "-I",
                str(instance),
                "--sysid",
                str(sysid),
                f"--home={home_arg}",
                "--wipe",
            ],
            cwd=workdir,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    return SitlInstance(
        f"arducopter-{instance}",
        proc,
        f"tcp:127.0.0.1:{ARDUPILOT_TCP_BASE + 10 * instance}",
        sysid,
        workdir,
        log_path,
        {"instance": instance, "params": dict(params or {})},
    )


@contextlib.contextmanager
def fleet(instances: list[SitlInstance]) -> Iterator[list[SitlInstance]]:
    """Yield ``instances``; stop every one of them on the way out, whatever happened."""
    try:
        yield instances
    finally:
        for inst in instances:
            inst.stop()


def geodetic_starts(mission_path: Path) -> list[tuple[float, float, float]]:
    """Each mission vehicle's start (lat, lon, alt) from the mission file, in mission order."""
    from gcs.mission import load_mission

    return [tuple(float(x) for x in row) for row in load_mission(mission_path).start_geodetic()]


def field_mission(source: Path, dest: Path, origin: Sequence[float], replace: dict[str, str] | None = None) -> Path:
    """Copy mission ``source`` to ``dest`` with its ``[origin]`` at ``origin`` (lat, lon, alt).

    The origin's altitude is used as given for the world origin: with each instance's home altitude taken
    from :func:`geodetic_starts` in the same datum, a constant geoid offset cancels. ``replace`` adds or
    replaces ``key = value`` lines in named sections (``{"formation.radius_tolerance_m": "0.1"}``).
    """
    import re

    text = source.read_text()
    for key, value in (("lat_deg", origin[0]), ("lon_deg", origin[1]), ("alt_m", origin[2])):
        text, n = re.subn(rf"(?m)^{key} = [-0-9.e]+", f"{key} = {float(value)!r}", text, count=1)
        if n != 1:
            text = text.replace("\n[origin]\n", f"\n[origin]\n{key} = {float(value)!r}\n", 1)
    for dotted, value in (replace or {}).items():
        section, key = dotted.rsplit(".", 1)
        header = f"\n[{section}]\n"
        pattern = rf"(?ms)(^\[{re.escape(section)}\][^\[]*?^){re.escape(key)} = [^\n#]*"
        text, n = re.subn(pattern, rf"\g<1>{key} = {value}", text, count=1)
        if n == 0:
            if header not in text:
                text += f"\n[{section}]\n"
            text = text.replace(header, f"{header}{key} = {value}\n", 1)
    dest.write_text(text)
    return dest
