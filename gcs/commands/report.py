"""``gcs report FILE [--out DIR]``: tracking-error tables and figures from a flight log."""

from __future__ import annotations

from pathlib import Path

from gcs.commands._help import DefaultsHelpFormatter


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="RMS tracking errors and figures from a flight log (MCAP)",
        description=(
            "Read a flight log written by the ground station and write report.md (RMS tracking errors "
            "e_phi, e_theta, e_psi [rad] and e_X, e_Y, e_Z [m] per vehicle, reference minus actual, "
            "SPEC §6, in the layout of the thesis's Table 5.2), report.json (vehicles.<sysid>.rms and "
            "messages; merged into an existing report.json) and PNG figures (X-Y and 3-D trajectories, "
            "attitude and position tracking per vehicle). The reference is what each vehicle's controller "
            "tracked as the vehicle reported it: ATTITUDE_TARGET vs ATTITUDE and POSITION_TARGET_LOCAL_NED "
            "vs LOCAL_POSITION_NED, from the first position setpoint to the landing start. The formation "
            "section (converged or not, reference and tracking errors, minimum separation, time to converge, "
            "how each vehicle ended) is recomputed from the flight's records in the log and equals what "
            "gcs run / gcs fly concluded."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("file", type=Path, help="flight log (.mcap); run `gcs recover` first on an unfinished one")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: the log's directory)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run)


def run(args) -> int:
    from gcs.recording.report import RMS_KEYS, build_report

    out = args.out if args.out is not None else args.file.parent
    rep = build_report(args.file, out, figures=not args.no_figures)
    header = "vehicle " + " ".join(f"{'e_' + k:>9}" for k in RMS_KEYS)
    print(header)
    for sysid in sorted(rep.rms):
        print(f"{sysid:>7} " + " ".join(f"{rep.rms[sysid][k]:9.4f}" for k in RMS_KEYS))
    if rep.formation is not None:
        from gcs.commands._progress import formation_figures_text

        print(f"formation {rep.formation['convergence']}: {formation_figures_text(rep.formation)}")
        for sysid, ending in sorted(rep.endings.items(), key=lambda kv: int(kv[0])):
            print(f"vehicle {sysid}: {ending}")
    m = rep.messages
    print(
        f"messages: link rx {m['rx']} tx {m['tx']} ({m['source']}); logged {m['logged']} "
        f"(rx {m['logged_rx']}, tx {m['logged_tx']})"
    )
    print(f"wrote {rep.markdown_path}, {rep.json_path} and {len(rep.figures)} figures")
    return 0
