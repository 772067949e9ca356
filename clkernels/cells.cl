/* cells.cl: cell binning and the per-grain neighbour list, with tangential history carried over.
 *
 * Cells are cubes of side >= 2 R_max + skin, so every neighbour within R_i + R_j + skin lies in the
 * 27 cells around a grain. The replica index is part of the cell key, so grains of different
 * replicas never meet. Binning fills cells in arbitrary order (integer atomics), but each grain's
 * list is sorted by neighbour grain id afterwards, so the lists, and every force sum over them, are
 * deterministic. Lists hold memory slots; grain_id maps a slot to its grain's id (the host reorders
 * the grains in memory from time to time, pyclog/core/memory_order.py), and sorting and merging by
 * id keeps every result independent of that order. Capacities are fixed; overflow is flagged with the size needed and the host rebuilds
 * with larger buffers (the old lists and their history are untouched until a build succeeds).
 *
 * Both kernels run every step and do nothing unless the step's drift asked for a rebuild (see
 * common.h). The two neighbour-list sets (0 and 1) alternate: a build reads the set FLAG_NB_CUR names
 * and writes the other, which the next step's drift then names current. The cells are emptied again
 * by forces_and_kick (each grain zeroes its own cell after the build), ready for the next build.
 */

inline int cell_coord(preal x, preal lo, preal inv_cell, int n_cells) {
    preal t = (x - lo) * inv_cell;
    if (!(t > (preal)0)) return 0; /* also catches NaN: the instability check reports it */
    if (t >= (preal)(n_cells - 1)) return n_cells - 1;
    return (int)t;
}

inline int cell_key(int rep, int cx, int cy, int cz, int nx, int ny, int nz) {
    return ((rep * nz + cz) * ny + cy) * nx + cx;
}

__kernel void bin_grains(const int n_work, __global const int *work, __global const preal4 *pos, __global const int *replica,
                         __global const int *state, const preal lo_x, const preal lo_y, const preal lo_z,
                         const preal inv_cell, const int nx, const int ny, const int nz,
                         __global int *cell_count, __global int *cell_grains, const int cell_cap,
                         __global int *flags, const int parity) {
    if (get_global_id(0) == 0) flags[FLAG_HALT_DRIFT] = flags[FLAG_HALT];
    if ((int)get_global_id(0) >= n_work || flags[FLAG_HALT] || !flags[rebuild_slot(parity)]) return;
    const int i = work[get_global_id(0)];
    if (state[i] != GRAIN_ACTIVE) return;
    const preal4 x = pos[i];
    const int c = cell_key(replica[i], cell_coord(x.x, lo_x, inv_cell, nx),
                           cell_coord(x.y, lo_y, inv_cell, ny), cell_coord(x.z, lo_z, inv_cell, nz), nx, ny, nz);
    const int slot = atomic_inc(&cell_count[c]);
    if (slot < cell_cap) cell_grains[c * cell_cap + slot] = i;
    else flag_overflow(flags, STATUS_CELL_OVERFLOW);
    atomic_max(&flags[FLAG_CELL_NEEDED], slot + 1);
}

__kernel void build_neighbours(const int n_work, __global const int *work, __global const preal4 *pos, __global const int *replica,
                               __global const int *state, const preal lo_x, const preal lo_y,
                               const preal lo_z, const preal inv_cell, const int nx, const int ny,
                               const int nz, __global const int *cell_count,
                               __global const int *cell_grains, const int cell_cap, const preal skin,
                               __global int *count_0, __global int *index_0,
                               __global real4 *shear_0, const int cap_0,
                               __global int *count_1, __global int *index_1,
                               __global real4 *shear_1, const int cap_1,
                               __global preal4 *pos_at_build, __global const int *grain_id,
                               __global int *flags, const int parity) {
    if ((int)get_global_id(0) >= n_work || flags[FLAG_HALT] || !flags[rebuild_slot(parity)]) return;
    const int to_1 = !flags[FLAG_NB_CUR];
    __global const int *old_count = to_1 ? count_0 : count_1;
    __global const int *old_index = to_1 ? index_0 : index_1;
    __global const real4 *old_shear = to_1 ? shear_0 : shear_1;
    const int old_cap = to_1 ? cap_0 : cap_1;
    __global int *new_count = to_1 ? count_1 : count_0;
    __global int *new_index = to_1 ? index_1 : index_0;
    __global real4 *new_shear = to_1 ? shear_1 : shear_0;
    const int nb_cap = to_1 ? cap_1 : cap_0;
    const int i = work[get_global_id(0)];
    if (state[i] != GRAIN_ACTIVE) { new_count[i] = 0; return; }
    const preal4 xi = pos[i];
    const int rep = replica[i];
    const int cx = cell_coord(xi.x, lo_x, inv_cell, nx), cy = cell_coord(xi.y, lo_y, inv_cell, ny),
              cz = cell_coord(xi.z, lo_z, inv_cell, nz);
    __global int *list = new_index + (size_t)i * nb_cap;
    int count = 0;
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
                        if (count < nb_cap) list[count] = j;
                        ++count;
                    }
                }
            }
    atomic_max(&flags[FLAG_NB_NEEDED], count);
    if (count > nb_cap) { flag_overflow(flags, STATUS_NB_OVERFLOW); count = nb_cap; }
    /* insertion sort by neighbour id: a fixed order for the force sum, whatever the memory order */
    for (int a = 1; a < count; ++a) {
        const int v = list[a], id_v = grain_id[v];
        int b = a - 1;
        while (b >= 0 && grain_id[list[b]] > id_v) { list[b + 1] = list[b]; --b; }
        list[b + 1] = v;
    }
    /* carry each surviving pair's history (its HISTORY_REAL4S real4); new pairs start from zero (the old list
     * is sorted by id too, its slots in the current memory order: a reorder remaps them) */
    const int n_old = old_count[i];
    __global const int *old = old_index + (size_t)i * old_cap;
    int p = 0;
    for (int a = 0; a < count; ++a) {
        const int j = list[a], id_j = grain_id[j];
        while (p < n_old && grain_id[old[p]] < id_j) ++p;
        const int kept = p < n_old && old[p] == j;
        for (int h = 0; h < HISTORY_REAL4S; ++h)
            new_shear[((size_t)i * nb_cap + a) * HISTORY_REAL4S + h] =
                kept ? old_shear[((size_t)i * old_cap + p) * HISTORY_REAL4S + h] : (real4)(0);
    }
    new_count[i] = count;
    pos_at_build[i] = xi;
}
