"""Shared fixtures of the engine tests.

Fixtures
--------
device        the OpenCL device of the session (pyclog.core.device.select_device(); PYCLOG_DEVICE narrows it)
precision     "float64", "float32" and "mixed" (float64 positions, walls and overlaps, float32 contact
              arithmetic); float64 and mixed are skipped on a device without fp64
backend       every backend a law test runs on: the float64 NumPy reference (pyclog.core.reference), then
              every OpenCL device that builds kernels x float64, mixed, float32 (PYCLOG_DEVICE narrows
              to that device; float64 and mixed are skipped without fp64). A pyclog.core.backends.Backend:
              .simulation(scene), .precision, .eps (unit roundoff of its contact arithmetic), .device
              (a pyopencl.Device, or "reference" for the impact harness)
dense_cluster a generator of dense, polydisperse, overlapping grain clusters (many contacts)
state_errors  the relative differences between a Simulation and a ReferenceSimulation
measurements  numbers worth quoting, printed as tables in the terminal summary

Markers: `slow` (the YADE comparisons and the long physics runs) are skipped unless --runslow is
given (everything) or -m selects them (`-m slow`: only those). `-n 2` (pytest-xdist) runs the suite on two
cores; the measurements of the workers are gathered into the one summary.

Tolerance conventions used throughout the tests: float64 rounding is ~1e-16 per operation, so results
that go through a few hundred operations agree to ~1e-13; float32 rounding is ~6e-8 per operation, but
the overlap delta = R_i + R_j - |r_ij| is a difference of two numbers of size |x| and loses the
digits of |x| / delta (cancellation): its relative error is ~ eps32 |x| / delta. Each test states
where its tolerance comes from.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from pyclog.core import device as devmod
from pyclog.core.backends import REFERENCE, Backend
from pyclog.core.walls import Plane, pack_walls, reference_wall_contact


class Measurements:
    """Numbers worth quoting, grouped in sections (tables), printed in pytest's terminal summary."""

    def __init__(self):
        self.sections: dict[str, list[str]] = {}

    def add(self, section: str, line: str, header: str | None = None):
        lines = self.sections.setdefault(section, [header] if header else [])
        lines.append(line)


MEASUREMENTS = Measurements()


@pytest.fixture(scope="session")
def device():
    """The session's OpenCL device; a missing device is an error, not a skip (the suite needs one)."""
    return devmod.select_device()


@pytest.fixture(params=["float64", "float32", "mixed"])
def precision(request, device):
    if request.param in ("float64", "mixed") and not device.double_fp_config:
        pytest.skip(f"{devmod.device_label(device)} has no fp64")
    return request.param


def _backend_params():
    """The reference, then each usable OpenCL device x precision (ids "reference", "cl0-float64", ...)."""
    params = [pytest.param(Backend(REFERENCE), id="reference")]
    devices = devmod._all_devices()
    if os.environ.get("PYCLOG_DEVICE", "").strip():
        chosen = devmod.select_device()
        indices = [k for k, d in enumerate(devices) if d == chosen]
    else:
        indices = [info.index for info in devmod.usable_devices()]
    for k in indices:
        dev = devices[k]
        for p in ("float64", "mixed", "float32"):
            marks = () if p == "float32" or dev.double_fp_config else (pytest.mark.skip(reason="no fp64"),)
            params.append(pytest.param(Backend(dev, p), id=f"cl{k}-{p}", marks=marks))
    return params


@pytest.fixture(params=_backend_params())
def backend(request):
    return request.param


@pytest.fixture(scope="session")
def measurements():
    """measurements.add(section, line): printed at the end of the run (pytest's terminal summary)."""
    return MEASUREMENTS


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False,
                     help="also run the tests marked slow (the YADE comparisons and the long physics runs)")


def pytest_collection_modifyitems(config, items):
    """Tests marked slow run with --runslow, or when -m names the marker (`-m slow`: only those)."""
    if config.getoption("--runslow") or "slow" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow (or -m slow)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


