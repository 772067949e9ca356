/* forces.cl: the contact forces, each contact evaluated once, then summed per grain in a fixed order.
 *
 * pair_forces: one work-item per grain i over its upper entries (the neighbours j of larger id, see
 * common.h): the law once per pair, its history kept once, its results left in pair_out. Then
 * forces_and_kick (every step) or contact_forces (start-up) add, per grain, its pairs' results in the
 * order of its full list (by neighbour id) and then its walls in index order: no floating-point atomics,
 * and the sum order is fixed whatever the memory order. What grain j adds of a pair owned by i is
 * exactly what j's own evaluation would give (hertz_mindlin() gives exactly opposite results for swapped
 * i and j: -F, and a_j C for the torque, with lever 1 giving C = F_t x n itself), so the sums are those
 * of a pass in which both grains evaluate every pair. Beside the law, contact_stability() watches each
 * contact: the worst raises the flags with the smaller grain id of the pair, as before.
 * dt_shear advances u_t (0 when forces are only evaluated, e.g. at start-up).
 *
 * forces_and_kick is the second lower of every step: the sums at x(t+dt), then the closing lower kick of
 * velocity Verlet (integrate.cl) with them, in one launch. The kick changes only the grain's own v, w
 * and state, which no other work-item of the launch reads (a grain that falls below the sink becomes
 * GRAIN_LEAVING, still counted by its partners, and kick_drift removes it next step).
 */

/* a contact that ended: its history (HISTORY_REAL4S real4 from contact number c) back to zero */
INLINE void forget_history(__global real4 *history, size_t c) {
    for (int h = 0; h < HISTORY_REAL4S; ++h) history[c * HISTORY_REAL4S + h] = (real4)(0);
}

/* the worst of a grain's contacts as the stability observer saw them, flagged once */
typedef struct {
    int unstable;
    real damping_rate, omega2;
} Watch;

INLINE void watch_flags(const Watch w, __global const int *grain_id, const int i, const real dt_shear,
                        const real max_omega_dt, __global int *flags) {
    /* explicit damping is stable only while gamma dt / m* stays below ~2; stop well before */
    const int overdamped = w.damping_rate * dt_shear > (real)1;
    /* velocity Verlet follows an oscillation of angular frequency omega only while omega dt is well
     * below 2: a contact resolved by fewer steps returns any restitution, above 1 too (measured:
     * the tangential spring of a sticking contact already drifts above omega dt ~ 1.25) */
    const int unresolved = w.omega2 * dt_shear * dt_shear > max_omega_dt * max_omega_dt;
    if (!(w.unstable || overdamped || unresolved)) return;  /* the grain's id is read only to flag it */
    const int id = grain_id[i];
    if (w.unstable) flag_instability(flags, STATUS_OVERLAP, id);
    if (overdamped) flag_instability(flags, STATUS_DAMPING, id);
    if (unresolved) {
        flag_instability(flags, STATUS_UNRESOLVED, id);
        atomic_max(&flags[FLAG_OMEGA_DT], (int)fmin(sqrt(w.omega2) * dt_shear * (real)1e4, (real)2e9));
    }
}

/* (max_omega_dt / dt)^2; no limit when forces are only evaluated (dt_shear = 0) */
INLINE real omega2_limit_of(const real dt_shear, const real max_omega_dt) {
    return dt_shear > (real)0 ? (max_omega_dt * max_omega_dt) / (dt_shear * dt_shear) : (real)INFINITY;
}

/* pair_forces' parameters (shared with the step block, step_block.cl) */
#define PAIR_PARAMS const int n_work, __global const int *work, const real dt_shear, __global const preal4 *pos, \
    __global const real4 *vel_pred, __global const real4 *omega_pred, __global const int *state, \
    NB_SET_PARAMS(0), NB_SET_PARAMS(1), __global real4 *pair_out, __global const int *grain_id, \
    __global const real *mass, __global const int *material, __global const real4 *pair_table, const int n_materials, \
    const real max_overlap_fraction, const real max_omega_dt, __global int *flags, const int parity
#define PAIR_ARGS n_work, work, dt_shear, pos, vel_pred, omega_pred, state, NB_SET_ARGS(0), NB_SET_ARGS(1), pair_out, \
    grain_id, mass, material, pair_table, n_materials, max_overlap_fraction, max_omega_dt, flags, parity

