/* mesh.h: the contact geometry of triangle-mesh walls (the twin of pyclog/core/mesh_contact.py, whose
 * docstring states the rule), compiled when PYCLOG_WALL_MESH is set.
 *
 * The triangles of every mesh wall are in mesh_tri (int4: vertex a, b, c, rim bits), their vertices in
 * mesh_vertex (preal4, m, at the wall's start position). The host bins each triangle, over the whole
 * path of its wall's motion and grown by the largest grain radius, into the cells of the neighbour grid
 * (pyclog/core/mesh_grid.py): the triangles of wall k that may touch a grain in spatial cell c are
 * mesh_cell_tri[mesh_cell_start[c * n_walls + k] .. mesh_cell_start[c * n_walls + k + 1]), ascending.
 * A grain looks only at its own cell's list, so the cost is linear in grains and in triangles.
 * A mesh wall guarded by another (the plate under an outlet) has no contacts on its rim (its edges of
 * one triangle, rim bits: edges (0,1), (1,2), (0,2) = 1, 2, 4; corners 0, 1, 2 = 8, 16, 32) while the
 * guard is on, as the guarded edge of an analytic wall.
 *
 * A mesh wall's reals: its velocity (3, m/s) and the duration of its translation (s); it moves from the
 * step wall_start[replica * n_walls + k] on (-1: not yet). Each (grain, mesh wall) keeps MESH_CONTACTS
 * contacts in mesh_shear, MESH_SLOT_REAL4S real4 each: the history (HISTORY_REAL4S) and the normal
 * (w = 1 when the slot holds a contact).
 */
#if PYCLOG_WALL_MESH
#define MESH_SLOT_REAL4S (HISTORY_REAL4S + 1)
/* the snapping distance of closest points onto edges and vertices, in grain radii: far above the
 * rounding of the positions (float64: ~1e-16 |x|; float32: ~1e-7 |x|), far below any overlap */
#if PYCLOG_DOUBLE || PYCLOG_MIXED
#define MESH_SNAP 1e-9
#else
#define MESH_SNAP 1e-4
#endif

INLINE preal pdot3(preal4 a, preal4 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

/* the closest point q of triangle (a, b, c) to x (Ericson 5.1.5): MESH_FACE, MESH_EDGE or MESH_VERTEX,
 * and the local corners (0..2) of the feature in j0 (and j1 for an edge, j0 < j1) */
INLINE int mesh_closest_point(preal4 x, preal4 a, preal4 b, preal4 c, preal4 *q, int *j0, int *j1) {
    const preal4 ab = b - a, ac = c - a, ap = x - a;
    const preal d1 = pdot3(ab, ap), d2 = pdot3(ac, ap);
    *j1 = -1;
    if (d1 <= (preal)0 && d2 <= (preal)0) { *q = a; *j0 = 0; return MESH_VERTEX; }
    const preal4 bp = x - b;
    const preal d3 = pdot3(ab, bp), d4 = pdot3(ac, bp);
    if (d3 >= (preal)0 && d4 <= d3) { *q = b; *j0 = 1; return MESH_VERTEX; }
    const preal vc = d1 * d4 - d3 * d2;
    if (vc <= (preal)0 && d1 >= (preal)0 && d3 <= (preal)0) {
        *q = a + (d1 / (d1 - d3)) * ab; *j0 = 0; *j1 = 1; return MESH_EDGE;
    }
    const preal4 cp = x - c;
    const preal d5 = pdot3(ab, cp), d6 = pdot3(ac, cp);
    if (d6 >= (preal)0 && d5 <= d6) { *q = c; *j0 = 2; return MESH_VERTEX; }
    const preal vb = d5 * d2 - d1 * d6;
    if (vb <= (preal)0 && d2 >= (preal)0 && d6 <= (preal)0) {
        *q = a + (d2 / (d2 - d6)) * ac; *j0 = 0; *j1 = 2; return MESH_EDGE;
    }
    const preal va = d3 * d6 - d5 * d4;
    if (va <= (preal)0 && (d4 - d3) >= (preal)0 && (d5 - d6) >= (preal)0) {
        *q = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b); *j0 = 1; *j1 = 2; return MESH_EDGE;
    }
    const preal denom = (preal)1 / (va + vb + vc);
    *q = a + ab * (vb * denom) + ac * (vc * denom);
    *j0 = -1;
    return MESH_FACE;
}

