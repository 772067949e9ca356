"""Fingerprints of results that a refactoring must keep bitwise: run before and after, compare.

    .venv/bin/python scripts/fingerprint.py OUT.json            # writes the fingerprints
    .venv/bin/python scripts/fingerprint.py OUT.json --compare BEFORE.json

Each entry is a SHA-256 of the raw bytes of a result: a dense cluster with every wall kind stepped on
the device in each precision (positions, velocities, spins, forces, torques, both histories), the
same scene in the NumPy reference, the host read-back of its contacts, and whole tiny-hopper runs
(flat and conical, a batch of two, every RunResult field but the wall-clock time, the commit and the device's name,
and the arch record; and batches of three, clogging and draining, under the local and the global
criterion in each precision, with two more criteria watching them, their decisions included). Same
device, same precision: the same bits, so any difference is a change of arithmetic or of protocol,
never noise. The commit is left out so that a copy of the older code (git archive) can give the
fingerprints before.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_determinism import mixed_cluster_scene  # noqa: E402
from tiny_hopper import tiny  # noqa: E402

from pyclog import Scene, Simulation  # noqa: E402
from pyclog.core.reference import ReferenceSimulation  # noqa: E402


def digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a)).tobytes())
    return h.hexdigest()[:20]


def cluster_scene(**changes) -> Scene:
    scene = mixed_cluster_scene()
    return scene.replace(**changes) if changes else scene


def sim_digest(sim) -> str:
    hist = sim.contact_history()
    keys = sorted(hist)
    return digest(sim.positions(), sim.velocities(), sim.angular_velocities(), sim.forces(), sim.torques(),
                  sim.wall_history(), np.array(keys, np.int64).reshape(-1), *[hist[k] for k in keys])


def contacts_digest(sim) -> str:
    c = sim.contacts()
    return digest(*[getattr(c, f.name) for f in dataclasses.fields(c)])


def fingerprints() -> dict[str, str]:
    from pyclog.hopper.clog_criteria import Criterion
    from pyclog.hopper.protocol import run_batch

    out = {}
    variants = {"default": {}, "clamped": {"normal_force": "clamped"}, "yade": {"sliding": "yade"},
                "calibrated": {"damping_map": "calibrated", "normal_force": "clamped"}}
    for label, changes in variants.items():
        scene = cluster_scene(**changes)
        for precision in ("float64", "float32", "mixed"):
            sim = Simulation(scene, precision=precision)
            sim.step(150)
            out[f"cluster/{label}/{precision}"] = sim_digest(sim)
            out[f"contacts/{label}/{precision}"] = contacts_digest(sim)
        ref = ReferenceSimulation(scene)
        ref.step(60)
        out[f"reference/{label}"] = digest(ref.x, ref.v, ref.w, ref.f, ref.t, ref.wall_history,
                                           *[ref.history[k] for k in sorted(ref.history)])
    for angle in (0.0, 60.0):
        for precision in ("float64", "float32"):
            cfg = tiny(angle=angle, discharge=0.3).with_changes({"numerics.precision": precision})
            results = run_batch(cfg, [1, 2])
            out[f"hopper/angle{angle:g}/{precision}"] = hopper_digest(results)
    # the clog tests of the protocol: the scene's criterion local or global, in every precision, with
    # two more criteria watching the same runs (the other one, stricter, and one confirming), so that
    # every path of a poll is taken; at D = 2.5 d the runs clog or run out of time, at 4 d they drain
    for outlet, discharge in (("2.5 d", 0.3), ("4 d", 0.5)):
        for name in ("local", "global"):
            for precision in ("float64", "float32", "mixed"):
                cfg = tiny(outlet=outlet, discharge=discharge).with_changes({"numerics.precision": precision,
                                                                            "protocol.clog_criterion": name})
                other = (Criterion.from_config(cfg, name="global", clog_energy=1e-4) if name == "local"
                         else Criterion.from_config(cfg, name="local", rest_speed=0.002))
                watch = {"other": other, "confirmed": Criterion.from_config(cfg, confirm_time=0.03, clog_time=0.03)}
                results = run_batch(cfg, [3, 4, 5], watch=watch)
                out[f"protocol/{outlet.replace(' ', '')}/{name}/{precision}"] = hopper_digest(results, watched=True)
    return out


def hopper_digest(results, watched=False) -> str:
    """Every RunResult field but the wall-clock time, the code's commit and the device's name (provenance,
    not results), the arch records and (watched) the watched decisions."""
    skip = ("wall_s", "git_commit", "device", "arch")
    rows = [json.dumps({k: v for k, v in dataclasses.asdict(r).items() if k not in skip},
                       sort_keys=True, default=str) for r in results]
    rows += [digest(*[np.asarray(v) for _, v in sorted((r.arch or {}).items())]) for r in results]
    if watched:
        rows += [json.dumps({k: dataclasses.asdict(d) for k, d in r.watched.items()}, sort_keys=True) for r in results]
    return hashlib.sha256("\n".join(rows).encode()).hexdigest()[:20]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--compare", type=Path, help="fingerprints written before, to compare with")
    args = ap.parse_args()
    fp = fingerprints()
    args.out.write_text(json.dumps(fp, indent=1) + "\n")
    if args.compare:
        before = json.loads(args.compare.read_text())
        moved = sorted(k for k in set(before) | set(fp) if before.get(k) != fp.get(k))
        for k in moved:
            print(f"moved: {k}: {before.get(k)} -> {fp.get(k)}")
        print(f"{len(fp) - len(moved)} of {len(fp)} fingerprints unchanged")
        sys.exit(1 if moved else 0)
    print(f"{len(fp)} fingerprints written to {args.out}")


if __name__ == "__main__":
    main()
