/* forces.cl: total contact force and torque on each grain, one work-item per grain.
 *
 * Each grain sums over its own (full, sorted by neighbour id) neighbour list and then over the walls
 * in index order, so no floating-point atomics are needed and the sum order is fixed. Both grains of a pair
 * evaluate it and keep their own copy of u_t; hertz_mindlin() makes the two exactly opposite.
 * Beside the law, contact_stability() watches each contact: the grain's worst one raises the flags.
 * dt_shear advances u_t (0 when forces are only evaluated, e.g. at start-up).
 *
 * contact_forces only evaluates (start-up); forces_and_kick is the second half of every step: the
 * forces at x(t+dt), then the closing half kick of velocity Verlet (integrate.cl) with them, in one
 * launch. The kick changes only the grain's own v, w and state, which no other work-item of the
 * launch reads (they read the predicted v*, w*; a grain that falls below the sink becomes
 * GRAIN_LEAVING, still active for the neighbours' sums, and kick_drift removes it next step).
 */

/* The arguments every contact sum needs, shared by grain_contacts and both force kernels (the host
 * binds kernel arguments by name, pyclog/core/kernel_args.py: their order is free) */
#define CONTACT_PARAMS __global const int *grain_id, __global const real *mass, __global const int *material, __global const int *replica, \
    __global const real4 *pair_table, const int n_materials, const int n_walls, __global const preal *wall_real, \
    __global const int *wall_int, __global const int *wall_enabled, __global real4 *wall_shear, \
    const real max_overlap_fraction, const real max_omega_dt, __global real4 *force, __global real4 *torque, \
    __global int *flags
#define CONTACT_ARGS grain_id, mass, material, replica, pair_table, n_materials, n_walls, wall_real, wall_int, wall_enabled, \
    wall_shear, max_overlap_fraction, max_omega_dt, force, torque, flags

/* a contact that ended: its history (HISTORY_REAL4S real4 from contact slot) back to zero */
inline void forget_history(__global real4 *history, size_t slot) {
    for (int h = 0; h < HISTORY_REAL4S; ++h) history[slot * HISTORY_REAL4S + h] = (real4)(0);
}

/* The total contact force and torque on active grain i (stored in force[i], torque[i] and returned),
 * flagging the instabilities it sees. Neighbours leaving at the sink in this launch still count. */