/* Snap a closest point within tol of an edge onto it, and within tol of a corner onto the corner: each
 * triangle sharing an edge or vertex then names the same feature (a vertex exactly, with the same
 * distance), whatever the rounding. The distance changes by ~tol^2 / d, far below rounding. */
INLINE preal4 corner_point(int j, preal4 a, preal4 b, preal4 c) { return j == 0 ? a : (j == 1 ? b : c); }

INLINE int mesh_snap(int kind, preal4 a, preal4 b, preal4 c, preal tol, preal4 *q, int *j0, int *j1) {
    if (kind == MESH_FACE) {
        for (int e = 0; e < 3 && kind == MESH_FACE; ++e) {
            const int k0 = e == 2 ? 0 : e, k1 = e == 0 ? 1 : 2;  /* edges (0, 1), (1, 2), (0, 2) */
            const preal4 p0 = corner_point(k0, a, b, c), d = corner_point(k1, a, b, c) - p0;
            const preal t = fmin(fmax(pdot3(*q - p0, d) / pdot3(d, d), (preal)0), (preal)1);
            const preal4 p = p0 + t * d;
            const preal4 r = *q - p;
            if (pdot3(r, r) < tol * tol) { *q = p; *j0 = k0; *j1 = k1; kind = MESH_EDGE; }
        }
    }
    if (kind == MESH_EDGE) {
        const preal4 p0 = corner_point(*j0, a, b, c), p1 = corner_point(*j1, a, b, c);
        const preal4 r0 = *q - p0, r1 = *q - p1;
        if (pdot3(r0, r0) < tol * tol) { *q = p0; *j1 = -1; kind = MESH_VERTEX; }
        else if (pdot3(r1, r1) < tol * tol) { *q = p1; *j0 = *j1; *j1 = -1; kind = MESH_VERTEX; }
    }
    return kind;
}

INLINE int corner_of(int4 tri, int j) { return j == 0 ? tri.x : (j == 1 ? tri.y : tri.z); }
INLINE int tri_has(int4 tri, int v) { return tri.x == v || tri.y == v || tri.z == v; }

/* grain (x, radius) and triangle t of a wall shifted by `shift`: 1 when they touch, with the closest
 * point q, its distance d, the feature kind and its global vertices (v0, v1; v1 = -1 for a vertex) */
INLINE int mesh_touch(int t, __global const int4 *mesh_tri, __global const preal4 *mesh_vertex, preal4 shift,
                      preal4 x, preal radius, int guarded, preal4 *q, preal *d, int *v0, int *v1) {
    const int4 tri = mesh_tri[t];
    int j0, j1;
    const preal4 a = mesh_vertex[tri.x] + shift, b = mesh_vertex[tri.y] + shift, c = mesh_vertex[tri.z] + shift;
    const int kind = mesh_snap(mesh_closest_point(x, a, b, c, q, &j0, &j1), a, b, c, (preal)MESH_SNAP * radius,
                               q, &j0, &j1);
    preal4 r = x - *q;
    r.w = (preal)0;
    *d = sqrt(NORM2_3(r));
    if (guarded && kind != MESH_FACE) {  /* a rim feature while the guard is on: no contact */
        const int bit = kind == MESH_VERTEX ? 8 << j0 : (j0 == 0 ? (j1 == 1 ? 1 : 4) : 2);
        if (tri.w & bit) return 0;
    }
    *v0 = j0 >= 0 ? corner_of(tri, j0) : -1;
    *v1 = j1 >= 0 ? corner_of(tri, j1) : -1;
    return (*d < radius && *d > (preal)0) ? kind + 1 : 0;  /* kind + 1: 0 means no contact */
}

/* the offset (m) and velocity (m/s) of mesh wall p at step `step`, moving from step `start` (-1: not yet) */
INLINE preal4 mesh_shift(__global const preal *p, int start, int step, real dt, real4 *v_wall) {
    *v_wall = (real4)(0);
    if (start < 0 || p[3] <= (preal)0) return (preal4)(0);
    preal elapsed = (preal)(step - start) * (preal)dt;
    if (elapsed < p[3]) *v_wall = vec3((real)p[0], (real)p[1], (real)p[2]);
    elapsed = fmin(fmax(elapsed, (preal)0), p[3]);
    return pvec3(p[0] * elapsed, p[1] * elapsed, p[2] * elapsed);
}