/* what pair_forces will read for grain a through its list: its contacts' history and its upper
 * neighbours' motion, state, mass and material (see PREFETCH; the last three: 0.94x a step at 1e6
 * grains, nothing at 1e5) */
INLINE void prefetch_pairs(const int a, const NbSet nb, __global const preal4 *pos, __global const real4 *vel_pred,
                           __global const real4 *omega_pred, __global const int *state, __global const real *mass,
                           __global const int *material) {
    const int count = nb.count[a], lower = nb.lower[a];
    __global const real4 *history = nb.shear + (size_t)nb.offset[a] * HISTORY_REAL4S;
    __global const int *list = nb.index + (size_t)a * nb.cap;
    for (int k = lower; k < count; ++k) {
        const int j = list[k];
        PREFETCH(history + (size_t)(k - lower) * HISTORY_REAL4S);
        PREFETCH(pos + j);
        PREFETCH(vel_pred + j);
        PREFETCH(omega_pred + j);
        PREFETCH(state + j);
        PREFETCH(mass + j);
        PREFETCH(material + j);
    }
}

/* the pairs that grain g of the work list owns */
KERNEL_BODY void pair_forces_at(const int g, PAIR_PARAMS) {
    if (g >= n_work || flags[FLAG_HALT] || flags[FLAG_OVERFLOW]) return;
    const int i = work[g];
    const NbSet nb = pick_set(flags[FLAG_NB_CUR] ^ flags[rebuild_slot(parity)], NB_SET_ARGS(0), NB_SET_ARGS(1));
    if (PREFETCHING && g + PREFETCH_AHEAD < n_work) prefetch_pairs(work[g + PREFETCH_AHEAD], nb, pos, vel_pred, omega_pred, state, mass, material);
    if (state[i] == GRAIN_REMOVED) return;  /* its partners skip the pair */
    const preal4 xi = pos[i];
    const real4 vi = vel_pred[i];
    const real Ri = (real)xi.w, mi = mass[i];
    const int mat_i = material[i];
#if PYCLOG_FRICTION
    const real4 wi = omega_pred[i];
#endif
    Watch watch = {0, (real)0, (real)0};
    const real omega2_limit = omega2_limit_of(dt_shear, max_omega_dt);
    const int count = nb.count[i], lower = nb.lower[i], first = nb.offset[i] - lower;
    __global const int *list = nb.index + (size_t)i * nb.cap;
    for (int k = lower; k < count; ++k) {
        const size_t c = (size_t)(first + k);
        __global real4 *out = pair_out + c * OUT_REAL4S;
        const int j = list[k];
        const preal4 xj = pos[j];
        preal4 r = xi - xj;
        r.w = (preal)0;
        const preal d2 = NORM2_3(r), reach = xi.w + xj.w;
        if (state[j] == GRAIN_REMOVED || d2 >= reach * reach) {
            forget_history(nb.shear, c);
            out[1] = (real4)(0);  /* no contact: the sums skip it */
            continue;
        }
        const preal dist = sqrt(d2);
        const real delta = (real)(reach - dist);
        const real Rj = (real)xj.w, mj = mass[j];
        if (delta > max_overlap_fraction * fmin(Ri, Rj)) watch.unstable = 1;
        const real4 n_ij = TO_REAL4(r / dist);
        const real a_i = Ri - (real)0.5 * delta, a_j = Rj - (real)0.5 * delta;
#if PYCLOG_FRICTION
        /* a_i w_i + a_j w_j in grain-id order (i has the smaller id): with FMA contraction the two
         * orders can differ in the last bit */
        const real4 wj = omega_pred[j];
        const real4 spin = a_i * wi + a_j * wj;
#else
        const real4 spin = (real4)(0);
#endif
        const real m_eff = mi * mj / (mi + mj);
        const real4 u_old = nb.shear[c * HISTORY_REAL4S];
        __global const real4 *pair = pair_table + PAIR_REAL4S * (mat_i * n_materials + material[j]);
        const real radius_eff = Ri * Rj / (Ri + Rj);
        /* lever 1: the torque comes back as C = F_t x n, which each grain scales by its own lever */
        const ContactResult res = hertz_mindlin(
            n_ij, delta, radius_eff, m_eff, xyz(vi) - xyz(vel_pred[j]), spin, (real)1,
            (real)((preal)1 / dist), pair[0], u_old, dt_shear);
        const ContactStability s = contact_stability(res, m_eff, u_old, omega2_limit);
        real4 f = res.force, torque = res.torque;
        f.w = delta;
        torque.w = (real)1;
        out[0] = f;
        out[1] = torque;
        /* the added terms compiled in (pyclog.core.law.kernel_prelude): their torques into out */
        PAIR_TERMS(contact_site(n_ij, delta, radius_eff, res.f_n, xyz(wi) - xyz(wj), pair[0], dt_shear), pair,
                   nb.shear + c * HISTORY_REAL4S, out);
        watch.damping_rate = fmax(watch.damping_rate, s.damping_rate);
        watch.omega2 = fmax(watch.omega2, s.omega2);
        nb.shear[c * HISTORY_REAL4S] = kept_shear(res, s);
    }
    watch_flags(watch, grain_id, i, dt_shear, max_omega_dt, flags);
}

