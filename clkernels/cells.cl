/* cells.cl: cell binning and the per-grain neighbour list, with tangential history carried over.
 *
 * Cells are cubes of side >= 2 R_max + skin, so every neighbour within R_i + R_j + skin lies in the
 * 27 cells around a grain. The replica index is part of the cell key, so grains of different
 * replicas never meet. Binning fills cells in arbitrary order (integer atomics), but each grain's
 * list is sorted by neighbour grain id afterwards, so the lists, and every force sum over them, are
 * deterministic. Lists hold memory slots; grain_id maps a slot to its grain's id (the host reorders
 * the grains in memory from time to time, pyclog/core/memory_order.py), and sorting and merging by
 * id keeps every result independent of that order. Each pair's history is kept once, by its grain of
 * smaller id (see common.h). Capacities are fixed; overflow is flagged with the size needed and the host rebuilds
 * with larger buffers (the old lists and their history are untouched until a build succeeds).
 *
 * Both kernels run every step and do nothing unless the step's drift asked for a rebuild (see
 * common.h). The two neighbour-list sets (0 and 1) alternate: a build reads the set FLAG_NB_CUR names
 * and writes the other, which the next step's drift then names current. The cells are emptied again
 * by forces_and_kick (each grain zeroes its own cell after the build), ready for the next build.
 */

INLINE int cell_coord(preal x, preal lo, preal inv_cell, int n_cells) {
    preal t = (x - lo) * inv_cell;
    if (!(t > (preal)0)) return 0; /* also catches NaN: the instability check reports it */
    if (t >= (preal)(n_cells - 1)) return n_cells - 1;
    return (int)t;
}

INLINE int cell_key(int rep, int cx, int cy, int cz, int nx, int ny, int nz) {
    return ((rep * nz + cz) * ny + cy) * nx + cx;
}

/* The cell grid's arguments: cell_lo = (its lowest corner, m; 1 / the cells' side, 1/m), cell_n = (its cells
 * along x, y, z, 0). The key of the cell of position x in replica rep: */
INLINE int grain_cell(const int rep, const preal4 x, const preal4 cell_lo, const int4 cell_n) {
    return cell_key(rep, cell_coord(x.x, cell_lo.x, cell_lo.w, cell_n.x), cell_coord(x.y, cell_lo.y, cell_lo.w, cell_n.y),
                    cell_coord(x.z, cell_lo.z, cell_lo.w, cell_n.z), cell_n.x, cell_n.y, cell_n.z);
}

/* bin_grains' parameters (shared with the step block, step_block.cl) */
#define BIN_PARAMS const int n_work, __global const int *work, __global const preal4 *pos, __global const int *replica, \
    __global const int *state, const preal4 cell_lo, const int4 cell_n, __global int *cell_count, \
    __global int *cell_grains, const int cell_cap, __global int *flags, const int parity
#define BIN_ARGS n_work, work, pos, replica, state, cell_lo, cell_n, cell_count, cell_grains, cell_cap, flags, parity

/* grain g of the work list into its cell (g = 0 also keeps the build's books) */
KERNEL_BODY void bin_grains_at(const int g, BIN_PARAMS) {
    if (g == 0) {
        flags[FLAG_HALT_DRIFT] = flags[FLAG_HALT];
        /* the contacts the build hands out count from zero (build_neighbours, the next launch) */
        if (!flags[FLAG_HALT] && flags[rebuild_slot(parity)]) flags[FLAG_PAIRS] = 0;
    }
    if (g >= n_work || flags[FLAG_HALT] || !flags[rebuild_slot(parity)]) return;
    const int i = work[g];
    if (state[i] != GRAIN_ACTIVE) return;
    const preal4 x = pos[i];
    const int c = grain_cell(replica[i], x, cell_lo, cell_n);
    const int slot = atomic_inc(&cell_count[c]);
    if (slot < cell_cap) cell_grains[c * cell_cap + slot] = i;
    else flag_overflow(flags, STATUS_CELL_OVERFLOW);
    atomic_max(&flags[FLAG_CELL_NEEDED], slot + 1);
}

__kernel void bin_grains(BIN_PARAMS) { bin_grains_at((int)get_global_id(0), BIN_ARGS); }

/* Each build also sorts every list by neighbour id, splits it at lower (the neighbours of smaller id first),
 * and gives each grain its block of contacts for its upper entries (see common.h), counted by FLAG_PAIRS
 * (reset by bin_grains): with PYCLOG_GROUP_PACK the blocks of a work-group are packed in work-item order
 * at a base that one integer atomic per group takes (GPUs), else each grain takes its own (CPUs). Where
 * a block lands changes no result: every sum runs over the sorted lists, and the read-backs and
 * checkpoints go by grain id. */
