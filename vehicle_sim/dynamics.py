"""6-DOF rigid-body quadrotor plant, batch-first (SPEC §2, thesis §3.1 eqs. 3.1-3.20).

Pure numerics: no clocks, no I/O. Every array carries a leading vehicle axis
``n``. World frame ENU, body frame FLU, attitude as a unit Hamilton
quaternion, scalar first (``quat_wxyz``), mapping body to world.

The model, term by term (SPEC §2):

* rotor thrust ``F_i = k w_i^2`` along body +z, reaction torque ``d w_i^2``;
* ``U1 = k sum w_i^2``, ``U2 = k l (w2^2 - w4^2)``, ``U3 = k l (w3^2 - w1^2)``,
  ``U4 = d (w1^2 - w2^2 + w3^2 - w4^2)``, ``W_r = -w1 + w2 - w3 + w4``;
* ``m v_dot = R (0, 0, U1) - m g e3 + F_aero`` with
  ``F_aero = R (-|v_a| C_D v_a)``, ``v_a = R^T (v - w_wind)`` (SPEC §4);
* ``I omega_dot = M - omega x (I omega)``, ``M = (U2, U3, U4) + M_gyro + M_aero``,
  ``M_gyro = -omega x (J_r W_r e3) = (-J_r q W_r, J_r p W_r, 0)``,
  ``M_aero = -C_M (omega - omega_gust)``;
* ``q_dot = q ⊗ (0, omega) / 2``;
* motors: ``w_dot = (w_cmd - w) / tau_m``; armed commands are saturated to
  ``[w_min, w_max]`` by :func:`mix`, the plant clips to ``[0, w_max]``
  (a disarmed motor stops); ``tau_m = 0`` is an ideal motor, whose speed is
  its command from the start of each step (the thesis-conditions airframe);
* ground: a plane at ``ground_z_m`` per vehicle. A vehicle at or below it
  whose net vertical force does not lift it rests there: position on the
  plane, zero velocity and body rates, roll and pitch levelled, yaw kept.

Integration is fixed-step classical RK4 with the rotor commands and the wind
held over the step (zero-order hold), then the quaternion is renormalised
and the ground contact applied.

The state is packed in one ``(n, 17)`` array, stepped by a compiled
per-vehicle RK4 (:func:`rk4_one`, shared by :func:`step_rk4` and the fused
batch step of :mod:`vehicle_sim.fused`); :class:`PlantState` exposes named views.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from geoframes.geodesy import STANDARD_GRAVITY_MPS2
from vehicle_sim.airframe import Airframe

GRAVITY_MPS2 = STANDARD_GRAVITY_MPS2

# Layout of the packed state (columns of the (n, 17) array).
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
OMEGA = slice(10, 13)
ROTOR = slice(13, 17)
STATE_WIDTH = 17


@dataclass
class PlantState:
    """True state of n vehicles; every field is a view into :attr:`packed`.

    Fields (all ``float64``):

    * ``pos_enu_m`` (n, 3) world ENU position;
    * ``vel_enu_mps`` (n, 3) world ENU velocity;
    * ``quat_wxyz`` (n, 4) body FLU -> world ENU, Hamilton, scalar first;
    * ``omega_flu_radps`` (n, 3) body rates p, q, r;
    * ``rotor_radps`` (n, 4) rotor speeds after the motor lag, rotors 1..4
      on +x, +y, -x, -y;
    * ``on_ground`` (n,) bool, resting on the ground plane.
    """

    packed: np.ndarray
    on_ground: np.ndarray

    @property
    def n(self) -> int:
        return self.packed.shape[0]

    @property
    def pos_enu_m(self) -> np.ndarray:
        return self.packed[:, POS]

    @property
    def vel_enu_mps(self) -> np.ndarray:
        return self.packed[:, VEL]

    @property
    def quat_wxyz(self) -> np.ndarray:
        return self.packed[:, QUAT]

    @property
    def omega_flu_radps(self) -> np.ndarray:
        return self.packed[:, OMEGA]

    @property
    def rotor_radps(self) -> np.ndarray:
        return self.packed[:, ROTOR]

    def copy(self) -> PlantState:
        return PlantState(self.packed.copy(), self.on_ground.copy())

    @classmethod
    def at_rest(cls, pos_enu_m: np.ndarray, yaw_enu_rad: np.ndarray | float = 0.0) -> PlantState:
        """n vehicles resting on the ground at ``pos_enu_m`` (n, 3), level, rotors stopped."""
        pos = np.atleast_2d(np.asarray(pos_enu_m, dtype=float))
        n = pos.shape[0]
        yaw = np.broadcast_to(np.asarray(yaw_enu_rad, dtype=float), (n,))
        packed = np.zeros((n, STATE_WIDTH))
        packed[:, POS] = pos
        packed[:, 6] = np.cos(0.5 * yaw)
        packed[:, 9] = np.sin(0.5 * yaw)
        return cls(packed, np.ones(n, dtype=bool))

    @classmethod
    def hovering(cls, pos_enu_m: np.ndarray, params: PlantParams, yaw_enu_rad: np.ndarray | float = 0.0) -> PlantState:
        """n vehicles in the air at ``pos_enu_m``, level, rotors at hover speed."""
        state = cls.at_rest(pos_enu_m, yaw_enu_rad)
        state.packed[:, ROTOR] = hover_rotor_speed_radps(params)[:, None]
        state.on_ground[:] = False
        return state


@dataclass(frozen=True)
class PlantParams:
    """Per-vehicle physical parameters as arrays with a leading vehicle axis."""

    mass_kg: np.ndarray  # (n,)
    inertia_kgm2: np.ndarray  # (n, 3) Ixx, Iyy, Izz
    arm_length_m: np.ndarray  # (n,)
    thrust_coeff: np.ndarray  # (n,) k, N s^2
    drag_coeff: np.ndarray  # (n,) d, N m s^2
    rotor_inertia_kgm2: np.ndarray  # (n,) J_r
    rotor_speed_min_radps: np.ndarray  # (n,)
    rotor_speed_max_radps: np.ndarray  # (n,)
    motor_time_constant_s: np.ndarray  # (n,)
    drag_coeff_body: np.ndarray  # (n, 3) C_D, N s^2/m^2
    rot_damping_nms: np.ndarray  # (n, 3) C_M, N m s/rad
    ground_z_m: np.ndarray  # (n,) height of each vehicle's ground plane, world ENU
    gravity_mps2: float = GRAVITY_MPS2

    @property
    def n(self) -> int:
        return self.mass_kg.shape[0]

    @classmethod
    def from_airframes(cls, airframes: Sequence[Airframe], ground_z_m: np.ndarray | float = 0.0) -> PlantParams:
        """Stack the parameters of one airframe per vehicle."""
        n = len(airframes)

        def col(attr: str) -> np.ndarray:
            return np.array([getattr(a, attr) for a in airframes], dtype=float)

        return cls(
            mass_kg=col("mass_kg"),
            inertia_kgm2=col("inertia_kgm2").reshape(n, 3),
            arm_length_m=col("arm_length_m"),
            thrust_coeff=col("thrust_coeff_n_s2"),
            drag_coeff=col("drag_coeff_nm_s2"),
            rotor_inertia_kgm2=col("rotor_inertia_kgm2"),
            rotor_speed_min_radps=col("rotor_speed_min_radps"),
            rotor_speed_max_radps=col("rotor_speed_max_radps"),
            motor_time_constant_s=col("motor_time_constant_s"),
            drag_coeff_body=col("drag_coeff_body").reshape(n, 3),
            rot_damping_nms=col("rot_damping_nms").reshape(n, 3),
            ground_z_m=np.broadcast_to(np.asarray(ground_z_m, dtype=float), (n,)).copy(),
        )


def hover_rotor_speed_radps(params: PlantParams) -> np.ndarray:
    """(n,) rotor speed at which the four rotors carry the weight: 4 k w^2 = m g."""
    return np.sqrt(params.mass_kg * params.gravity_mps2 / (4.0 * params.thrust_coeff))


@dataclass(frozen=True)
class MixResult:
    """Output of :func:`mix`."""

    rotor_cmd_radps: np.ndarray
    """(n, 4) commanded rotor speeds after saturation."""
    saturated: np.ndarray
    """(n,) bool: at least one rotor hit a limit, the demand was not met."""
    u_achieved: np.ndarray
    """(n, 4) U1..U4 the saturated rotor speeds produce (N, N m, N m, N m)."""


def mix(u: np.ndarray, params: PlantParams) -> MixResult:
    """Invert ``(U1, U2, U3, U4) -> w_i^2`` (SPEC §2) and saturate.

    ``u`` is (n, 4): total thrust U1 (N), roll torque U2, pitch torque U3 and
    yaw torque U4 (N m, FLU body). Squared speeds are clipped to
    ``[w_min^2, w_max^2]``; ``saturated`` says where the demand was not met so
    that controllers can stop integrating (anti-windup).
    """
    u = np.asarray(u, dtype=float)
    k = params.thrust_coeff
    kl = k * params.arm_length_m
    d = params.drag_coeff
    a = u[:, 0] / (4.0 * k)
    b = u[:, 1] / (2.0 * kl)
    c = u[:, 2] / (2.0 * kl)
    e = u[:, 3] / (4.0 * d)
    w_sq = np.empty((u.shape[0], 4))
    w_sq[:, 0] = a - c + e  # rotor 1, +x, clockwise
    w_sq[:, 1] = a + b - e  # rotor 2, +y, counter-clockwise
    w_sq[:, 2] = a + c + e  # rotor 3, -x, clockwise
    w_sq[:, 3] = a - b - e  # rotor 4, -y, counter-clockwise
    lo = (params.rotor_speed_min_radps**2)[:, None]
    hi = (params.rotor_speed_max_radps**2)[:, None]
    clipped = np.clip(w_sq, lo, hi)
    saturated = np.any(clipped != w_sq, axis=1)
    return MixResult(np.sqrt(clipped), saturated, inputs_from_rotor_sq(clipped, params))


def inputs_from_rotor_sq(w_sq: np.ndarray, params: PlantParams) -> np.ndarray:
    """(n, 4) squared rotor speeds -> (n, 4) U1..U4 (SPEC §2, thesis eq. 3.13)."""
    k = params.thrust_coeff
    kl = k * params.arm_length_m
    u = np.empty_like(w_sq)
    u[:, 0] = k * w_sq.sum(axis=1)
    u[:, 1] = kl * (w_sq[:, 1] - w_sq[:, 3])
    u[:, 2] = kl * (w_sq[:, 2] - w_sq[:, 0])
    u[:, 3] = params.drag_coeff * (w_sq[:, 0] - w_sq[:, 1] + w_sq[:, 2] - w_sq[:, 3])
    return u


@njit(cache=True, fastmath=False)
def _derivative_one(
    x,
    cmd,
    inv_mass,
    inv_ix,
    inv_iy,
    inv_iz,
    izy,
    ixz,
    iyx,
    kf,
    arm,
    kd,
    jr,
    inv_tau,
    cdx,
    cdy,
    cdz,
    cmx,
    cmy,
    cmz,
    g,
    wx_e,
    wy_e,
    wz_e,
    gp,
    gq,
    gr,
    out,
):
    """Derivative of one vehicle's 17-state (SPEC §2), free flight; writes ``out``.

    Takes the reciprocals of the mass, the inertias and the motor time constant
    and the inertia differences ``izy = Izz - Iyy``, ``ixz = Ixx - Izz``,
    ``iyx = Iyy - Ixx`` (computed once per step by :func:`rk4_one`): RK4 evaluates this four
    times per step, multiplications instead of ten divisions each.
    """
    vx, vy, vz = x[3], x[4], x[5]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    p, q, r = x[10], x[11], x[12]
    w1, w2, w3, w4 = x[13], x[14], x[15], x[16]
    s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
    u1 = kf * (s1 + s2 + s3 + s4)  # SPEC §2 (thesis eq. 3.13)
    u2 = kf * arm * (s2 - s4)
    u3 = kf * arm * (s3 - s1)
    u4 = kd * (s1 - s2 + s3 - s4)
    w_r = -w1 + w2 - w3 + w4  # net rotor speed about +z

    # Body-to-world rotation R from the quaternion.
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)

    # SPEC §4: v_a = R^T (v - w_wind); F_aero_body = -|v_a| C_D v_a.
    ax_w, ay_w, az_w = vx - wx_e, vy - wy_e, vz - wz_e
    vab_x = r00 * ax_w + r10 * ay_w + r20 * az_w
    vab_y = r01 * ax_w + r11 * ay_w + r21 * az_w
    vab_z = r02 * ax_w + r12 * ay_w + r22 * az_w
    speed = np.sqrt(vab_x * vab_x + vab_y * vab_y + vab_z * vab_z)
    fbx = -speed * cdx * vab_x
    fby = -speed * cdy * vab_y
    fbz = -speed * cdz * vab_z + u1

    out[0] = vx
    out[1] = vy
    out[2] = vz
    # SPEC §2: m v_dot = R (0, 0, U1) + R F_aero_body - m g e3
    out[3] = (r00 * fbx + r01 * fby + r02 * fbz) * inv_mass
    out[4] = (r10 * fbx + r11 * fby + r12 * fbz) * inv_mass
    out[5] = (r20 * fbx + r21 * fby + r22 * fbz) * inv_mass - g

    # q_dot = q ⊗ (0, omega) / 2
    out[6] = 0.5 * (-qx * p - qy * q - qz * r)
    out[7] = 0.5 * (qw * p + qy * r - qz * q)
    out[8] = 0.5 * (qw * q - qx * r + qz * p)
    out[9] = 0.5 * (qw * r + qx * q - qy * p)

    # SPEC §2: I omega_dot = (U2, U3, U4) + M_gyro + M_aero - omega x (I omega),
    # M_gyro = (-J_r q W_r, +J_r p W_r, 0), M_aero = -C_M (omega - omega_gust).
    jw = jr * w_r
    out[10] = (u2 - jw * q - cmx * (p - gp) - izy * q * r) * inv_ix
    out[11] = (u3 + jw * p - cmy * (q - gq) - ixz * r * p) * inv_iy
    out[12] = (u4 - cmz * (r - gr) - iyx * p * q) * inv_iz

    # SPEC §2: first-order motor lag towards the (saturated) command.
    out[13] = (cmd[0] - w1) * inv_tau
    out[14] = (cmd[1] - w2) * inv_tau
    out[15] = (cmd[2] - w3) * inv_tau
    out[16] = (cmd[3] - w4) * inv_tau


@njit(cache=True, inline="always", _nrt=False)
def rk4_one(
    i,
    x0,
    cmd_in,
    mass,
    inertia,
    kf,
    arm,
    kd,
    jr,
    wmax,
    tau,
    cd,
    cm,
    ground_z,
    g,
    wind,
    gust,
    dt,
    was_on_ground,
    x1,
    on_ground,
    scratch,
):
    """RK4 step plus ground contact for vehicle ``i``; writes ``x1[i]`` and ``on_ground[i]``.

    ``scratch`` is a (7, 17) work array. ``x1`` may be ``x0`` and ``on_ground``
    may be ``was_on_ground`` (in-place update, as the fused step does).
    ``tau[i] == 0`` (ideal motors): the step starts with the rotor speeds at the
    (clipped) command and holds them.
    """
    cmd = scratch[0, 0:4]
    k1 = scratch[1]
    k2 = scratch[2]
    k3 = scratch[3]
    k4 = scratch[4]
    xt = scratch[5]
    was = was_on_ground[i]
    for j in range(4):
        c = cmd_in[i, j]
        if c < 0.0:
            c = 0.0
        elif c > wmax[i]:
            c = wmax[i]
        cmd[j] = c
    xi = x0[i]
    inv_tau = 0.0
    if tau[i] > 0.0:
        inv_tau = 1.0 / tau[i]
    else:  # ideal motors: the rotor speeds are the command
        xs = scratch[6]
        for j in range(13):
            xs[j] = xi[j]
        for j in range(4):
            xs[13 + j] = cmd[j]
        xi = xs
    ix, iy, iz = inertia[i, 0], inertia[i, 1], inertia[i, 2]
    args = (
        1.0 / mass[i],
        1.0 / ix,
        1.0 / iy,
        1.0 / iz,
        iz - iy,
        ix - iz,
        iy - ix,
        kf[i],
        arm[i],
        kd[i],
        jr[i],
        inv_tau,
        cd[i, 0],
        cd[i, 1],
        cd[i, 2],
        cm[i, 0],
        cm[i, 1],
        cm[i, 2],
        g,
        wind[i, 0],
        wind[i, 1],
        wind[i, 2],
        gust[i, 0],
        gust[i, 1],
        gust[i, 2],
    )
    _derivative_one(xi, cmd, *args, k1)
    for j in range(17):
        xt[j] = xi[j] + 0.5 * dt * k1[j]
    _derivative_one(xt, cmd, *args, k2)
    for j in range(17):
        xt[j] = xi[j] + 0.5 * dt * k2[j]
    _derivative_one(xt, cmd, *args, k3)
    for j in range(17):
        xt[j] = xi[j] + dt * k3[j]
    _derivative_one(xt, cmd, *args, k4)
    for j in range(17):  # element-wise: safe when x1 is x0
        x1[i, j] = xi[j] + (dt / 6.0) * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])
    qn = np.sqrt(x1[i, 6] ** 2 + x1[i, 7] ** 2 + x1[i, 8] ** 2 + x1[i, 9] ** 2)
    for j in range(6, 10):
        x1[i, j] /= qn

    # Ground contact (SPEC §2): rest on the plane unless thrust lifts the weight.
    z_ground = ground_z[i]
    below = x1[i, 2] <= z_ground
    on_ground[i] = False
    if below or was:
        s = 0.0
        for j in range(13, 17):
            s += x1[i, j] * x1[i, j]
        up = 1.0 - 2.0 * (x1[i, 7] ** 2 + x1[i, 8] ** 2)
        lifts = kf[i] * s * up > mass[i] * g
        if not lifts and (below or x1[i, 2] <= z_ground + 1e-9):
            on_ground[i] = True
            x1[i, 2] = z_ground
            for j in range(3, 6):
                x1[i, j] = 0.0
            for j in range(10, 13):
                x1[i, j] = 0.0
            qw, qx, qy, qz = x1[i, 6], x1[i, 7], x1[i, 8], x1[i, 9]
            yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            x1[i, 6] = np.cos(0.5 * yaw)
            x1[i, 7] = 0.0
            x1[i, 8] = 0.0
            x1[i, 9] = np.sin(0.5 * yaw)
        elif below:
            # Lifting off from below the plane: on the plane, never moving down.
            x1[i, 2] = z_ground
            if x1[i, 5] < 0.0:
                x1[i, 5] = 0.0


@njit(cache=True, _nrt=False)
def _rk4_kernel(
    x0,
    cmd_in,
    mass,
    inertia,
    kf,
    arm,
    kd,
    jr,
    wmax,
    tau,
    cd,
    cm,
    ground_z,
    g,
    wind,
    gust,
    dt,
    was_on_ground,
    x1,
    on_ground,
    scratch,
):
    """RK4 step plus ground contact for every vehicle; writes ``x1`` and ``on_ground``."""
    for i in range(x0.shape[0]):
        rk4_one(
            i,
            x0,
            cmd_in,
            mass,
            inertia,
            kf,
            arm,
            kd,
            jr,
            wmax,
            tau,
            cd,
            cm,
            ground_z,
            g,
            wind,
            gust,
            dt,
            was_on_ground,
            x1,
            on_ground,
            scratch,
        )


def derivative(
    x: np.ndarray,
    rotor_cmd_radps: np.ndarray,
    params: PlantParams,
    wind_enu_mps: np.ndarray | None = None,
    omega_gust_flu_radps: np.ndarray | None = None,
) -> np.ndarray:
    """Time derivative (n, 17) of the packed state in free flight (SPEC §2).

    Not used on the hot path (the RK4 kernel calls the per-vehicle version
    directly); exposed for tests and linearisation.
    """
    n = x.shape[0]
    wind = np.zeros((n, 3)) if wind_enu_mps is None else np.asarray(wind_enu_mps, dtype=float)
    gust = np.zeros((n, 3)) if omega_gust_flu_radps is None else np.asarray(omega_gust_flu_radps, dtype=float)
    out = np.empty((n, STATE_WIDTH))
    for i in range(n):
        ix, iy, iz = params.inertia_kgm2[i]
        _derivative_one(
            np.ascontiguousarray(x[i], dtype=float),
            np.asarray(rotor_cmd_radps[i], dtype=float),
            1.0 / params.mass_kg[i],
            1.0 / ix,
            1.0 / iy,
            1.0 / iz,
            iz - iy,
            ix - iz,
            iy - ix,
            params.thrust_coeff[i],
            params.arm_length_m[i],
            params.drag_coeff[i],
            params.rotor_inertia_kgm2[i],
            _inverse_or_zero(params.motor_time_constant_s[i]),
            params.drag_coeff_body[i, 0],
            params.drag_coeff_body[i, 1],
            params.drag_coeff_body[i, 2],
            params.rot_damping_nms[i, 0],
            params.rot_damping_nms[i, 1],
            params.rot_damping_nms[i, 2],
            params.gravity_mps2,
            wind[i, 0],
            wind[i, 1],
            wind[i, 2],
            gust[i, 0],
            gust[i, 1],
            gust[i, 2],
            out[i],
        )
    return out


def step_rk4(
    state: PlantState,
    rotor_cmd_radps: np.ndarray,
    params: PlantParams,
    dt_s: float,
    wind_enu_mps: np.ndarray | None = None,
    omega_gust_flu_radps: np.ndarray | None = None,
    out: PlantState | None = None,
) -> PlantState:
    """One fixed RK4 step of length ``dt_s`` plus ground contact (SPEC §2).

    ``rotor_cmd_radps`` (n, 4) is held over the step and clipped to
    ``[0, w_max]`` (0 is a disarmed, stopped rotor; :func:`mix` applies the
    armed idle ``w_min``); ``wind_enu_mps`` (n, 3) total wind in world ENU
    and ``omega_gust_flu_radps`` (n, 3) rotational gusts (FLU) default to
    calm air. Returns the new state; the input state is not modified. Pass
    ``out`` (a state of the same n, not ``state`` itself) to reuse its
    buffers on a hot loop.
    """
    n = state.n
    if out is None:
        out = PlantState(np.empty((n, STATE_WIDTH)), np.empty(n, dtype=bool))
    wind = _ZEROS3.get(n) if wind_enu_mps is None else wind_enu_mps
    gust = _ZEROS3.get(n) if omega_gust_flu_radps is None else omega_gust_flu_radps
    _rk4_kernel(
        state.packed,
        np.ascontiguousarray(rotor_cmd_radps, dtype=float),
        params.mass_kg,
        params.inertia_kgm2,
        params.thrust_coeff,
        params.arm_length_m,
        params.drag_coeff,
        params.rotor_inertia_kgm2,
        params.rotor_speed_max_radps,
        params.motor_time_constant_s,
        params.drag_coeff_body,
        params.rot_damping_nms,
        params.ground_z_m,
        params.gravity_mps2,
        np.ascontiguousarray(wind, dtype=float),
        np.ascontiguousarray(gust, dtype=float),
        float(dt_s),
        state.on_ground,
        out.packed,
        out.on_ground,
        _SCRATCH,
    )
    return out


_SCRATCH = np.empty((7, STATE_WIDTH))  # RK4 work array (the kernel is not re-entrant across threads)


def _inverse_or_zero(tau_s: float) -> float:
    """1 / tau, or 0 for an ideal motor (tau 0: no lag; :func:`derivative` then gives the rotors no rate)."""
    return 1.0 / tau_s if tau_s > 0.0 else 0.0


class _ZeroCache:
    """Read-only (n, 3) zero arrays, one per n, for calm-air defaults."""

    def __init__(self) -> None:
        self._by_n: dict[int, np.ndarray] = {}

    def get(self, n: int) -> np.ndarray:
        arr = self._by_n.get(n)
        if arr is None:
            arr = np.zeros((n, 3))
            arr.setflags(write=False)
            self._by_n[n] = arr
        return arr


_ZEROS3 = _ZeroCache()
