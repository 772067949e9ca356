/* integrate.cl: velocity Verlet for translation and rotation (second order in dt for forces that
 * depend on positions only).
 *
 *   kick_drift: v(t+dt/2) = v(t) + dt/2 a(t);  x(t+dt) = x(t) + dt v(t+dt/2)
 *               and the velocities the next force evaluation uses, predicted to t+dt:
 *               v*(t+dt) = v(t+dt/2) + dt/2 a(t)  (likewise for w)
 *   [forces at x(t+dt) with v*, w*]
 *   kick:       v(t+dt) = v(t+dt/2) + dt/2 a(t+dt)
 *
 * a = F/m + g, dw/dt = T/I with I = 2/5 m R^2 (SPHERE_INERTIA) (spheres; the inertia tensor is isotropic, so no
 * orientation needs integrating). kick also counts exits, removes grains below the sink and flags
 * NaN/Inf and runaway speeds. The kick runs in the force launch (forces_and_kick in forces.cl),
 * right after the grain's force sum; one step is kick_drift, the two (usually idle) build kernels of
 * cells.cl, and forces_and_kick.
 */

/* kick_drift's parameters, shared by the kernel and the step block (step_block.cl) that calls the same body */
#define KICK_DRIFT_PARAMS const int n_work, __global const int *work, const real dt, const real4 gravity, \
    __global preal4 *pos, __global real4 *vel, __global real4 *omega, __global real4 *vel_pred, \
    __global real4 *omega_pred, __global const real4 *force, __global const real4 *torque, __global const real *mass, \
    __global int *state, __global const preal4 *pos_at_build, const preal half_skin, __global int *flags, const int parity
#define KICK_DRIFT_ARGS KICK_DRIFT_ARGS_AT(parity)
/* the same for the step of parity p (a step block starts with the drift of its first step) */
#define KICK_DRIFT_ARGS_AT(p) n_work, work, dt, gravity, pos, vel, omega, vel_pred, omega_pred, force, torque, mass, \
    state, pos_at_build, half_skin, flags, (p)

/* The step's books, kept before its drifts take effect: work-item 0 of kick_drift, or in a step block the
 * worker that closes the meeting before a step's fused drifts (step_block.cl). An instability flagged
 * by the last step halts the block (the drift itself still runs, as the host always had it), else the
 * step is counted and the last step's build request settled. Nothing once halted or overflowed. */
INLINE void step_books(__global int *flags, const int parity) {
    if (flags[FLAG_HALT_DRIFT] || flags[FLAG_OVERFLOW]) return;
    if (flags[FLAG_STATUS]) {
        flags[FLAG_HALT] = 1;
    } else {
        flags[FLAG_STEP] += 1;
        const int last = rebuild_slot(1 - parity);
        if (flags[last]) {
            flags[FLAG_NB_CUR] ^= 1;
            flags[FLAG_REBUILDS] += 1;
        }
        flags[last] = 0;
    }
}

/* the opening half kick and the drift of active grain i, with the force and torque of its last sum */
INLINE void drift_grain(const int i, const real dt, const real4 gravity, __global preal4 *pos, __global real4 *vel,
                        __global real4 *omega, __global real4 *vel_pred, __global real4 *omega_pred,
                        const real4 f, const real4 t, __global const real *mass,
                        __global const preal4 *pos_at_build, const preal half_skin, __global int *flags,
                        const int parity) {
    const real half_dt = (real)0.5 * dt;
    const preal4 x = pos[i];
    const real m = mass[i], R = (real)x.w;
    const real4 a = f / m + gravity;
    const real4 v = vel[i] + half_dt * a;
    preal4 x_new = x + (preal)dt * TO_PREAL4(xyz(v));
    x_new.w = x.w;
    pos[i] = x_new;
    vel[i] = v;
    vel_pred[i] = v + half_dt * a;
#if PYCLOG_FRICTION
    const real4 alpha = t / ((real)SPHERE_INERTIA * m * R * R);
    const real4 w = omega[i] + half_dt * alpha;
    omega[i] = w;
    omega_pred[i] = w + half_dt * alpha;
#endif
    preal4 moved = x_new - pos_at_build[i];
    moved.w = (preal)0;
    if (NORM2_3(moved) > half_skin * half_skin) flags[rebuild_slot(parity)] = 1;
}

/* grain g of the work list (work-item g of a kick_drift launch; g = 0 also keeps the step's books) */
KERNEL_BODY void kick_drift_at(const int g, KICK_DRIFT_PARAMS) {
    if (flags[FLAG_HALT_DRIFT] || flags[FLAG_OVERFLOW]) return;
    if (g == 0) step_books(flags, parity);
    if (g >= n_work) return;
    const int i = work[g];
    const int s = state[i];
    if (s == GRAIN_LEAVING) state[i] = GRAIN_REMOVED;
    if (s != GRAIN_ACTIVE) return;
    drift_grain(i, dt, gravity, pos, vel, omega, vel_pred, omega_pred, force[i], torque[i], mass, pos_at_build,
                half_skin, flags, parity);
}

__kernel void kick_drift(KICK_DRIFT_PARAMS) { kick_drift_at((int)get_global_id(0), KICK_DRIFT_ARGS); }

/* The closing half kick of the grain in slot i with its new force f and torque t, the exit count and the
 * checks (its id read from grain_id only to flag it). */
INLINE void closing_kick(const int i, __global const int *grain_id, const int step, const real dt, const real4 gravity,
                         const preal4 x, const real4 f, const real4 t, __global real4 *vel,
                         __global real4 *omega, __global const real *mass, __global const int *replica,
                         __global int *state, const preal exit_z, const preal sink_z,
                         __global int *exit_step, __global int *exit_count, const real max_speed,
                         __global int *flags) {
    const real half_dt = (real)0.5 * dt;
    const real m = mass[i], R = (real)x.w;
    const real4 v = vel[i] + half_dt * (f / m + gravity);
    vel[i] = v;
#if PYCLOG_FRICTION
    const real4 w = omega[i] + half_dt * t / ((real)SPHERE_INERTIA * m * R * R);
    omega[i] = w;
    if (!(isfinite(w.x) && isfinite(w.y) && isfinite(w.z))) flag_instability(flags, STATUS_NAN, grain_id[i]);
#endif
    if (!(isfinite(x.x) && isfinite(x.y) && isfinite(x.z) && isfinite(v.x) && isfinite(v.y) &&
          isfinite(v.z))) {
        flag_instability(flags, STATUS_NAN, grain_id[i]);
        return;
    }
    if (dot3(v, v) > max_speed * max_speed) flag_instability(flags, STATUS_SPEED, grain_id[i]);
    if (x.z < exit_z && exit_step[i] < 0) {
        exit_step[i] = step;
        atomic_inc(&exit_count[replica[i]]);
    }
    if (x.z < sink_z) {
        state[i] = GRAIN_LEAVING;
        vel[i] = (real4)(0);
        omega[i] = (real4)(0);
        atomic_inc(&flags[FLAG_SUNK]);
    }
}