__kernel void pair_forces(PAIR_PARAMS) { pair_forces_at((int)get_global_id(0), PAIR_ARGS); }

#if PYCLOG_WALL_MESH
/* the mesh walls' arguments (clkernels/mesh.h): triangles, their cell bins, the contacts' history, the
 * start steps of the walls' motion, the cell grid (lo x, y, z, 1 / side) and its cells per axis */
#define MESH_PARAMS , __global const int4 *mesh_tri, __global const preal4 *mesh_vertex, \
    __global const int *mesh_cell_start, __global const int *mesh_cell_tri, __global real4 *mesh_shear, \
    __global const int *wall_start, __global const preal *mesh_grid, __global const int *mesh_dims, const real mesh_dt
#define MESH_ARGS , mesh_tri, mesh_vertex, mesh_cell_start, mesh_cell_tri, mesh_shear, wall_start, mesh_grid, \
    mesh_dims, mesh_dt
#else
#define MESH_PARAMS
#define MESH_ARGS
#endif

/* The arguments every per-grain sum needs, shared by grain_sum and both kernels that call it (the host
 * binds kernel arguments by name, pyclog/core/kernel_args.py: their order is free) */
#define SUM_PARAMS __global const int *grain_id, __global const real *mass, __global const int *material, \
    __global const int *replica, __global const real4 *pair_table, const int n_materials, const int n_walls, \
    __global const preal *wall_real, __global const int *wall_int, __global const int *wall_enabled, \
    __global real4 *wall_shear, __global const int *wall_near, const real max_overlap_fraction, const real max_omega_dt, \
    __global const real4 *pair_out, __global real4 *force, __global real4 *torque, __global int *flags MESH_PARAMS
#define SUM_ARGS grain_id, mass, material, replica, pair_table, n_materials, n_walls, wall_real, wall_int, \
    wall_enabled, wall_shear, wall_near, max_overlap_fraction, max_omega_dt, pair_out, force, torque, flags MESH_ARGS

#if PYCLOG_WALL_MESH
/* Grain i's contacts with mesh wall k (wall_on: the replica's switches): the law of the analytic walls for each
 * (the wall's velocity in the relative one), each contact's history taken over from the last step's
 * contact of the nearest normal (mesh_match), added to f and t in triangle order. */
