"""What float32 positions can resolve in a scene, checked before a float32 run starts.

A float32 coordinate x is known to one ulp, about 1.2e-7 |x|: 1e-9 m at 1 cm. Two things a granular
run needs can fall below that (docs/tradeoff/tradeoff.md):

* resting contacts: a grain of mass m under its own weight overlaps its neighbour by the Hertz
  delta = (3 m g / (4 Y* sqrt(R*)))^(2/3) (R* = R / 2), 6e-10 m for 1 mm glass. The overlap is a
  difference of two coordinates, so it is wrong by about ulp / delta; measured in a resting column
  at 1-2 cm: 1% for 70 MPa grains (ulp / delta = 0.03), 125% for glass (ulp / delta = 3).
* slow motion: a grain slower than ulp / dt does not move at all (v dt rounds away), and an impact
  at speed v is integrated with displacements of v dt / ulp ulps a step. Measured on head-on glass
  impacts (e = 0.8, R = 0.5 mm, near x = 1 mm, dt = t_c/1000, 5 start phases), the float32 e off the
  float64 one by up to 0.071 at 0.64 ulp a step (0.01 m/s), 0.027 at 1.6, 0.007 at 4.1, 0.001 at 9.8
  and < 5e-4 at 26 (and e = 0.754 for 0.8 at 0.1 m/s, 1 TPa grains, 3 ulp). A scene is flagged when
  an impact at the rest speed (0.01 m/s, the hopper protocol's default) moves less than
  MIN_STEP_ULPS ulps a step: REST_SPEED dt < MIN_STEP_ULPS ulp.

The mixed precision (float64 positions and walls, float32 contact arithmetic) resolves both.
"""

from __future__ import annotations

import math

import numpy as np

from pyclog.core import materials as mat

MAX_OVERLAP_ULPS = 0.1  # ulp / delta above which a resting overlap is wrong by more than a few %
# m/s: the slowest motion a run must still integrate. The hopper protocol takes its default
# protocol.rest_speed from here (pyclog.hopper.config), so the engine does not depend on the TOML schema.
REST_SPEED = 0.01
# ulps a step below which an impact at REST_SPEED is mis-integrated: e off by up to 0.007 at 4.1, 0.027 at 1.6
# (measured above); the default hopper scene moves 8.7 ulps a step at the top of its domain
MIN_STEP_ULPS = 4


def float32_problems(scene) -> list[str]:
    """Why float32 positions cannot resolve this scene; empty when they can."""
    coords = [np.abs(scene.positions).max()]
    if scene.domain is not None:
        coords.append(np.abs(np.asarray(scene.domain, float)).max())
    size = float(max(coords))
    ulp = float(np.spacing(np.float32(size)))
    problems = []
    g = math.sqrt(sum(x * x for x in scene.gravity))
    if g > 0:
        k = int(np.argmin(scene.masses))
        m = scene.materials[scene.material[k]]
        weight, r_eff = scene.masses[k] * g, 0.5 * scene.radii[k]
        delta = (3 * weight / (4 * mat.effective_young(m, m) * math.sqrt(r_eff))) ** (2 / 3)
        if ulp / delta > MAX_OVERLAP_ULPS:
            problems.append(f"a grain resting under its own weight overlaps its neighbour by {delta:.2g} m, "
                            f"{ulp / delta:.2g} ulp of a float32 coordinate at {size:.2g} m ({ulp:.2g} m): static "
                            f"overlaps and forces will be wrong by up to ~{min(ulp / delta, 10):.0%}")
    v_min = ulp / scene.dt
    step_ulps = REST_SPEED * scene.dt / ulp
    if step_ulps < MIN_STEP_ULPS:
        problems.append(f"a grain at the rest speed {REST_SPEED} m/s moves {step_ulps:.2g} float32 ulp a step "
                        f"({ulp:.2g} m at {size:.2g} m, dt = {scene.dt:.3g} s; below {MIN_STEP_ULPS}): slow impacts "
                        f"are integrated in steps of a few ulps (their restitution off by up to ~0.03 at 1-2 ulp a "
                        f"step) and a grain slower than {v_min:.2g} m/s does not move")
    return problems
