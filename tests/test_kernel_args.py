"""Kernel arguments bound by name (pyclog.core.kernel_args): one table of the Simulation states what each
argument name holds; every kernel of the program takes its arguments from it by its own names."""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import Material, Plane, Scene, Simulation
from pyclog.core.kernel_args import ArgumentTable, arg_names

R = 0.5e-3
# the arguments a kernel gets per launch or per instance, not from the table
OWN = {"parity", "dt_shear", "link_set", "cx", "cy", "cz", "reach", "hole_radius", "n_steps", "first_parity"}
# kernels that take every argument per launch: a reordering moves one buffer after another (memory_order.py)
PER_LAUNCH = {"permute_rows", "permute_lists"}


def small_sim(device):
    x = [[0, 0, R], [0, 0, 3.1 * R], [2.05 * R, 0, R]]
    scene = Scene(positions=x, radii=R, materials=(Material(young=70e6, friction=0.4),), walls=(Plane(),), dt=1e-6)
    return Simulation(scene, device=device)


def test_every_kernel_argument_is_in_the_table(device):
    sim = small_sim(device)
    for kernel in sim.program.all_kernels():
        if kernel.function_name in PER_LAUNCH:
            continue
        missing = set(arg_names(kernel)) - set(sim.kernel_args.values) - OWN
        assert not missing, f"{kernel.function_name} takes {missing}, which the table does not hold"


def test_the_force_kernels_share_one_argument_list(device):
    """contact_forces and forces_and_kick take the contact arguments under the same names (SUM_PARAMS)."""
    sim = small_sim(device)
    kernels = {k.function_name: set(arg_names(k)) for k in sim.program.all_kernels()}
    shared = {"grain_id", "mass", "material", "replica", "pair_table", "n_materials", "n_walls", "wall_real", "wall_int",
              "wall_enabled", "wall_shear", "max_overlap_fraction", "max_omega_dt", "pair_out", "force", "torque", "flags"}
    assert shared <= kernels["contact_forces"] and shared <= kernels["forces_and_kick"]


def test_an_unknown_name_is_refused(device):
    sim = small_sim(device)
    with pytest.raises(KeyError, match="no_such"):
        sim.kernel_args.update(no_such=np.int32(1))
    with pytest.raises(KeyError, match="n_work"):
        ArgumentTable({}).args_for(sim.k_force)


def test_grown_capacities_reach_every_bound_kernel(device):
    """reserve() replaces the cell and neighbour buffers through the table: the run goes on unchanged."""
    a, b = small_sim(device), small_sim(device)
    b.reserve(neighbours=64, per_cell=32)
    a.step(200)
    b.step(200)
    for get in ("positions", "velocities", "angular_velocities", "forces"):
        assert np.array_equal(getattr(a, get)(), getattr(b, get)()), get