/* The contacts of grain (x, radius) in spatial cell `cell` with mesh wall k, in triangle order, after
 * the one-contact-per-feature rule: their normals and overlaps; returns how many (more than
 * MESH_GATHER: the first MESH_GATHER are kept and the count says the rest were dropped). */
INLINE int mesh_wall_contacts(int k, int cell, int n_walls, preal4 x, preal radius, preal4 shift, int guarded,
                              __global const int4 *mesh_tri, __global const preal4 *mesh_vertex,
                              __global const int *mesh_cell_start, __global const int *mesh_cell_tri,
                              real4 *n_out, real *delta_out) {
    const int from = mesh_cell_start[cell * n_walls + k], to = mesh_cell_start[cell * n_walls + k + 1];
    int found = 0;
    for (int a = from; a < to; ++a) {
        const int t = mesh_cell_tri[a];
        preal4 q;
        preal d;
        int v0, v1;
        const int touch = mesh_touch(t, mesh_tri, mesh_vertex, shift, x, radius, guarded, &q, &d, &v0, &v1);
        if (!touch) continue;
        if (touch - 1 != MESH_FACE) {  /* an edge or vertex: does a touching triangle holding it win? */
            int beaten = 0;
            for (int b = from; b < to && !beaten; ++b) {
                const int t2 = mesh_cell_tri[b];
                const int4 tri2 = mesh_tri[t2];
                if (t2 == t || !tri_has(tri2, v0) || (v1 >= 0 && !tri_has(tri2, v1))) continue;
                preal4 q2;
                preal d2;
                int w0, w1;
                const int touch2 = mesh_touch(t2, mesh_tri, mesh_vertex, shift, x, radius, guarded, &q2, &d2, &w0, &w1);
                beaten = touch2 && (touch2 - 1 == MESH_FACE || d2 < d || (d2 == d && t2 < t));
            }
            if (beaten) continue;
        }
        if (found < MESH_GATHER) {
            preal4 r = x - q;
            r.w = (preal)0;
            n_out[found] = TO_REAL4(r / d);
            delta_out[found] = (real)(radius - d);
        }
        ++found;
    }
    return found;
}

/* Of contacts whose normals are within MESH_MERGE_COS of each other (the facets either side of a shallow
 * valley of a facetted curve), only the deepest stays (the first of equals): compacted in order,
 * returns how many stay (merge_contacts in mesh_contact.py) */
INLINE int mesh_merge(int count, real4 *n, real *delta) {
    int kept = 0;
    for (int c = 0; c < count; ++c) {
        int beaten = 0;
        for (int e = 0; e < count && !beaten; ++e)
            beaten = e != c && dot3(n[c], n[e]) > (real)MESH_MERGE_COS && (delta[e] > delta[c] || (delta[e] == delta[c] && e < c));
        if (!beaten) { n[kept] = n[c]; delta[kept] = delta[c]; ++kept; }
    }
    return kept;
}

/* which old contact each new one takes its spring from (-1: none), greedily in order: the unclaimed
 * old contact with the largest n . n_old above MESH_MATCH_COS (match_history in mesh_contact.py) */
INLINE void mesh_match(int count, const real4 *n_new, __global const real4 *slots, int *from) {
    int claimed[MESH_CONTACTS];
    for (int j = 0; j < MESH_CONTACTS; ++j) claimed[j] = 0;
    for (int c = 0; c < count; ++c) {
        int best = -1;
        real best_dot = (real)MESH_MATCH_COS;
        for (int j = 0; j < MESH_CONTACTS; ++j) {
            const real4 n_old = slots[j * MESH_SLOT_REAL4S + HISTORY_REAL4S];
            if (n_old.w == (real)0 || claimed[j]) continue;
            const real dot = dot3(n_new[c], n_old);
            if (dot > best_dot) { best = j; best_dot = dot; }
        }
        if (best >= 0) claimed[best] = 1;
        from[c] = best;
    }
}
#endif
