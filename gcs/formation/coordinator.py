"""The ground station's formation: one virtual structure, stepped by the compiled law (pure).

:class:`Coordinator` holds the state of one formation's virtual masses (:class:`CoordinatorState`,
world ENU horizontal, ``(n, 2)`` arrays) and advances it with :func:`gcs.formation.law.grouped_step`
as a batch of one formation: the law of SPEC §5 (thesis §4) is defined there, once. No clock, no
I/O: the caller passes the step length ``dt_s`` and the target. Vehicles lost and found change the
active set (:meth:`Coordinator.drop`, :meth:`Coordinator.add`); the others re-space to the new
``d_near`` (thesis eq. 4.4).

The altitude profile (:func:`gcs.formation.profile.quintic_profile`) is separate from the
horizontal law; :func:`formation_reference` combines the two into what every vehicle is sent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.formation.law import GroupedState, GroupedStep, StageInfo, clip_xy, grouped_law, grouped_rollout, grouped_step
from gcs.formation.metrics import formation_metrics
from gcs.formation.params import CoordinatorParams, d_near_m
from gcs.formation.safety import predicted_min_separation_planned

__all__ = [
    "Coordinator",
    "CoordinatorState",
    "FormationReference",
    "formation_reference",
    "warm_up_compiled",
]


@dataclass
class CoordinatorState:
    """State of the virtual masses, world ENU horizontal. Shapes (n, 2) and (n,)."""

    pos_xy_m: np.ndarray
    """(n, 2) virtual-mass positions, m."""
    vel_xy_mps: np.ndarray
    """(n, 2) virtual-mass velocities, m/s."""
    acc_xy_mps2: np.ndarray
    """(n, 2) virtual-mass accelerations, m/s^2."""
    active: np.ndarray
    """(n,) bool: mass takes part in the formation (False: dropped; frozen, zero velocity)."""

    @classmethod
    def at_rest(cls, pos_enu_m, active=None) -> CoordinatorState:
        """Masses at rest at measured positions ((n, 2) or (n, 3) ENU; z ignored)."""
        pos = np.array(pos_enu_m, dtype=float, ndmin=2)
        if pos.ndim != 2 or pos.shape[1] not in (2, 3):
            raise ValueError(f"pos_enu_m: expected shape (n, 2) or (n, 3), got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("pos_enu_m: must be finite")
        n = pos.shape[0]
        act = np.ones(n, bool) if active is None else np.array(active, dtype=bool).reshape(n)
        return cls(pos[:, :2].copy(), np.zeros((n, 2)), np.zeros((n, 2)), act)

    @property
    def n(self) -> int:
        return self.pos_xy_m.shape[0]

    def copy(self) -> CoordinatorState:
        return CoordinatorState(
            self.pos_xy_m.copy(), self.vel_xy_mps.copy(), self.acc_xy_mps2.copy(), self.active.copy()
        )

    def grouped(self) -> GroupedState:
        """This formation as a batch of one, ``(1, n, 2)`` views of its arrays."""
        return GroupedState(self.pos_xy_m[None], self.vel_xy_mps[None], self.acc_xy_mps2[None], self.active[None])


@dataclass(frozen=True)
class FormationReference:
    """Reference for every vehicle at one instant, world ENU. Shapes (n, 3) / (n,)."""

    pos_enu_m: np.ndarray
    """(n, 3) position, m: virtual mass x, y and the altitude profile z."""
    vel_enu_mps: np.ndarray
    """(n, 3) velocity, m/s."""
    acc_enu_mps2: np.ndarray
    """(n, 3) acceleration, m/s^2."""
    yaw_enu_rad: np.ndarray
    """(n,) yaw, rad (ENU: from east, counter-clockwise)."""
    yaw_rate_enu_radps: np.ndarray
    """(n,) yaw rate, rad/s (0: yaw is held constant, SPEC §5)."""
    active: np.ndarray
    """(n,) bool: vehicle is in the formation."""
    s: np.ndarray | None
    """(n,) sigmoid s_i (1 far, 0 near; NaN if inactive), for logging (None from :meth:`Coordinator.setpoints`)."""
    k_coord: np.ndarray | None
    """(n,) coordination spring coefficient, N/m, for logging (None: see ``s``)."""
    d_c_m: np.ndarray | None
    """(n,) coordination rest length, m, for logging (None: see ``s``)."""
    stage: np.ndarray | None
    """(n,) int8 :class:`gcs.formation.law.Stage` values (0 inactive), for logging (None: see ``s``)."""
    neighbours: np.ndarray | None
    """(n, 2) neighbour indices (-1 none), for drawing springs (None: see ``s``)."""


def formation_reference(
    state: CoordinatorState,
    info: StageInfo | None,
    altitude: tuple,
    yaw_enu_rad,
) -> FormationReference:
    """Combine the horizontal state with an altitude triple ``(z, zdot, zddot)``
    (each broadcastable to (n,), e.g. from :func:`gcs.formation.profile.quintic_profile`) and a yaw
    (scalar or (n,), held constant). ``info`` None: the stage fields are None."""
    n = state.n
    out = []
    for xy, c in zip((state.pos_xy_m, state.vel_xy_mps, state.acc_xy_mps2), altitude):
        a = np.empty((n, 3))  # filled in place: a third of the cost of column_stack at 50 Hz
        a[:, :2] = xy
        a[:, 2] = c  # broadcasts a scalar or (n,)
        out.append(a)
    pos, vel, acc = out
    yaw = np.empty(n)
    yaw[:] = yaw_enu_rad
    return FormationReference(
        pos_enu_m=pos,
        vel_enu_mps=vel,
        acc_enu_mps2=acc,
        yaw_enu_rad=yaw,
        yaw_rate_enu_radps=np.zeros(n),
        active=state.active.copy(),
        s=None if info is None else info.s,
        k_coord=None if info is None else info.k_coord,
        d_c_m=None if info is None else info.d_c_m,
        stage=None if info is None else info.stage,
        neighbours=None if info is None else info.neighbours,
    )


def warm_up_compiled(params: CoordinatorParams) -> None:
    """Compile (or load from numba's cache) the kernels the ground station flies with, now: the
    law's step and roll-out, the formation metrics and the planned separation.

    Seconds on a fresh checkout: a ground station calls it before it flies, so the first
    formation step (or separation check) does not stall the setpoint stream.
    """
    start = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    c = Coordinator(params, start)
    c.step(0.02, (10.0, 10.0))
    _ = c.info  # the stage info of a step
    path = c.rollout(0.1, (10.0, 10.0), 2)
    formation_metrics(start, (10.0, 10.0), params.d_targ, vel_xy_mps=np.zeros_like(start))
    predicted_min_separation_planned(path, np.zeros(3), np.zeros((1, 2)))


class Coordinator:
    """Holds a :class:`CoordinatorState` and advances it with the compiled law. No clock, no I/O.

    ``Coordinator(params, start_pos_enu_m)`` puts the masses at rest at the
    vehicles' measured positions ((n, 2) or (n, 3) ENU, z ignored).
    """

    def __init__(self, params: CoordinatorParams, start_pos_enu_m, *, active=None, target_xy_m=(0.0, 0.0)) -> None:
        """``target_xy_m`` only sets the stage info reported before the first step."""
        if not isinstance(params, CoordinatorParams):
            raise TypeError("params: must be a CoordinatorParams")
        self.params = params
        self.state = CoordinatorState.at_rest(start_pos_enu_m, active)
        self._target_xy_m = target_xy_m
        self._last: GroupedStep | None = None  # the most recent step (None: none yet)
        self._info: StageInfo | None = None

    @property
    def n(self) -> int:
        return self.state.n

    @property
    def n_active(self) -> int:
        return int(self.state.active.sum())

    @property
    def d_near_m(self) -> float:
        """Current neighbour chord for the active vehicles, m (eq. 4.4)."""
        return d_near_m(self.params.d_targ, self.n_active)

    @property
    def info(self) -> StageInfo:
        """Stage info of the most recent step (evaluated at its start; before the first step, the
        law at the start state). Worked out when asked for: the log records it at 10 Hz."""
        if self._info is None:
            law = self._last
            if law is None:
                law = grouped_law(self.state.copy().grouped(), self.params, 1.0, self._target_xy_m)
            self._info = law.stage_info(0)
        return self._info

    @property
    def last_jerk_xy_mps3(self) -> np.ndarray:
        """(n, 2) constant jerk of the most recent step, m/s^3 (zeros before the first)."""
        if self._last is None:
            return np.zeros((self.state.n, 2))
        return self._last.jerk_xy_mps3[0]

    def step(self, dt_s: float, target_xy_m, target_vel_xy_mps=None) -> CoordinatorState:
        """Advance by ``dt_s`` s towards the target (ENU x, y in m; moving at ``target_vel_xy_mps``
        m/s, None: at rest). Returns the new state. One compiled call (``bench/coordinator.py``:
        tens of microseconds a step at n = 5; at 20x real time a 50 Hz ground station has 1 ms per
        setpoint tick). ``dt_s`` must be a finite number > 0 (``ValueError``)."""
        st = self.state
        r = grouped_step(st.grouped(), self.params, dt_s, target_xy_m, target_vel_xy_mps)
        self._last, self._info = r, None
        new = r.state
        self.state = CoordinatorState(
            pos_xy_m=new.pos_xy_m[0],
            vel_xy_mps=new.vel_xy_mps[0],
            acc_xy_mps2=new.acc_xy_mps2[0],
            active=st.active.copy(),
        )
        return self.state

    def rollout(self, dt_s: float, target_xy_m, steps: int) -> np.ndarray:
        """Positions of the masses over ``steps`` further steps of ``dt_s`` from the current state,
        which stays as it is: ``(steps + 1, n, 2)`` ENU m, the current positions first.

        One compiled call (:func:`gcs.formation.law.grouped_rollout`, the same numbers as
        :meth:`step` step by step): the separation guard rolls the plan out several times a second.
        """
        return grouped_rollout(self.state.grouped(), self.params, dt_s, target_xy_m, int(steps))[:, 0]

    def _check_index(self, index: int) -> int:
        i = int(index)
        if not 0 <= i < self.n:
            raise ValueError(f"index: {index} out of range 0..{self.n - 1}")
        return i

    def drop(self, index: int) -> None:
        """Remove vehicle ``index`` (lost): its mass freezes with zero velocity and
        acceleration; the others re-space to the new ``d_near``."""
        i = self._check_index(index)
        self.state.active[i] = False
        self.state.vel_xy_mps[i] = 0.0
        self.state.acc_xy_mps2[i] = 0.0

    def add(self, index: int, pos_enu_m, vel_enu_mps=None) -> None:
        """(Re-)add vehicle ``index`` with its mass at its measured position (ENU, m;
        z ignored) and velocity (m/s, default 0; clipped to ``v_max_mps``), zero acceleration."""
        i = self._check_index(index)
        pos = np.asarray(pos_enu_m, float).reshape(-1)[:2]
        vel = np.zeros(2) if vel_enu_mps is None else np.asarray(vel_enu_mps, float).reshape(-1)[:2]
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            raise ValueError("pos_enu_m / vel_enu_mps: must be finite")
        self.state.pos_xy_m[i] = pos
        self.state.vel_xy_mps[i] = clip_xy(float(vel[0]), float(vel[1]), self.params.v_max_mps)
        self.state.acc_xy_mps2[i] = 0.0
        self.state.active[i] = True

    def reference(self, altitude: tuple, yaw_enu_rad) -> FormationReference:
        """Reference at the current state with the given altitude triple and yaw."""
        return formation_reference(self.state, self.info, altitude, yaw_enu_rad)

    def setpoints(self, altitude: tuple, yaw_enu_rad) -> FormationReference:
        """:meth:`reference` without its stage info (``s``, ``k_coord``, ``d_c_m``, ``stage`` and
        ``neighbours`` are None): what the setpoint stream needs, without re-evaluating the law."""
        return formation_reference(self.state, None, altitude, yaw_enu_rad)