INLINE void mesh_wall_forces(const int i, const int k, const preal4 xi, const real4 vi, const real4 wi, const real mi,
                             const int mat_i, __global const int *wall_on, const real dt_shear, const real omega2_limit, const int n_walls,
                             __global const preal *wall_real, __global const int *wall_int,
                             __global const real4 *pair_table, const int n_materials, const real max_overlap_fraction,
                             const int rep, __global int *flags, __global const int *grain_id MESH_PARAMS, Watch *watch,
                             real4 *f, real4 *t) {
    __global real4 *slots = mesh_shear + ((size_t)i * n_walls + k) * (MESH_CONTACTS * MESH_SLOT_REAL4S);
    real4 n_c[MESH_GATHER];
    real delta_c[MESH_GATHER];
    int count = 0;
    real4 v_wall = (real4)(0);
    if (wall_on[k]) {
        const preal4 shift = mesh_shift(wall_real + REALS_PER_WALL * k, wall_start[(size_t)rep * n_walls + k],
                                        flags[FLAG_STEP], mesh_dt, &v_wall);
        const int cell = (cell_coord(xi.z, mesh_grid[2], mesh_grid[3], mesh_dims[2]) * mesh_dims[1] +
                          cell_coord(xi.y, mesh_grid[1], mesh_grid[3], mesh_dims[1])) * mesh_dims[0] +
                         cell_coord(xi.x, mesh_grid[0], mesh_grid[3], mesh_dims[0]);
        const int guard = wall_int[INTS_PER_WALL * k + 3];
        /* the rim is guarded while the guard wall is there and has not started to move */
        const int guarded = guard >= 0 && wall_on[guard] && wall_start[(size_t)rep * n_walls + guard] < 0;
        count = mesh_wall_contacts(k, cell, n_walls, xi, xi.w, shift, guarded, mesh_tri, mesh_vertex, mesh_cell_start,
                                   mesh_cell_tri, n_c, delta_c);
        if (count > MESH_GATHER) flag_instability(flags, STATUS_MESH_CONTACTS, grain_id[i]);
        count = mesh_merge(min(count, MESH_GATHER), n_c, delta_c);
        if (count > MESH_CONTACTS) {
            flag_instability(flags, STATUS_MESH_CONTACTS, grain_id[i]);
            count = MESH_CONTACTS;
        }
    }
    /* the slots are compacted: an empty first slot means no contact last step; nothing then to write */
    const int had = slots[HISTORY_REAL4S].w != (real)0;
    if (!count && !had) return;
    int from[MESH_CONTACTS];
    mesh_match(count, n_c, slots, from);
    const real Ri = (real)xi.w;
    __global const real4 *pair = pair_table + PAIR_REAL4S * (mat_i * n_materials + wall_int[INTS_PER_WALL * k + 2]);
    real4 kept[MESH_CONTACTS * MESH_SLOT_REAL4S];
    for (int c = 0; c < count; ++c) {
        const real delta = delta_c[c];
        const real4 n_w = n_c[c];
        if (delta > max_overlap_fraction * Ri) watch->unstable = 1;
        const real a_i = Ri - (real)0.5 * delta;
        const real4 u_old = from[c] >= 0 ? slots[from[c] * MESH_SLOT_REAL4S] : (real4)(0);
        const ContactResult res = hertz_mindlin(
            n_w, delta, Ri, mi, xyz(vi) - v_wall, a_i * wi, a_i, (real)0, pair[0], u_old, dt_shear);
        const ContactStability s = contact_stability(res, mi, u_old, omega2_limit);
        *f += res.force;
        *t += res.torque;
        /* the added terms' histories come with the contact's: from the matched slot (a fresh contact: zero) */
        real4 old_row[HISTORY_REAL4S];
        for (int h = 0; h < HISTORY_REAL4S; ++h)
            old_row[h] = from[c] >= 0 ? slots[from[c] * MESH_SLOT_REAL4S + h] : (real4)(0);
        WALL_TERMS_FROM(contact_site(n_w, delta, Ri, res.f_n, xyz(wi), pair[0], dt_shear), pair, old_row,
                        kept + c * MESH_SLOT_REAL4S, *t);
        watch->damping_rate = fmax(watch->damping_rate, s.damping_rate);
        watch->omega2 = fmax(watch->omega2, s.omega2);
        kept[c * MESH_SLOT_REAL4S] = kept_shear(res, s);
        real4 n_kept = n_w;
        n_kept.w = (real)1;
        kept[c * MESH_SLOT_REAL4S + HISTORY_REAL4S] = n_kept;
    }
    for (int j = 0; j < MESH_CONTACTS * MESH_SLOT_REAL4S; ++j)
        slots[j] = j < count * MESH_SLOT_REAL4S ? kept[j] : (real4)(0);
}
#endif

/* the pair results grain a will sum: its partners' through its links, then its own block (see PREFETCH) */
INLINE void prefetch_sums(const int a, const NbSet nb, __global const real4 *pair_out) {
    const int count = nb.count[a], lower = nb.lower[a];
    __global const int *link = nb.pair + (size_t)a * nb.cap;
    for (int k = 0; k < lower; ++k) {
        const int c = link[k];
        if (c >= 0) PREFETCH(pair_out + (size_t)c * OUT_REAL4S);
    }
    __global const real4 *own = pair_out + (size_t)nb.offset[a] * OUT_REAL4S;
    for (int k = lower; k < count; ++k) PREFETCH(own + (size_t)(k - lower) * OUT_REAL4S);
}

#if PYCLOG_WALLS
/* Grain i's contacts with the walls within its reach, added to f and t in index order, flagging what the
 * walls' observer sees. */