inline void grain_contacts(const int i, const real dt_shear, __global const preal4 *pos,
                           __global const real4 *vel, __global const real4 *omega, __global const int *state,
                           __global const int *nb_count, __global const int *nb_index,
                           __global real4 *nb_shear, const int nb_cap, CONTACT_PARAMS,
                           real4 *f_out, real4 *t_out) {
    const preal4 xi = pos[i];
    const real4 vi = vel[i];
    const real Ri = (real)xi.w, mi = mass[i];
    const int mat_i = material[i], id_i = grain_id[i];
#if PYCLOG_FRICTION
    const real4 wi = omega[i];
#else
    const real4 wi = (real4)(0);
#endif
    real4 f = (real4)(0), t = (real4)(0);
    int unstable = 0;
    real damping_rate = (real)0, omega2 = (real)0;
    /* (max_omega_dt / dt)^2; no limit when forces are only evaluated (dt_shear = 0) */
    const real omega2_limit = dt_shear > (real)0 ? (max_omega_dt * max_omega_dt) / (dt_shear * dt_shear) : (real)INFINITY;

    const int count = nb_count[i];
    for (int k = 0; k < count; ++k) {
        const size_t slot = (size_t)i * nb_cap + k;
        const int j = nb_index[slot];
        const preal4 xj = pos[j];
        preal4 r = xi - xj;
        r.w = (preal)0;
        const preal d2 = NORM2_3(r), reach = xi.w + xj.w;
        if (state[j] == GRAIN_REMOVED || d2 >= reach * reach) { forget_history(nb_shear, slot); continue; }
        const preal dist = sqrt(d2);
        const real delta = (real)(reach - dist);
        const real Rj = (real)xj.w, mj = mass[j];
        if (delta > max_overlap_fraction * fmin(Ri, Rj)) unstable = 1;
        const real4 n_ij = TO_REAL4(r / dist);
        const real a_i = Ri - (real)0.5 * delta, a_j = Rj - (real)0.5 * delta;
#if PYCLOG_FRICTION
        /* a_i w_i + a_j w_j summed in grain-id order: with FMA contraction the two orders can
         * differ in the last bit, and both sides of the pair must see the same spin */
        const real4 wj = omega[j];
        const real4 spin = (id_i < grain_id[j]) ? a_i * wi + a_j * wj : a_j * wj + a_i * wi;
#else
        const real4 spin = (real4)(0);
#endif
        const real m_eff = mi * mj / (mi + mj);
        const real4 u_old = nb_shear[slot * HISTORY_REAL4S];
        __global const real4 *pair = pair_table + PAIR_REAL4S * (mat_i * n_materials + material[j]);
        const real radius_eff = Ri * Rj / (Ri + Rj);
        const ContactResult c = hertz_mindlin(
            n_ij, delta, radius_eff, m_eff, xyz(vi) - xyz(vel[j]), spin, a_i,
            (real)((preal)1 / dist), pair[0], u_old, dt_shear);
        const ContactStability s = contact_stability(c, m_eff, u_old, omega2_limit);
        f += c.force;
        t += c.torque;
#if PYCLOG_ROLLING
        const RollingTorque roll = rolling_resistance(n_ij, delta, c.f_n, radius_eff, xyz(wi) - xyz(wj), pair[0],
                                                      pair[1].x, nb_shear[slot * HISTORY_REAL4S + 1], dt_shear);
        t += roll.torque;
        nb_shear[slot * HISTORY_REAL4S + 1] = roll.spring;
#endif
        damping_rate = fmax(damping_rate, s.damping_rate);
        omega2 = fmax(omega2, s.omega2);
        nb_shear[slot * HISTORY_REAL4S] = kept_shear(c, s);
    }

#if PYCLOG_WALLS
    __global const int *wall_on = wall_enabled + (size_t)replica[i] * n_walls;
    for (int k = 0; k < n_walls; ++k) {
        const size_t slot = (size_t)i * n_walls + k;
        real4 n_w;
        real delta;
        if (!wall_on[k] || !wall_contact(k, wall_real, wall_int, wall_on, xi, xi.w, &n_w, &delta)) {
            forget_history(wall_shear, slot);
            continue;
        }
        if (delta > max_overlap_fraction * Ri) unstable = 1;
        const real a_i = Ri - (real)0.5 * delta;
        const real4 u_old = wall_shear[slot * HISTORY_REAL4S];
        __global const real4 *pair = pair_table + PAIR_REAL4S * (mat_i * n_materials + wall_int[INTS_PER_WALL * k + 2]);
        const ContactResult c = hertz_mindlin(
            n_w, delta, Ri, mi, xyz(vi), a_i * wi, a_i, (real)0, pair[0], u_old, dt_shear);
        const ContactStability s = contact_stability(c, mi, u_old, omega2_limit);
        f += c.force;
        t += c.torque;
#if PYCLOG_ROLLING
        const RollingTorque roll = rolling_resistance(n_w, delta, c.f_n, Ri, xyz(wi), pair[0], pair[1].x,
                                                      wall_shear[slot * HISTORY_REAL4S + 1], dt_shear);
        t += roll.torque;
        wall_shear[slot * HISTORY_REAL4S + 1] = roll.spring;
#endif
        damping_rate = fmax(damping_rate, s.damping_rate);
        omega2 = fmax(omega2, s.omega2);
        wall_shear[slot * HISTORY_REAL4S] = kept_shear(c, s);
    }
#endif
    if (unstable) flag_instability(flags, STATUS_OVERLAP, id_i);
    /* explicit damping is stable only while gamma dt / m* stays below ~2; stop well before */
    if (damping_rate * dt_shear > (real)1) flag_instability(flags, STATUS_DAMPING, id_i);
    /* velocity Verlet follows an oscillation of angular frequency omega only while omega dt is well
     * below 2: a contact resolved by fewer steps returns any restitution, above 1 too (measured:
     * the tangential spring of a sticking contact already drifts above omega dt ~ 1.25) */
    if (omega2 * dt_shear * dt_shear > max_omega_dt * max_omega_dt) {
        flag_instability(flags, STATUS_UNRESOLVED, id_i);
        atomic_max(&flags[FLAG_OMEGA_DT], (int)fmin(sqrt(omega2) * dt_shear * (real)1e4, (real)2e9));
    }
    force[i] = f;
    torque[i] = t;
    *f_out = f;
    *t_out = t;
}

