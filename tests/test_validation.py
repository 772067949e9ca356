"""Bad input is refused before any work, with a ParameterError that names the field (or a DeviceError)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from pyclog import Annulus, Cone, Cylinder, DeviceError, Material, ParameterError, Plane, Scene, Simulation
from pyclog.core import device as devmod

R = 0.5e-3
POS = [[0.0, 0.0, 0.0], [0.0, 0.0, 1.5e-3]]


def refused(field, make):
    """make() raises a ParameterError whose .field is `field` and whose message starts with it."""
    with pytest.raises(ParameterError) as info:
        make()
    assert info.value.field == field
    assert str(info.value).startswith(f"{field} = ")
    return info.value


@pytest.mark.parametrize("radii, field", [
    ([R, 0.0], "radii[1]"), ([-R, R], "radii[0]"), ([R, math.nan], "radii[1]"), ([R, math.inf], "radii[1]"),
])
def test_bad_radius(radii, field):
    refused(field, lambda: Scene(positions=POS, radii=radii))


@pytest.mark.parametrize("name, value", [
    ("density", 0.0), ("density", -2500.0), ("density", math.nan), ("density", math.inf),
    ("young", 0.0), ("young", -1e9), ("young", math.nan),
    ("poisson", -1.0), ("poisson", 0.5), ("poisson", 0.7), ("poisson", math.nan),
    ("restitution", 0.0), ("restitution", -0.5), ("restitution", 1.01), ("restitution", math.nan),
    ("friction", -0.1), ("friction", math.nan), ("friction", math.inf),
])
def test_bad_material(name, value):
    err = refused(f"material 'sand'.{name}", lambda: Material("sand", **{name: value}))
    assert err.value is value or (isinstance(value, float) and math.isnan(value))


@pytest.mark.parametrize("name, value", [
    ("poisson", -0.99), ("poisson", 0.49), ("poisson", 0.0), ("restitution", 1.0), ("restitution", 1e-3),
    ("friction", 0.0),
])
def test_material_limits_accepted(name, value):
    assert getattr(Material(**{name: value}), name) == value


def test_time_step_above_rayleigh_limit():
    tr = Scene(positions=POS, radii=R).rayleigh_time
    err = refused("dt", lambda: Scene(positions=POS, radii=R, dt=1.01 * tr))
    assert "Rayleigh" in str(err) and "allow_large_dt" in str(err)
    assert Scene(positions=POS, radii=R, dt=1.01 * tr, allow_large_dt=True).dt == 1.01 * tr
    assert Scene(positions=POS, radii=R, dt=tr).dt == tr  # the limit itself is allowed
    # the limit follows the stiffness: 70 MPa grains have a 32 x longer Rayleigh time
    assert Scene(positions=POS, radii=R, materials=(Material(young=70e6),), dt=30 * tr).dt == 30 * tr
    for dt in (0.0, -1e-7, math.nan, math.inf):
        refused("dt", lambda dt=dt: Scene(positions=POS, radii=R, dt=dt))


@pytest.mark.parametrize("change, field", [
    (dict(positions=[[0.0, 0.0], [1.0, 1.0]]), "positions"),
    (dict(positions=[0.0, 0.0, 0.0]), "positions"),
    (dict(positions=np.zeros((0, 3))), "positions"),
    (dict(velocities=np.zeros((3, 3))), "velocities"),
    (dict(velocities=np.zeros((2, 2))), "velocities"),
    (dict(angular_velocities=np.zeros((2, 4))), "angular_velocities"),
    (dict(radii=[R, R, R]), "radii"),
    (dict(masses=[1e-6, 1e-6, 1e-6]), "masses"),
    (dict(material=[0, 0, 0]), "material"),
    (dict(replica=[0, 0, 0]), "replica"),
])
def test_wrong_array_shapes(change, field):
    args = dict(positions=POS, radii=R) | change
    refused(field, lambda: Scene(**args))


@pytest.mark.parametrize("name", ["positions", "velocities", "angular_velocities"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_state(name, bad):
    a = np.zeros((2, 3))
    if name == "positions":
        a[:] = POS
    a[1, 2] = bad
    refused(f"{name}[1]", lambda: Scene(**(dict(positions=POS, radii=R) | {name: a})))


@pytest.mark.parametrize("change, field", [
    (dict(normal_force="repulsive"), "normal_force"),
    (dict(damping_map="linear"), "damping_map"),
    (dict(precision="float16"), "precision"),
    (dict(gravity=(0.0, 0.0, math.nan)), "gravity"),
    (dict(skin=0.0), "skin"),
    (dict(skin=-1e-4), "skin"),
    (dict(max_overlap_fraction=0.0), "max_overlap_fraction"),
    (dict(max_overlap_fraction=1.0), "max_overlap_fraction"),
    (dict(max_speed=0.0), "max_speed"),
    (dict(masses=[1e-6, 0.0]), "masses"),
    (dict(material=[0, 1]), "material"),
    (dict(replica=[0, -1]), "replica"),
    (dict(replica=[0, 2], n_replicas=2), "n_replicas"),
    (dict(materials=()), "materials"),
    (dict(exit_z=math.nan), "exit_z"),
    (dict(sink_z=math.inf), "sink_z"),
])
def test_other_scene_fields(change, field):
    args = dict(positions=POS, radii=R) | change
    refused(field, lambda: Scene(**args))


@pytest.mark.parametrize("wall, field", [
    (Annulus(r_inner=2e-3, r_outer=1e-3, name="floor"), "wall 'floor'.r_inner"),
    (Annulus(r_inner=-1e-3, r_outer=1e-3, name="floor"), "wall 'floor'.r_inner"),
    (Cylinder(radius=0.0, name="tube"), "wall 'tube'"),
    (Cylinder(radius=1e-3, z_low=1.0, z_high=0.0, name="tube"), "wall 'tube'"),
    (Cone(r_low=2e-3, r_high=1e-3, name="cone"), "wall 'cone'"),
    (Cone(r_low=1e-3, z_low=0.0, r_high=1.1e-3, z_high=1e-2, name="cone"), "wall 'cone'.angle"),  # 89 deg
    (Plane(normal=(0.0, 0.0, 0.0), name="lid"), "wall 'lid'.normal"),
    (Plane(point=(0.0, math.nan, 0.0), name="lid"), "wall 'lid'"),
    (Plane(material=3, name="lid"), "wall 'lid'.material"),
    (Annulus(guard=0, name="floor"), "wall 'floor'.guard"),  # guarded by itself
    (Annulus(guard=5, name="floor"), "wall 'floor'.guard"),
])
def test_bad_walls(wall, field):
    refused(field, lambda: Scene(positions=POS, radii=R, walls=(wall,)))


def test_replace_recomputes_derived_defaults():
    """Scene.replace changes some fields and validates again; values that were derived from the
    replaced fields by default (mass = rho 4/3 pi R^3, skin = 0.1 x the largest diameter) must follow."""
    scene = Scene(positions=POS, radii=R)
    bigger = scene.replace(radii=2 * R)
    assert bigger.masses[0] == pytest.approx(8 * scene.masses[0], rel=1e-14)
    assert bigger.skin == pytest.approx(2 * scene.skin, rel=1e-14)
    denser = scene.replace(materials=(Material(density=5000.0),))
    assert denser.masses[0] == pytest.approx(2 * scene.masses[0], rel=1e-14)


# ---- devices -------------------------------------------------------------------------------------
def test_float64_refused_on_a_device_without_fp64(device):
    """check_precision refuses float64 on a device without fp64. Where the machine has such a device
    it is used; otherwise a stand-in carrying only the three attributes check_precision reads."""
    import pyopencl as cl

    no_fp64 = [d for p in cl.get_platforms() for d in p.get_devices() if not d.double_fp_config]
    dev = no_fp64[0] if no_fp64 else SimpleNamespace(double_fp_config=0, name="Test GPU ",
                                                     platform=SimpleNamespace(name="Test platform"))
    with pytest.raises(DeviceError) as info:
        devmod.check_precision(dev, "float64")
    message = str(info.value)
    assert "float64" in message and "fp64" in message and "float32" in message
    assert dev.name.strip() in message
    with pytest.raises(DeviceError, match="mixed"):  # mixed keeps positions in float64
        devmod.check_precision(dev, "mixed")
    devmod.check_precision(dev, "float32")  # float32 is fine
    with pytest.raises(DeviceError):  # and Simulation refuses before touching the device
        Simulation(Scene(positions=POS, radii=R), device=dev, precision="float64")
    if device.double_fp_config:
        devmod.check_precision(device, "float64")


def test_device_selection(device, monkeypatch):
    monkeypatch.setenv("PYCLOG_DEVICE", device.name.strip())
    assert devmod.select_device().name == device.name
    monkeypatch.setenv("PYCLOG_DEVICE", "no such device anywhere")
    with pytest.raises(DeviceError, match="no OpenCL device matches"):
        devmod.select_device()
    monkeypatch.delenv("PYCLOG_DEVICE")
    with pytest.raises(DeviceError, match="does not exist"):
        devmod.select_device(999)
    assert devmod.default_precision(device) == ("float64" if device.double_fp_config else "float32")
