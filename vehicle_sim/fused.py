"""Fused multi-rate stepping kernel: many physics steps of a batch in one compiled call.

The step-by-step path of :meth:`vehicle_sim.sim.VehicleBatch.step` is a loop over
physics steps, each calling the position kernel (every ``pos_div`` steps), the
attitude kernel and mixer (every ``att_div`` steps), the Dryden wind and RK4
as separate compiled calls with numpy glue in between. :func:`fused_steps`
runs the same sequence for ``n_steps`` steps inside one compiled call, from
the same per-vehicle functions (:func:`~vehicle_sim.control.kernels.position_one`,
:func:`~vehicle_sim.control.kernels.attitude_one`,
:func:`~vehicle_sim.wind.wind_step_one`, :func:`~vehicle_sim.dynamics.rk4_one`),
so the result is bit-for-bit that of the step-by-step path.

Within one call the vehicles are independent (every input that couples them,
the reference and the wind tuning, is held for the call), so the loop runs
vehicle by vehicle, each through all its steps: the state of one vehicle stays
in cache. Per step ``k = k0 + s``, in this order (SPEC §2-§4 multi-rate loop):
position controller if ``k % pos_div == 0``, attitude controller and mixer if
``k % att_div == 0``, one Dryden gust step (``dryden``; noise ``noise[s]``,
yaw from the state before the step), one RK4 step plus ground contact, in
place. Without ``dryden`` the plant sees the fixed ``wind``/``gust`` arrays.

The caller (the batch) keeps the Dryden retuning in Python: it splits the
steps so that a retune check only ever falls on the first step of a call
(:meth:`vehicle_sim.wind.DrydenWind.begin_steps`).
"""

from __future__ import annotations

from numba import njit

from geoframes.frames import euler_from_quat_one
from vehicle_sim.control.kernels import attitude_one, position_one
from vehicle_sim.dynamics import rk4_one
from vehicle_sim.wind import wind_step_one


# No reference counting (``_nrt=False``; nothing here allocates): the per-vehicle functions are
# inlined with some twenty array arguments each, and numba's refcount pruning would leave an atomic
# incref/decref pair per argument per step, which costs more than the arithmetic.
@njit(cache=True, _nrt=False)
def fused_steps(
    n_steps,
    k0,
    pos_div,
    att_div,
    use_pid,
    flat_ff,
    armed,
    saturated,
    x,
    on_ground,
    ref_pos,
    ref_vel,
    ref_acc,
    ref_yaw,
    ref_jerk,
    ref_snap,
    ib_pos,
    ib_pos_chi,
    pid_pos,
    pid_pos_chi,
    mass_b,
    limits,
    g_b,
    pos_dt,
    ib_att,
    fcoef,
    filt,
    att_ref,
    ib_att_chi,
    pid_att,
    pid_att_chi,
    inertia_jr,
    mixer,
    motor_tau,
    rotor_prev,
    att_dt,
    thrust_sp,
    att_sp,
    fb,
    torque_sp,
    rotor_cmd,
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
    dt,
    dryden,
    wind_state,
    noise,
    coef,
    mean_enu,
    cos_h,
    sin_h,
    heading,
    wind,
    gust,
    uvw,
    scratch,
):
    """Advance every vehicle ``n_steps`` physics steps from step ``k0``, all arrays updated in place.

    Arguments in groups: rates; per-vehicle flags and the packed plant state
    ``x`` (n, 17) with ``on_ground``; the reference (held; the attitude steps
    evaluate its acceleration ``tau = (k % pos_div) dt`` after the position step
    from its jerk and snap, SPEC §3.4); the position controller's bank arrays
    (:class:`~vehicle_sim.control.kernels.ControllerBank`), the attitude
    controller's; the held setpoints, their feedback part and the rotor commands; the plant
    parameters (:class:`~vehicle_sim.dynamics.PlantParams`) and ``dt``; the wind
    (``dryden`` and the :meth:`~vehicle_sim.wind.DrydenWind.kernel_arrays`,
    ``noise`` (n_steps, n, 4), the (n, 3) ``wind``/``gust`` the plant sees,
    written each step when ``dryden``, and ``uvw`` scratch); ``scratch``
    (n, 7, 17) RK4 work rows.
    """
    n = x.shape[0]
    for i in range(n):
        work = scratch[i]
        for s in range(n_steps):
            k = k0 + s
            if k % pos_div == 0:
                position_one(
                    i,
                    use_pid,
                    armed,
                    on_ground,
                    saturated,
                    x,
                    ref_pos,
                    ref_vel,
                    ref_acc,
                    ref_yaw,
                    ib_pos,
                    ib_pos_chi,
                    pid_pos,
                    pid_pos_chi,
                    mass_b,
                    limits,
                    g_b,
                    pos_dt,
                    thrust_sp,
                    att_sp,
                    fb,
                )
            if k % att_div == 0:
                attitude_one(
                    i,
                    use_pid,
                    flat_ff,
                    armed,
                    on_ground,
                    saturated,
                    x,
                    att_sp,
                    fb,
                    ref_acc,
                    ref_jerk,
                    ref_snap,
                    (k % pos_div) * dt,
                    g_b,
                    mass_b,
                    ib_att,
                    fcoef,
                    filt,
                    att_ref,
                    ib_att_chi,
                    pid_att,
                    pid_att_chi,
                    inertia_jr,
                    mixer,
                    motor_tau,
                    rotor_prev,
                    att_dt,
                    torque_sp,
                    rotor_cmd,
                )
            if dryden:
                yaw = euler_from_quat_one(x[i, 6], x[i, 7], x[i, 8], x[i, 9])[2]
                wind_step_one(
                    i, wind_state, noise[s], coef, mean_enu, cos_h, sin_h, True, heading, yaw, wind, gust, uvw
                )
            rk4_one(
                i,
                x,
                rotor_cmd,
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
                on_ground,
                x,
                on_ground,
                work,
            )