INLINE void wall_forces(const int i, const preal4 xi, const real dt_shear, __global const real4 *vel,
                        __global const real4 *omega, SUM_PARAMS, real4 *f, real4 *t) {
    const int near = wall_near[i];
    /* most grains of a bed have no wall within reach: their motion, mass and material stay unread */
    if (near == 0 && n_walls <= WALLS_IN_MASK) return;
    const real Ri = (real)xi.w;
    const real4 vi = vel[i];
    const real mi = mass[i];
    const int mat_i = material[i];
#if PYCLOG_FRICTION
    const real4 wi = omega[i];
#else
    const real4 wi = (real4)(0);
#endif
    Watch watch = {0, (real)0, (real)0};
    const real omega2_limit = omega2_limit_of(dt_shear, max_omega_dt);
    __global const int *wall_on = wall_enabled + (size_t)replica[i] * n_walls;
    for (int k = 0; k < n_walls; ++k) {
        if (!wall_is_near(near, k)) continue;  /* out of reach until the next build (walls.h) */
        const size_t slot = (size_t)i * n_walls + k;
#if PYCLOG_WALL_MESH
        if (wall_int[INTS_PER_WALL * k] == WALL_KIND_MESH) {
            mesh_wall_forces(i, k, xi, vi, wi, mi, mat_i, wall_on, dt_shear, omega2_limit, n_walls, wall_real, wall_int,
                             pair_table, n_materials, max_overlap_fraction,
                             replica[i], flags, grain_id MESH_ARGS, &watch, f, t);
            continue;
        }
#endif
        real4 n_w;
        real delta;
        if (!wall_on[k] || !wall_contact(k, wall_real, wall_int, wall_on, xi, xi.w, &n_w, &delta)) {
            forget_history(wall_shear, slot);
            continue;
        }
        if (delta > max_overlap_fraction * Ri) watch.unstable = 1;
        const real a_i = Ri - (real)0.5 * delta;
        const real4 u_old = wall_shear[slot * HISTORY_REAL4S];
        __global const real4 *pair = pair_table + PAIR_REAL4S * (mat_i * n_materials + wall_int[INTS_PER_WALL * k + 2]);
        const ContactResult c = hertz_mindlin(
            n_w, delta, Ri, mi, xyz(vi), a_i * wi, a_i, (real)0, pair[0], u_old, dt_shear);
        const ContactStability s = contact_stability(c, mi, u_old, omega2_limit);
        *f += c.force;
        *t += c.torque;
        WALL_TERMS(contact_site(n_w, delta, Ri, c.f_n, xyz(wi), pair[0], dt_shear), pair,
                   wall_shear + slot * HISTORY_REAL4S, *t);
        watch.damping_rate = fmax(watch.damping_rate, s.damping_rate);
        watch.omega2 = fmax(watch.omega2, s.omega2);
        wall_shear[slot * HISTORY_REAL4S] = kept_shear(c, s);
    }
    watch_flags(watch, grain_id, i, dt_shear, max_omega_dt, flags);
}
#endif

/* The total contact force and torque on active grain i (stored in force[i], torque[i] and returned):
 * its pairs' results from pair_out in the order of its list, then its walls, flagging what the
 * walls' observer sees. Partners leaving at the sink in this launch still count. */
INLINE void grain_sum(const int i, const real dt_shear, __global const preal4 *pos, __global const real4 *vel,
                      __global const real4 *omega, __global const int *state, const NbSet nb, SUM_PARAMS,
                      real4 *f_out, real4 *t_out) {
    const preal4 xi = pos[i];
    const real Ri = (real)xi.w;
    real4 f = (real4)(0), t = (real4)(0);
    const int count = nb.count[i], lower = nb.lower[i];
    __global const int *list = nb.index + (size_t)i * nb.cap;
    __global const int *link = nb.pair + (size_t)i * nb.cap;
    /* the lower entries first (they come first in the list), each pair through its link; a partner removed
     * before this step left its results stale: skipped */
    for (int k = 0; k < lower; ++k) {
        const int c = link[k];
        if (c < 0 || state[list[k]] == GRAIN_REMOVED) continue;
        __global const real4 *out = pair_out + (size_t)c * OUT_REAL4S;
        const real4 lever_c = out[1];
        if (lever_c.w == (real)0) continue;  /* not touching */
        const real4 f_pair = out[0];
        /* each term as its own statement, as the sum of a pass over every pair had them (no contraction
         * of a product into the sum) */
        const real4 torque = (Ri - (real)0.5 * f_pair.w) * xyz(lever_c);
        f -= xyz(f_pair);
        t += torque;
        PAIR_TERMS_LOWER(t, out);
    }
    /* then the grain's own pairs, in its block (pair_forces marked those with a removed partner) */
    __global const real4 *own = pair_out + (size_t)nb.offset[i] * OUT_REAL4S;
    for (int k = lower; k < count; ++k) {
        __global const real4 *out = own + (size_t)(k - lower) * OUT_REAL4S;
        const real4 lever_c = out[1];
        if (lever_c.w == (real)0) continue;
        const real4 f_pair = out[0];
        const real4 torque = (Ri - (real)0.5 * f_pair.w) * xyz(lever_c);
        f += xyz(f_pair);
        t += torque;
        PAIR_TERMS_OWN(t, out);
    }

#if PYCLOG_WALLS
    wall_forces(i, xi, dt_shear, vel, omega, SUM_ARGS, &f, &t);
#endif
    force[i] = f;
    torque[i] = t;
    *f_out = f;
    *t_out = t;
}

