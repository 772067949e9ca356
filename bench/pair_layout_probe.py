"""Which layout of the pair pass suits a device: per grain over its list, or one work-item per pair.

    python bench/pair_layout_probe.py [--n 5000] [--per-grain 6] [--launches 500] [--device D]

A probe, not pyclog's kernels: one OpenCL program with a reduced Hertz-Mindlin pair law (normal
spring-dashpot, tangential spring with the Coulomb cap, history per pair) in three layouts over the
same pairs (N grains with K partners each, every other pair touching):

- `per grain, real4`: one work-item per grain looping over its K partners (pyclog's layout);
- `per pair, real4`: one work-item per pair, the law as straight-line code with selects;
- `per pair, scalar SoA`: the same with every vector split into x, y, z arrays, the form a CPU
  compiler's loop vectorizer can widen across work-items.

It prints the time per launch of each. On a CPU OpenCL (PoCL) the per-pair forms only pay if the
compiler vectorizes them across work-items; with the indexed loads of a pair list it may judge that
not beneficial (`POCL_VECTORIZER_REMARKS=1` shows its verdict).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

LAW = r"""
    const real sq = sqrt(R_EFF * fmax(delta, (real)0));
    const real kn = (real)(4.0 / 3.0) * Y_EFF * sq;
    const real fn = fmax(kn * delta - GAMMA * sqrt(kn) * vn, (real)0);
    const real kt = (real)8 * G_EFF * sq;
