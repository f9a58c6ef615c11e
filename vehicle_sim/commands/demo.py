"""``vehicle-sim demo``: the simulator's tracking demo, flown without MAVLink.

A quintic climb 0 -> 5 m in 5 s, then a 2 m circle at 0.5 m/s for 20 s,
on one airframe with the chosen controller and wind; prints and writes the
SPEC §6 RMS tracking errors.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from clikit.errors import UserError
from vehicle_sim.airframe import AIRFRAME_NAMES, DEFAULT_AIRFRAME, load_airframe


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="fly the tracking demo (climb + circle) in-process and report RMS errors",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--airframe",
        default=DEFAULT_AIRFRAME,
        help=f"airframe name ({', '.join(AIRFRAME_NAMES)}) or TOML path (default {DEFAULT_AIRFRAME})",
    )
    p.add_argument("--controller", choices=("ib", "pid"), default="ib", help="onboard controller (default ib)")
    p.add_argument(
        "--wind",
        choices=("none", "light", "moderate", "severe"),
        default="none",
        help="Dryden turbulence intensity (default none)",
    )
    p.add_argument(
        "--wind-mean",
        default="0,0",
        metavar="SPEED_MPS,FROM_DEG",
        help="mean wind speed, m/s, and the direction it blows from, deg (default 0,0: calm)",
    )
    p.add_argument("--seed", type=int, default=1, help="random seed of the wind (default 1)")
    p.add_argument("--out", type=Path, default=None, help="directory for report.json (default: print only)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vehicle_sim.sim import ControllerKind, VehicleBatch
    from vehicle_sim.tracking import fly
    from vehicle_sim.trajectories import ClimbThenCircle
    from vehicle_sim.wind import TurbulenceIntensity, WindConfig

    airframe = load_airframe(args.airframe)
    try:
        speed_s, from_s = args.wind_mean.split(",")
        wind = WindConfig(TurbulenceIntensity(args.wind), mean_speed_mps=float(speed_s), mean_from_deg=float(from_s))
    except ValueError as exc:
        raise UserError(f"--wind-mean {args.wind_mean!r}: expected SPEED_MPS,FROM_DEG ({exc})") from exc
    traj = ClimbThenCircle()
    vb = VehicleBatch(
        airframe,
        1,
        rng=np.random.default_rng(args.seed),
        controller=ControllerKind(args.controller),
        wind=wind,
        start_pos_enu_m=traj.start_enu_m[None, :],
    )
    vb.set_armed(0, True)
    print(f"flying {traj.duration_s:.0f} s: {airframe.name}, {args.controller}, wind {args.wind}", file=sys.stderr)
    wall0 = time.monotonic()
    errors = fly(vb, traj)
    wall = time.monotonic() - wall0
    rms_att = errors.rms_att_rad()[0]
    rms_pos = errors.rms_pos_m()[0]
    report = {
        "airframe": airframe.name,
        "controller": args.controller,
        "wind": args.wind,
        "seed": args.seed,
        "sim_time_s": vb.t_s,
        "wall_time_s": wall,
        "rms": {
            "phi": rms_att[0],
            "theta": rms_att[1],
            "psi": rms_att[2],
            "x": rms_pos[0],
            "y": rms_pos[1],
            "z": rms_pos[2],
        },
        "position_rms_m": float(np.sqrt(np.mean(np.sum(errors.pos_err_enu_m[:, 0] ** 2, axis=1)))),
        "attitude_rms_rad": float(np.sqrt(np.mean(np.sum(errors.att_err_rad[:, 0] ** 2, axis=1)))),
    }
    print(
        "RMS  e_phi {phi:.5f}  e_theta {theta:.5f}  e_psi {psi:.5f} rad   "
        "e_X {x:.5f}  e_Y {y:.5f}  e_Z {z:.5f} m".format(**report["rms"])
    )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.out / 'report.json'}", file=sys.stderr)
    return 0
