"""The backends a scene runs on: an OpenCL device at a precision (pyclog.core.engine.Simulation), or the
float64 NumPy reference (pyclog.core.reference.ReferenceSimulation), behind one set of accessors, so a
check written once runs on each (as OpenMM's Reference platform and HOOMD's device fixture do).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REFERENCE = "reference"  # the backend name of the float64 NumPy reference
EPS = {"float64": float(np.finfo(np.float64).eps), "mixed": float(np.finfo(np.float32).eps),
       "float32": float(np.finfo(np.float32).eps)}  # unit roundoff of the contact arithmetic


class ReferenceRun:
    """ReferenceSimulation with the accessors of engine.Simulation (positions() ... set_wall)."""

    def __init__(self, scene):
        from pyclog.core.reference import ReferenceSimulation

        self.ref = ReferenceSimulation(scene)
        self.scene = scene
        self.precision = "float64"

    def set_wall(self, k, enabled, replicas=None):
        rows = slice(None) if replicas is None else np.atleast_1d(replicas)
        self.ref.wall_on[rows, k] = bool(enabled)

    def step(self, n=1):
        self.ref.step(n)

    @property
    def step_count(self):
        return self.ref.step_count

    @property
    def time(self):
        return self.ref.step_count * self.scene.dt

    def positions(self):
        return self.ref.x.copy()

    def velocities(self):
        return self.ref.v.copy()

    def angular_velocities(self):
        return self.ref.w.copy()

    def forces(self):
        return self.ref.f.copy()

    def torques(self):
        return self.ref.t.copy()


@dataclass(frozen=True)
class Backend:
    """device: a pyopencl.Device (None: the default one) or REFERENCE; precision: "float64", "mixed" or
    "float32" (the reference is float64)."""

    device: object
    precision: str = "float64"

    @property
    def is_reference(self) -> bool:
        return isinstance(self.device, str) and self.device == REFERENCE

    @property
    def eps(self) -> float:
        """Unit roundoff of the contact arithmetic."""
        return EPS[self.precision]

    def simulation(self, scene):
        """The scene on this backend: an engine.Simulation or a ReferenceRun."""
        if self.is_reference:
            return ReferenceRun(scene)
        from pyclog.core.engine import Simulation

        return Simulation(scene, device=self.device, precision=self.precision)

    def label(self) -> str:
        if self.is_reference:
            return "reference"
        from pyclog.core.device import device_label

        return f"{device_label(self.device)} {self.precision}"
