"""The fused step (one compiled call for many physics steps) against the step-by-step path."""

from __future__ import annotations

import numpy as np
import pytest

from formation_mc.noise import PerVehicleNormals
from vehicle_sim.airframe import load_airframe
from vehicle_sim.sim import ControllerKind, VehicleBatch
from vehicle_sim.wind import DrydenWind, TurbulenceIntensity, WindConfig

START = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 3.0, 1.0], [3.0, 3.0, 0.0], [6.0, 0.0, 0.5]])
KINDS = [ControllerKind.IB, ControllerKind.PID, ControllerKind.IB, ControllerKind.PID, ControllerKind.IB]
CHUNKS = (5, 7, 1, 13, 100, 3, 871, 1000)  # 2000 steps, chunks across controller and retune boundaries

WINDS = {
    "calm": None,
    "dryden": WindConfig(TurbulenceIntensity.MODERATE, 3.0, 45.0),
    "mean_only": WindConfig(TurbulenceIntensity.NONE, 2.0, 10.0),
}


def _batch(fused: bool, wind: WindConfig | None, rng=None) -> VehicleBatch:
    vb = VehicleBatch(
        load_airframe("os4"),
        len(START),
        rng=rng if rng is not None else np.random.default_rng(3),
        controller=KINDS,
        wind=wind,
        start_pos_enu_m=START,
        fused=fused,
    )
    vb.set_armed([0, 1, 2, 4], True)  # vehicle 3 stays disarmed on the ground
    vb.set_reference([0, 1, 2, 3], vb.state.pos_enu_m[:4] + [0.5, -0.3, 3.0], [0.1, 0.0, 0.0], 0.0, 0.3)
    vb.set_reference(4, vb.state.pos_enu_m[4] + [8.0, 0.0, 6.0], np.zeros(3), np.zeros(3), -2.0)  # hard: limits
    return vb


def _snapshot(vb: VehicleBatch) -> dict[str, np.ndarray]:
    b = vb._bank
    return {
        "packed": vb.state.packed.copy(),
        "on_ground": vb.state.on_ground.copy(),
        "thrust": vb.thrust_setpoint_n.copy(),
        "att_sp": vb.attitude_setpoint_rad.copy(),
        "torque": vb.torque_setpoint_nm.copy(),
        "rotor_cmd": vb.rotor_cmd_radps.copy(),
        "saturated": vb.saturated.copy(),
        "wind": np.array(vb.wind_enu_mps),
        "gust": np.array(vb.omega_gust_flu_radps),
        "filt": b.filt.copy(),
        "chi": np.concatenate([b.ib_att_chi, b.ib_pos_chi, b.pid_att_chi, b.pid_pos_chi]),
    }


def _assert_same(a: dict, b: dict, where: str) -> None:
    for key in a:
        np.testing.assert_allclose(a[key], b[key], rtol=0.0, atol=1e-12, err_msg=f"{key} at {where}")


@pytest.mark.parametrize("wind", list(WINDS))
def test_fused_step_matches_the_step_by_step_path(wind):
    fused, ref = _batch(True, WINDS[wind]), _batch(False, WINDS[wind])
    for chunk in CHUNKS:
        fused.step(chunk)
        for _ in range(chunk):
            ref.step(1)
        assert fused.step_count == ref.step_count
        _assert_same(_snapshot(fused), _snapshot(ref), f"step {fused.step_count}")
    st = fused.state
    assert st.on_ground[3] and st.pos_enu_m[3, 2] == 0.0  # disarmed: stayed on the ground
    assert np.all(st.pos_enu_m[[0, 1, 2], 2] > START[[0, 1, 2], 2] + 2.0)  # the armed ones climbed
    assert fused.saturated.any() or np.any(fused._bank.limits)  # something non-trivial happened
    if wind == "dryden":
        assert np.ptp(fused.wind_enu_mps[:, 2]) > 0.0  # independent gusts per vehicle
    if wind == "mean_only":
        np.testing.assert_allclose(fused.wind_enu_mps, np.broadcast_to(WINDS[wind].mean_wind_enu_mps, (5, 3)))


