"""Fly one mission for many seeds at once, in one process, without MAVLink (pure core).

The phases mirror :class:`gcs.flight.FlightRunner` (``gcs run``) for PX4
vehicles, in mission time measured from arming:

* **arm**: every vehicle is armed at ``t = 0`` and holds its start position
  (PX4 needs the setpoint stream first; the ground station then waits 1.5
  heartbeat periods for fresh heartbeats, ``_rearm_idle_disarmed``);
* **formation** from ``t0 = 1.5 * SessionParams.heartbeat_period_s``: the
  coordinator starts at rest at the measured positions; every
  ``1 / setpoints.rate_hz`` the setpoint loop steps it in fixed steps of the
  setpoint period (horizontal motion after the climb unless
  ``altitude.overlap``) and sends position, velocity, acceleration and yaw,
  the altitude on the quintic climb from the measured start heights (SPEC §5);
* every ``min(0.1, 5 / rate)`` s the runner's poll: the separation guard
  (:class:`gcs.formation.safety.SeparationGuard`; HOLD pins every vehicle and freezes
  the coordinator, LAND abandons the formation), the measured formation
  metrics and the convergence rule of :mod:`gcs.formation.convergence` (the references
  sent at the last tick within the radius, spacing and altitude tolerances and
  settled, every vehicle within the tracking tolerance of its reference, held
  ``formation.hold_time_s``; timeout ``formation.timeout_s``);
* **land**: the vehicle's LAND mode as vehicle-sim's PX4 personality flies it,
  vehicle-sim's own :func:`vehicle_sim.behaviours.land_setpoint` for all the
  landing vehicles at once (horizontal hold where the mode started, descent at
  ``MPC_LAND_SPEED``, ``MPC_Z_VEL_MAX_DN`` above 10 m; landed: the descent
  asked for where it is, no climb); the ground
  station disarms each vehicle when its landed state (2 Hz) reads ON_GROUND;
  a seed ends when all its vehicles are disarmed.

What the vehicles receive: as in vehicle-sim, every position step
(``Rates.position_hz``) the autopilot's command — the last setpoint received
(position, velocity, acceleration, yaw) or its LAND mode's — goes through
vehicle-sim's reference smoother (:class:`formation_mc.smoother.BatchSmoother`,
the node's ``_smooth`` batched, with the PX4 personality's speed limits) into
the batch's reference; the controllers and physics are
:class:`vehicle_sim.sim.VehicleBatch`, at their own rates. The setpoint of a
tick is applied at the position step at or after it, without MAVLink's
latency and jitter.

Telemetry for the tracking report is sampled as the ground station asks
vehicle-sim for it (:data:`gcs.flight.TELEMETRY_RATES_HZ`): targets and
actuals at 25 Hz on the same tick, the landed state at 2 Hz (samples while it
reads ON_GROUND are excluded), from arming to the landing start (SPEC §6).

Not modelled: MAVLink, link losses and rejoins, the estimator warm-up and
pre-flight checks (the mission clock starts at arming), ArduPilot's take-off
(missions with ArduPilot vehicles are refused).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from formation_mc.noise import PerVehicleNormals, vehicle_generator
from formation_mc.smoother import BatchSmoother
from clikit.errors import UserError
from gcs.flight import TELEMETRY_RATES_HZ, Ending, FlightResult, FlightTimeouts, VehicleOutcome
from gcs.formation.convergence import (
    CheckFigures,
    Tolerances,
    Verdict,
    check_record,
    config_record,
    converged_now,
    hold_step,
)
from gcs.formation.law import GroupedState, grouped_rollout, grouped_step
from gcs.formation.metrics import FormationMetrics, grouped_metrics, grouped_min_distance
from gcs.formation.params import d_near_m
from gcs.formation.profile import quintic_profile
from gcs.formation.safety import (
    PLAN_STEPS,
    RECOVERY_S,
    GuardAction,
    GuardConfig,
    SeparationGuard,
    grouped_path_separation,
    grouped_predicted_separation,
)
from gcs.mission import Autopilot, Mission
from gcs.recording.recorder import json_safe
from gcs.recording.report import VehicleTracking
from gcs.session import SessionParams
from geoframes.frames import enu_to_ned, ned_to_enu
from vehicle_sim.behaviours import LimitArrays, land_setpoint

# Mirrors of gcs.flight.stream's private constants (values, not imports of private names).
_MAX_CATCH_UP_STEPS = 25
_EPS_S = 1e-9


class SeedStage:
    """Per-seed stage (ints in a numpy array)."""

    FORMATION = 0
    """Arming, climbing, forming, holding: streaming setpoints."""
    LAND = 1
    DONE = 2


@dataclass
class SeedFlight:
    """What one seed's flight produced (the inputs of its report.json)."""

    seed: int
    result: FlightResult
    tracks: dict[int, VehicleTracking]
    """Per sysid: aligned reference/actual series within the window (times s from arming)."""
    sim_time_s: float
    """Mission seconds from arming to the last disarm (or the end of the run)."""
    land_start_s: float | None
    """Mission time the landing started (end of the tracking window), s."""


