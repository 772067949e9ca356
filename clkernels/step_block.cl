/* step_block.cl: a whole block of steps in one launch, for PoCL's CPU driver, where each launch costs
 * tens of microseconds of hand-over between the driver's threads while a global barrier between
 * spinning threads costs well under one (the host's choice: pyclog.core.step_workers).
 *
 * The launch has one work-item per work-group and as many work-groups ("workers") as the host chose
 * (at most the device's compute units, so that all of them run at once). Step after step, the
 * workers run the bodies of the five kernels of a step (kick_drift_at, bin_grains_at,
 * build_neighbours_at, pair_forces_at, forces_and_kick_at) over the work list, each taking chunks of
 * grains in turn, and meet between two bodies where the next reads what the last wrote. A launch boundary is
 * exactly such a meeting, and each body reads only flags that no other grain writes in the same body
 * (common.h), so a block gives the same bits as the same steps launched kernel by kernel, with any
 * number of workers. Builds are skipped, with their two meetings, in the steps that ask for none: after
 * the drift's meeting the request and the halt are settled for the rest of the step.
 *
 * Within a block, the drift of the next step follows each grain's sum and closing kick in the same pass
 * (sum_kick_drift_at): it reads only the grain's own force, torque, velocity and position, which no
 * other grain's sum reads, so kick_drift_at's own pass over the grains is saved (at 1e6 grains it read
 * their velocities, forces and positions from memory once more). What that drift must not do
 * before every sum is done waits: the step's books, kept at the meeting by the last worker to arrive,
 * and the removal of grains that reached the sink, a pass of its own in the steps that have any.
 *
 * Only without PYCLOG_GROUP_PACK (the CPU build): on GPUs the kernels launch one by one (engine.py). */
#if !PYCLOG_GROUP_PACK

/* step_sync: [0] workers arrived, [1] meetings so far (the generation), [2] a wait failed, [3], [4] the
 * grains handed out in the phases of even and odd number (FOR_EACH_GRAIN) */
#define SYNC_TAKEN 3

/* Every worker of the block waits here for all the others at the end of phase `phase`, whose count of
 * grains handed out the last to arrive resets for the phase after next. With books >= 0 the last to
 * arrive also keeps the books of the step of that parity (step_books, integrate.cl) before it lets the
 * others on, so that none of them reads the flags half-kept. Returns 0 once a wait ran past
 * STEP_SYNC_SPINS or another worker's did (step_sync[2], FLAG_SYNC_FAILED): the driver could not run
 * the workers at once, and the host stops with an error. */
INLINE int workers_meet(__global int *step_sync, const int workers, __global int *flags, const int phase,
                        const int books) {
    if (workers == 1) {
        if (books >= 0) step_books(flags, books);
        return 1;
    }
    volatile __global int *sync = step_sync;
    mem_fence(CLK_GLOBAL_MEM_FENCE);
    const int generation = sync[1];
    if (atomic_inc(&step_sync[0]) == workers - 1) {
        if (books >= 0) step_books(flags, books);
        mem_fence(CLK_GLOBAL_MEM_FENCE);
        atomic_xchg(&step_sync[0], 0);
        atomic_xchg(&step_sync[SYNC_TAKEN + (phase & 1)], 0);  /* the phase that ended: no chunk taken */
        atomic_inc(&step_sync[1]);
    } else {
        for (long spins = 0; sync[1] == generation; ++spins)
            if (spins > STEP_SYNC_SPINS || sync[2]) {
                atomic_or(&step_sync[2], 1);
                atomic_or(&flags[FLAG_SYNC_FAILED], 1);
                return 0;
            }
    }
    mem_fence(CLK_GLOBAL_MEM_FENCE);
    return !sync[2];
}

/* `call` for each grain g of this worker in phase `phase`: several workers take chunks of `chunk`
 * grains in turn from the phase's counter, so that one that is done early takes more (per-grain costs
 * differ: a flowing replica against a resting one); one worker takes them all, g = 0 also when there
 * are none (its books) */
#define FOR_EACH_GRAIN(phase, call)                                                                    \
    if (workers == 1 || n_work == 0) {                                                                 \
        if (w == 0)                                                                                    \
            for (int g = 0; g < max(n_work, 1); ++g) call;                                             \
    } else {                                                                                           \
        __global int *taken = step_sync + SYNC_TAKEN + ((phase) & 1);                                  \
        for (int first = atomic_add(taken, chunk); first < n_work; first = atomic_add(taken, chunk))   \
            for (int g = first; g < min(first + chunk, n_work); ++g) call;                             \
    }

#define NO_BOOKS (-1)

/* grain g's sum and closing kick (forces_and_kick_at), then with `next` the opening kick and drift of the
 * next step, as kick_drift_at would give them: nothing once halted or overflowed, nothing for a grain
 * that is not active. One that reaches the sink in this kick stays GRAIN_LEAVING, still counted by the
 * sums of its partners that run after it, until remove_leaving_at; its books are kept at the meeting. */