/* build_neighbours' parameters (shared with the step block, step_block.cl) */
#define BUILD_PARAMS const int n_work, __global const int *work, __global const preal4 *pos, \
    __global const int *replica, __global const int *state, const preal4 cell_lo, const int4 cell_n, \
    __global const int *cell_count, __global const int *cell_grains, const int cell_cap, const preal skin, \
    NB_SET_PARAMS(0), NB_SET_PARAMS(1), __global preal4 *pos_at_build, __global const int *grain_id, \
    __global const preal *wall_real, __global const int *wall_int, const int n_walls, __global int *wall_near, \
    __global int *flags, const int parity
#define BUILD_ARGS n_work, work, pos, replica, state, cell_lo, cell_n, cell_count, cell_grains, cell_cap, skin, \
    NB_SET_ARGS(0), NB_SET_ARGS(1), pos_at_build, grain_id, wall_real, wall_int, n_walls, wall_near, flags, parity

/* grain g's new list. With PYCLOG_GROUP_PACK every work-item of the group calls it (it holds barriers):
 * up, the group's upper counts, then their prefix sum, and base, where the group's contacts start, are
 * the kernel's local memory */
#if PYCLOG_GROUP_PACK
KERNEL_BODY void build_neighbours_at(const int g, BUILD_PARAMS, __local int *up, __local int *base) {
#else
KERNEL_BODY void build_neighbours_at(const int g, BUILD_PARAMS) {
#endif
    /* the same decision in every work-item; with PYCLOG_GROUP_PACK every work-item reaches the barriers
     * below (PoCL's CPU driver mishandles a return before a barrier, even one the whole group takes) */
    const int go = !flags[FLAG_HALT] && flags[rebuild_slot(parity)];
#if !PYCLOG_GROUP_PACK
    if (!go) return;
#endif
    const int to_1 = !flags[FLAG_NB_CUR];
    const NbSet old = pick_set(!to_1, NB_SET_ARGS(0), NB_SET_ARGS(1));
    const NbSet nb = pick_set(to_1, NB_SET_ARGS(0), NB_SET_ARGS(1));
    const int i = go && g < n_work ? work[g] : -1;
    const int listed = i >= 0 && state[i] == GRAIN_ACTIVE;
    int count = 0, lower = 0;
    preal4 xi = (preal4)(0);
    __global int *list = nb.index + (size_t)(listed ? i : 0) * nb.cap;
    if (listed) {
        xi = pos[i];
        const int rep = replica[i];
        const int nx = cell_n.x, ny = cell_n.y, nz = cell_n.z;
        const int cx = cell_coord(xi.x, cell_lo.x, cell_lo.w, nx), cy = cell_coord(xi.y, cell_lo.y, cell_lo.w, ny),
                  cz = cell_coord(xi.z, cell_lo.z, cell_lo.w, nz);
        for (int z = max(cz - 1, 0); z <= min(cz + 1, nz - 1); ++z)
            for (int y = max(cy - 1, 0); y <= min(cy + 1, ny - 1); ++y)
                for (int x = max(cx - 1, 0); x <= min(cx + 1, nx - 1); ++x) {
                    const int c = cell_key(rep, x, y, z, nx, ny, nz);
                    const int m = min(cell_count[c], cell_cap);
                    for (int s = 0; s < m; ++s) {
                        const int j = cell_grains[c * cell_cap + s];
                        if (j == i) continue;
                        const preal4 xj = pos[j];
                        preal4 d = xi - xj;
                        d.w = (preal)0;
                        const preal cut = xi.w + xj.w + skin;
                        if (NORM2_3(d) < cut * cut) {
                            if (count < nb.cap) list[count] = j;
                            ++count;
                        }
                    }
                }
        atomic_max(&flags[FLAG_NB_NEEDED], count);
        if (count > nb.cap) { flag_overflow(flags, STATUS_NB_OVERFLOW); count = nb.cap; }
        /* insertion sort by neighbour id: a fixed order for the force sum, whatever the memory order */
        const int id_i = grain_id[i];
        for (int a = 1; a < count; ++a) {
            const int v = list[a], id_v = grain_id[v];
            int b = a - 1;
            while (b >= 0 && grain_id[list[b]] > id_v) { list[b + 1] = list[b]; --b; }
            list[b + 1] = v;
        }
        while (lower < count && grain_id[list[lower]] < id_i) ++lower;
    } else if (i >= 0) {
        nb.count[i] = 0;
        nb.lower[i] = 0;
    }
#if PYCLOG_GROUP_PACK
    /* the group's blocks of contacts: a prefix sum of the upper counts in local memory */
    const int lid = (int)get_local_id(0);
    up[lid] = count - lower;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid == 0) {
        int sum = 0;
        for (int a = 0; a < BUILD_GROUP; ++a) { const int u = up[a]; up[a] = sum; sum += u; }
        *base = sum ? atomic_add(&flags[FLAG_PAIRS], sum) : 0;
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    if (!listed) return;
    const int offset = *base + up[lid];
#else
    if (!listed) return;
    const int offset = atomic_add(&flags[FLAG_PAIRS], count - lower);
#endif
    if (offset + (count - lower) > nb.pair_cap) { flag_overflow(flags, STATUS_PAIR_OVERFLOW); return; }
    /* carry each surviving pair's history (its HISTORY_REAL4S real4) from the old set, where it sat with
     * the same grain (the lower id owns a pair in any set); new pairs start from zero. The old upper entries
     * are sorted by id too, their slots in the current memory order (a reorder remaps them) */
    const int n_old = old.count[i];
    const int old_lower = clamp(old.lower[i], 0, n_old), old_offset = old.offset[i];
    __global const int *old_list = old.index + (size_t)i * old.cap;
    int p = old_lower;
    for (int a = lower; a < count; ++a) {
        const int j = list[a], id_j = grain_id[j];
        while (p < n_old && grain_id[old_list[p]] < id_j) ++p;
        const int kept = p < n_old && old_list[p] == j;
        const size_t to = (size_t)(offset + a - lower) * HISTORY_REAL4S;
        const size_t from = (size_t)(old_offset + p - old_lower) * HISTORY_REAL4S;
        for (int h = 0; h < HISTORY_REAL4S; ++h) nb.shear[to + h] = kept ? old.shear[from + h] : (real4)(0);
    }
    nb.count[i] = count;
    nb.lower[i] = lower;
    nb.offset[i] = offset;
    pos_at_build[i] = xi;
#if PYCLOG_WALLS
    wall_near[i] = walls_near(wall_real, wall_int, n_walls, xi, xi.w + skin);  /* with pos_at_build: see walls.h */
#endif
}

#if PYCLOG_GROUP_PACK
__kernel __attribute__((reqd_work_group_size(BUILD_GROUP, 1, 1))) void build_neighbours(BUILD_PARAMS) {
    __local int up[BUILD_GROUP];
    __local int base;
    build_neighbours_at((int)get_global_id(0), BUILD_ARGS, up, &base);
}
#else
__kernel void build_neighbours(BUILD_PARAMS) { build_neighbours_at((int)get_global_id(0), BUILD_ARGS); }
#endif

/* For each lower entry of grain i's list (partner j of smaller id), the contact number of the pair in
 * j's block: i's place among j's upper entries, found by bisection (j's list is sorted by id); -1 if
 * absent (the lists are symmetric, so only after an overflow that the host then redoes). */
INLINE void link_lower(const int i, const NbSet nb, __global const int *grain_id) {
    const int id_i = grain_id[i], lower = nb.lower[i];
    __global const int *list = nb.index + (size_t)i * nb.cap;
    __global int *pair = nb.pair + (size_t)i * nb.cap;
    for (int a = 0; a < lower; ++a) {
        const int j = list[a];
        __global const int *other = nb.index + (size_t)j * nb.cap;
        const int count_j = nb.count[j], lower_j = nb.lower[j];
        int lo = lower_j, hi = count_j;
        while (lo < hi) {
            const int mid = (lo + hi) / 2;
            if (grain_id[other[mid]] < id_i) lo = mid + 1;
            else hi = mid;
        }
        pair[a] = (lo < count_j && other[lo] == i) ? nb.offset[j] + (lo - lower_j) : -1;
    }
}

/* link_lower for every grain of set link_set, after a build the host asked for (the device loop's
 * builds are linked by forces_and_kick in the same step) */
__kernel void link_pairs(const int n_work, __global const int *work, __global const int *state,
                         NB_SET_PARAMS(0), NB_SET_PARAMS(1), __global const int *grain_id, const int link_set) {
    if ((int)get_global_id(0) >= n_work) return;
    const int i = work[get_global_id(0)];
    if (state[i] != GRAIN_ACTIVE) return;
    link_lower(i, pick_set(link_set, NB_SET_ARGS(0), NB_SET_ARGS(1)), grain_id);
}
