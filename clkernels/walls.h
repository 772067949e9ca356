/* walls.h: the contact geometry of the analytic walls (see pyclog/core/walls.py for the shapes and edge rules).
 *
 * Each wall has REALS_PER_WALL = 8 reals and INTS_PER_WALL = 4 ints (kind id, edge flags, material, guard).
 * Each shape has one function here, <kind>_contact(p, low_on, high_on, x, radius, &n, &delta), the twin
 * of its class's reference_contact in walls.py, compiled when PYCLOG_WALL_<KIND> is set: it returns 1
 * and the unit normal n (towards the grain) and the overlap delta when the grain (centre x, radius)
 * touches the wall of parameters p. A sheet finds the closest point c of its surface (inside the face,
 * or on an edge that is switched on) and sheet_contact makes the contact: n = (x - c)/|x - c|,
 * delta = R - |x - c|; a plane gives n and the signed distance directly. The host generates the
 * dispatch over the compiled shapes, WALL_SHAPE_CONTACT, from the registry of shapes.
 */
/* WALL_KIND_*, EDGE_*, REALS_PER_WALL and INTS_PER_WALL come from pyclog/core (the prelude). */

/* parameter t of the closest point along an edge-bounded coordinate, or -1 when the edge is off */
INLINE int clamp_with_edges(preal *t, preal lo, preal hi, int low_edge_on, int high_edge_on) {
    if (*t < lo) { if (!low_edge_on) return 0; *t = lo; }
    else if (*t > hi) { if (!high_edge_on) return 0; *t = hi; }
    return 1;
}

/* unit horizontal direction from the axis (cx, cy) to x, and the distance rho */
INLINE preal4 radial_direction(preal4 x, preal cx, preal cy, preal *rho) {
    preal dx = x.x - cx, dy = x.y - cy;
    *rho = sqrt(dx * dx + dy * dy);
    if (*rho > (preal)0) return pvec3(dx / *rho, dy / *rho, (preal)0);
    return pvec3((preal)1, (preal)0, (preal)0); /* on the axis any direction gives the same distance */
}

/* the contact of grain (x, radius) with the closest point c of a sheet: 1 and n, delta when they overlap */
INLINE int sheet_contact(preal4 c, preal4 x, preal radius, real4 *n, real *delta) {
    preal4 d = x - c;
    d.w = (preal)0;
    preal len = sqrt(NORM2_3(d));
    if (len >= radius || len <= (preal)0) return 0;
    *n = TO_REAL4(d / len);
    *delta = (real)(radius - len);
    return 1;
}

#if PYCLOG_WALL_PLANE
/* p: point (3), unit normal (3); one-sided: delta = R - (x - point) . n */
INLINE int plane_contact(__global const preal *p, int low_on, int high_on, preal4 x, preal radius, real4 *n,
                         real *delta) {
    preal4 normal = pvec3(p[3], p[4], p[5]);
    preal d = (x.x - p[0]) * normal.x + (x.y - p[1]) * normal.y + (x.z - p[2]) * normal.z;
    *delta = (real)(radius - d);
    *n = TO_REAL4(normal);
    return radius - d > (preal)0;
}
#endif

#if PYCLOG_WALL_ANNULUS
/* p: cx, cy, z, r_inner, r_outer */
INLINE int annulus_contact(__global const preal *p, int low_on, int high_on, preal4 x, preal radius, real4 *n,
                           real *delta) {
    preal rho;
    preal4 e = radial_direction(x, p[0], p[1], &rho);
    if (!clamp_with_edges(&rho, p[3], p[4], low_on, high_on)) return 0;
    return sheet_contact(pvec3(p[0] + rho * e.x, p[1] + rho * e.y, p[2]), x, radius, n, delta);
}
#endif

#if PYCLOG_WALL_CYLINDER
/* p: cx, cy, radius, z_low, z_high */
INLINE int cylinder_contact(__global const preal *p, int low_on, int high_on, preal4 x, preal radius, real4 *n,
                            real *delta) {
    preal rho;
    preal4 e = radial_direction(x, p[0], p[1], &rho);
    preal z = x.z;
    if (!clamp_with_edges(&z, p[3], p[4], low_on, high_on)) return 0;
    return sheet_contact(pvec3(p[0] + p[2] * e.x, p[1] + p[2] * e.y, z), x, radius, n, delta);
}
#endif

#if PYCLOG_WALL_CONE
/* p: cx, cy, r_low, z_low, r_high, z_high */
INLINE int cone_contact(__global const preal *p, int low_on, int high_on, preal4 x, preal radius, real4 *n,
                        real *delta) {
    preal rho;
    preal4 e = radial_direction(x, p[0], p[1], &rho);
    /* closest point on the generator segment A=(r_low, z_low) -> B=(r_high, z_high), meridian plane */
    preal ar = p[4] - p[2], az = p[5] - p[3];
    preal t = ((rho - p[2]) * ar + (x.z - p[3]) * az) / (ar * ar + az * az);
    if (!clamp_with_edges(&t, (preal)0, (preal)1, low_on, high_on)) return 0;
    preal r = p[2] + t * ar;
    return sheet_contact(pvec3(p[0] + r * e.x, p[1] + r * e.y, p[3] + t * az), x, radius, n, delta);
}
#endif

/* Contact geometry of grain (x, radius) with wall k: returns 1 and n, delta when they overlap. The
 * low edge of a guarded wall counts only while its guard is switched off. */
INLINE int wall_contact(int k, __global const preal *wall_real, __global const int *wall_int,
                        __global const int *wall_on, preal4 x, preal radius, real4 *n, real *delta) {
    __global const preal *p = wall_real + REALS_PER_WALL * k;
    __global const int *q = wall_int + INTS_PER_WALL * k;
    const int kind = q[0], edges = q[1], guard = q[3];
    int low_on = (edges & EDGE_LOW) != 0;
    if ((edges & EDGE_LOW_GUARDED) && guard >= 0 && wall_on[guard]) low_on = 0;
    const int high_on = (edges & EDGE_HIGH) != 0;
    return WALL_SHAPE_CONTACT(kind, p, low_on, high_on, x, radius, n, delta);
}

/* The walls a grain may touch before the next build: bit k of wall_near[i] is set when grain i, at
 * its position of the last build, lies within its radius plus the skin of wall k with both its edges
 * on (a superset of every contact its switches allow). The rebuild comes before the grain has moved
 * half a skin, so a wall whose bit is clear cannot touch it, and its history is zero (a contact that
 * ended while the wall was near was forgotten then). Walls from index WALLS_IN_MASK on, and mesh
 * walls (binned in the cell grid instead), are always near. */
#define WALLS_IN_MASK 31
INLINE int wall_is_near(const int near, const int k) { return k >= WALLS_IN_MASK || ((near >> k) & 1); }

INLINE int walls_near(__global const preal *wall_real, __global const int *wall_int, const int n_walls,
                      const preal4 x, const preal reach) {
    int near = 0;
    for (int k = 0; k < min(n_walls, WALLS_IN_MASK); ++k) {
        const int kind = wall_int[INTS_PER_WALL * k];
        real4 n;
        real delta;
        if (kind == WALL_KIND_MESH || WALL_SHAPE_CONTACT(kind, wall_real + REALS_PER_WALL * k, 1, 1, x, reach, &n, &delta))
            near |= 1 << k;
    }
    return near;
}
