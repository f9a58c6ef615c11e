"""Separation guard: predict the closest approach of every vehicle pair and decide hold / fly / land.

Pure: positions and velocities in, a decision out; no I/O, no clock (the
caller passes mission time).

Prediction along the plan (while the formation flies): the ground station
rolls the coordinator forward over the horizon and asks how close the
*references* (the recent ones and the plan) come, less how far each vehicle
is off that path
(:func:`predicted_min_separation_planned`). A straight-line extrapolation
of two vehicles the coordinator is steering past each other predicts a
collision that the plan avoids (the thesis's 5-vehicle start did that twice
per flight), and holding them then is itself the hazard: references that
stop dead. The guard holds only when both predictions fall below the safety
distance (a stale or lagging position can make the planned one pessimistic
too). Otherwise (holding, or no plan) the straight line alone decides:

Prediction (constant velocity over a horizon ``h``): for vehicles ``i, j``
with horizontal relative position ``dp = p_i - p_j`` and velocity
``dv = v_i - v_j`` the distance ``|dp + dv t|`` is smallest over
``t in [0, h]`` at ``t* = clamp(-dp.dv / |dv|^2, 0, h)``. The separation is
horizontal, as ``formation.safety_distance_m`` (the coordinator works on the
horizontal projection, SPEC §5).

Rule (documented in docs/mission-format.md, ``[formation]``):

* FLY -> HOLD when the predicted minimum separation falls below
  ``safety_distance_m``: every vehicle holds its current position and the
  coordinator is frozen.
* HOLD -> FLY once the predicted separation (of the holding vehicles) has
  been at least ``safety_distance_m * (1 + RESUME_MARGIN)`` for
  ``resume_after_s``.
* The ``max_holds``-th hold is final: LAND (the formation is abandoned,
  every vehicle lands where it is).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

RESUME_MARGIN = 0.1
"""Hysteresis: resume only with 10 % more than the safety distance."""

PLAN_STEPS = 10
"""Steps of the coordinator roll-out over the horizon for the planned prediction."""

RECOVERY_S = 0.5
"""How long a vehicle's velocity error is assumed to carry it off its reference before its
position loop pulls it back, s (PX4's and vehicle-sim's position loops: time constants ~0.3 s).
Used where there is no latency to allow for (the in-process simulator): a vehicle's tracking
margin is then its position error plus its velocity error times ``min(horizon, RECOVERY_S)``."""

LAG_WINDOW_S = 0.5
"""Over MAVLink a vehicle's reported position lags the reference just sent (link latency plus
tracking lag: 200 ms of delay at 2 m/s is 0.4 m). The ground station keeps the references of
the last LAG_WINDOW_S and takes a vehicle's margin as its distance to the nearest of them (off
the path, not behind on it), and the path as those references followed by the plan."""


def predicted_min_separation(pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray,
                             horizon_s: float) -> tuple[float, int, int]:
    """Smallest horizontal pair distance over ``[0, horizon_s]`` at constant velocity, and the pair.

    ``pos_enu_m``, ``vel_enu_mps``: (n, 2) or (n, 3) world ENU (only x, y are used); a vehicle
    without a valid estimate (a non-finite distance) is not judged here. Returns
    ``(inf, -1, -1)`` for fewer than two vehicles.
    """
    p = np.asarray(pos_enu_m, dtype=float)[:, :2]
    if len(p) < 2:
        return float("inf"), -1, -1
    d, i, j = _predicted(p[None], np.asarray(vel_enu_mps, dtype=float)[:, :2][None], horizon_s)
    return float(d[0]), int(i[0]), int(j[0])


def grouped_predicted_separation(pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray, horizon_s: float) -> np.ndarray:
    """(S,) :func:`predicted_min_separation` of ``S`` formations of ``m`` vehicles at once:
    ``(S, m, 2)`` or ``(S, m, 3)`` world ENU positions and velocities (inf below two vehicles)."""
    p = np.asarray(pos_enu_m, float)[..., :2]
    S, m, _ = p.shape
    if m < 2:
        return np.full(S, np.inf)
    return _predicted(p, np.asarray(vel_enu_mps, float)[..., :2], horizon_s)[0]


def _predicted(p: np.ndarray, v: np.ndarray, horizon_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S,) closest approaches at constant velocity and their pairs ``i < j`` (the first minimum in
    row-major order) of (S, m, 2) positions and velocities, ``m >= 2``.

    For vehicles ``i, j`` with ``dp = p_i - p_j`` and ``dv = v_i - v_j`` the distance
    ``|dp + dv t|`` is smallest over ``[0, h]`` at ``t* = clamp(-dp.dv / |dv|^2, 0, h)``.
    """
    S = p.shape[0]
    d = np.empty(S)
    ij = np.empty((2, S), np.int64)
    _predicted_kernel(np.ascontiguousarray(p, float), np.ascontiguousarray(v, float), max(float(horizon_s), 0.0), d, ij)
    return d, ij[0], ij[1]


