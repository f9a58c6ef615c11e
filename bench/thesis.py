"""Reproduce the thesis's Tables 5.2-5.7 and Figures 5.1-5.25 through the full MAVLink loop.

Flies, each with ``gcs run`` as a subprocess (real ``vehicle-sim`` processes, MAVLink over
loopback UDP), the thesis's eight scenarios -- 3 and 5 vehicles x IB and PID x calm and
wind -- plus a moderate-turbulence column. "Wind" is *light* Dryden turbulence (SPEC §4,
MIL-F-8785C, W20 = 15 kt) at the flight altitude with no mean wind: the thesis gives no
intensity. Writes

* ``DIR/thesis.json``: every scenario's ``report.json`` (keyed ``<n>quad_<controller>_<wind>``),
  the command lines, wall times and exit codes, and the thesis's values;
* ``DIR/thesis.md``: for each thesis table our value beside the thesis's, cell by cell, the
  moderate-turbulence tables, the IB targets with pass/fail, and links to the figures
  (each scenario's PNGs in ``DIR/<scenario>/``).

Columns: the default flies the realistic profile (the ``os4`` airframe, its 20 ms motor lag)
on the true state (the thesis missions' ``estimator = "perfect"``) into ``DIR``;
``--profile thesis`` flies the thesis-conditions profile (the ``os4_thesis`` airframe: ideal
motors, SPEC §2) into ``DIR/thesis_conditions/``, ``--estimator realistic`` flies with the
simulated estimator on (SPEC §7.1) into ``DIR/estimator_on/``. ``DIR/thesis.md`` shows every
column flown beside the thesis's values (``--render`` rewrites it from the JSON files).

It is a benchmark, not a test: nothing is asserted. Usage::

    python bench/thesis.py [--out DIR] [--speedup S] [--quick] [--seed N]
                           [--profile realistic|thesis] [--estimator perfect|realistic]

``--quick`` flies only the 3-vehicle scenarios, calm and light.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-m", "gcs"]
AXES = ("phi", "theta", "psi", "x", "y", "z")
AXIS_LABEL = {
    "phi": "e_phi (rad)",
    "theta": "e_theta (rad)",
    "psi": "e_psi (rad)",
    "x": "e_X (m)",
    "y": "e_Y (m)",
    "z": "e_Z (m)",
}

# Thesis chapter 5, cell by cell: THESIS[table][controller][vehicle] = (phi, theta, psi, X, Y, Z).
THESIS: dict[str, dict[str, dict[int, tuple[float, ...]]]] = {
    "5.2": {  # 3 quadrotors, no disturbance
        "ib": {
            1: (0.0007, 0.0025, 0.0005, 0.0117, 0.0032, 0.1311),
            2: (0.0026, 0.0029, 0.0003, 0.0128, 0.0118, 0.1310),
            3: (0.0025, 0.0032, 0.0009, 0.0128, 0.0115, 0.1310),
        },
        "pid": {
            1: (0.0031, 0.0099, 0.0003, 0.0173, 0.0067, 0.0004),
            2: (0.0097, 0.0100, 0.0004, 0.0167, 0.0168, 0.0034),
            3: (0.0104, 0.0114, 0.0002, 0.0166, 0.0187, 0.0040),
        },
    },
    "5.3": {  # 3 quadrotors, Dryden wind
        "ib": {
            1: (0.0009, 0.0026, 0.0013, 0.0117, 0.0033, 0.1311),
            2: (0.0027, 0.0030, 0.0010, 0.0128, 0.0118, 0.1310),
            3: (0.0026, 0.0032, 0.0012, 0.0127, 0.0115, 0.1310),
        },
        "pid": {
            1: (0.0166, 0.0161, 0.0016, 0.0156, 0.0065, 0.0020),
            2: (0.0131, 0.0225, 0.0016, 0.0144, 0.0161, 0.0039),
            3: (0.0217, 0.0199, 0.0017, 0.0179, 0.0183, 0.0049),
        },
    },
    "5.4": {
        "ib": {  # 5 quadrotors, IB, no disturbance
            1: (0.0009, 0.0012, 0.0001, 0.0015, 0.0019, 0.1311),
            2: (0.0013, 0.0012, 0.0001, 0.0019, 0.0021, 0.1310),
            3: (0.0010, 0.0003, 0.0001, 0.0007, 0.0014, 0.1311),
            4: (0.0008, 0.0013, 0.0001, 0.0019, 0.0019, 0.1310),
            5: (0.0050, 0.0004, 0.0001, 0.0007, 0.0028, 0.1311),
        }
    },
    "5.5": {
        "pid": {  # 5 quadrotors, PID, no disturbance
            1: (0.0009, 0.0025, 0.0005, 0.0117, 0.0031, 0.0022),
            2: (0.0026, 0.0029, 0.0001, 0.0131, 0.0115, 0.0011),
            3: (0.0024, 0.0002, 0.0005, 0.0007, 0.0115, 0.0014),
            4: (0.0006, 0.0027, 0.0005, 0.0123, 0.0027, 0.0013),
            5: (0.0055, 0.0004, 0.0008, 0.0012, 0.0029, 0.0028),
        }
    },
    "5.6": {
        "ib": {  # 5 quadrotors, IB, Dryden wind
            1: (0.0010, 0.0026, 0.0013, 0.0022, 0.0019, 0.1310),
            2: (0.0026, 0.0030, 0.0012, 0.0027, 0.0023, 0.1310),
            3: (0.0025, 0.0006, 0.0013, 0.0023, 0.0017, 0.1310),
            4: (0.0008, 0.0027, 0.0014, 0.0045, 0.0019, 0.1311),
            5: (0.0056, 0.0007, 0.0014, 0.0040, 0.0110, 0.1311),
        }
    },
    "5.7": {
        "pid": {  # 5 quadrotors, PID, Dryden wind
            1: (0.0069, 0.0074, 0.0008, 0.0117, 0.0030, 0.0022),
            2: (0.0067, 0.0072, 0.0007, 0.0132, 0.0113, 0.0020),
            3: (0.0063, 0.0062, 0.0007, 0.0010, 0.0116, 0.0022),
            4: (0.0066, 0.0072, 0.0007, 0.0123, 0.0029, 0.0022),
            5: (0.0099, 0.0084, 0.0008, 0.0018, 0.0292, 0.0031),
        }
    },
}
# Thesis table -> (vehicles, wind) of our scenario; the controllers are the table's keys.
TABLE_SCENARIO = {
    "5.2": (3, "none"),
    "5.3": (3, "light"),
    "5.4": (5, "none"),
    "5.5": (5, "none"),
    "5.6": (5, "light"),
    "5.7": (5, "light"),
}
TABLE_TITLE = {
    "5.2": "RMS errors for PID and IB, no external disturbance (3 quadrotors)",
    "5.3": "RMS errors for PID and IB, Dryden wind (3 quadrotors)",
    "5.4": "RMS errors for IB, no external disturbance (5 quadrotors)",
    "5.5": "RMS errors for PID, no external disturbance (5 quadrotors)",
    "5.6": "RMS errors for IB, Dryden wind (5 quadrotors)",
    "5.7": "RMS errors for PID, Dryden wind (5 quadrotors)",
}
# Thesis-reproduction targets (IB): (vehicles, wind) -> (attitude rad, e_X/e_Y m, e_Z m).
TARGETS = {
    (3, "none"): (0.0035, 0.013, 0.02),
    (5, "none"): (0.005, 0.003, 0.02),
    (3, "light"): (0.006, 0.013, 0.03),
    (5, "light"): (0.006, 0.013, 0.03),
}
# Figures: thesis figure numbers -> (vehicles, wind, what).
FIGURES = [
    ("5.1 / 5.3", 3, "none", "trajectories_xy.png", "trajectories on the X-Y plane (PID / IB)"),
    ("5.2 / 5.4", 3, "none", "trajectories_3d.png", "trajectories in 3-D (PID / IB)"),
    ("5.12 / 5.14", 5, "none", "trajectories_xy.png", "trajectories on the X-Y plane (PID / IB)"),
    ("5.13 / 5.15", 5, "none", "trajectories_3d.png", "trajectories in 3-D (PID / IB)"),
]


def scenario_name(n: int, controller: str, wind: str) -> str:
    return f"{n}quad_{controller}_{wind}"


def scenarios(quick: bool) -> list[tuple[int, str, str]]:
    counts = (3,) if quick else (3, 5)
    winds = ("none", "light") if quick else ("none", "light", "moderate")
    return [(n, c, w) for w in winds for n in counts for c in ("ib", "pid")]


#: Formation tolerances (radius and spacing, m) per wind, where they differ from the mission's
#: 0.02 m. In moderate turbulence the vehicles are pushed around by more than 2 cm, so the
#: formation never *stays* within 0.02 m for the whole hold; 0.05 m is the ground station's
#: end-to-end acceptance figure. The virtual structure itself converges as in calm air.
TOLERANCE_BY_WIND_M = {"moderate": 0.05}


#: Columns of the tables: key -> (label, airframe, estimator). The first is the default, written to
#: DIR itself; the others to DIR/<key>/.
COLUMNS: dict[str, tuple[str, str, str]] = {
    "realistic": ("ours", "os4", "perfect"),
    "thesis_conditions": ("ours, thesis conditions", "os4_thesis", "perfect"),
    "estimator_on": ("ours, estimator on", "os4", "realistic"),
}
PROFILE_AIRFRAME = {"realistic": "os4", "thesis": "os4_thesis"}


def column_for(profile: str, estimator: str) -> str:
    """The COLUMNS key of a profile and an estimator (one of them non-default at a time)."""
    airframe = PROFILE_AIRFRAME[profile]
    for key, (_, af, est) in COLUMNS.items():
        if (af, est) == (airframe, estimator):
            return key
    raise ValueError(f"no column for --profile {profile} --estimator {estimator} (change one of them at a time)")


def column_dir(out: Path, key: str) -> Path:
    return out if key == next(iter(COLUMNS)) else out / key


def mission_for(n: int, wind: str, out: Path, column: str = "realistic") -> Path:
    """The thesis mission, or a copy: wider tolerances for winds in TOLERANCE_BY_WIND_M, the
    column's airframe and estimator where they differ from the mission's."""
    base = ROOT / "missions" / f"thesis_{n}quad.toml"
    _, airframe, estimator = COLUMNS[column]
    tol = TOLERANCE_BY_WIND_M.get(wind)
    text = base.read_text("utf-8")
    new = text
    if tol is not None:
        if "\n[formation]\n" not in new:
            raise RuntimeError(f"{base}: no [formation] section to widen the tolerances in")
        widened = f"\n[formation]\nradius_tolerance_m = {tol}\nspacing_tolerance_m = {tol}\n"
        new = new.replace("\n[formation]\n", widened, 1)
    for key, value in (("airframe", airframe), ("estimator", estimator)):
        old = re.search(rf'^{key} = "([a-z0-9_]+)"', new, re.MULTILINE)
        if old is None:
            raise RuntimeError(f"{base}: no [simulation] {key} to set")
        new = new[: old.start()] + f'{key} = "{value}"' + new[old.end() :]
    if new == text:
        return base
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"thesis_{n}quad_{wind}.toml"
    path.write_text(new, "utf-8")
    return path


def fly(n: int, controller: str, wind: str, out: Path, speedup: float, seed: int, column: str = "realistic") -> dict:
    """One ``gcs run``; returns its record (report, exit code, wall time)."""
    name = scenario_name(n, controller, wind)
    cmd = [
        *GCS,
        "run",
        str(mission_for(n, wind, out, column)),
        "--out",
        str(out / name),
        "--controller",
        controller,
        "--wind",
        wind,
        "--seed",
        str(seed),
        "--speedup",
        f"{speedup:g}",
        "--base-port",
        "0",
        "-q",
    ]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - t0
    report_path = out / name / "report.json"
    report = json.loads(report_path.read_text("utf-8")) if report_path.is_file() else None
    # A vehicle leaving setpoint control means the ground station's setpoint stream stalled
    # (a CPU-starved machine): the scenario's tracking figures are then not representative.
    left = proc.stderr.count("left setpoint control")
    return {
        "command": cmd,
        "exit_code": proc.returncode,
        "wall_s": round(wall, 1),
        "report": report,
        "setpoint_control_losses": left,
        "stderr_tail": proc.stderr[-2000:] if proc.returncode else "",
    }


def _rms(results: dict, n: int, controller: str, wind: str, sysid: int) -> dict | None:
    rec = results.get(scenario_name(n, controller, wind))
    if not rec or not rec["report"]:
        return None
    v = rec["report"].get("vehicles", {}).get(str(sysid), {})
    return v.get("rms")


def _f(v) -> str:
    return "n/a" if v is None else f"{v:.4f}"


SHORT = {"realistic": "ours", "thesis_conditions": "ours (thesis cond.)", "estimator_on": "ours (est. on)"}


def table_md(flown: dict[str, dict], n: int, wind: str, columns: list[tuple[str, tuple | None]]) -> list[str]:
    """Rows: the six errors; columns: per vehicle and controller, each flown column of ours, then the thesis's."""
    keys = [k for k in COLUMNS if k in flown]
    head = ["Error"]
    for label, thesis in columns:
        head += [f"{label} {SHORT[k]}" for k in keys] + ([f"{label} thesis"] if thesis is not None else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k, axis in enumerate(AXES):
        cells = [AXIS_LABEL[axis]]
        for label, thesis in columns:
            sysid, controller = label.split(". ")
            for key in keys:
                r = _rms(flown[key], n, controller.lower(), wind, int(sysid))
                cells.append(_f(r.get(axis) if r else None))
            if thesis is not None:
                cells.append(_f(thesis[k]))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def worst(rec: dict | None) -> tuple[float, float, float] | None:
    """(worst attitude RMS, worst e_X/e_Y, worst e_Z) of one scenario's record, or None if not flown."""
    if not rec or not rec["report"]:
        return None
    vs = rec["report"]["vehicles"].values()
    return (
        max(max(v["rms"][a] for a in ("phi", "theta", "psi")) for v in vs),
        max(max(v["rms"]["x"], v["rms"]["y"]) for v in vs),
        max(v["rms"]["z"] for v in vs),
    )


def targets_md(flown: dict[str, dict]) -> list[str]:
    keys = [k for k in COLUMNS if k in flown]
    head = ["Scenario", "Target (att rad / e_X,e_Y m / e_Z m)"]
    for key in keys:
        head += [f"Worst {SHORT[key]} (att / e_XY / e_Z)", "Met"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (n, wind), (t_att, t_xy, t_z) in TARGETS.items():
        cells = [f"{n} IB {wind}", f"{t_att} / {t_xy} / {t_z}"]
        for key in keys:
            w = worst(flown[key].get(scenario_name(n, "ib", wind)))
            if w is None:
                cells += ["not flown", "-"]
                continue
            att, xy, z = w
            met = att <= t_att and xy <= t_xy and z <= t_z
            cells += [f"{att:.4f} / {xy:.4f} / {z:.4f}", "yes" if met else "NO"]
        lines.append("| " + " | ".join(cells) + " |")
    for n in (3, 5):
        for wind in ("light", "moderate"):
            cells = [f"{n}, {wind}: IB roll/pitch RMS below PID's for every vehicle", "-"]
            any_flown = False
            for key in keys:
                ib, pid = (flown[key].get(scenario_name(n, c, wind)) for c in ("ib", "pid"))
                if not (ib and pid and ib["report"] and pid["report"]):
                    cells += ["not flown", "-"]
                    continue
                any_flown = True
                ok = []
                for sid, v in ib["report"]["vehicles"].items():
                    p = pid["report"]["vehicles"].get(sid)
                    if p:
                        ok.append(all(v["rms"][a] < p["rms"][a] for a in ("phi", "theta")))
                cells += [f"{sum(ok)}/{len(ok)} vehicles", "yes" if ok and all(ok) else "NO"]
            if any_flown:
                lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "| Column | Scenario | exit | converged | radius err m | spacing err m | d_near m | min sep m | "
        "t converge s | wall s | left setpoint control |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key in keys:
        for name, rec in flown[key].items():
            f = (rec["report"] or {}).get("formation", {})
            lines.append(
                f"| {COLUMNS[key][0]} | {name} | {rec['exit_code']} | {f.get('converged')} | "
                f"{_g(f.get('radius_error_m'))} | {_g(f.get('spacing_error_m'))} | {_g(f.get('d_near_m'))} | "
                f"{_g(f.get('min_separation_m'))} | {_g(f.get('time_to_converge_s'), 2)} | {rec['wall_s']} | "
                f"{rec.get('setpoint_control_losses', '?')} |"
            )
    return lines


def _g(v, digits: int = 4) -> str:
    return "n/a" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


DIAGNOSIS = """\
## What the attitude figures measure, and what is left in them

The attitude RMS is taken against ATTITUDE_TARGET, the position controller's raw desired
attitude (SPEC §6), over the formation window; it is a transient of the first seconds of the
formation, when that setpoint moves fastest (the coordinator's jerk limit lets it tilt at up to
about 1 rad/s). The IB attitude loop tracks it with the flat references of SPEC §3.4: roll and
pitch and their first and second derivatives in closed form from the reference's acceleration,
jerk and snap at every attitude step, the command filter (33 ms) only on the position loop's
feedback part, and the rotor commands anticipating the first-order motor lag (docs/gains.md).
A filter on the whole setpoint and an unanticipated motor would leave the lag of both times the
tilt rate. What is left is the feedback part's filter lag, the position loop's 100 Hz hold
between its steps and, under wind, the gusts themselves. With ideal motors (the thesis-conditions
column) the calm IB figures are the realistic ones to within 0.1 mrad in the committed run: the
anticipation recovers the motor lag there; in moderate turbulence the ideal motors' faster torque
lowers them by about a third; in light turbulence with 3 vehicles one vehicle's pitch (Q3) is
higher than with the realistic motors, the others equal. The baseline
PID acts on the raw setpoint with the derivative on the measured rates and no feed-forward
(`PID_FLAT_FF` 0, the thesis's comparison), so it trails the setpoint by its own closed-loop
lag; the jerk/snap stage that gives the reference its smooth jerk and snap also shapes its
acceleration (docs/gains.md, "The reference's jerk and snap"), and the PID follows that shaped
setpoint late. `PID_FLAT_FF` 1 gives it the same references as IB. The estimator column flies
on the simulated EKF's estimate (SPEC §7.1): its errors are measured against the vehicles'
reported, estimated state, as a real autopilot's are. The one IB position cell above its target
is the 5-vehicle calm e_X/e_Y (target 0.003 m, the thesis's Table 5.4). The light-turbulence
cells are transients of a few gusts: a second run of the default column with the same code
(bench/results/thesis_repeat/, figures not kept) gives the calm and 3-vehicle cells to within
0.1 mrad of these and the 5-vehicle light-wind cell at 0.0062 rad, just above its 0.006 target,
where this run has 0.0059: that cell sits at its target within the runs' spread.
"""


def markdown(flown: dict[str, dict], speedup: float, seed: int) -> str:
    """DIR/thesis.md from the flown columns (COLUMNS key -> scenario name -> record)."""
    results = flown[next(iter(COLUMNS))]
    lines = [
        "# Thesis chapter 5 through the full MAVLink loop",
        "",
        "Each scenario: `gcs run missions/thesis_<n>quad.toml --controller C --wind W` (real `vehicle-sim`",
        f"processes, MAVLink over loopback UDP, speed-up {speedup:g}, seed {seed}). RMS of reference minus",
        "actual over the formation window (SPEC §6, `gcs/recording/report.py`), computed from the",
        "vehicles' ATTITUDE vs ATTITUDE_TARGET and LOCAL_POSITION_NED vs POSITION_TARGET_LOCAL_NED in",
        'the MCAP log. "Wind" in the thesis\'s tables is flown as **light** Dryden turbulence',
        "(MIL-F-8785C, W20 = 15 kt) at the flight altitude with no mean wind: the thesis gives no",
        "intensity. Our e_Z includes the take-off, as the thesis's does; the thesis's IB 0.131 m is",
        "its take-off transient.",
        "",
        "Columns: **ours** is the realistic profile (the `os4` airframe with its 20 ms motor lag) on the",
        'true state (the thesis missions\' `estimator = "perfect"`); **ours (thesis cond.)** the',
        "thesis-conditions profile (`os4_thesis`: the same airframe with ideal motors, the thesis's",
        "model, SPEC §2; `bench/thesis.py --profile thesis`); **ours (est. on)** the realistic profile",
        "flying on the simulated estimator (SPEC §7.1; `bench/thesis.py --estimator realistic`), whose",
        "errors are measured, as the thesis's, against the vehicles' reported (estimated) state.",
        "Columns not flown are left out: "
        + ", ".join(f"{COLUMNS[k][0]}: {'yes' if k in flown else 'not flown'}" for k in COLUMNS)
        + ". The figures are the default column's",
        "(the other columns' figures are not committed: `.gitignore`).",
        "",
    ]
    for table, (n, wind) in TABLE_SCENARIO.items():
        columns = []
        for sysid in range(1, n + 1):
            for controller in ("ib", "pid"):
                if controller in THESIS[table]:
                    columns.append((f"{sysid}. {controller.upper()}", THESIS[table][controller][sysid]))
        lines += [f"## Table {table}: {TABLE_TITLE[table]}", ""] + table_md(flown, n, wind, columns) + [""]
    for n in (3, 5):
        columns = [(f"{s}. {c.upper()}", None) for s in range(1, n + 1) for c in ("ib", "pid")]
        if any(scenario_name(n, c, "moderate") in results for c in ("ib", "pid")):
            lines += [f"## Beyond the thesis: moderate turbulence (W20 = 30 kt), {n} quadrotors", ""]
            lines += table_md(flown, n, "moderate", columns) + [""]
    lines += ["## Targets and convergence", ""] + targets_md(flown) + [""]
    lines += [DIAGNOSIS]
    lines += [
        "## Figures",
        "",
        "Thesis Fig. 5.8 (disturbance forces and moments) has no counterpart: the wind is not logged as forces.",
        "",
    ]
    for fig, n, wind, png, what in FIGURES:
        links = [
            f"[{c.upper()}]({scenario_name(n, c, wind)}/{png})"
            for c in ("pid", "ib")
            if scenario_name(n, c, wind) in results
        ]
        lines.append(f"- Fig. {fig}: {n} quadrotors, {what}: " + ", ".join(links))
    firsts = {(3, "none"): 5, (3, "light"): 9, (5, "none"): 16, (5, "light"): 21}
    for (n, wind), first in firsts.items():
        for sysid in range(1, n + 1):
            links = []
            for c in ("pid", "ib"):
                name = scenario_name(n, c, wind)
                rec = results.get(name)
                figs = (rec or {}).get("report") or {}
                for png in figs.get("figures", []):
                    if png.startswith(f"vehicle{sysid}_"):
                        links.append(f"[{c.upper()} {png[len(f'vehicle{sysid}_') : -4]}]({name}/{png})")
            lines.append(
                f"- Fig. 5.{first + sysid - 1}: Q{sysid}, {n} quadrotors, "
                f"{'no disturbance' if wind == 'none' else 'wind'}: " + ", ".join(links)
            )
    return "\n".join(lines) + "\n"


def load_flown(out: Path) -> tuple[dict[str, dict], dict | None]:
    """Every column's scenarios found under ``out`` (COLUMNS key -> results) and the default column's document."""
    flown: dict[str, dict] = {}
    first = None
    for key in COLUMNS:
        path = column_dir(out, key) / "thesis.json"
        if path.is_file():
            doc = json.loads(path.read_text("utf-8"))
            flown[key] = doc["scenarios"]
            if key == next(iter(COLUMNS)):
                first = doc
    flown.setdefault(next(iter(COLUMNS)), {})
    return flown, first


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "thesis")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="only the 3-vehicle scenarios, calm and light")
    ap.add_argument("--render", action="store_true", help="only rewrite DIR/thesis.md from the columns' thesis.json")
    ap.add_argument(
        "--only",
        nargs="+",
        metavar="SCENARIO",
        help="fly only these scenarios (e.g. 5quad_ib_none) and merge them into the column's thesis.json",
    )
    ap.add_argument(
        "--profile",
        choices=sorted(PROFILE_AIRFRAME),
        default="realistic",
        help="realistic (default: os4, 20 ms motor lag) or thesis (os4_thesis: ideal motors), "
        "written to DIR/thesis_conditions/",
    )
    ap.add_argument(
        "--estimator",
        choices=("perfect", "realistic"),
        default="perfect",
        help="what the vehicles fly on: perfect (default, the thesis missions' true state) or "
        "realistic (the simulated estimator on), written to DIR/estimator_on/",
    )
    args = ap.parse_args(argv)
    try:
        column = column_for(args.profile, args.estimator)
    except ValueError as exc:
        ap.error(str(exc))
    args.out.mkdir(parents=True, exist_ok=True)
    out = column_dir(args.out, column)
    out.mkdir(parents=True, exist_ok=True)
    flown, first = load_flown(args.out)
    if args.render:
        if first is None:
            ap.error(f"--render: no {args.out / 'thesis.json'}")
        (args.out / "thesis.md").write_text(markdown(flown, first["speedup"], first["seed"]), "utf-8")
        print(f"wrote {args.out / 'thesis.md'}")
        return 0
    todo = scenarios(args.quick)
    results: dict = {}
    if args.only:
        known = {scenario_name(*sc): sc for sc in scenarios(False)}
        bad = [o for o in args.only if o not in known]
        if bad:
            ap.error(f"--only: unknown scenario(s) {', '.join(bad)}; known: {', '.join(known)}")
        todo = [known[o] for o in args.only]
        results = dict(flown.get(column, {}))
    flown[column] = results
    t_start = time.monotonic()
    for k, (n, controller, wind) in enumerate(todo, 1):
        name = scenario_name(n, controller, wind)
        print(f"[{k}/{len(todo)}] {name} ...", end=" ", flush=True)
        rec = fly(n, controller, wind, out, args.speedup, args.seed, column)
        results[name] = rec
        rep = rec["report"] or {}
        vs = rep.get("vehicles", {}).values()
        att = max((max(v["rms"][a] for a in ("phi", "theta", "psi")) for v in vs if v.get("rms")), default=None)
        conv = rep.get("formation", {}).get("converged")
        print(
            f"exit {rec['exit_code']}, converged {conv}, worst attitude RMS {_f(att)} rad, "
            f"{rec['wall_s']:.0f} s (total {time.monotonic() - t_start:.0f} s)",
            flush=True,
        )
        rec["speedup"] = args.speedup
        doc = {
            "speedup": args.speedup,
            "seed": args.seed,
            "column": column,
            "airframe": COLUMNS[column][1],
            "estimator": COLUMNS[column][2],
            "wind_note": "thesis 'wind' = light Dryden (W20 15 kt), no mean wind; thesis gives no intensity",
            "thesis": {
                t: {c: {str(s): dict(zip(AXES, v)) for s, v in cols.items()} for c, cols in d.items()}
                for t, d in THESIS.items()
            },
            "scenarios": results,
        }
        (out / "thesis.json").write_text(json.dumps(doc, indent=2) + "\n", "utf-8")
        first_doc = doc if out == args.out else (first or doc)
        (args.out / "thesis.md").write_text(markdown(flown, first_doc["speedup"], first_doc["seed"]), "utf-8")
    print(f"wrote {out / 'thesis.json'} and {args.out / 'thesis.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
