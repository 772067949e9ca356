"""A settled bed: filled once, saved, and started again for many discharges or changed scenes.

`pyclog fill SCENE --out bed.h5` runs the fill of one seed until it is at rest (protocol.settle_energy,
as before an opening) and saves the grains: positions (m), diameters (m), velocities (m/s) and
angular velocities (rad/s), with the scene that filled it, its seed, the simulated time and steps.
`pyclog run --from-bed bed.h5` (and run_from_bed) puts those grains back into the hopper for each
run and opens the plate as soon as the bed is at rest (protocol.min_fill_time = 0: the bed has
settled already; a changed material or step lets it settle again first, up to max_fill_time).

What a restart keeps and what it does not: the grains' state, exactly; not the tangential springs
of the contacts (they build up again within a few steps of rest), nor the engine's neighbour lists.
A restart is therefore not bitwise the continuation of the fill. Each run's seed jitters the bed's
velocities by a random vector of speed uniform in [0, jitter) m/s, so that discharges from one bed
differ; runs from one bed are still correlated, which is why their store records the bed: their
stored scene closes with a comment naming it (so their configuration has its own digest and run
ids), and the configuration's grid names it too (from_bed, bed_file, bed_seed, bed_jitter_m_s).

A bed fixes the grains and the walls they rest on: a changed scene must keep grains.count,
grains.diameter, grains.size_spread, hopper.diameter and hopper.angle, and for a cone the outlet.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pyclog.core.constants import GRAVITY
from pyclog.errors import ParameterError, PyclogError
from pyclog.hopper.config import HopperConfig

BED_FORMAT = "pyclog-bed-1"
FIXED_KEYS = ("grains.count", "grains.diameter", "grains.size_spread", "hopper.diameter", "hopper.angle")


def default_jitter(cfg: HopperConfig) -> float:
    """m/s: 1e-3 sqrt(g d), a speed whose kinetic energy is far below the settle threshold."""
    return 1e-3 * math.sqrt(GRAVITY * cfg.d)


@dataclass
class Bed:
    """A settled bed of one replica. Arrays in grain-id order, SI units."""

    scene_toml: str  # the scene that filled it (HopperConfig.to_toml)
    seed: int
    time_s: float  # simulated time of the fill when it was saved
    steps: int
    settled: bool  # at rest by protocol.settle_energy (False: max_fill_time came first)
    positions: np.ndarray  # (N, 3) m
    diameters: np.ndarray  # (N,) m
    velocities: np.ndarray  # (N, 3) m/s
    angular_velocities: np.ndarray  # (N, 3) rad/s
    device: str = ""
    precision: str = ""
    version: str = ""

    @property
    def digest(self) -> str:
        """The bed's identity: the first 12 hex digits of the sha256 of its scene and its grains."""
        h = hashlib.sha256(self.scene_toml.encode())
        for a in (self.positions, self.diameters, self.velocities, self.angular_velocities):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
        return h.hexdigest()[:12]

    def config(self) -> HopperConfig:
        from pyclog.hopper import config

        return config.load(self.scene_toml, is_text=True)

    def save(self, path) -> Path:
        import h5py

        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with h5py.File(tmp, "w") as f:
            f.attrs.update({"format": BED_FORMAT, "scene_toml": self.scene_toml, "seed": self.seed,
                            "time_s": self.time_s, "steps": self.steps, "settled": self.settled,
                            "device": self.device, "precision": self.precision, "version": self.version,
                            "digest": self.digest})
            for name, unit in (("positions", "m"), ("diameters", "m"), ("velocities", "m/s"),
                               ("angular_velocities", "rad/s")):
                ds = f.create_dataset(name, data=np.asarray(getattr(self, name), np.float64))
                ds.attrs["units"] = unit
        tmp.replace(path)  # never a half-written bed under the name
        return path

    @classmethod
    def load(cls, path) -> Bed:
        import h5py

        path = Path(path)
        if not path.is_file():
            raise PyclogError(f"--from-bed {path}: no such file (make one with `pyclog fill SCENE --out {path.name}`)")
        try:
            with h5py.File(path, "r") as f:
                if f.attrs.get("format") != BED_FORMAT:
                    raise PyclogError(f"--from-bed {path}: not a bed saved by `pyclog fill` (format "
                                      f"{f.attrs.get('format', 'none')!r}, expected {BED_FORMAT!r})")
                a = dict(f.attrs)
                arrays = {k: f[k][()] for k in ("positions", "diameters", "velocities", "angular_velocities")}
        except OSError as exc:
            raise PyclogError(f"--from-bed {path}: not an HDF5 file ({exc})") from None
        bed = cls(scene_toml=str(a["scene_toml"]), seed=int(a["seed"]), time_s=float(a["time_s"]), steps=int(a["steps"]),
                  settled=bool(a["settled"]), device=str(a["device"]), precision=str(a["precision"]),
                  version=str(a["version"]), **arrays)
        if bed.digest != a["digest"]:
            raise PyclogError(f"--from-bed {path}: its grains do not match its digest (the file is damaged)")
        return bed


