/* common.h: the `real` type and small vector helpers shared by every pyclog kernel.
 *
 * The host prepends the feature defines (PYCLOG_DOUBLE, PYCLOG_FRICTION, ...; each 0 or 1) and the
 * constants shared with Python (pyclog/core/constants.py).
 * Vectors are real4 with w used for a scalar (pos.w = radius) or 0, so that one load brings a
 * whole grain and the OpenCL geometric built-ins (dot, cross, length) apply.
 * Units are SI throughout.
 */
/* real: forces, velocities and the contact law; preal: positions, walls and the overlap
 * (float64, float32, or "mixed": float64 positions with float32 contact arithmetic, so that the
 * overlap delta = R_i + R_j - |r_ij| keeps its digits when |x| >> delta). */
#if PYCLOG_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double real;
typedef double4 real4;
typedef double preal;
typedef double4 preal4;
#define TO_REAL4(v) (v)
#define TO_PREAL4(v) (v)
#elif PYCLOG_MIXED
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef float real;
typedef float4 real4;
typedef double preal;
typedef double4 preal4;
#define TO_REAL4(v) convert_float4(v)
#define TO_PREAL4(v) convert_double4(v)
#else
typedef float real;
typedef float4 real4;
typedef float preal;
typedef float4 preal4;
#define TO_REAL4(v) (v)
#define TO_PREAL4(v) (v)
#endif

/* Grain states (GRAIN_*), the slots of the flags buffer (FLAG_*), the status bits
 * (STATUS_*), the Coulomb modes (SHEAR_*, STUCK_STEPS), the wall kinds, edge bits and table widths
 * (WALL_KIND_*, EDGE_*, *_PER_WALL) and the physical constants (SPHERE_INERTIA, SQRT_5_6) are not typed here: the host generates their
 * `#define`s from pyclog/core/constants.py (where each is explained) into the prelude of the program. */

/* The step loop stays on the device: the host enqueues a block of steps (kick_drift, bin_grains,
 * build_neighbours, pair_forces, forces_and_kick each; on CPUs the same bodies in one launch of
 * step_block, step_block.cl) and reads the flags once at its end. Each kernel decides
 * from the flags whether it has anything to do, reading only slots that no work-item of the same
 * launch writes (so every work-item takes the same decision, and no read races a write). The
 * kernels of step s get parity = s % 2 as an argument: the drift of step s requests a rebuild in
 * slot rebuild_slot(parity), and work-item 0 of the same drift settles step s - 1's request (the
 * other slot: switch the current set if it rebuilt, clear the slot), so no extra launch is needed (in a
 * step block, where the drift runs in the pass of the last step's sums, the worker that closes the
 * meeting after that pass keeps these books: step_block.cl).
 *   kick_drift     nothing once halted (FLAG_HALT_DRIFT) or after a capacity overflow (the host then
 *                  resumes the step); work-item 0 also halts the block on an instability flagged by
 *                  the last step (the drift itself still runs, as the host always had it), else
 *                  counts the step
 *   bin_grains, build_neighbours  nothing once halted or unless this step's drift asked for a build
 *   forces_and_kick  nothing once halted or after an overflow in this step's build */
/* Every device function is always inlined. Left to PoCL's inliner, the contact law (mindlin_tangential)
 * and the per-grain sums (grain_sum) stayed calls that pass their structs through memory: inlined, a step
 * of 8 packed `small` hoppers costs 10-20 % less, with the same bits (PoCL 3.1, float64). A kernel's body,
 * called per grain by its kernel and by step_block (step_block.cl), is marked KERNEL_BODY: a call per
 * grain, passing some sixty arguments, made the kernels 1.2-1.5x slower. */
#define INLINE inline __attribute__((always_inline))
#define KERNEL_BODY INLINE

/* PREFETCH(p): start loading the cache line of *p now, for a use a few grains later. With PYCLOG_PREFETCH
 * (the host's choice on a CPU, where the batch's buffers overflow the caches) and clang (PoCL): there a step
 * waits on the loads that go through an index (a partner's pair results through its link, a neighbour's
 * motion), which no hardware prefetcher follows. A bed of 1e6 grains spent a fifth of its step on the
 * partners' pair results; with the sums and the pair pass prefetching, its step takes about 0.75x the
 * time, while `small` hoppers, whose data stay in the caches, ran 1.1x slower with it. On GPUs other
 * work-items hide that wait. OpenCL's own prefetch() built-in compiles to nothing in PoCL 3.1, hence
 * clang's. A hint only: the results are the same bits. */
