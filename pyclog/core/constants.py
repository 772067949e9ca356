"""Every constant pyclog states once: those the OpenCL kernels share with Python, and the physical ones.

The kernels' copies are generated from this module: `kernel_defines()` is written into the program
prelude as `#define NAME value` lines (pyclog.core.device.program_source), so that clkernels/ and Python
read the same numbers by the same names. The program cache key covers the prelude.
"""

from __future__ import annotations

import math

# ---- physics --------------------------------------------------------------------------------------
GRAVITY = 9.81  # m/s^2, the magnitude of the paper's gravity (Scene default (0, 0, -GRAVITY))
SPHERE_INERTIA = 0.4  # I = SPHERE_INERTIA m R^2: the moment of inertia of a solid sphere, 2/5 m R^2
# the damping factor of Tsuji et al. 1992 in the form LIGGGHTS and EDEM use (and YADE's betan = betas =
# SQRT_5_6 |beta|): gamma = -2 SQRT_5_6 beta sqrt(k m*) (docs/model.md)
SQRT_5_6 = math.sqrt(5.0 / 6.0)

# ---- the paper's reported values (Ma et al., Acta Phys. Sin. 67, 044501 (2018)) -------------------
# the divergence of the mean avalanche size with the outlet, <s> = A / |D - D_c|^gamma (D in grain diameters)
PAPER_DIVERGENCE = {"A": 123.8, "D_c": 4.75, "gamma": 1.5}
PAPER_PEAK = 6  # the most probable avalanche size at D = 3 d, grains
PAPER_SECOND_PEAK = 9  # the second peak of the avalanche-size distribution at D = 3 d, grains
PAPER_CRITICAL_ANGLE = 77.0  # deg from the horizontal: steeper hoppers no longer clog

# ---- shared with the kernels (generated into the program prelude) ---------------------------------
# grain states
GRAIN_ACTIVE = 0
GRAIN_REMOVED = 1
# fell below the sink in this step's kick: removed at the next drift, so that the force sums of the
# same launch still see it as active
GRAIN_LEAVING = 2

# slots of the flags buffer (int32, N_FLAGS long) through which the device loop reports (see common.h)
FLAG_REBUILD = 0  # a grain moved more than half the skin since the last build (even steps)
FLAG_STATUS = 1  # bit set of the STATUS_ codes below
FLAG_GRAIN = 2  # smallest grain id involved in an instability (NO_GRAIN when none)
FLAG_NB_NEEDED = 3  # largest neighbour count seen by the last build
FLAG_CELL_NEEDED = 4  # largest cell occupancy seen by the last binning
FLAG_OMEGA_DT = 5  # largest omega dt above the limit, in units of 1e-4
FLAG_STEP = 6  # the step counter: steps completed, the current one once its drift ran
FLAG_HALT = 7  # an instability stopped the block: the builds and forces do nothing
FLAG_HALT_DRIFT = 8  # FLAG_HALT as the drift reads it (copied by bin_grains, one launch later)
FLAG_NB_CUR = 9  # the current neighbour-list set (0 or 1) before this step's build, if any
FLAG_REBUILDS = 10  # neighbour-list builds decided on the device
FLAG_SUNK = 11  # grains removed below the sink (the host then shortens the work list)
FLAG_OVERFLOW = 12  # the STATUS_OVERFLOW bits again, in a slot that only the builds write
FLAG_REBUILD_ODD = 13  # FLAG_REBUILD of the odd steps
FLAG_PAIRS = 14  # contacts (pairs) handed out by the last build: the size its pair arrays need
FLAG_SYNC_FAILED = 15  # a step block's workers did not all run at once (step_block.cl): the block stopped
N_FLAGS = 16
# spins of a step block's worker waiting for the others (step_block.cl) before it gives up: seconds of
# spinning, far beyond any wait for a thread the OS preempted (milliseconds), so reached only when the
# driver cannot run the block's workers at once
STEP_SYNC_SPINS = 2**31 - 1
STEP_SYNC_INTS = 8  # the step block's meeting point (step_block.cl: count, generation, failed, grains taken)
NO_GRAIN = 2**31 - 1  # FLAG_GRAIN before any grain is flagged: the largest int32, which atomic_min lowers

