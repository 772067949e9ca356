"""Independent (non-YADE) reference: restitution coefficient of the damped Hertz contact of
docs/model.md, integrated with RK4 at a very fine step (not scipy's DOP853, which
pyclog.core.materials.restitution_of_beta uses: an independent check of that solver, on the same law).

    .venv/bin/python validation/hertz_restitution_ode.py

Dimensionless form (m* = 1, 4/3 Y* sqrt(R*) = 1, v0 = 1; e depends on the damping ratio only):
    x'' = -F(x, x'),  F = x^1.5 + 2 b sqrt(1.5 sqrt(x)) x'   (x = overlap, x' = approach speed)
which is docs/model.md's law with b = -sqrt(5/6) beta (b is YADE's `betan`). The force is the one
statement of the law, pyclog.core.law.hertz_normal, at Y* = 3/4, R* = 1, m* = 1.
"attractive": F used as is (paper); "clamped": F = max(F, 0) (YADE).
The contact ends when x < 0; e = -x'(end) / x'(0).
"""
import math

import numpy as np

from pyclog.core.law import hertz_normal

NORMAL = np.array([1.0, 0.0, 0.0])
SQRT_5_6 = math.sqrt(5.0 / 6.0)


def restitution(b, clamp, n=40000):
    pair = (0.75, 0.0, -b / SQRT_5_6, 0.0)  # (Y*, G*, beta, mu): 4/3 Y* sqrt(R*) = 1

    def acc(x, v):
        if x <= 0.0:
            return 0.0
        # the approach speed x' is -v_n (v_n = v_ij . n < 0 while approaching)
        return -hertz_normal(x, 1.0, 1.0, -v, pair, attractive=not clamp).f_n

    x, v, dt, t = 0.0, 1.0, 3.3 / n, 0.0
    while True:
        k1x, k1v = v, acc(x, v)
        k2x, k2v = v + 0.5 * dt * k1v, acc(x + 0.5 * dt * k1x, v + 0.5 * dt * k1v)
        k3x, k3v = v + 0.5 * dt * k2v, acc(x + 0.5 * dt * k2x, v + 0.5 * dt * k2v)
        k4x, k4v = v + dt * k3v, acc(x + dt * k3x, v + dt * k3v)
        x += dt / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v += dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        t += dt
        if x < 0.0 and t > 2 * dt:
            return -v


def calibrate(e, clamp, n=40000):
    lo, hi = 0.0, 3.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if restitution(mid, clamp, n) > e:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


if __name__ == "__main__":
    print("e_target  betan_paper  e(attractive)  e(clamped)  betan_calibrated_clamped")
    for e in [0.1, 0.3, 0.5, 0.8, 0.95]:
        le = math.log(e)
        b = math.sqrt(5.0 / 6.0) * abs(le / math.sqrt(le * le + math.pi ** 2))
        print(f"{e:.2f}      {b:.7f}    {restitution(b, False, 80000):.8f}     {restitution(b, True, 80000):.8f}  {calibrate(e, True):.7f}")