"""

SOURCE = r"""
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double real; typedef double4 real4;
#define R_EFF 0.25e-3
#define Y_EFF 3.7e10
#define G_EFF 1.5e10
#define GAMMA 1e-3
#define MU 0.2
__kernel void per_grain(const int n, const int k_max, __global const int *partner, __global const real4 *pos,
                        __global const real4 *vel, __global real4 *hist, __global real4 *out, const real dt) {
    const int i = get_global_id(0);
    if (i >= n) return;
    for (int k = 0; k < k_max; ++k) {
        const int c = i * k_max + k, j = partner[c];
        real4 r = pos[i] - pos[j]; r.w = 0;
        const real d2 = dot(r, r), reach = pos[i].w + pos[j].w;
        if (d2 >= reach * reach) { hist[c] = (real4)(0); out[c] = (real4)(0); continue; }
        const real dist = sqrt(d2), delta = reach - dist;
        const real4 n_ij = r / dist, v = vel[i] - vel[j];
        const real vn = dot(v, n_ij);
""" + LAW + r"""
        real4 u = hist[c] + dt * (v - vn * n_ij), ft = -kt * u;
        const real ftl = sqrt(dot(ft, ft)), cap = (real)MU * fn;
        if (ftl > cap) { ft *= cap / ftl; u *= cap / ftl; }
        hist[c] = u;
        out[c] = fn * n_ij + ft;
    }
}
__kernel void per_pair(const int m, __global const int *owner, __global const int *partner, __global const real4 *pos,
                       __global const real4 *vel, __global real4 *hist, __global real4 *out, const real dt) {
    const int c = get_global_id(0);
    if (c >= m) return;
    const int i = owner[c], j = partner[c];
    real4 r = pos[i] - pos[j]; r.w = 0;
    const real d2 = dot(r, r), reach = pos[i].w + pos[j].w;
    const int touch = d2 < reach * reach;
    const real dist = sqrt(d2), delta = reach - dist;
    const real4 n_ij = r / dist, v = vel[i] - vel[j];
    const real vn = dot(v, n_ij);
""" + LAW + r"""
    real4 u = hist[c] + dt * (v - vn * n_ij), ft = -kt * u;
    const real ftl = sqrt(dot(ft, ft)), cap = (real)MU * fn;
    const real s = ftl > cap ? cap / ftl : (real)1;
    hist[c] = touch ? u * s : (real4)(0);
    out[c] = touch ? fn * n_ij + ft * s : (real4)(0);
}
__kernel void per_pair_soa(const int m, __global const int *owner, __global const int *partner,
                           __global const real *px, __global const real *py, __global const real *pz,
                           __global const real *pr, __global const real *vx, __global const real *vy,
                           __global const real *vz, __global real *ux, __global real *uy, __global real *uz,
                           __global real *fx, __global real *fy, __global real *fz, const real dt) {
    const int c = get_global_id(0);
    if (c >= m) return;
    const int i = owner[c], j = partner[c];
    const real rx = px[i] - px[j], ry = py[i] - py[j], rz = pz[i] - pz[j];
    const real d2 = rx * rx + ry * ry + rz * rz, reach = pr[i] + pr[j];
    const int touch = d2 < reach * reach;
    const real dist = sqrt(d2), delta = reach - dist, inv = (real)1 / dist;
    const real nx = rx * inv, ny = ry * inv, nz = rz * inv;
    const real wx = vx[i] - vx[j], wy = vy[i] - vy[j], wz = vz[i] - vz[j];
    const real vn = wx * nx + wy * ny + wz * nz;
""" + LAW + r"""
    const real ax = ux[c] + dt * (wx - vn * nx), ay = uy[c] + dt * (wy - vn * ny), az = uz[c] + dt * (wz - vn * nz);
    const real tx = -kt * ax, ty = -kt * ay, tz = -kt * az;
    const real ftl = sqrt(tx * tx + ty * ty + tz * tz), cap = (real)MU * fn;
    const real s = ftl > cap ? cap / ftl : (real)1, keep = touch ? s : (real)0;
    ux[c] = ax * keep; uy[c] = ay * keep; uz[c] = az * keep;
    fx[c] = touch ? fn * nx + tx * s : (real)0;
    fy[c] = touch ? fn * ny + ty * s : (real)0;
    fz[c] = touch ? fn * nz + tz * s : (real)0;
}
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=5000, help="grains")
    ap.add_argument("--per-grain", type=int, default=6, help="partners per grain")
    ap.add_argument("--launches", type=int, default=500)
    ap.add_argument("--device", help="pyclog's device choice (index or name)")
    a = ap.parse_args(argv)
    import pyopencl as cl

    from pyclog.bench import machine
    from pyclog.core.device import device_label, select_device

    dev = select_device(a.device)
    ctx = cl.Context([dev])
    q = cl.CommandQueue(ctx)
    prg = cl.Program(ctx, SOURCE).build()
    n, k = a.n, a.per_grain
    rng = np.random.default_rng(0)
    pos = np.zeros((n, 4))
    pos[:, :3] = rng.uniform(0.0, 0.015, (n, 3))
    pos[:, 3] = 0.5e-3
    partner = rng.integers(0, n, (n, k)).astype(np.int32)
    owner = np.repeat(np.arange(n, dtype=np.int32), k)
    flat = partner.ravel().copy()
    pos[flat[::2], :3] = pos[owner[::2], :3] + np.array([0.99e-3, 0.0, 0.0])  # every other pair touches
    vel = np.zeros((n, 4))
    vel[:, :3] = rng.normal(0.0, 0.01, (n, 3))
    m = n * k
    mf = cl.mem_flags

    def buf(x):
        return cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(x))

    dt = np.float64(1e-7)
    P, V = buf(pos), buf(vel)
    rows = {
        "per grain, real4": (prg.per_grain, n, [np.int32(n), np.int32(k), buf(flat), P, V, buf(np.zeros((m, 4))),
                                                buf(np.zeros((m, 4))), dt]),
        "per pair, real4": (prg.per_pair, m, [np.int32(m), buf(owner), buf(flat), P, V, buf(np.zeros((m, 4))),
                                              buf(np.zeros((m, 4))), dt]),
        "per pair, scalar SoA": (prg.per_pair_soa, m, [np.int32(m), buf(owner), buf(flat)]
                                 + [buf(pos[:, c]) for c in range(4)] + [buf(vel[:, c]) for c in range(3)]
                                 + [buf(np.zeros(m)) for _ in range(6)] + [dt]),
    }
    where = machine()
    print(f"pair layout probe: {device_label(dev)}, float64, {n} grains x {k} partners ({m} pairs, half touching)\n"
          f"{where['cpu']} ({where['cores']} cores), load average {where['load_average']}, {where['date_utc']} UTC")
    for name, (kernel, items, args) in rows.items():
        size = ((items + 255) // 256 * 256,)
        for _ in range(20):
            kernel(q, size, None, *args)
        q.finish()
        t = time.perf_counter()
        for _ in range(a.launches):
            kernel(q, size, None, *args)
        q.finish()
        us = (time.perf_counter() - t) / a.launches * 1e6
        print(f"  {name:22s} {us:9.1f} us a launch   {us * 1e3 / m:7.2f} ns a pair")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