# status bits (FLAG_STATUS)
STATUS_NAN = 1  # NaN or Inf in a position, velocity or spin
STATUS_OVERLAP = 2  # an overlap above max_overlap_fraction of the grain radius
STATUS_SPEED = 4  # a speed above max_speed
STATUS_NB_OVERFLOW = 8  # a neighbour list longer than its capacity (the host grows it and resumes)
STATUS_CELL_OVERFLOW = 16  # a cell fuller than its capacity (likewise)
STATUS_DAMPING = 32  # gamma_n dt / m* > 1: the explicit step cannot follow the damping
STATUS_UNRESOLVED = 64  # omega dt above the limit: the step cannot follow the contact's oscillation
STATUS_PAIR_OVERFLOW = 128  # more contacts than the pair arrays hold (the host grows them and resumes)
STATUS_MESH_CONTACTS = 256  # a grain touches one mesh wall at more than MESH_CONTACTS places
STATUS_UNSTABLE = STATUS_NAN | STATUS_OVERLAP | STATUS_SPEED | STATUS_DAMPING | STATUS_UNRESOLVED | STATUS_MESH_CONTACTS
STATUS_OVERFLOW = STATUS_NB_OVERFLOW | STATUS_CELL_OVERFLOW | STATUS_PAIR_OVERFLOW

# work-items per work-group of the neighbour-list build (its blocks of contacts are packed per group)
# and of every other launch's global size
BUILD_GROUP = 64

# what the tangential force of a contact did in its last step, kept with u_t (shear.w = 4 x stuck
# steps + mode) so that the host can rebuild each contact's force (pyclog.core.contacts)
SHEAR_STICKS = 0  # spring and viscous shear
SHEAR_SLIDES = 1  # the spring alone, capped at mu |F_n|
# a tangential spring above the omega dt limit drifts only when it stays there: an impact's few steps
# do not count (glass at the paper's step reaches omega_t dt ~ 1.3 in 2 m/s impacts)
STUCK_STEPS = 20

# edge bits and table widths of the walls (pyclog.core.walls; each wall's ints are kind id, edge bits,
# material, guard; the kind ids WALL_KIND_* belong to the shapes there)
EDGE_LOW = 1  # inner edge of an annulus, lower edge of a cylinder or cone
EDGE_HIGH = 2  # outer edge of an annulus, upper edge of a cylinder or cone
EDGE_LOW_GUARDED = 4  # the low edge counts only while the guard wall is off
REALS_PER_WALL = 8
INTS_PER_WALL = 4
# mesh walls (pyclog.core.mesh_contact): the contacts kept per (grain, mesh wall), the least n . n_old by
# which a contact takes over the spring of the last step's one, the merging of near-parallel contacts
# (a facetted curve's valleys), and the closest-point features
MESH_CONTACTS = 4
MESH_GATHER = 8  # contacts a grain may have with one mesh before near-parallel ones merge
MESH_MATCH_COS = 0.5
MESH_MERGE_COS = 0.9396926207859084  # cos 20 deg: contacts of one mesh with normals closer than this merge
MESH_FACE = 0
MESH_EDGE = 1
MESH_VERTEX = 2

# the names the kernels read (the others above are the host's alone)
KERNEL_SHARED = (
    "SPHERE_INERTIA", "SQRT_5_6",
    "GRAIN_ACTIVE", "GRAIN_REMOVED", "GRAIN_LEAVING",
    "FLAG_REBUILD", "FLAG_STATUS", "FLAG_GRAIN", "FLAG_NB_NEEDED", "FLAG_CELL_NEEDED", "FLAG_OMEGA_DT",
    "FLAG_STEP", "FLAG_HALT", "FLAG_HALT_DRIFT", "FLAG_NB_CUR", "FLAG_REBUILDS", "FLAG_SUNK", "FLAG_OVERFLOW",
    "FLAG_REBUILD_ODD", "FLAG_PAIRS", "FLAG_SYNC_FAILED", "STEP_SYNC_SPINS",
    "STATUS_NAN", "STATUS_OVERLAP", "STATUS_SPEED", "STATUS_NB_OVERFLOW", "STATUS_CELL_OVERFLOW",
    "STATUS_DAMPING", "STATUS_UNRESOLVED", "STATUS_PAIR_OVERFLOW", "BUILD_GROUP",
    "SHEAR_STICKS", "SHEAR_SLIDES", "STUCK_STEPS",
    "EDGE_LOW", "EDGE_HIGH", "EDGE_LOW_GUARDED", "REALS_PER_WALL", "INTS_PER_WALL",
    "STATUS_MESH_CONTACTS", "MESH_CONTACTS", "MESH_GATHER", "MESH_MATCH_COS", "MESH_MERGE_COS", "MESH_FACE", "MESH_EDGE", "MESH_VERTEX",
)


def kernel_defines() -> dict[str, str]:
    """The constants the kernels use, as preprocessor text: integers in decimal, reals as the shortest
    decimal that reads back as the same float64 (repr), so a kernel's `(real)SQRT_5_6` is the very
    number Python uses."""
    out = {}
    for name in KERNEL_SHARED:
        value = globals()[name]
        out[name] = str(value) if isinstance(value, int) else repr(float(value))
    return out