def test_fused_matches_through_arming_and_live_wind_changes():
    fused, ref = _batch(True, None), _batch(False, None)
    script = [
        (200, lambda vb: vb.set_wind(WINDS["dryden"])),
        (137, lambda vb: vb.set_armed(1, False)),
        (300, lambda vb: vb.set_wind(WindConfig(TurbulenceIntensity.SEVERE))),
        (99, lambda vb: vb.set_armed([1, 3], True)),
        (250, lambda vb: vb.set_wind(WindConfig())),
        (64, lambda vb: vb.set_wind(WINDS["mean_only"])),
        (500, None),
    ]
    for steps, action in script:
        for vb in (fused, ref):
            if action is not None:
                action(vb)
        fused.step(steps)
        ref.step(steps)  # the reference path steps one by one internally
        _assert_same(_snapshot(fused), _snapshot(ref), f"step {fused.step_count}")
    assert not fused.state.on_ground[3]  # armed late and flew


def test_per_vehicle_noise_source_gives_the_same_flight_fused_or_not():
    def rng():
        return PerVehicleNormals([np.random.default_rng(10 + i) for i in range(len(START))], block=64)

    fused, ref = _batch(True, WINDS["dryden"], rng()), _batch(False, WINDS["dryden"], rng())
    fused.step(777)
    ref.step(777)
    _assert_same(_snapshot(fused), _snapshot(ref), "step 777")
    assert np.any(fused.omega_gust_flu_radps != 0.0)


class _PlainNormals:
    """A generator-like source with only standard_normal (the wind's generic fallback)."""

    def __init__(self, seed: int) -> None:
        self._g = np.random.default_rng(seed)
        self.calls = 0

    def standard_normal(self, size):
        self.calls += 1
        return self._g.standard_normal(size)


def test_generic_noise_source_draws_step_by_step_and_matches():
    a, b = _PlainNormals(4), _PlainNormals(4)
    fused, ref = _batch(True, WINDS["dryden"], a), _batch(False, WINDS["dryden"], b)
    fused.step(60)
    ref.step(60)
    _assert_same(_snapshot(fused), _snapshot(ref), "step 60")
    assert a.calls == b.calls == 60 + 1  # one draw per step plus the stationary start


def test_state_object_is_updated_in_place_on_both_paths():
    for fused in (True, False):
        vb = _batch(fused, None)
        st, packed = vb.state, vb.state.packed
        vb.step(5)
        assert vb.state is st and vb.state.packed is packed
        assert np.all(st.rotor_radps[0] > 0.0)  # and it moved on (rotors spinning up)


def test_generator_draws_in_one_block_equal_successive_draws():
    wind = DrydenWind(WINDS["dryden"], 3, 0.002, np.random.default_rng(7), 0.5)
    block = wind._draw_noise(9)
    g = np.random.default_rng(7)
    np.testing.assert_array_equal(block, np.stack([g.standard_normal((3, 4)) for _ in range(9)]))


def test_begin_steps_splits_at_retune_checks():
    wind = DrydenWind(WINDS["dryden"], 2, 0.002, np.random.default_rng(1), 0.5, retune_period_s=0.01)  # every 5
    alt, speed = np.full(2, 5.0), np.full(2, 1.0)
    assert wind.retune_due()
    with pytest.raises(ValueError, match="alt_m and airspeed_mps needed"):
        wind.begin_steps(3)
    k, noise = wind.begin_steps(12, alt, speed)
    assert k == 5 and noise.shape == (5, 2, 4) and wind.retune_due()
    k, _ = wind.begin_steps(2, alt, speed)
    assert k == 2 and not wind.retune_due()
    k, _ = wind.begin_steps(10)
    assert k == 3 and wind.retune_due()
    calm = DrydenWind(WindConfig(mean_speed_mps=1.0), 2, 0.002, np.random.default_rng(1), 0.5)
    assert not calm.turbulent and not calm.retune_due()
    with pytest.raises(ValueError, match="no turbulence"):
        calm.begin_steps(1)


def test_other_wind_models_take_the_step_by_step_path():
    class CountingWind(DrydenWind):
        calls = 0

        def step(self, alt_m, airspeed_mps, yaw_enu_rad=None):
            CountingWind.calls += 1
            return super().step(alt_m, airspeed_mps, yaw_enu_rad)

    vb, ref = _batch(True, None), _batch(False, WINDS["dryden"])
    vb._wind = CountingWind(WINDS["dryden"], vb.n, vb.dt_s, np.random.default_rng(3), 0.5)
    ref._wind = DrydenWind(WINDS["dryden"], ref.n, ref.dt_s, np.random.default_rng(3), 0.5)
    vb.step(10)
    ref.step(10)
    assert CountingWind.calls == 10
    _assert_same(_snapshot(vb), _snapshot(ref), "step 10")
