"""PNG figures of a flight, like the thesis's Figures 5.1-5.25 (matplotlib, Agg backend).

Trajectories on the X-Y plane and in 3-D (world ENU: the ground station's
``/vehicle<sysid>/pose`` and ``/reference`` channels when logged, else each
vehicle's local ENU from LOCAL_POSITION_NED / POSITION_TARGET_LOCAL_NED),
and per vehicle the attitude and position tracking, reference against
actual, over the report window.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _paths(vl):
    if vl.world_pose.rows:
        act = np.asarray(vl.world_pose.rows, dtype=float).reshape(-1, 3)
        ref = np.asarray(vl.world_reference.rows, dtype=float).reshape(-1, 3)
        return act, ref, "world ENU"
    act = np.asarray(vl.position.rows, dtype=float).reshape(-1, 3)
    ref = np.asarray(vl.position_target.rows, dtype=float).reshape(-1, 3)
    return act, ref, "local ENU"


def write_figures(out_dir: Path, vehicles: dict, tracks: dict, t0_ns: int) -> list[Path]:
    """Write the figures into ``out_dir``; returns their paths."""
    out: list[Path] = []
    if not vehicles:
        return out
    frame = "world ENU"
    fig_xy, ax_xy = plt.subplots(figsize=(7, 6))
    fig_3d = plt.figure(figsize=(8, 6))
    ax_3d = fig_3d.add_subplot(projection="3d")
    for sysid in sorted(vehicles):
        act, ref, frame = _paths(vehicles[sysid])
        if len(act):
            (line,) = ax_xy.plot(act[:, 0], act[:, 1], label=f"vehicle {sysid}")
            ax_xy.plot(act[0, 0], act[0, 1], "o", color=line.get_color())
            ax_3d.plot(act[:, 0], act[:, 1], act[:, 2], color=line.get_color(), label=f"vehicle {sysid}")
            if len(ref):
                ax_xy.plot(ref[:, 0], ref[:, 1], "--", color=line.get_color(), linewidth=0.8)
    ax_xy.set(xlabel="X (east), m", ylabel="Y (north), m", title=f"Trajectories on the X-Y plane ({frame})")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.grid(True)
    ax_xy.legend(fontsize="small")
    ax_3d.set(xlabel="X, m", ylabel="Y, m", zlabel="Z, m", title=f"Trajectories ({frame})")
    ax_3d.legend(fontsize="small")
    for fig, name in ((fig_xy, "trajectories_xy.png"), (fig_3d, "trajectories_3d.png")):
        p = out_dir / name
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        out.append(p)
    for sysid in sorted(tracks):
        tr = tracks[sysid]
        for kind, t, ref, act, labels, unit in (
            ("attitude", tr.att_t_s, tr.att_ref_rad, tr.att_act_rad, ("phi", "theta", "psi"), "rad"),
            ("position", tr.pos_t_s, tr.pos_ref_m, tr.pos_act_m, ("X", "Y", "Z"), "m"),
        ):
            fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
            for j, ax in enumerate(axes):
                if len(t):
                    ax.plot(t, ref[:, j], "--", label="reference")
                    ax.plot(t, act[:, j], label="actual")
                ax.set_ylabel(f"{labels[j]}, {unit}")
                ax.grid(True)
            axes[0].legend(fontsize="small")
            axes[0].set_title(f"Vehicle {sysid}: {kind} tracking")
            axes[-1].set_xlabel("time since log start, s")
            p = out_dir / f"vehicle{sysid}_{kind}.png"
            fig.savefig(p, dpi=100, bbox_inches="tight")
            plt.close(fig)
            out.append(p)
    return out