/* start-up (and any evaluation without a step): the sums of pair_forces' results, no kick */
__kernel void contact_forces(const int n_work, __global const int *work, const real dt_shear,
                             __global const preal4 *pos, __global const real4 *vel_pred,
                             __global const real4 *omega_pred, __global const int *state,
                             NB_SET_PARAMS(0), NB_SET_PARAMS(1), SUM_PARAMS) {
    if ((int)get_global_id(0) >= n_work) return;
    const int i = work[get_global_id(0)];
    if (state[i] != GRAIN_ACTIVE) { force[i] = (real4)(0); torque[i] = (real4)(0); return; }
    real4 f, t;
    grain_sum(i, dt_shear, pos, vel_pred, omega_pred, state,
              pick_set(flags[FLAG_NB_CUR], NB_SET_ARGS(0), NB_SET_ARGS(1)), SUM_ARGS, &f, &t);
}

/* forces_and_kick's parameters (shared with the step block, step_block.cl) */
#define STEP_PARAMS const int n_work, __global const int *work, const real dt, const real4 gravity, \
    __global const preal4 *pos, __global real4 *vel, __global real4 *omega, __global const real4 *vel_pred, \
    __global const real4 *omega_pred, __global int *state, NB_SET_PARAMS(0), NB_SET_PARAMS(1), SUM_PARAMS, \
    const preal4 cell_lo, const int4 cell_n, __global int *cell_count, const preal exit_z, const preal sink_z, \
    __global int *exit_step, __global int *exit_count, const real max_speed, const int parity
#define STEP_ARGS n_work, work, dt, gravity, pos, vel, omega, vel_pred, omega_pred, state, NB_SET_ARGS(0), NB_SET_ARGS(1), \
    SUM_ARGS, cell_lo, cell_n, cell_count, exit_z, sink_z, exit_step, exit_count, max_speed, parity

/* grain g of the work list: its sum and closing kick */
KERNEL_BODY void forces_and_kick_at(const int g, STEP_PARAMS) {
    if (g >= n_work || flags[FLAG_HALT] || flags[FLAG_OVERFLOW]) return;
    const int built = flags[rebuild_slot(parity)];
    const int i = work[g];
    const NbSet nb = pick_set(flags[FLAG_NB_CUR] ^ built, NB_SET_ARGS(0), NB_SET_ARGS(1));
    /* after a build the links ahead are not made yet */
    if (PREFETCHING && !built && g + PREFETCH_AHEAD < n_work) prefetch_sums(work[g + PREFETCH_AHEAD], nb, pair_out);
    if (state[i] != GRAIN_ACTIVE) { force[i] = (real4)(0); torque[i] = (real4)(0); return; }
    const preal4 x = pos[i];
    if (built) {  /* empty the grain's cell for the next build (this one is done), link the new lists */
        cell_count[grain_cell(replica[i], x, cell_lo, cell_n)] = 0;
        link_lower(i, nb, grain_id);
    }
    real4 f, t;
    grain_sum(i, dt, pos, vel_pred, omega_pred, state, nb, SUM_ARGS, &f, &t);
    closing_kick(i, grain_id, flags[FLAG_STEP], dt, gravity, x, f, t, vel, omega, mass, replica, state, exit_z, sink_z,
                 exit_step, exit_count, max_speed, flags);
}

__kernel void forces_and_kick(STEP_PARAMS) { forces_and_kick_at((int)get_global_id(0), STEP_ARGS); }
