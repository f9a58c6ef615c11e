"""VehicleBatch: tracking, IB vs PID in wind, determinism, arming, limits, anti-windup."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geoframes.frames import wrap_pi
from vehicle_sim import dynamics
from vehicle_sim.airframe import load_airframe
from vehicle_sim.control.gains import IBGains, PIDGains
from vehicle_sim.sim import ControllerKind, Rates, VehicleBatch
from vehicle_sim.trajectories import ClimbThenCircle
from vehicle_sim.wind import TurbulenceIntensity, WindConfig

OS4 = load_airframe("os4")
MODERATE = WindConfig(TurbulenceIntensity.MODERATE, mean_speed_mps=2.0, mean_from_deg=30.0)


def fly(vb: VehicleBatch, traj: ClimbThenCircle, duration_s: float | None = None):
    """Fly ``traj`` (same for every vehicle, offset by its start point); SPEC §6 errors per physics step.

    The reference is updated at the position-loop rate (what a MAVLink setpoint
    stream does); errors are reference minus actual at the same instant:
    position vs the reference in use, attitude vs the position loop's setpoint.
    Returns (pos_err (N, n, 3), att_err (N, n, 3)).
    """
    duration = traj.duration_s if duration_s is None else duration_s
    steps = int(round(duration / vb.dt_s))
    offset = vb.state.pos_enu_m.copy() - traj.start_enu_m
    pos_div = int(round(vb.rates.physics_hz / vb.rates.position_hz))
    pos_err = np.empty((steps, vb.n, 3))
    att_err = np.empty((steps, vb.n, 3))
    for k in range(steps):
        if k % pos_div == 0:
            p, v, a = traj.sample(vb.t_s)
            vb.set_reference(np.arange(vb.n), p + offset, v, a, 0.0)
        pos_err[k] = vb.reference.pos_enu_m - vb.state.pos_enu_m
        e = vb.attitude_setpoint_rad - vb.attitude_rad
        e[:, 2] = wrap_pi(e[:, 2])
        att_err[k] = e
        vb.step(1)
    return pos_err, att_err


def rms(err: np.ndarray) -> np.ndarray:
    """Per-vehicle, per-axis RMS over time: (n, 3)."""
    return np.sqrt(np.mean(err**2, axis=0))


def hovering_batch(n: int = 1, alt_m: float = 5.0, **kwargs) -> VehicleBatch:
    vb = VehicleBatch(OS4, n, rng=np.random.default_rng(0), **kwargs)
    pos = vb.state.pos_enu_m.copy()
    pos[:, 2] += alt_m
    hover = dynamics.PlantState.hovering(pos, vb.params)
    vb.state.packed[:] = hover.packed
    vb.state.on_ground[:] = False
    vb.set_armed(np.arange(n), True)
    vb.set_reference(np.arange(n), pos, np.zeros(3), np.zeros(3), 0.0)
    return vb


# ---------------------------------------------------------------- tracking acceptance


def test_ib_tracks_quintic_climb_and_circle_to_millimetres_without_wind():
    """Tracking demo: os4, IB, no wind: 0 -> 5 m in 5 s, then a 2 m circle at 0.5 m/s for 20 s."""
    traj = ClimbThenCircle()
    assert traj.climb_s == 5.0 and traj.altitude_m == 5.0 and traj.radius_m == 2.0
    assert traj.speed_mps == 0.5 and traj.circle_s == 20.0
    vb = VehicleBatch(OS4, 1, rng=np.random.default_rng(1), start_pos_enu_m=traj.start_enu_m[None])
    assert vb.landed[0]
    vb.set_armed(0, True)
    pos_err, att_err = fly(vb, traj)
    pos_rms, att_rms = rms(pos_err)[0], rms(att_err)[0]
    assert np.all(pos_rms < 5e-3), pos_rms
    assert np.all(att_rms < 2e-3), att_rms
    # It really flew the circle: 5 m up, on the far side of the circle after 20 s.
    assert vb.state.pos_enu_m[0, 2] == pytest.approx(5.0, abs=0.01)
    assert not vb.landed[0]


@pytest.mark.parametrize("airframe", ["x500", "crazyflie"])
def test_default_gains_fly_the_other_shipped_airframes_too(airframe):
    """Gains act on accelerations (torques scale with the inertia), so they carry across airframes."""
    traj = ClimbThenCircle(circle_s=8.0)
    vb = VehicleBatch(load_airframe(airframe), 1, rng=np.random.default_rng(1), start_pos_enu_m=traj.start_enu_m[None])
    vb.set_armed(0, True)
    pos_err, att_err = fly(vb, traj)
    assert np.all(rms(pos_err)[0] < 5e-3) and np.all(rms(att_err)[0] < 2e-3)


def test_ib_has_lower_attitude_error_than_pid_in_moderate_wind():
    traj = ClimbThenCircle(circle_s=10.0)
    results = {}
    for kind in (ControllerKind.IB, ControllerKind.PID):
        vb = VehicleBatch(
            OS4,
            1,
            rng=np.random.default_rng(42),
            controller=kind,
            wind=MODERATE,
            start_pos_enu_m=traj.start_enu_m[None],
        )
        vb.set_armed(0, True)
        pos_err, att_err = fly(vb, traj)
        results[kind] = (rms(pos_err)[0], rms(att_err)[0])
    ib_att = np.linalg.norm(results[ControllerKind.IB][1])
    pid_att = np.linalg.norm(results[ControllerKind.PID][1])
    assert ib_att < pid_att, (results[ControllerKind.IB], results[ControllerKind.PID])
    # Both still fly (the baseline is not a strawman): decimetre position errors at worst.
    assert np.all(results[ControllerKind.PID][0] < 0.2)
    assert np.all(results[ControllerKind.IB][0] < 0.1)


def _flight_record(seed: int, steps: int = 1500) -> np.ndarray:
    vb = VehicleBatch(
        OS4, 2, rng=np.random.default_rng(seed), wind=MODERATE, start_pos_enu_m=[[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]
    )
    vb.set_armed([0, 1], True)
    vb.set_reference([0, 1], vb.state.pos_enu_m + [0.0, 0.0, 2.0], np.zeros(3), np.zeros(3), 0.0)
    out = np.empty((steps, 2, 17))
    for k in range(steps):
        vb.step(1)
        out[k] = vb.state.packed
    return out


def test_same_seed_same_flight_other_seed_other_flight():
    a = _flight_record(5)
    b = _flight_record(5)
    c = _flight_record(6)
    assert np.array_equal(a, b)
    assert np.abs(a[-1, :, :3] - c[-1, :, :3]).max() > 1e-4


def test_wind_can_be_switched_on_live_and_gusts_move_a_hovering_vehicle():
    vb = hovering_batch()
    vb.step(500)
    assert np.all(vb.wind_enu_mps == 0.0)
    calm_pos = vb.state.pos_enu_m.copy()
    vb.set_wind(MODERATE)
    vb.step(1000)
    mean = MODERATE.mean_wind_enu_mps
    assert np.linalg.norm(vb.wind_enu_mps[0] - mean) > 1e-3  # gusts on top of the mean
    assert np.linalg.norm(vb.state.pos_enu_m - calm_pos) > 1e-3  # and they push the vehicle
    assert np.linalg.norm(vb.state.pos_enu_m - calm_pos) < 0.5  # which the controller holds


# ---------------------------------------------------------------- arming, ground, landed


def test_disarmed_vehicle_on_the_ground_stays_there_even_with_a_reference_above():
    vb = VehicleBatch(OS4, 2, rng=np.random.default_rng(0), start_pos_enu_m=[[1.0, 2.0, 0.5], [0.0, 0.0, 0.0]])
    vb.set_reference([0, 1], [[1.0, 2.0, 5.5], [0.0, 0.0, 0.0]], np.zeros(3), np.zeros(3), 0.0)
    vb.step(1000)
    np.testing.assert_array_equal(vb.state.pos_enu_m, [[1.0, 2.0, 0.5], [0.0, 0.0, 0.0]])
    assert vb.landed.all() and vb.state.on_ground.all()
    assert np.all(vb.rotor_cmd_radps == 0.0)
    # Armed with a reference on the ground: still landed, motors at most idling to hover.
    vb.set_armed(1, True)
    vb.step(1000)
    assert vb.landed[1] and vb.state.pos_enu_m[1, 2] == 0.0
    # Arming vehicle 0 with its reference 5 m up: it takes off.
    vb.set_armed(0, True)
    vb.step(1500)
    assert vb.state.pos_enu_m[0, 2] > 2.0 and not vb.landed[0]


def test_disarming_in_flight_cuts_the_rotors_and_resets_the_integrators():
    vb = hovering_batch()
    vb.set_reference(0, vb.state.pos_enu_m[0] + [0.5, 0.0, 0.0], np.zeros(3), np.zeros(3), 0.0)
    vb.step(500)
    bank = vb._bank
    assert np.abs(bank.ib_pos_chi).max() > 0.0
    vb.set_armed(0, False)
    assert np.abs(bank.ib_pos_chi).max() == 0.0 and np.abs(bank.ib_att_chi).max() == 0.0
    vb.step(2)
    assert np.all(vb.rotor_cmd_radps == 0.0) and vb.thrust_setpoint_n[0] == 0.0
    vb.step(1500)  # falls 5 m
    assert vb.state.on_ground[0] and vb.landed[0]
    assert vb.state.pos_enu_m[0, 2] == 0.0


# ---------------------------------------------------------------- limits and anti-windup


@pytest.mark.parametrize("kind", [ControllerKind.IB, ControllerKind.PID])
def test_tilt_limit_is_respected_and_position_integrators_hold_while_limited(kind):
    vb = hovering_batch(controller=kind)
    tilt_max = math.radians(25.0)
    vb.set_param(0, "CTL_TILT_MAX", tilt_max)
    vb.set_reference(0, vb.state.pos_enu_m[0] + [30.0, -20.0, 0.0], np.zeros(3), np.zeros(3), 0.0)
    bank = vb._bank
    chi = bank.pid_pos_chi if kind is ControllerKind.PID else bank.ib_pos_chi
    sp_tilt, tilt, limited_chi = [], [], []
    for _ in range(800):
        vb.step(1)
        sp = vb.attitude_setpoint_rad[0]
        sp_tilt.append(math.acos(math.cos(sp[0]) * math.cos(sp[1])))
        att = vb.attitude_rad[0]
        tilt.append(math.acos(math.cos(att[0]) * math.cos(att[1])))
        if sp_tilt[-1] > tilt_max - 1e-9:
            limited_chi.append(chi[0, :2].copy())
    assert max(sp_tilt) <= tilt_max + 1e-9
    assert max(sp_tilt) > tilt_max - 1e-6  # the limit was active
    # ... and the vehicle respects it, within the attitude loop's overshoot (PID has no feed-forward;
    # IB's command-filter feed-forward overshoots a saturated step by 0.065 rad at 60 rad/s, 0.023 at
    # 40, and 0.077 at 60 with the motor lag anticipated, CTL_MOT_FF: docs/gains.md).
    assert max(tilt) < tilt_max + (0.085 if kind is ControllerKind.IB else 0.08)
    assert len(limited_chi) > 100
    assert np.all(np.array(limited_chi) == 0.0)  # no horizontal wind-up while limited


def test_saturated_mixer_freezes_the_attitude_integrators():
    vb = hovering_batch()
    vb.set_param(0, "CTL_THR_MAX", 1.0)  # no torque headroom at full thrust
    vb.set_reference(0, vb.state.pos_enu_m[0] + [3.0, 2.0, 20.0], np.zeros(3), np.zeros(3), 0.0)
    bank = vb._bank
    att_div = int(round(vb.rates.physics_hz / vb.rates.attitude_hz))
    saturated_steps = 0
    for _ in range(1500):
        if vb.step_count % att_div == 0:
            was_saturated = bool(vb.saturated[0])
            before = bank.ib_att_chi.copy()
            vb.step(1)
            if was_saturated:
                saturated_steps += 1
                np.testing.assert_array_equal(bank.ib_att_chi, before)
        else:
            vb.step(1)
        assert np.all(np.abs(bank.ib_att_chi) <= bank.ib_att[:, :, 5] + 1e-15)
    assert saturated_steps > 20  # the scenario did saturate
    # ... and the vehicle recovers to track the new point.
    vb.step(3000)
    err = vb.reference.pos_enu_m[0] - vb.state.pos_enu_m[0]
    assert np.linalg.norm(err) < 0.05


# ---------------------------------------------------------------- batch semantics and API


def test_a_batch_flies_like_separate_vehicles_and_mixed_controllers_are_per_vehicle():
    starts = [[0.0, 0.0, 0.0], [4.0, -1.0, 0.0], [-2.0, 3.0, 0.0]]
    kinds = [ControllerKind.IB, ControllerKind.PID, ControllerKind.IB]
    traj = ClimbThenCircle(climb_s=2.0, altitude_m=2.0, circle_s=1.0)
    vb = VehicleBatch(OS4, 3, rng=np.random.default_rng(0), controller=kinds, start_pos_enu_m=starts)
    vb.set_armed([0, 1, 2], True)
    fly(vb, traj)
    for i in range(3):
        single = VehicleBatch(OS4, 1, rng=np.random.default_rng(0), controller=kinds[i], start_pos_enu_m=[starts[i]])
        single.set_armed(0, True)
        fly(single, traj)
        np.testing.assert_allclose(single.state.packed[0], vb.state.packed[i], rtol=0, atol=1e-12)
    assert not np.allclose(vb.state.packed[0, 3:6], vb.state.packed[1, 3:6], atol=1e-6)


def test_controllers_run_at_their_own_rates_with_zero_order_hold():
    vb = hovering_batch(rates=Rates(physics_hz=1000.0, attitude_hz=250.0, position_hz=50.0))
    vb.set_reference(0, vb.state.pos_enu_m[0] + [0.2, 0.0, 0.05], np.zeros(3), np.zeros(3), 0.0)
    thrust, cmd = [], []
    for _ in range(200):
        vb.step(1)
        thrust.append(vb.thrust_setpoint_n[0])
        cmd.append(vb.rotor_cmd_radps[0, 0])
    changes_thrust = np.flatnonzero(np.diff(thrust))
    changes_cmd = np.flatnonzero(np.diff(cmd))
    assert len(changes_thrust) > 5 and np.all((changes_thrust + 1) % 20 == 0)
    assert len(changes_cmd) > 20 and np.all((changes_cmd + 1) % 4 == 0)
    with pytest.raises(ValueError):
        VehicleBatch(OS4, 1, rng=np.random.default_rng(0), rates=Rates(500.0, 300.0, 100.0))


def test_gains_change_live_per_vehicle_by_parameter_name():
    vb = hovering_batch(n=2)
    before = vb.params_of(1)
    assert vb.set_param(0, "IB_ROLL_C1", 3.0) == 3.0
    assert vb.params_of(0)["IB_ROLL_C1"] == 3.0 and vb.ib_gains[0].roll.c1 == 3.0
    assert vb.params_of(1) == before
    assert vb._bank.ib_att[0, 0, 0] == 3.0 and vb._bank.ib_att[1, 0, 0] == before["IB_ROLL_C1"]
    with pytest.raises(KeyError):
        vb.set_param(0, "NOPE", 1.0)
    with pytest.raises(ValueError):
        vb.set_param(0, "PID_ROLL_P", -2.0)
    assert vb.params_of(0)["PID_ROLL_P"] == PIDGains().roll.kp
    vb.set_gains(1, ib=IBGains(cmd_filter_omega_radps=60.0))
    assert vb.params_of(1)["IB_CMDF_OMEGA"] == 60.0


def test_references_with_nan_are_refused_and_change_nothing():
    vb = VehicleBatch(OS4, 2, rng=np.random.default_rng(0))
    before = vb.reference.copy()
    with pytest.raises(ValueError):
        vb.set_reference([0, 1], [[0.0, 0.0, 1.0], [np.nan, 0.0, 1.0]], np.zeros(3), np.zeros(3), 0.0)
    with pytest.raises(ValueError):
        vb.set_reference(0, [0.0, 0.0, 1.0], np.zeros(3), np.zeros(3), float("inf"))
    np.testing.assert_array_equal(vb.reference.pos_enu_m, before.pos_enu_m)
    np.testing.assert_array_equal(vb.reference.yaw_enu_rad, before.yaw_enu_rad)