@njit(cache=True)
def _predicted_kernel(p, v, horizon_s, d_out, ij_out):
    """:func:`_predicted` into ``d_out`` (S,) and ``ij_out`` (2, S): every pair ``i < j`` in
    row-major order, a non-finite distance counted as infinite, ``(inf, 0, 0)`` when none is finite."""
    S, m = p.shape[0], p.shape[1]
    for s in range(S):
        best, bi, bj = np.inf, 0, 0
        for i in range(m):
            for j in range(i + 1, m):
                dpx, dpy = p[s, i, 0] - p[s, j, 0], p[s, i, 1] - p[s, j, 1]
                dvx, dvy = v[s, i, 0] - v[s, j, 0], v[s, i, 1] - v[s, j, 1]
                dv2 = dvx * dvx + dvy * dvy
                t = -(dpx * dvx + dpy * dvy) / dv2 if dv2 > 0.0 else 0.0
                t = min(max(t, 0.0), horizon_s) if t == t else t
                x, y = dpx + dvx * t, dpy + dvy * t
                d = math.sqrt(x * x + y * y)
                if d < best:
                    best, bi, bj = d, i, j
        d_out[s], ij_out[0, s], ij_out[1, s] = best, bi, bj


def predicted_min_separation_planned(ref_path_xy_m: np.ndarray, tracking_margin_m: np.ndarray,
                                     obstacles_xy_m: np.ndarray | None = None) -> tuple[float, int, int]:
    """Smallest horizontal pair separation of vehicles that follow planned references, and the pair.

    ``ref_path_xy_m``: (k, n, 2) world ENU reference positions of the n vehicles at k instants
    over the horizon (the coordinator's plan; the ground station puts the recent references
    first). ``tracking_margin_m``: (n,) how far each vehicle may be off that path over the
    horizon (see LAG_WINDOW_S and RECOVERY_S): a pair is then at least
    ``|r_i(t) - r_j(t)| - m_i - m_j`` apart. ``obstacles_xy_m``: (m, 2) fixed points (lost
    vehicles hovering), indices n..n+m-1, margin 0. A pair whose separation is not finite is not
    judged. ``(inf, -1, -1)`` for fewer than two. :func:`grouped_path_separation` of one formation.
    """
    path = np.asarray(ref_path_xy_m, dtype=float)[..., :2]
    margin = np.asarray(tracking_margin_m, dtype=float).reshape(-1)
    if obstacles_xy_m is not None and len(obstacles_xy_m):
        obs = np.asarray(obstacles_xy_m, dtype=float).reshape(-1, np.asarray(obstacles_xy_m).shape[-1])[:, :2]
        path = np.concatenate([path, np.broadcast_to(obs, (path.shape[0], *obs.shape))], axis=1)
        margin = np.concatenate([margin, np.zeros(len(obs))])
    if path.shape[1] < 2:
        return float("inf"), -1, -1
    d, i, j = _path_separation(path[:, None], margin[None], True)
    return float(d[0]), int(i[0]), int(j[0])


