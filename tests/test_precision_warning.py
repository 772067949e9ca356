"""The float32 resolution check (pyclog.core.precision) flags slow impacts that float32 positions
mis-integrate: two glass grains meeting at 0.01 m/s (the hopper's rest speed) at dt = t_c/500 near
x = 1 mm move 1.3 float32 ulp a step, and their restitution comes out off the float64 one by several
hundredths (measured 0.054) over five start phases. The check used to compare ulp / dt (7.7e-3 m/s here) with the rest
speed and let this pass; the engine must say so before the run, and float64 must not."""

from __future__ import annotations

import warnings

import numpy as np

from pyclog import PrecisionWarning
from pyclog.core.impact import Impact, run_impacts
from pyclog.core.precision import MIN_STEP_ULPS, REST_SPEED
from pyclog.validation.common import glass


def slow_impacts(precision):
    g = glass(0.8, 0.0)
    ims = [Impact("ss", g, 0.5e-3, REST_SPEED, phase=p) for p in (0.1, 0.3, 0.5, 0.7, 0.9)]
    dt = ims[0].hertz()[0] / 500
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_impacts(ims, dt, "attractive", "paper", precision=precision)
    said = [str(w.message) for w in caught if issubclass(w.category, PrecisionWarning)]
    return np.array([r["e_measured"] for r in res]), said, dt


def test_slow_float32_impacts_are_flagged_and_float64_ones_are_not(device):
    e32, said32, dt = slow_impacts("float32")
    e64, said64, _ = slow_impacts("float64")
    ulp = float(np.spacing(np.float32(1e-3)))
    assert ulp / dt < REST_SPEED  # what the former check let pass
    assert REST_SPEED * dt / ulp < 2 < MIN_STEP_ULPS
    assert np.abs(e32 - e64).max() > 0.01, np.abs(e32 - e64).max()  # what the warning is about
    assert any("rest speed" in m and "ulp a step" in m for m in said32), said32
    assert not said64, said64