def fill_bed(cfg: HopperConfig, seed: int, device=None, progress=None) -> Bed:
    """Fill the hopper of cfg with the grains of seed and let them settle (the protocol's fill, with
    the plate kept closed); the bed at the moment the plate would open."""
    from pyclog.hopper.protocol import Hooks, run_batch

    kept = {}

    class Keep(Hooks):
        def opened(self, sim, replica, seed_):
            mine = sim.scene.replica == replica
            kept.update(time_s=sim.time, steps=sim.step_count, positions=sim.positions()[mine],
                        velocities=sim.velocities()[mine], angular_velocities=sim.angular_velocities()[mine],
                        diameters=2 * sim.scene.radii[mine])

    # the plate kept closed, and the run ended at the first poll after the moment it would open
    closed = cfg.with_changes({"protocol.open_plate": False, "protocol.max_discharge_time": 1e-12})
    (res,) = run_batch(closed, [seed], device=device, progress=progress, hooks=Keep(), snapshot_every=0)
    return Bed(scene_toml=cfg.to_toml(), seed=int(seed), settled=res.settled, device=res.device,
               precision=res.precision, version=res.version, **kept)


def check_scene(bed: Bed, cfg: HopperConfig) -> None:
    """ParameterError naming the first key of cfg that the bed cannot take (its grains and walls are fixed)."""
    was = bed.config().flat()
    now = cfg.flat()
    for key in FIXED_KEYS + (("hopper.outlet",) if was["hopper.angle"] > 0 else ()):
        if not np.isclose(float(now[key]), float(was[key]), rtol=1e-12, atol=0.0):
            raise ParameterError(key, now[key], f"must be the bed's {was[key]:g} (the bed's grains rest on its "
                                 "walls and are its size)", "fill a new bed for another hopper or grains")


def restart_config(cfg: HopperConfig) -> HopperConfig:
    """The scene as a run from a bed runs it: the plate opens as soon as the bed is at rest."""
    return cfg.with_changes({"protocol.min_fill_time": 0.0})


def bed_scene(cfg: HopperConfig, bed: Bed, seeds, jitter: float):
    """The engine Scene of a batch from the bed: one replica per seed, its velocities jittered by the seed."""
    from pyclog.hopper.fill import scene_of_grains

    if not (jitter >= 0 and math.isfinite(jitter)):
        raise ParameterError("--bed-jitter", jitter, "must be a speed >= 0 (m/s)")
    fills = []
    for s in seeds:
        rng = np.random.default_rng([int(s), 0xBED])
        direction = rng.normal(size=bed.velocities.shape)
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        kick = direction * (jitter * rng.random(len(direction)))[:, None]
        fills.append((bed.positions, bed.diameters, bed.velocities + kick, bed.angular_velocities))
    return scene_of_grains(cfg, fills)


def bed_grid(bed: Bed, jitter: float, path) -> dict:
    """What the store records of a run from a bed (its configuration's grid)."""
    return {"from_bed": bed.digest, "bed_file": Path(path).name, "bed_seed": bed.seed, "bed_jitter_m_s": float(jitter)}


def bed_scene_text(cfg: HopperConfig, bed: Bed, jitter: float) -> str:
    """The scene text stored with runs from a bed: the scene, and a closing comment naming the bed,
    which gives these runs their own configuration digest (never that of the scene's own fills)."""
    return (cfg.to_toml().rstrip("\n") + f"\n\n# runs started from the settled bed {bed.digest} (filled with seed "
            f"{bed.seed}); each run's seed jitters its velocities below {float(jitter)!r} m/s\n")


def bed_digest(cfg: HopperConfig, bed: Bed, jitter: float) -> str:
    """The configuration digest of runs of scene cfg from the bed (that of bed_scene_text)."""
    from pyclog.hopper.config import scene_text_digest

    return scene_text_digest(bed_scene_text(cfg, bed, jitter))


def run_from_bed(cfg: HopperConfig, bed: Bed, seeds, jitter: float | None = None, **kw):
    """Runs of scene cfg started from the bed (run_batch's keywords pass through): results in seed order."""
    from pyclog.hopper.protocol import run_batch

    check_scene(bed, cfg)
    cfg = restart_config(cfg)
    jitter = default_jitter(cfg) if jitter is None else jitter
    return run_batch(cfg, seeds, scene=bed_scene(cfg, bed, seeds, jitter), **kw)