__kernel void contact_forces(const int n_work, __global const int *work, const real dt_shear,
                             __global const preal4 *pos, __global const real4 *vel_pred,
                             __global const real4 *omega_pred, __global const int *state,
                             __global const int *nb_count, __global const int *nb_index,
                             __global real4 *nb_shear, const int nb_cap, CONTACT_PARAMS) {
    if ((int)get_global_id(0) >= n_work) return;
    const int i = work[get_global_id(0)];
    if (state[i] != GRAIN_ACTIVE) { force[i] = (real4)(0); torque[i] = (real4)(0); return; }
    real4 f, t;
    grain_contacts(i, dt_shear, pos, vel_pred, omega_pred, state, nb_count, nb_index, nb_shear, nb_cap,
                   CONTACT_ARGS, &f, &t);
}

__kernel void forces_and_kick(const int n_work, __global const int *work, const real dt, const real gx,
                              const real gy, const real gz, __global const preal4 *pos,
                              __global real4 *vel, __global real4 *omega,
                              __global const real4 *vel_pred, __global const real4 *omega_pred,
                              __global int *state,
                              __global const int *count_0, __global const int *index_0,
                              __global real4 *shear_0, const int cap_0,
                              __global const int *count_1, __global const int *index_1,
                              __global real4 *shear_1, const int cap_1, CONTACT_PARAMS,
                              const preal lo_x, const preal lo_y,
                              const preal lo_z, const preal inv_cell, const int nx, const int ny,
                              const int nz, __global int *cell_count, const preal exit_z,
                              const preal sink_z, __global int *exit_step, __global int *exit_count,
                              const real max_speed, const int parity) {
    if ((int)get_global_id(0) >= n_work || flags[FLAG_HALT] || flags[FLAG_OVERFLOW]) return;
    const int built = flags[rebuild_slot(parity)];
    const int i = work[get_global_id(0)];
    if (state[i] != GRAIN_ACTIVE) { force[i] = (real4)(0); torque[i] = (real4)(0); return; }
    const preal4 x = pos[i];
    if (built)  /* empty the grain's cell for the next build (this one is done) */
        cell_count[cell_key(replica[i], cell_coord(x.x, lo_x, inv_cell, nx), cell_coord(x.y, lo_y, inv_cell, ny),
                            cell_coord(x.z, lo_z, inv_cell, nz), nx, ny, nz)] = 0;
    const int set_1 = flags[FLAG_NB_CUR] ^ built;
    real4 f, t;
    grain_contacts(i, dt, pos, vel_pred, omega_pred, state, set_1 ? count_1 : count_0, set_1 ? index_1 : index_0,
                   set_1 ? shear_1 : shear_0, set_1 ? cap_1 : cap_0, CONTACT_ARGS, &f, &t);
    closing_kick(i, grain_id[i], flags[FLAG_STEP], dt, gx, gy, gz, x, f, t, vel, omega, mass, replica, state, exit_z, sink_z,
                 exit_step, exit_count, max_speed, flags);
}