@dataclass(frozen=True)
class BatchProgress:
    """Reported about once per simulated second of a batch."""

    mission_time_s: float
    seeds_done: int
    """Seeds whose flight ended (landed and disarmed, or given up)."""
    seeds_total: int
    seeds_converged: int = 0
    """Seeds whose formation converged and held (so far)."""


@dataclass
class _Telemetry:
    """Samples of one batch, lists of arrays over the vehicle axis (appended at 25 Hz)."""

    t_s: list = field(default_factory=list)
    pos_ref: list = field(default_factory=list)
    pos_act: list = field(default_factory=list)
    att_ref: list = field(default_factory=list)
    att_act: list = field(default_factory=list)
    on_ground: list = field(default_factory=list)


def _rate_of(name: str) -> float:
    return dict(TELEMETRY_RATES_HZ)[name]


def check_supported(mission: Mission) -> None:
    """Raise UserError if the mission needs something this simulator does not model."""
    for i, v in enumerate(mission.vehicles):
        ap = mission.simulated_autopilot(i)
        if ap is not Autopilot.PX4:
            raise UserError(f"{mission.source}: vehicle {v.sysid} is simulated as {ap.value}; gcs simulate "
                            "models PX4 vehicles only (ArduPilot's take-off is not modelled)")


def build_batch(mission: Mission, seeds: Sequence[int], *, fused: bool = True):
    """One :class:`vehicle_sim.sim.VehicleBatch` with the mission's vehicles for every seed.

    Row ``k * m + i`` is mission vehicle ``i`` of ``seeds[k]``; its wind
    noise comes from :func:`formation_mc.noise.vehicle_generator` ``(seed, i)``.
    ``fused=False`` gives the batch's step-by-step path (benches, tests).
    """
    from vehicle_sim.airframe import load_airframe
    from vehicle_sim.sim import ControllerKind, VehicleBatch
    from vehicle_sim.wind import TurbulenceIntensity, WindConfig

    m = mission.n_vehicles
    sim = mission.simulation
    cache: dict[str, object] = {}
    airframes = []
    for i in range(m):
        name = mission.airframe_for(i)
        if name not in cache:
            cache[name] = load_airframe(name)
        airframes.append(cache[name])
    kinds = [ControllerKind(mission.controller_for(i).value) for i in range(m)]
    wind = WindConfig(TurbulenceIntensity(sim.wind.value), sim.wind_mean_mps, sim.wind_from_deg)
    rng = PerVehicleNormals([vehicle_generator(s, i) for s in seeds for i in range(m)])
    start = np.tile(mission.start_pos_enu_m(), (len(seeds), 1))
    n = m * len(seeds)
    return VehicleBatch(airframes * len(seeds), n, rng=rng, controller=kinds * len(seeds), wind=wind,
                        start_pos_enu_m=start, start_yaw_enu_rad=np.full(n, mission.setpoints.yaw_enu_rad),
                        fused=fused)


def _motion_limits(mission: Mission):
    """vehicle-sim's PX4 personality's motion limits of each mission vehicle (defaults of its parameters)."""
    from vehicle_sim.autopilots import make_personality

    return [make_personality("px4", v.sysid).motion_limits() for v in mission.vehicles]


