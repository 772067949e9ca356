/* walls.h: closest points on the analytic walls (see pyclog/core/walls.py for the shapes and edge rules).
 *
 * Each wall has REALS_PER_WALL = 8 reals and INTS_PER_WALL = 4 ints (kind, edge flags, material, guard). A function returns 1 and the
 * closest point c when the grain centre x has a valid closest point on the wall (inside the face, or
 * on an edge that is switched on), else 0. The contact is then the usual one with n = (x - c)/|x - c|
 * and delta = R - |x - c|; a plane gives n and the signed distance directly.
 */
/* WALL_KIND_*, EDGE_*, REALS_PER_WALL and INTS_PER_WALL come from pyclog/core/constants.py (the prelude). */

/* parameter t of the closest point along an edge-bounded coordinate, or -1 when the edge is off */
inline int clamp_with_edges(preal *t, preal lo, preal hi, int low_edge_on, int high_edge_on) {
    if (*t < lo) { if (!low_edge_on) return 0; *t = lo; }
    else if (*t > hi) { if (!high_edge_on) return 0; *t = hi; }
    return 1;
}

/* unit horizontal direction from the axis (cx, cy) to x, and the distance rho */
inline preal4 radial_direction(preal4 x, preal cx, preal cy, preal *rho) {
    preal dx = x.x - cx, dy = x.y - cy;
    *rho = sqrt(dx * dx + dy * dy);
    if (*rho > (preal)0) return pvec3(dx / *rho, dy / *rho, (preal)0);
    return pvec3((preal)1, (preal)0, (preal)0); /* on the axis any direction gives the same distance */
}

inline int wall_closest_point(int kind, __global const preal *p, int low_on, int high_on, preal4 x,
                              preal4 *c) {
    preal rho;
#if PYCLOG_WALL_ANNULUS
    if (kind == WALL_KIND_ANNULUS) { /* p: cx, cy, z, r_inner, r_outer */
        preal4 e = radial_direction(x, p[0], p[1], &rho);
        if (!clamp_with_edges(&rho, p[3], p[4], low_on, high_on)) return 0;
        *c = pvec3(p[0] + rho * e.x, p[1] + rho * e.y, p[2]);
        return 1;
    }
#endif
#if PYCLOG_WALL_CYLINDER
    if (kind == WALL_KIND_CYLINDER) { /* p: cx, cy, radius, z_low, z_high */
        preal4 e = radial_direction(x, p[0], p[1], &rho);
        preal z = x.z;
        if (!clamp_with_edges(&z, p[3], p[4], low_on, high_on)) return 0;
        *c = pvec3(p[0] + p[2] * e.x, p[1] + p[2] * e.y, z);
        return 1;
    }
#endif
#if PYCLOG_WALL_CONE
    if (kind == WALL_KIND_CONE) { /* p: cx, cy, r_low, z_low, r_high, z_high */
        preal4 e = radial_direction(x, p[0], p[1], &rho);
        /* closest point on the generator segment A=(r_low, z_low) -> B=(r_high, z_high), meridian plane */
        preal ar = p[4] - p[2], az = p[5] - p[3];
        preal t = ((rho - p[2]) * ar + (x.z - p[3]) * az) / (ar * ar + az * az);
        if (!clamp_with_edges(&t, (preal)0, (preal)1, low_on, high_on)) return 0;
        preal r = p[2] + t * ar;
        *c = pvec3(p[0] + r * e.x, p[1] + r * e.y, p[3] + t * az);
        return 1;
    }
#endif
    return 0;
}

/* Contact geometry of grain (x, radius) with wall k: returns 1 and n, delta when they overlap. */
inline int wall_contact(int k, __global const preal *wall_real, __global const int *wall_int,
                        __global const int *wall_on, preal4 x, preal radius, real4 *n, real *delta) {
    __global const preal *p = wall_real + REALS_PER_WALL * k;
    __global const int *q = wall_int + INTS_PER_WALL * k;
    const int kind = q[0], edges = q[1], guard = q[3];
#if PYCLOG_WALL_PLANE
    if (kind == WALL_KIND_PLANE) {
        preal4 normal = pvec3(p[3], p[4], p[5]);
        preal d = (x.x - p[0]) * normal.x + (x.y - p[1]) * normal.y + (x.z - p[2]) * normal.z;
        *delta = (real)(radius - d);
        *n = TO_REAL4(normal);
        return radius - d > (preal)0;
    }
#endif
    int low_on = (edges & EDGE_LOW) != 0;
    if ((edges & EDGE_LOW_GUARDED) && guard >= 0 && wall_on[guard]) low_on = 0;
    const int high_on = (edges & EDGE_HIGH) != 0;
    preal4 c;
    if (!wall_closest_point(kind, p, low_on, high_on, x, &c)) return 0;
    preal4 d = x - c;
    d.w = (preal)0;
    preal len = sqrt(NORM2_3(d));
    if (len >= radius || len <= (preal)0) return 0;
    *n = TO_REAL4(d / len);
    *delta = (real)(radius - len);
    return 1;
}
