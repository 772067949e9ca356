/* step_block.cl: a whole block of steps in one launch, for CPU drivers (PoCL), where each launch costs
 * tens of microseconds of hand-over between the driver's threads while a global barrier between
 * spinning threads costs well under one.
 *
 * The launch has one work-item per work-group and as many work-groups ("workers") as the host chose
 * (at most the device's compute units, so that all of them run at once). Worker w takes a contiguous
 * share of the work list and runs, step after step, the bodies of the five kernels of a step
 * (kick_drift_at, bin_grains_at, build_neighbours_at, pair_forces_at, forces_and_kick_at) over it, the
 * workers meeting between two bodies where the next reads what the last wrote. A launch boundary is
 * exactly such a meeting, and each body reads only flags that no other grain writes in the same body
 * (common.h), so a block gives the same bits as the same steps launched kernel by kernel, with any
 * number of workers. Builds are skipped, with their two meetings, in the steps that ask for none: after
 * the drift's meeting the request and the halt are settled for the rest of the step.
 *
 * Only without PYCLOG_GROUP_PACK (the CPU build): on GPUs the kernels launch one by one (engine.py). */
#if !PYCLOG_GROUP_PACK

/* Every worker of the block waits here for all the others (a counter and a generation in step_sync[0],
 * step_sync[1]). Returns 0 once a wait ran past STEP_SYNC_SPINS or another worker's did (step_sync[2],
 * FLAG_SYNC_FAILED): the driver could not run the workers at once, and the host stops with an error. */
inline int workers_meet(__global int *step_sync, const int workers, __global int *flags) {
    if (workers == 1) return 1;
    volatile __global int *sync = step_sync;
    mem_fence(CLK_GLOBAL_MEM_FENCE);
    const int generation = sync[1];
    if (atomic_inc(&step_sync[0]) == workers - 1) {
        atomic_xchg(&step_sync[0], 0);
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
    /* this worker's grains g in [lo, hi) (rounded up, so that worker 0 holds g = 0, which keeps the step's
     * books; with no grains left it visits g = 0 for them alone) */
    const int lo = (int)(((long)n_work * w + workers - 1) / workers);
    const int hi = max((int)(((long)n_work * (w + 1) + workers - 1) / workers), w == 0 ? 1 : 0);
    for (int step = 0; step < n_steps; ++step) {
        const int parity = (first_parity + step) & 1;
        for (int g = lo; g < hi; ++g) kick_drift_at(g, KICK_DRIFT_ARGS);
        if (!workers_meet(step_sync, workers, flags)) return;
        if (!flags[FLAG_HALT] && flags[rebuild_slot(parity)]) {
            for (int g = lo; g < hi; ++g) bin_grains_at(g, BIN_ARGS);
            if (!workers_meet(step_sync, workers, flags)) return;
            for (int g = lo; g < hi; ++g) build_neighbours_at(g, BUILD_ARGS);
            if (!workers_meet(step_sync, workers, flags)) return;
        } else if (w == 0) {
            bin_grains_at(0, BIN_ARGS);  /* its books alone: nothing to bin */
        }
        for (int g = lo; g < hi; ++g) pair_forces_at(g, PAIR_ARGS);
        if (!workers_meet(step_sync, workers, flags)) return;
        for (int g = lo; g < hi; ++g) forces_and_kick_at(g, STEP_ARGS);
        if (!workers_meet(step_sync, workers, flags)) return;
    }
}
#endif