def pytest_sessionfinish(session, exitstatus):
    """An xdist worker hands its measurements to the controller (which prints the summary)."""
    if hasattr(session.config, "workeroutput"):
        session.config.workeroutput["pyclog_measurements"] = MEASUREMENTS.sections


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """The controller of `pytest -n N` gathers each worker's measurements."""
    for title, lines in getattr(node, "workeroutput", {}).get("pyclog_measurements", {}).items():
        mine = MEASUREMENTS.sections.get(title)
        if mine is None:
            MEASUREMENTS.sections[title] = list(lines)
        else:  # a section's header line comes once
            mine.extend(lines[1:] if lines[:1] == mine[:1] else lines)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if MEASUREMENTS.sections:
        terminalreporter.section("pyclog engine measurements")
        for title, lines in MEASUREMENTS.sections.items():
            terminalreporter.write_line(title)
            for line in lines:
                terminalreporter.write_line("    " + line)


# ---- dense clusters -------------------------------------------------------------------------------
def _dense_cluster(rng, n, radius=0.5e-3, spread=0.2, phi=0.64, max_overlap=0.1, walls=(), n_materials=1):
    """A dense polydisperse cluster about the origin: radii uniform in radius*(1 +- spread).

    Grains start at random in a ball filled to packing fraction phi (heavily overlapping) and are
    pushed apart, and off the walls, until no overlap exceeds max_overlap x the smaller radius (so
    most neighbours, and the grains next to a wall, stay in contact at overlaps of up to ~0.1 R, well
    below the engine's 0.25 R instability limit). A plane pushes grains to its front side; the other
    walls are thin sheets and push a grain to whichever side its centre is on.
    Returns (positions (N, 3), radii (N,)).
    """
    r = radius * rng.uniform(1.0 - spread, 1.0 + spread, n)
    ball = (3.0 * (4.0 / 3.0 * np.pi * r**3).sum() / phi / (4.0 * np.pi)) ** (1.0 / 3.0)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    x = u * ball * rng.uniform(0.0, 1.0, n)[:, None] ** (1.0 / 3.0)
    limit = max_overlap * np.minimum(r[:, None], r[None, :])
    reals, ints = pack_walls(list(walls), n_materials)
    on = np.ones(max(len(walls), 1), bool)
    for _ in range(400):
        dv = x[:, None, :] - x[None, :, :]
        d = np.linalg.norm(dv, axis=2)
        np.fill_diagonal(d, np.inf)
        overlap = r[:, None] + r[None, :] - d
        excess = np.clip(overlap - 0.8 * limit, 0.0, None)
        done = not (overlap > limit).any()
        x += 0.5 * (excess[:, :, None] * dv / d[:, :, None]).sum(axis=1)
        for i in range(n):
            for k, w in enumerate(walls):
                hit = _wall_hit(w, reals[k], ints[k], on, x[i], r[i])
                if hit is not None and hit[1] > max_overlap * r[i]:
                    done = False
                    x[i] += (hit[1] - 0.8 * max_overlap * r[i]) * hit[0]
        if done:
            break
    # grains jammed between walls (the relaxation cannot satisfy every constraint) are dropped
    keep = np.ones(n, bool)
    for i in range(n):
        for k, w in enumerate(walls):
            hit = _wall_hit(w, reals[k], ints[k], on, x[i], r[i])
            if hit is not None and hit[1] > max_overlap * r[i]:
                keep[i] = False
    for i in range(n):
        if keep[i]:
            d = np.linalg.norm(x - x[i], axis=1)
            bad = keep & (r + r[i] - d > limit[i]) & (np.arange(n) > i)
            keep[bad] = False
    x, r = x[keep], r[keep]
    return x, r


def _wall_hit(wall, reals, ints, on, x, radius):
    """(n, delta) of a grain with a wall, like the reference; a plane reports any delta (even deep)."""
    if isinstance(wall, Plane):
        normal = np.asarray(wall.normal, float) / np.linalg.norm(wall.normal)
        return normal, radius - float((x - np.asarray(wall.point)) @ normal)
    if wall.kind == "mesh":  # its deepest contact
        from pyclog.core.mesh_contact import merge_contacts, mesh_contacts

        hits = merge_contacts(mesh_contacts(wall.mesh.vertices, wall.mesh.triangles, range(len(wall.mesh.triangles)),
                                            x, radius))
        return max(((n, d) for _t, n, d in hits), key=lambda h: h[1], default=None)
    return reference_wall_contact(reals, ints, on, x, radius)


