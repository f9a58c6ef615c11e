"""Flat attitude references (SPEC §3.4, docs/gains.md "Flatness-based attitude references")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_sim import dynamics
from vehicle_sim.airframe import load_airframe
from vehicle_sim.control.flatness import flat_attitude, flat_attitude_one
from vehicle_sim.sim import ControllerKind, VehicleBatch

G = dynamics.GRAVITY_MPS2
OS4 = load_airframe("os4")


def _trajectory(t):
    """A known smooth trajectory: acceleration (ENU, without gravity), its jerk and snap, and the yaw with
    its rates, all analytic (a sum of sines)."""
    w = np.array([1.3, 0.9, 1.7])
    amp = np.array([2.5, -1.8, 1.2])
    ph = np.array([0.3, 1.1, -0.4])
    acc = amp * np.sin(w * t + ph)
    jerk = amp * w * np.cos(w * t + ph)
    snap = -amp * w * w * np.sin(w * t + ph)
    psi = 0.8 + 0.6 * math.sin(0.7 * t)
    psi_d = 0.42 * math.cos(0.7 * t)
    psi_dd = -0.294 * math.sin(0.7 * t)
    return acc, jerk, snap, psi, psi_d, psi_dd


def _flat(t):
    acc, jerk, snap, psi, psi_d, psi_dd = _trajectory(t)
    return np.array(flat_attitude_one(*acc, *jerk, *snap, psi, psi_d, psi_dd, G))


def _rot_zyx(phi, theta, psi):
    cx, sx = math.cos(phi), math.sin(phi)
    cy, sy = math.cos(theta), math.sin(theta)
    cz, sz = math.cos(psi), math.sin(psi)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return rz @ ry @ rx


@pytest.mark.parametrize("t", [0.0, 0.7, 2.1, 3.9, 5.5])
def test_flat_attitude_puts_the_body_z_axis_along_the_thrust_and_keeps_the_yaw(t):
    acc, _, _, psi, _, _ = _trajectory(t)
    phi, _, _, theta, _, _, f = _flat(t)
    r = _rot_zyx(phi, theta, psi)
    thrust = acc + np.array([0.0, 0.0, G])
    np.testing.assert_allclose(r[:, 2] * f, thrust, atol=1e-12)
    assert math.atan2(r[1, 0], r[0, 0]) == pytest.approx(psi, abs=1e-12)  # ZYX yaw of R


@pytest.mark.parametrize("t", [0.0, 0.7, 2.1, 3.9, 5.5])
def test_flat_attitude_rates_are_the_derivatives_of_the_angles(t):
    """First and second derivatives in closed form against central differences of the angles themselves."""
    h = 1e-4
    cur, up, down = _flat(t), _flat(t + h), _flat(t - h)
    for angle, rate, acc in ((0, 1, 2), (3, 4, 5)):
        fd_rate = (up[angle] - down[angle]) / (2.0 * h)
        fd_acc = (up[angle] - 2.0 * cur[angle] + down[angle]) / (h * h)
        assert cur[rate] == pytest.approx(fd_rate, abs=1e-7)
        assert cur[acc] == pytest.approx(fd_acc, abs=2e-4)
        # ... and the second derivative is the derivative of the closed-form rate.
        assert cur[acc] == pytest.approx((up[rate] - down[rate]) / (2.0 * h), abs=1e-6)


def test_flat_attitude_batch_form_is_the_scalar_one():
    ts = [0.0, 1.0, 2.5]
    rows = [_trajectory(t) for t in ts]
    got = flat_attitude(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]),
        np.array([r[4] for r in rows]),
        np.array([r[5] for r in rows]),
        G,
    )
    np.testing.assert_array_equal(got, np.array([_flat(t) for t in ts]))


def _circle(t, radius=1.5, w=1.2, alt=5.0):
    """Position to snap of a horizontal circle at constant angular speed (step-free: every derivative smooth)."""
    c, s = math.cos(w * t), math.sin(w * t)
    pos = np.array([radius * c, radius * s, alt])
    vel = radius * w * np.array([-s, c, 0.0])
    acc = radius * w**2 * np.array([-c, -s, 0.0])
    jerk = radius * w**3 * np.array([s, -c, 0.0])
    snap = radius * w**4 * np.array([c, s, 0.0])
    return pos, vel, acc, jerk, snap


def _fly_circle(flat_ff: bool, duration_s=8.0, controller=ControllerKind.IB):
    """IB on the os4 airframe (motor lag included, body drag removed) flying the circle from the matching
    state; returns per position step the time, the attitude, the raw desired attitude (what ATTITUDE_TARGET reports) and
    the flat attitude of the reference."""
    vb = VehicleBatch(OS4, 1, rng=np.random.default_rng(0), controller=controller)
    vb.params.drag_coeff_body[:] = 0.0  # no body drag: the reference's own flat attitude is the one to fly
    pos, vel, acc, _, _ = _circle(0.0)
    hover = dynamics.PlantState.hovering(pos[None], vb.params)
    vb.state.packed[:] = hover.packed
    vb.state.vel_enu_mps[0] = vel
    vb.state.on_ground[:] = False
    vb.set_armed(0, True)
    vb.set_param(0, "PID_FLAT_FF" if controller is ControllerKind.PID else "IB_FLAT_FF", 1.0 if flat_ff else 0.0)
    pos_div = int(round(vb.rates.physics_hz / vb.rates.position_hz))
    dt_pos = pos_div * vb.dt_s
    out = []
    for k in range(int(round(duration_s / dt_pos))):
        t = k * dt_pos
        pos, vel, acc, jerk, snap = _circle(t)
        vb.set_reference(0, pos, vel, acc, 0.0, 0.0, jerk, snap)
        att, pos_err = vb.attitude_rad[0].copy(), vb.state.pos_enu_m[0] - pos  # the state at t
        vb.step(pos_div)  # its first physics step runs the position loop at t
        f = flat_attitude_one(*acc, *jerk, *snap, 0.0, 0.0, 0.0, G)
        out.append((t, att, vb.attitude_setpoint_rad[0].copy(), np.array([f[0], f[3]]), pos_err))
    return out


def test_a_step_free_reference_is_tracked_without_steady_lag():
    """On a circle (tilt about 0.22 rad turning at 1.2 rad/s) the attitude settles onto its reference:
    no steady lag, against the setpoint and against the reference's flat attitude (a lag of 50 ms
    would leave about 13 mrad); without the flat references the filter's lag remains."""
    results = {}
    for flat_ff in (True, False):
        rows = [r for r in _fly_circle(flat_ff) if r[0] > 4.0]  # after the start's transient
        att = np.array([r[1][:2] for r in rows])
        setpoint = np.array([r[2][:2] for r in rows])
        flat = np.array([r[3] for r in rows])
        pos_err = np.array([r[4] for r in rows])
        results[flat_ff] = (np.sqrt(np.mean((setpoint - att) ** 2)), np.abs(flat - att).max(), np.abs(pos_err).max())
    err_sp, err_flat, err_pos = results[True]
    assert err_sp < 2e-4, results  # against what ATTITUDE_TARGET reports
    assert err_flat < 5e-4, results  # and against the reference's own flat attitude
    assert err_pos < 5e-4, results
    assert results[False][0] > 10.0 * err_sp, results  # the command filter alone lags


def test_pid_with_the_flat_references_tracks_the_same_circle_without_steady_lag():
    """PID_FLAT_FF 1 gives the attitude PID the same references and feed-forward; 0 (the thesis's
    baseline, on the raw setpoint with the derivative on the measured rates) lags."""
    rms = {}
    for flat_ff in (True, False):
        rows = [r for r in _fly_circle(flat_ff, controller=ControllerKind.PID) if r[0] > 4.0]
        err = np.array([r[2][:2] - r[1][:2] for r in rows])
        rms[flat_ff] = np.sqrt(np.mean(err**2))
    assert rms[True] < 2e-4 and rms[False] > 10.0 * rms[True], rms