def fly_batch(
    mission: Mission,
    seeds: Sequence[int],
    *,
    progress: Callable[[BatchProgress], None] | None = None,
    timeouts: FlightTimeouts = FlightTimeouts(),
    session_params: SessionParams = SessionParams(),
) -> list[SeedFlight]:
    """Fly ``mission`` once per seed in ``seeds``, all in one batch. See the module docstring.

    Pure apart from the progress callback: no files, no clock (the caller
    times it). Deterministic: a seed's flight does not depend on which other
    seeds share the batch.
    """
    check_supported(mission)
    seeds = [int(s) for s in seeds]
    S, m = len(seeds), mission.n_vehicles
    n = S * m
    batch = build_batch(mission, seeds)
    st = batch.state
    steps_per_tick = batch.rates.divisors()[1]  # physics steps per position-controller step
    dt_pos = batch.dt_s * steps_per_tick  # one position-controller period, s

    alt, fm, sp = mission.altitude, mission.formation, mission.setpoints
    period_s = 1.0 / sp.rate_hz
    yaw = sp.yaw_enu_rad
    target_xy = mission.target_enu_m()[:2]
    t0_formation = 1.5 * session_params.heartbeat_period_s
    poll_s = min(0.1, 1.0 / sp.rate_hz * 5)
    telemetry_every = max(1, int(round(1.0 / _rate_of("POSITION_TARGET_LOCAL_NED") / dt_pos)))
    landed_every = max(1, int(round(1.0 / _rate_of("EXTENDED_SYS_STATE") / dt_pos)))
    lim = _motion_limits(mission) * S
    limit_arrays = LimitArrays.of(lim)
    external_limits = np.array([[x.horizontal_mps, x.up_mps, x.down_mps] for x in lim])
    yaw_rate_max = np.array([x.yaw_rate_radps for x in lim])
    guards = [SeparationGuard(GuardConfig(safety_distance_m=fm.safety_distance_m,
                                          horizon_s=fm.separation_horizon_s)) for _ in range(S)]
    use_guard = fm.safety_distance_m > 0.0 and m >= 2
    guard_fly = np.ones(S, bool)  # guards[s].action is FLY

    # Per seed.
    stage = np.full(S, SeedStage.FORMATION)
    converged_at = np.full(S, np.nan)
    tolerances = Tolerances(fm.radius_tolerance_m, fm.spacing_tolerance_m, fm.tracking_tolerance_m)
    config = config_record(mission.sysids, tolerances, hold_time_s=fm.hold_time_s, timeout_s=fm.timeout_s,
                           climb_time_s=alt.climb_time_s, d_targ_m=mission.coordinator.d_targ,
                           altitude_m=alt.target_m, safety_distance_m=fm.safety_distance_m)
    verdicts: list[Verdict | None] = [None] * S
    hold_tracking_max = np.full(S, np.nan)  # largest tracking error over the current hold, m
    converged = np.zeros(S, bool)
    time_to_converge = np.full(S, np.nan)
    final_metrics: list[FormationMetrics | None] = [None] * S
    land_start = np.full(S, np.nan)
    done_t = np.full(S, np.nan)
    min_sep = np.full(S, np.inf)
    coord_t = np.zeros(S)
    errors: list[list[str]] = [[] for _ in range(S)]
    # Per vehicle.
    outcomes = [[VehicleOutcome(v.sysid, autopilot=Autopilot.PX4.value, connected=True, engaged=True)
                 for v in mission.vehicles] for _ in range(S)]
    # What each vehicle's autopilot is commanded (world ENU, NaN = axis free): the last setpoint
    # received (hold at the start position), or its LAND mode's command.
    cmd_pos = st.pos_enu_m.copy()
    cmd_vel = np.zeros((n, 3))
    cmd_acc = np.zeros((n, 3))
    cmd_yaw = np.full(n, yaw)
    cmd_limits = external_limits.copy()
    hold_pos = st.pos_enu_m.copy()
    land_hold_ned = enu_to_ned(st.pos_enu_m)  # LAND: where each vehicle's mode started, NED of the world frame
    land_t0 = np.full(n, np.nan)
    smoother = BatchSmoother(st.pos_enu_m, batch.attitude_rad[:, 2], reference=batch.reference)
    all_rows = np.arange(n)
    disarmed = np.zeros(n, bool)
    landed_zoh = np.ones(n, bool)
    home_ned = enu_to_ned(st.pos_enu_m)  # home: where each vehicle armed, at the start
    coord: GroupedState | None = None
    start_alt = np.zeros((S, m))
    climb_done: list[np.ndarray] = []  # the quintic profile's (constant) end values, once reached

    batch.set_armed(np.arange(n), True)
    tel = _Telemetry()
    ref = batch.reference

    def seed_rows(mask_s: np.ndarray) -> np.ndarray:
        return np.repeat(mask_s, m)

    # What the seeds' stages and the vehicles' arming say, worked out once per change: the stages
    # change only in start_landing and landing_checks (which also disarm), and each clears this.
    masks: dict[str, object] = {}

    def stage_masks() -> dict[str, object]:
        if not masks:
            streaming = stage == SeedStage.FORMATION
            running = stage != SeedStage.DONE
            land_rows = np.flatnonzero(seed_rows(stage == SeedStage.LAND) & ~disarmed)
            armed = batch.armed
            masks.update(
                streaming=streaming,
                all_streaming=bool(streaming.all()),
                any_streaming=bool(streaming.any()),
                streaming_rows=seed_rows(streaming),
                running=running,
                all_running=bool(running.all()),
                any_running=bool(running.any()),
                land_rows=land_rows,
                land_home_ned=home_ned[land_rows],
                land_limits=limit_arrays.take(land_rows),
                all_armed=bool(armed.all()),
                armed_rows=np.flatnonzero(armed),
                disarmed_rows=np.flatnonzero(~armed),
            )
        return masks

    def start_landing(s: int, t: float) -> None:
        stage[s] = SeedStage.LAND
        masks.clear()
        land_start[s] = t
        rows = slice(s * m, (s + 1) * m)
        for i, o in enumerate(outcomes[s]):
            if o.final_position_enu_m is None:
                o.final_position_enu_m = [float(x) for x in st.pos_enu_m[s * m + i]]
        # vehicle-sim LAND (write_references): over the horizontal position where the mode started.
        land_hold_ned[rows] = enu_to_ned(st.pos_enu_m[rows])
        cmd_yaw[rows] = np.nan
        land_t0[rows] = t

    def planned_separation(t: float, pos: np.ndarray, vel: np.ndarray, ask: np.ndarray):
        """Per formation, the closest approach along the coordinator's plan less the tracking
        margins, as gcs.flight.monitor.FlightMonitor.planned_separation: ((S,) m, (S,) i, (S,) j), or None
        before the coordinator starts. Only formations in ``ask`` (S,) are rolled out along the
        plan; the values of the others are not meaningful."""
        if coord is None:
            return None
        horizon = fm.separation_horizon_s
        moving = (t - t0_formation) >= (0.0 if alt.overlap else alt.climb_time_s)
        ref_vel = coord.vel_xy_mps if moving else np.zeros_like(coord.vel_xy_mps)
        margin = (np.linalg.norm(pos[..., :2] - coord.pos_xy_m, axis=2)
                  + np.linalg.norm(vel[..., :2] - ref_vel, axis=2) * min(horizon, RECOVERY_S))  # (S, m)
        path = coord.pos_xy_m[None]
        if moving and horizon > 0.0:
            # The references move at most v_max each over the horizon: formations whose bound
            # already clears the safety distance need no roll-out (same decision, less work).
            diff0 = coord.pos_xy_m[:, :, None, :] - coord.pos_xy_m[:, None, :, :]
            d0 = np.hypot(diff0[..., 0], diff0[..., 1]) - margin[:, :, None] - margin[:, None, :]
            d0[:, np.arange(m), np.arange(m)] = np.inf
            bound = d0.reshape(S, -1).min(axis=1) - 2.0 * mission.coordinator.v_max_mps * horizon
            need = ask & (bound < fm.safety_distance_m)
            if need.any():
                path = grouped_rollout(coord, mission.coordinator, horizon / PLAN_STEPS, target_xy, PLAN_STEPS,
                                       frozen=~need)
            else:
                path = np.broadcast_to(coord.pos_xy_m, (PLAN_STEPS + 1, *coord.pos_xy_m.shape))
        # (k, S, m, 2); formations not rolled out stay put (their bound holds)
        return grouped_path_separation(path, margin)

    def poll(t: float) -> None:
        t_s = t - t0_formation
        active = stage == SeedStage.FORMATION
        if not active.any():
            return
        pos = st.pos_enu_m.reshape(S, m, 3)
        vel = st.vel_enu_mps.reshape(S, m, 3)
        if use_guard:
            sep = grouped_predicted_separation(pos, vel, fm.separation_horizon_s)
            # gcs.formation.safety.SeparationGuard.update asks for the prediction along the coordinator's plan
            # only while flying with the straight-line one below the safety distance; it counts the
            # larger of the two.
            ask = guard_fly & (sep < fm.safety_distance_m)
            planned = planned_separation(t, pos, vel, ask) if ask.any() else None
            if planned is not None:
                sep = np.where(ask, np.maximum(sep, planned[0]), sep)
            for s in np.flatnonzero(active):
                g = guards[s]
                if g.action is GuardAction.FLY and not sep[s] < fm.safety_distance_m:
                    continue  # update() would change nothing (FLY and clear)
                plan = None
                if planned is not None and ask[s]:
                    plan = (float(planned[0][s]), int(planned[1][s]), int(planned[2][s]))
                d = g.update(t, pos[s], vel[s], labels=list(mission.sysids), planned=plan)
                guard_fly[s] = d.action is GuardAction.FLY
                if d.changed and d.action is not GuardAction.FLY:
                    hold_pos[s * m:(s + 1) * m] = pos[s]
                if d.action is GuardAction.LAND:
                    errors[s].append("separation guard: formation abandoned, landing")
                    start_landing(s, t)
            active = stage == SeedStage.FORMATION
        radius, spacing, separation, speed = grouped_metrics(pos[..., :2], vel[..., :2], target_xy,
                                                             mission.coordinator.d_targ)
        # gcs.formation.convergence: the references sent (the last tick's commands) and the tracking against them
        ref = cmd_pos.reshape(S, m, 3)
        ref_radius, ref_spacing, _, ref_speed = grouped_metrics(ref[..., :2], cmd_vel.reshape(S, m, 3)[..., :2],
                                                             target_xy, mission.coordinator.d_targ)
        ref_alt_err = np.max(np.abs(ref[..., 2] - alt.target_m), axis=1)
        tracking = np.max(np.linalg.norm(pos - ref, axis=2), axis=1)
        ok = converged_now(
            t_s >= alt.climb_time_s, ref_radius, ref_spacing, ref_alt_err, ref_speed, tracking, tolerances
        )
        # gcs.formation.convergence.hold_step for every active formation at once; Python only for
        # the formations whose flight ends at this check.
        was_holding = ~np.isnan(converged_at)
        held, done = hold_step(converged_at, ok, t_s, fm.hold_time_s)
        converged_at[active] = held[active]
        holding = ~np.isnan(converged_at)
        prev = np.where(was_holding, hold_tracking_max, -np.inf)
        longest = np.where(tracking > prev, tracking, prev)  # Python's max(prev, tracking): prev unless larger
        hold_tracking_max[active] = np.where(holding, longest, np.nan)[active]
        done &= active
        timed_out = active & ~done & ~holding & (t_s >= fm.timeout_s)
        for s in np.flatnonzero(done | timed_out):

            def metrics_now() -> FormationMetrics:
                return FormationMetrics(float(radius[s]), float(spacing[s]), float(separation[s]), float(speed[s]),
                                        d_near_m(mission.coordinator.d_targ, m), m)
            def verdict_now() -> Verdict:
                measured = metrics_now()
                figures = CheckFigures(bool(t_s >= alt.climb_time_s), float(ref_radius[s]), float(ref_spacing[s]),
                                       float(ref_alt_err[s]), float(ref_speed[s]), float(tracking[s]))
                alt_err_m = float(np.max(np.abs(pos[s, :, 2] - alt.target_m)))
                return Verdict(tolerances, fm.hold_time_s, float(converged_at[s]), bool(converged[s]),
                               None if np.isnan(time_to_converge[s]) else float(time_to_converge[s]),
                               json_safe(check_record(t_s, mission.sysids, figures,
                                                      np.linalg.norm(pos[s] - ref[s], axis=1), measured, alt_err_m,
                                                      math.inf, "formation")),
                               None if np.isnan(hold_tracking_max[s]) else float(hold_tracking_max[s]))

            final_metrics[s] = metrics_now()
            if done[s]:
                converged[s] = True
                time_to_converge[s] = converged_at[s]
            verdicts[s] = verdict_now()
            start_landing(s, t)

    def setpoint_tick(t: float) -> None:
        nonlocal coord
        sm = stage_masks()
        streaming = sm["streaming"]
        pos = st.pos_enu_m.reshape(S, m, 3)
        if t >= t0_formation - _EPS_S and coord is None:
            coord = GroupedState.at_rest(pos[..., :2])
            start_alt[:] = pos[..., 2] if alt.start_m is None else alt.start_m
        fly = np.zeros(S, bool)
        if coord is not None:
            fly = streaming & guard_fly
            held = streaming & ~fly
            if held.any():
                coord_t[held] += period_s  # frozen while held: no catch-up burst on resume
            t_s = t - t0_formation
            horizontal_t = t_s - (0.0 if alt.overlap else alt.climb_time_s)
            for _ in range(_MAX_CATCH_UP_STEPS):
                due = fly & (coord_t + period_s <= horizontal_t + _EPS_S)
                if not due.any():
                    break
                coord = grouped_step(coord, mission.coordinator, period_s, target_xy, frozen=~due).state
                coord_t[due] += period_s
            if t_s >= alt.climb_time_s and climb_done:  # past the climb the profile no longer changes
                z, zd, zdd = climb_done
            else:
                z, zd, zdd = quintic_profile(t_s, start_alt, alt.target_m, alt.climb_time_s)  # SPEC §5 quintic climb
                if t_s >= alt.climb_time_s:
                    climb_done.extend((z, zd, zdd))
            if fly.all():
                fly_s = slice(None)
            else:
                fly_s = np.flatnonzero(fly)
            for cmd, xy, zz in ((cmd_pos, coord.pos_xy_m, z), (cmd_vel, coord.vel_xy_mps, zd),
                                (cmd_acc, coord.acc_xy_mps2, zdd)):
                grid = cmd.reshape(S, m, 3)
                grid[fly_s, :, :2] = xy[fly_s]
                grid[fly_s, :, 2] = zz[fly_s]
        if not (fly.all() or not sm["any_streaming"]):
            hold = seed_rows(streaming & ~fly)
            cmd_pos[hold] = hold_pos[hold]
            cmd_vel[hold] = 0.0
            cmd_acc[hold] = 0.0
        if m >= 2 and sm["any_running"]:
            d = grouped_min_distance(pos)
            if sm["all_running"]:
                np.minimum(min_sep, d, out=min_sep)
            else:
                running = sm["running"]
                min_sep[running] = np.minimum(min_sep[running], d[running])

    def write_references() -> None:
        """One position step of every vehicle's autopilot: command of its mode through the smoother."""
        landed = batch.landed
        on_ground = landed | st.on_ground
        sm = stage_masks()
        if (rows := sm["land_rows"]).size:
            sp = land_setpoint(
                land_hold_ned[rows],
                enu_to_ned(st.pos_enu_m[rows]),
                sm["land_home_ned"],
                landed[rows],
                sm["land_limits"],
            )
            cmd_pos[rows] = ned_to_enu(sp.pos_ned_m)
            cmd_vel[rows] = ned_to_enu(sp.vel_ned_mps)
            cmd_acc[rows] = ned_to_enu(sp.acc_ned_mps2)
            cmd_limits[rows] = sp.limits_mps
        if sm["all_armed"]:
            rows = all_rows
        else:
            rows = sm["armed_rows"]
            off = sm["disarmed_rows"]
            smoother.reset(off, st.pos_enu_m[off], batch.attitude_rad[off, 2])
        # Writes the batch's reference in place (the smoother's state is the batch's Reference arrays).
        smoother.step(rows, cmd_pos, cmd_vel, cmd_acc, cmd_yaw, cmd_limits, yaw_rate_max,
                      st.pos_enu_m, st.vel_enu_mps, on_ground, dt_pos)

    def landing_checks(t: float) -> None:
        """At each landed-state sample: disarm landed vehicles, time out slow ones, end seeds."""
        changed = False
        for s in np.flatnonzero(stage == SeedStage.LAND):
            rows = np.arange(s * m, (s + 1) * m)
            for k, r in enumerate(rows):
                o = outcomes[s][k]
                if disarmed[r]:
                    continue
                if landed_zoh[r]:
                    changed = True
                    o.landed = True
                    batch.set_armed(int(r), False)
                    disarmed[r] = True
                    o.disarmed = True
                    o.ending = Ending.LANDED_DISARMED
                elif t - land_t0[r] > timeouts.land_s:
                    changed = True
                    o.error = f"vehicle {o.sysid}: not landed after {timeouts.land_s:.0f} s"
                    o.ending = Ending.LEFT_AIRBORNE
                    disarmed[r] = True  # given up on: out of the loop
            if disarmed[rows].all():
                stage[s] = SeedStage.DONE
                done_t[s] = t
        if changed:
            masks.clear()  # vehicles disarmed, seeds done

    t_limit = t0_formation + fm.timeout_s + fm.hold_time_s + timeouts.land_s + 10.0
    tick = 0
    t = 0.0
    next_sp = 0.0
    next_poll = t0_formation + poll_s
    next_progress = 1.0
    while stage_masks()["any_running"] and t < t_limit:
        if t >= next_sp - _EPS_S:
            setpoint_tick(t)
            next_sp += period_s
        if t >= next_poll - _EPS_S:
            poll(t)
            next_poll += poll_s
        write_references()
        batch.step(steps_per_tick)
        tick += 1
        t = tick * dt_pos
        if tick % landed_every == 0:
            landed_zoh[:] = batch.landed
            landing_checks(t)
        if tick % telemetry_every == 0:
            tel.t_s.append(t)
            tel.pos_ref.append(ref.pos_enu_m.copy())
            tel.pos_act.append(st.pos_enu_m.copy())
            tel.att_ref.append(batch.attitude_setpoint_rad.copy())
            tel.att_act.append(batch.attitude_rad)
            tel.on_ground.append(landed_zoh.copy())
        if progress is not None and t >= next_progress:
            next_progress += 1.0
            progress(BatchProgress(t, int((stage == SeedStage.DONE).sum()), S, int(converged.sum())))
    for s in np.flatnonzero(stage != SeedStage.DONE):
        errors[s].append(f"simulation stopped at {t:.1f} s before the mission ended")
        done_t[s] = t
    return _collect(mission, seeds, tel, outcomes, converged, time_to_converge, final_metrics, min_sep,
                    errors, land_start, done_t, config, verdicts)