@pytest.fixture(scope="session")
def dense_cluster():
    return _dense_cluster


# ---- comparing with the reference -----------------------------------------------------------------
def _rel(a, b, scale):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size == 0:
        return 0.0
    return float(np.abs(a - b).max() / scale) if scale > 0 else float(np.abs(a - b).max())


def _state_errors(sim, ref, length_scale, history_min_overlap=1e-2, active=None):
    """Relative differences kernel vs reference.

    F, T, V, W: max |kernel - reference| / max |reference| over all grains and components, for forces,
    torques, velocities and spins. X: max |position difference| / length_scale (the grain radius).
    U, UW: the same for the tangential histories of the grain-grain and grain-wall contacts whose
    overlap (in the reference) is at least history_min_overlap x length_scale. A contact about to open
    has delta -> 0, and its history, when it slides, is u = -F_t / k_t = mu |F_n| / k_t along the spring
    with every term a power of delta: its relative error is that of delta, eps |x| / delta, without bound as delta -> 0
    (float64 measured 2e-11 at delta = 1e-5 R), so those few contacts are left out of U and UW (their
    forces are still in F). K: the number of such contacts on which the two disagree about whether a
    tangential history exists (should be 0). active: compare only these grains (a boolean mask).
    """
    cut = history_min_overlap * length_scale
    x, r = ref.x, ref.r

    def deep(i, j):
        return r[i] + r[j] - np.linalg.norm(x[i] - x[j]) >= cut

    hk = {k: v for k, v in sim.contact_history().items() if deep(*k)}
    hr = {k: v for k, v in ref.history.items() if np.any(v) and deep(*k)}
    keys = sorted(set(hk) | set(hr))
    uk = np.array([hk.get(k, np.zeros(3)) for k in keys]).reshape(-1, 3)
    ur = np.array([hr.get(k, np.zeros(3)) for k in keys]).reshape(-1, 3)
    wk, wr = sim.wall_history(), ref.wall_history[:, : ref.n_walls].copy()
    if ref.n_walls:
        on = ref.wall_on[0]
        for i in range(ref.n):
            for k in range(ref.n_walls):
                if k in ref.meshes:  # mesh contacts keep their history apart (UM below)
                    continue
                hit = reference_wall_contact(ref.wall_real[k], ref.wall_int[k], on, x[i], r[i]) if on[k] else None
                if hit is None or hit[1] < cut:
                    wk[i, k] = wr[i, k] = 0.0
    # mesh walls: each kept contact's u_t, in the order both keep them (triangle order), deep ones only
    mk, mr = [], []
    if ref.meshes:
        kept = sim.mesh_history()
        for k, m in ref.meshes.items():
            for i in range(ref.n):
                for c, (_n, u, _roll) in enumerate(m.kept[i]):
                    mk.append(kept[i, k, c, :3])
                    mr.append(u)
    mk, mr = np.array(mk).reshape(-1, 3), np.array(mr).reshape(-1, 3)
    a = np.ones(ref.n, bool) if active is None else np.asarray(active, bool)
    return {
        "UM": _rel(mk, mr, np.abs(mr).max() if mr.size else 0.0),
        "F": _rel(sim.forces()[a], ref.f[a], np.abs(ref.f[a]).max()),
        "T": _rel(sim.torques()[a], ref.t[a], np.abs(ref.t[a]).max()),
        "X": _rel(sim.positions()[a], ref.x[a], length_scale),
        "V": _rel(sim.velocities()[a], ref.v[a], np.abs(ref.v[a]).max()),
        "W": _rel(sim.angular_velocities()[a], ref.w[a], np.abs(ref.w[a]).max()),
        "U": _rel(uk, ur, np.abs(ur).max() if ur.size else 0.0),
        "UW": _rel(wk, wr, np.abs(wr).max() if wr.size else 0.0),
        "K": len(set(hk) ^ set(hr)),
    }


@pytest.fixture(scope="session")
def state_errors():
    return _state_errors


def hertz(young_eff, radius_eff, delta):
    """Hertz normal force 4/3 Y* sqrt(R*) delta^(3/2), N."""
    return 4.0 / 3.0 * young_eff * math.sqrt(radius_eff) * delta**1.5


@pytest.fixture(scope="session")
def hertz_force():
    return hertz