def grouped_path_separation(path_xy_m: np.ndarray, margin_m: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per formation, the closest approach of two masses along ``path_xy_m`` (k, S, m, 2) less both
    masses' ``margin_m`` (S, m): ``((S,) m, (S,) i, (S,) j)``, ``i < j`` the pair.

    Over the pairs ``(i, j)``, ``i != j``: ``min_k |p_k,i - p_k,j| - margin_i - margin_j``; the
    first minimum in row-major ``(i, j)`` order, as numpy's ``argmin`` over the flattened
    (m, m) matrix with an infinite diagonal gives it (inf, 0, 0 without a pair). A NaN
    propagates (the formation's figure is NaN, its pair the first NaN's).
    """
    return _path_separation(path_xy_m, margin_m, False)


def _path_separation(path_xy_m, margin_m, finite_only: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    path = np.ascontiguousarray(path_xy_m, dtype=float)
    margin = np.ascontiguousarray(margin_m, dtype=float)
    S = path.shape[1]
    d, i, j = np.empty(S), np.empty(S, np.int64), np.empty(S, np.int64)
    _path_separation_kernel(path, margin, finite_only, d, i, j)
    return d, i, j


@njit(cache=True)
def _path_separation_kernel(path, margin, finite_only, out_d, out_i, out_j):
    """:func:`grouped_path_separation` into ``out_*``; with ``finite_only`` a pair whose figure is not
    finite counts as infinitely far apart (:func:`predicted_min_separation_planned`)."""
    n_k, n_s, m = path.shape[0], path.shape[1], path.shape[2]
    for s in range(n_s):
        best = np.inf
        bi = 0
        bj = 0
        nan_seen = False
        for i in range(m):
            for j in range(m):
                if i == j or nan_seen:
                    continue
                dm = np.inf
                for k in range(n_k):
                    h = math.hypot(path[k, s, i, 0] - path[k, s, j, 0], path[k, s, i, 1] - path[k, s, j, 1])
                    if h < dm or h != h:  # a NaN propagates, as np.min
                        dm = h
                        if h != h:
                            break
                v = dm - margin[s, i] - margin[s, j]
                if finite_only and not math.isfinite(v):
                    v = np.inf
                if v != v:  # argmin: the first NaN
                    best, bi, bj, nan_seen = v, i, j, True
                elif v < best:
                    best, bi, bj = v, i, j
        out_d[s] = best
        out_i[s] = min(bi, bj)
        out_j[s] = max(bi, bj)


class GuardAction(enum.Enum):
    FLY = "fly"
    HOLD = "hold"
    LAND = "land"


@dataclass(frozen=True)
class GuardConfig:
    safety_distance_m: float
    horizon_s: float = 1.0
    resume_after_s: float = 1.0
    max_holds: int = 3


@dataclass(frozen=True)
class GuardDecision:
    action: GuardAction
    changed: bool
    """True on the update that switched to ``action``."""
    separation_m: float
    pair: tuple[int, int]
    reason: str = ""


class SeparationGuard:
    """The FLY/HOLD/LAND state machine of the module docstring (indices are the caller's)."""

    def __init__(self, config: GuardConfig) -> None:
        self.config = config
        self.action = GuardAction.FLY
        self.holds = 0
        self._clear_since_s: float | None = None

    def update(self, t_s: float, pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray,
               labels: list[int] | None = None,
               planned: tuple[float, int, int] | Callable[[], tuple[float, int, int] | None] | None = None,
               ) -> GuardDecision:
        """One decision. The prediction is constant velocity (:func:`predicted_min_separation`);
        with ``planned`` (one made along the coordinator's plan,
        :func:`predicted_min_separation_planned`, same indices as ``labels``) the larger of the
        two counts: a real conflict shows in both, while each alone is pessimistic in its own way
        (straight lines where the plan curves; stale or lagging positions against the plan).

        ``planned`` may be a function computing it: it is then called only when the decision
        depends on it (flying, and the straight-line prediction below the safety distance), since
        a roll-out of the plan costs several coordinator steps. ``separation_m`` is then the
        straight-line figure whenever that alone already clears the safety distance."""
        c = self.config
        sep, i, j = predicted_min_separation(pos_enu_m, vel_enu_mps, c.horizon_s)
        if callable(planned):
            planned = planned() if self.action is GuardAction.FLY and sep < c.safety_distance_m else None
        if planned is not None and planned[0] > sep:
            sep, i, j = planned
        name = (lambda k: str(labels[k]) if labels is not None else str(k))
        previous = self.action
        reason = ""
        if self.action is GuardAction.FLY and sep < c.safety_distance_m:
            self.holds += 1
            self.action = GuardAction.LAND if self.holds >= c.max_holds else GuardAction.HOLD
            self._clear_since_s = None
            reason = (f"separation guard: vehicles {name(i)} and {name(j)} predicted {sep:.2f} m apart within "
                      f"{c.horizon_s:g} s, below the safety distance {c.safety_distance_m:g} m; "
                      + ("holding every vehicle at its position" if self.action is GuardAction.HOLD
                         else f"hold {self.holds} of {c.max_holds}: landing the formation"))
        elif self.action is GuardAction.HOLD:
            if sep >= c.safety_distance_m * (1.0 + RESUME_MARGIN):
                if self._clear_since_s is None:
                    self._clear_since_s = t_s
                if t_s - self._clear_since_s >= c.resume_after_s:
                    self.action = GuardAction.FLY
                    reason = (f"separation guard: predicted separation {sep:.2f} m clear for "
                              f"{c.resume_after_s:g} s; resuming the formation")
            else:
                self._clear_since_s = None
        pair = (i, j) if labels is None or i < 0 else (labels[i], labels[j])
        return GuardDecision(self.action, self.action is not previous, sep, pair, reason)