def _collect(mission, seeds, tel, outcomes, converged, time_to_converge, final_metrics, min_sep, errors,
             land_start, done_t, config, verdicts) -> list[SeedFlight]:
    """Per seed: the FlightResult and the tracking series of its vehicles."""
    m = mission.n_vehicles
    t = np.asarray(tel.t_s)
    pos_ref, pos_act = np.stack(tel.pos_ref, axis=1), np.stack(tel.pos_act, axis=1)  # (n, k, 3)
    att_ref, att_act = np.stack(tel.att_ref, axis=1), np.stack(tel.att_act, axis=1)
    on_ground = np.stack(tel.on_ground, axis=1)  # (n, k)
    flights = []
    for s, seed in enumerate(seeds):
        end_s = land_start[s] if np.isfinite(land_start[s]) else done_t[s]
        in_window = t < end_s - _EPS_S
        tracks = {}
        for i, v in enumerate(mission.vehicles):
            r = s * m + i
            keep = in_window & ~on_ground[r]
            tracks[v.sysid] = VehicleTracking(
                v.sysid, (0, int(round(end_s * 1e9))), t[keep], att_ref[r, keep], att_act[r, keep],
                t[keep], pos_ref[r, keep], pos_act[r, keep])
        vehicles = {o.sysid: o for o in outcomes[s]}
        result = FlightResult(vehicles, converged=bool(converged[s]), final_metrics=final_metrics[s],
                              time_to_converge_s=None if np.isnan(time_to_converge[s]) else float(time_to_converge[s]),
                              min_separation_m=float(min_sep[s]), mission_time_s=float(done_t[s]),
                              errors=list(errors[s]), config=config, verdict=verdicts[s],
                              tolerances=verdicts[s].tol if verdicts[s] is not None else None)
        flights.append(SeedFlight(seed, result, tracks, float(done_t[s]),
                                  None if np.isnan(land_start[s]) else float(land_start[s])))
    return flights


__all__ = ["BatchProgress", "SeedFlight", "build_batch", "check_supported", "fly_batch"]
