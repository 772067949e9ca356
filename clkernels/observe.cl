/* observe.cl: the per-replica summary the protocol polls, reduced on the device so that a poll reads
 * O(replicas) bytes instead of every grain's state.
 *
 * One work-item per replica sums over its grains in grain-id order (rep_grains lists their memory
 * slots in ascending grain id, between rep_start[r] and rep_start[r + 1]), with the host's expressions in the host's order and
 * without FMA contraction, so that in float64 and mixed builds every value equals the NumPy one
 * bitwise (Simulation.kinetic_energy, the protocol's outlet tests). float32 builds sum in float32.
 *
 * summary[r] = (kinetic energy of the active grains, J;
 *               largest speed of the active, not yet exited grains within `reach` of the outlet
 *               centre, m/s (0 when there are none);
 *               how many such grains;
 *               how many active, not yet exited grains are over the hole: axial distance from the
 *               outlet centre below hole_radius - R)
 *
 * The outlet tests are the twins of pyclog.hopper.outlet_region's predicates near_outlet, over_hole and
 * speeds (the same expressions in the same order); reach and hole_radius come from its
 * summary_parameters(), which states the outlet region once.
 */
#pragma OPENCL FP_CONTRACT OFF
#if PYCLOG_DOUBLE || PYCLOG_MIXED
typedef double sreal;
typedef double4 sreal4;
#else
typedef float sreal;
typedef float4 sreal4;
#endif

__kernel void replica_summary(const int n_replicas, __global const int *rep_start, __global const int *rep_grains,
                              __global const preal4 *pos, __global const real4 *vel, __global const real4 *omega,
                              __global const sreal *mass_s, __global const sreal *radius_s, __global const int *state,
                              __global const int *exit_step, const sreal cx, const sreal cy, const sreal cz,
                              const sreal reach, const sreal hole_radius, __global sreal4 *summary) {
    const int r = get_global_id(0);
    if (r >= n_replicas) return;
    sreal energy = (sreal)0, v_max = (sreal)0, near = (sreal)0, over = (sreal)0;
    for (int k = rep_start[r]; k < rep_start[r + 1]; ++k) {
        const int i = rep_grains[k];
        if (state[i] != GRAIN_ACTIVE) continue;
        const sreal vx = (sreal)vel[i].x, vy = (sreal)vel[i].y, vz = (sreal)vel[i].z;
        const sreal wx = (sreal)omega[i].x, wy = (sreal)omega[i].y, wz = (sreal)omega[i].z;
        const sreal m = mass_s[i], R = radius_s[i];
        const sreal v2 = vx * vx + vy * vy + vz * vz, w2 = wx * wx + wy * wy + wz * wz;
        /* 0.5 m v^2 + 0.5 (2/5) m R^2 w^2, as Simulation.kinetic_energy writes it */
        energy += (sreal)0.5 * m * v2 + (sreal)(0.5 * SPHERE_INERTIA) * m * (R * R) * w2;
        if (exit_step[i] >= 0) continue;
        const sreal x = (sreal)pos[i].x - cx, y = (sreal)pos[i].y - cy, z = (sreal)pos[i].z - cz;
        if (sqrt(x * x + y * y + z * z) < reach) {
            v_max = fmax(v_max, sqrt(v2));
            near += (sreal)1;
        }
        if (sqrt(x * x + y * y) < hole_radius - R) over += (sreal)1;
    }
    summary[r] = (sreal4)(energy, v_max, near, over);
}