#if PYCLOG_PREFETCH && defined(__clang__)
#define PREFETCHING 1
#define PREFETCH(p) __builtin_prefetch(p)
#else
#define PREFETCHING 0
#define PREFETCH(p) ((void)0)
#endif
/* how many grains of the work list ahead the passes prefetch (measured at 1e6 grains: 4 and 8 alike) */
#define PREFETCH_AHEAD 4
INLINE int rebuild_slot(int parity) { return parity ? FLAG_REBUILD_ODD : FLAG_REBUILD; }
INLINE void flag_overflow(__global int *flags, int status) {
    atomic_or(&flags[FLAG_STATUS], status);
    atomic_or(&flags[FLAG_OVERFLOW], status);
}

/* Each contact keeps HISTORY_REAL4S real4 of history (u_t with its Coulomb mode, then each added term's
 * of the law compiled in) and each material pair PAIR_REAL4S real4 of parameters ((Y*, G*, beta, mu),
 * then each added term's columns): the prelude defines both from the terms' declarations
 * (pyclog.core.law.kernel_prelude), and OUT_REAL4S below. */

/* Each contact is evaluated once (forces.cl: pair_forces) and its results are added to both grains in a
 * second pass. A neighbour-list set holds, per grain i, the full list of its neighbours (index: slots,
 * sorted by neighbour id; count) in which the first lower[i] have a smaller id than i (its "lower" entries) and the
 * rest a larger one ("upper"). The pair (i, j) with id_i < id_j belongs to i: its history and its results
 * sit once, at contact number offset[i] + (k - lower[i]) for i's upper entry k, in arrays of pair_cap
 * contacts (one block of contacts per grain, the blocks packed by the build); j reaches it through
 * pair[j's entry of i], filled after each build (link_lower). Per contact the pass leaves OUT_REAL4S
 * real4 in pair_out: (F, delta) with F the force on i, (C, 1) with C = F_t x n for i's tangential force and
 * normal (the torque on either grain about its centre is a C, a = R - delta/2 of that grain) or (0, 0, 0, 0) when the pair does
 * not touch, then each added term's torque on i (minus it on j). */
#define NB_SET_PARAMS(s) __global int *count_##s, __global int *index_##s, __global int *lower_##s, \
    __global int *offset_##s, __global int *pair_##s, __global real4 *shear_##s, const int cap_##s, const int pair_cap_##s
#define NB_SET_ARGS(s) count_##s, index_##s, lower_##s, offset_##s, pair_##s, shear_##s, cap_##s, pair_cap_##s

typedef struct {
    __global int *count, *index, *lower, *offset, *pair;
    __global real4 *shear;
    int cap, pair_cap;
} NbSet;

/* set 1 when one, else set 0 */
INLINE NbSet pick_set(const int one, NB_SET_PARAMS(0), NB_SET_PARAMS(1)) {
    NbSet s;
    s.count = one ? count_1 : count_0;
    s.index = one ? index_1 : index_0;
    s.lower = one ? lower_1 : lower_0;
    s.offset = one ? offset_1 : offset_0;
    s.pair = one ? pair_1 : pair_0;
    s.shear = one ? shear_1 : shear_0;
    s.cap = one ? cap_1 : cap_0;
    s.pair_cap = one ? pair_cap_1 : pair_cap_0;
    return s;
}

INLINE real4 vec3(real x, real y, real z) { return (real4)(x, y, z, (real)0); }
INLINE preal4 pvec3(preal x, preal y, preal z) { return (preal4)(x, y, z, (preal)0); }
/* squared length of the xyz part, summed in the order dot3 uses */
#define NORM2_3(a) ((a).x * (a).x + (a).y * (a).y + (a).z * (a).z)
INLINE real4 xyz(real4 a) { a.w = (real)0; return a; }
INLINE real dot3(real4 a, real4 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
INLINE real4 cross3(real4 a, real4 b) {
    return vec3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

/* grain: the grain's id (not its memory slot), so the smallest id flagged is the same in any memory order */
INLINE void flag_instability(__global int *flags, int status, int grain) {
    atomic_or(&flags[FLAG_STATUS], status);
    atomic_min(&flags[FLAG_GRAIN], grain);
}