INLINE void sum_kick_drift_at(const int g, const int next, STEP_PARAMS, __global const preal4 *pos_at_build,
                              const preal half_skin) {
    forces_and_kick_at(g, STEP_ARGS);
    if (!next || g >= n_work || flags[FLAG_HALT_DRIFT] || flags[FLAG_OVERFLOW]) return;
    const int i = work[g];
    if (state[i] != GRAIN_ACTIVE) return;
    drift_grain(i, dt, gravity, (__global preal4 *)pos, vel, omega, (__global real4 *)vel_pred,
                (__global real4 *)omega_pred, force[i], torque[i], mass, pos_at_build, half_skin, flags,
                1 - parity);
}

/* what kick_drift_at does to a grain that left at the sink in the last kick */
INLINE void remove_leaving_at(const int g, const int n_work, __global const int *work, __global int *state) {
    if (g < n_work && state[work[g]] == GRAIN_LEAVING) state[work[g]] = GRAIN_REMOVED;
}

/* n_steps steps, the first of parity first_parity; the arguments are those of the five kernels */
__kernel void step_block(const int n_steps, const int first_parity, __global int *step_sync, const int n_work,
                         __global const int *work, const real dt, const real4 gravity, __global preal4 *pos,
                         __global real4 *vel, __global real4 *omega, __global real4 *vel_pred,
                         __global real4 *omega_pred, __global real4 *force, __global real4 *torque,
                         __global const real *mass, __global int *state, __global preal4 *pos_at_build,
                         const preal half_skin, const preal skin, __global int *flags, __global const int *replica,
                         const preal4 cell_lo, const int4 cell_n, __global int *cell_count, __global int *cell_grains,
                         const int cell_cap, NB_SET_PARAMS(0), NB_SET_PARAMS(1), __global const int *grain_id,
                         __global const preal *wall_real, __global const int *wall_int, const int n_walls,
                         __global int *wall_near, __global real4 *pair_out, __global const int *material,
                         __global const real4 *pair_table, const int n_materials, const real max_overlap_fraction,
                         const real max_omega_dt, __global const int *wall_enabled, __global real4 *wall_shear,
                         const preal exit_z, const preal sink_z, __global int *exit_step, __global int *exit_count,
                         const real max_speed MESH_PARAMS) {
    const int w = (int)get_global_id(0), workers = (int)get_global_size(0);
    const real dt_shear = dt;  /* the step's pair pass advances the history by a whole step */
    /* chunks of about an eighth of a worker's share: few atomics, and still a balance */
    const int chunk = max(64, n_work / (8 * workers));
    int phase = 0;  /* phases so far: every worker takes the same branches, so all agree on it */
    FOR_EACH_GRAIN(phase, kick_drift_at(g, KICK_DRIFT_ARGS_AT(first_parity)));
    if (!workers_meet(step_sync, workers, flags, phase++, NO_BOOKS)) return;
    for (int step = 0; step < n_steps; ++step) {
        const int parity = (first_parity + step) & 1, next = step + 1 < n_steps;
        /* the sink's count before this step's kicks: read while no worker can be past the pair pass */
        const int sunk = flags[FLAG_SUNK];
        if (!flags[FLAG_HALT] && flags[rebuild_slot(parity)]) {
            FOR_EACH_GRAIN(phase, bin_grains_at(g, BIN_ARGS));
            if (!workers_meet(step_sync, workers, flags, phase++, NO_BOOKS)) return;
            FOR_EACH_GRAIN(phase, build_neighbours_at(g, BUILD_ARGS));
            if (!workers_meet(step_sync, workers, flags, phase++, NO_BOOKS)) return;
        } else if (w == 0) {
            bin_grains_at(0, BIN_ARGS);  /* its books alone: nothing to bin */
        }
        FOR_EACH_GRAIN(phase, pair_forces_at(g, PAIR_ARGS));
        if (!workers_meet(step_sync, workers, flags, phase++, NO_BOOKS)) return;
        /* the next step's drift (and its books, at the meeting) comes with this step's sums */
        FOR_EACH_GRAIN(phase, sum_kick_drift_at(g, next, STEP_ARGS, pos_at_build, half_skin));
        if (!workers_meet(step_sync, workers, flags, phase++, next ? 1 - parity : NO_BOOKS)) return;
        /* grains that reached the sink in these kicks leave now, after every sum that counted them */
        if (next && flags[FLAG_SUNK] != sunk && !flags[FLAG_HALT_DRIFT] && !flags[FLAG_OVERFLOW]) {
            FOR_EACH_GRAIN(phase, remove_leaving_at(g, n_work, work, state));
            if (!workers_meet(step_sync, workers, flags, phase++, NO_BOOKS)) return;
        }
    }
}
#endif
