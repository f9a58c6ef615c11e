"""The lockstep gate alone: when received setpoints and commands take effect, how far a vehicle may run
(the node's lockstep in flight is tests/vehicle_sim/test_lockstep.py)."""

from __future__ import annotations

import math

import pytest

from vehicle_sim.lockstep import LockstepGate

W = 0.04


def _gate(pipeline: int = 0):
    applied: list[tuple[str, float]] = []
    starts: list[tuple[float, float]] = []
    return LockstepGate(W, pipeline), applied, starts


def test_not_held_until_a_setpoint_and_after_a_release():
    """No setpoint yet: no limit; the first one holds the vehicle; a release lets it go."""
    gate, applied, starts = _gate()
    assert gate.limit_s(False) == math.inf and not gate.takes_commands()
    gate.setpoint(0.05, lambda: applied.append(("sp", 0.05)), lambda t0, w: starts.append((t0, w)))
    assert applied == [("sp", 0.05)]
    assert starts == [(pytest.approx(0.04), W)]  # the stream's windows on the grid of whole windows
    assert gate.limit_s(False) == pytest.approx(0.04 + W)  # one setpoint: to the next window's start
    assert gate.limit_s(True) == math.inf  # flying by itself: not held
    gate.release()
    assert gate.limit_s(False) == math.inf and gate.report_s == math.inf


@pytest.mark.parametrize("pipeline", [0, 2])
def test_setpoint_k_is_applied_at_window_k_plus_pipeline(pipeline):
    """Setpoint k answers window k's start and is applied at the start of window k + P; with r
    received the vehicle may run to t0 + (r + P) W."""
    gate, applied, _ = _gate(pipeline)
    now = {"t": 0.0}
    gate.setpoint(0.0, lambda: applied.append(("sp0", now["t"])), lambda t0, w: None)
    for k in range(1, 5):
        now["t"] = k * W  # the vehicle reached window k's start and the answer arrives
        gate.setpoint(now["t"], lambda k=k: applied.append((f"sp{k}", now["t"])), lambda t0, w: None)
        assert gate.limit_s(False) == pytest.approx((k + 1 + pipeline) * W)
        for step in range(4):  # the vehicle runs on through its window, position ticks of W / 4
            now["t"] = k * W + step * W / 4
            gate.apply_due_setpoints(now["t"])
    assert applied[0] == ("sp0", 0.0)
    for name, at in applied[1:]:
        assert at == pytest.approx((int(name[2:]) + pipeline) * W)
    assert len(applied) == 5 - pipeline


def test_a_command_while_held_waits_for_the_limit():
    """A command received while the vehicle is held is handled at the last tick at or before the limit."""
    gate, applied, _ = _gate(pipeline=1)
    gate.setpoint(0.0, lambda: None, lambda t0, w: None)
    limit = gate.limit_s(False)
    assert limit == pytest.approx(2 * W)
    assert gate.takes_commands()
    gate.command(0.01, limit, 0.01, lambda: applied.append("arm"))
    assert applied == [] and gate.holds_commands
    gate.apply_due_commands(0.07)
    assert applied == []
    gate.apply_due_commands(0.08)
    assert applied == ["arm"] and not gate.holds_commands


def test_a_command_when_not_held_any_more_goes_at_once():
    """Released (limit inf), a command waits for nothing."""
    gate, applied, _ = _gate()
    gate.command(0.3, math.inf, 0.01, lambda: applied.append("mode"))
    assert applied == ["mode"]


def test_window_ends_are_reported_once_each():
    """window_ended is true once per window end reached, and moves the next report on."""
    gate, _, _ = _gate()
    gate.setpoint(0.0, lambda: None, lambda t0, w: None)
    assert not gate.window_ended(0.03)
    assert gate.window_ended(0.04)
    assert not gate.window_ended(0.05)
    assert gate.window_ended(0.13)  # several windows at once: one report
    assert gate.report_s == pytest.approx(0.16)
