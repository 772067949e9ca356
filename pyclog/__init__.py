"""pyclog: a portable OpenCL discrete-element code for the first clog of a 3D hopper.

SI units inside. See README.md and docs/model.md for the model.
"""

__version__ = "0.1.0"

from pyclog.core.engine import Simulation  # noqa: E402
from pyclog.core.materials import Material  # noqa: E402
from pyclog.core.mesh import from_arrays as mesh_from_arrays  # noqa: E402
from pyclog.core.scene import Scene  # noqa: E402
from pyclog.core.walls import Annulus, Cone, Cylinder, MeshWall, Plane, mesh_from_stl  # noqa: E402
from pyclog.errors import DeviceError, InstabilityError, ParameterError, PrecisionWarning, PyclogError  # noqa: E402

__all__ = ["Simulation", "Scene", "Material", "Plane", "Annulus", "Cylinder", "Cone", "MeshWall",
           "mesh_from_stl", "mesh_from_arrays",
           "PyclogError", "ParameterError", "InstabilityError", "DeviceError", "PrecisionWarning", "__version__"]
