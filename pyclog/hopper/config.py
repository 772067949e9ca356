"""Hopper scene files (TOML): the schema, units and validation.

Lengths may be written as a number in metres, or as a string with a unit: "3 d" (grain diameters),
"1.5 mm", "0.002 m". Times are in seconds, angles in degrees. Every key is checked against the
schema below; an unknown key, a wrong unit or a value out of range is an error that names the field,
raised before any work is done. (Just over 400 lines: the schema, every key with its unit, range
and description, is the file's bulk and reads best in one table.)
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path, PurePath, PureWindowsPath
from typing import Any

import tomli_w

from pyclog.core import law
from pyclog.core.precision import REST_SPEED
from pyclog.errors import ParameterError, PyclogError
from pyclog.hopper.geometry import fill_region, hopper_dt

LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "cm": 1e-2}
LENGTH_MAX = 1e3  # m: the bound of every length without its own (beyond it the fill volume overflows floats)
TIME_MAX = 1e4  # s of simulated time: the bound of every time without its own (hours of hopper flow)
SPEED_MAX = 10.0  # m/s: the bound of rest_speed (fill_speed has the same)
STEPS_MAX = 10**9  # time steps: the bound of every step count without its own
SEED_MAX = 2**62  # the largest seed (protocol.seed, --seed, campaign seeds)
BATCH_MAX = 4096  # replicas in one device batch (--batch, campaign.batch)
DEVICE_GRAINS_MAX = 2**31 - 1  # grains of one batch, all replicas together: the device indexes them in int32


@dataclass(frozen=True)
class Field:
    kind: str  # "length", "float", "int", "str", "bool", "time", "angle", "length|auto", "float|auto"
    default: Any
    lo: float | None = None  # inclusive lower bound
    hi: float | None = None  # inclusive upper bound
    doc: str = ""  # what the key means, for a user (`pyclog schema`, docs/schema.md); every key has one
    choices: tuple | None = None
    lo_open: bool = False  # lower bound exclusive
    # keys added after scenes were first stored: left out of to_toml() while at their default, so the
    # digests (run ids) of earlier scenes, and the scenes stored with their runs, stay the same
    omit_at_default: bool = False
    unit: str = ""  # the SI unit where the kind does not say it (lengths m, times s, angles deg)
    # False: the key says how a run is carried out, never what it computes (checkpoints): left out of
    # the scene text that run ids are made from (scene_digest_text), so changing it keeps them
    in_run_id: bool = True


SCHEMA: dict[str, dict[str, Field]] = {
    "grains": {
        "diameter": Field("length", 1e-3, 0, 1.0, "grain diameter d (the mean diameter when size_spread > 0)", lo_open=True),
        "count": Field("int", 5000, 1, 10_000_000, "number of grains N in each run"),
        "size_spread": Field("float", 0.0, 0.0, 0.5, "relative half-width of a uniform diameter spread (0: monodisperse)"),
    },
    "material": {
        "density": Field("float", 2500.0, 0, 1e5, "grain density rho", lo_open=True, unit="kg/m^3"),
        "young": Field("float", 70e9, 0, 1e13, "Young's modulus E of grains and walls", lo_open=True, unit="Pa"),
        "poisson": Field("float", 0.25, -0.999, 0.499, "Poisson ratio nu of grains and walls"),
        "friction": Field("float", 0.2, 0.0, 100.0, "Coulomb friction mu (grain-grain and grain-wall)"),
        "restitution": Field("float", 0.8, 0.0, 1.0, "restitution e (grain-grain and grain-wall)", lo_open=True),
        # then the parameters of the law's added terms (pyclog.core.law.material_parameters), each left out
        # of the scene text at its default (the term off), so that scenes stored before it keep their digests
        **{q.name: Field("float", q.default, q.lo, q.hi, q.doc, lo_open=q.lo_open, omit_at_default=True, unit=q.unit)
           for q in law.material_parameters()},
    },
    "hopper": {
        "diameter": Field("length", "15 d", 0, None, "hopper diameter D0", lo_open=True),
        "outlet": Field("length", "3 d", 0, None, "outlet diameter D", lo_open=True),
        "angle": Field("angle", 0.0, 0.0, 85.0, "cone angle theta from the horizontal (0: flat bottom)"),
        "height": Field("length|auto", "auto", 0, None, "height of the cylinder above the cone top ('auto': tall "
                        "enough for the fill)", lo_open=True),
    },
    "protocol": {
        "fill_fraction": Field("float", 0.25, 0.01, 0.35, "packing fraction of the random fill region"),
        "fill_gap": Field("length", "2 d", 0, None, "gap between the cone top and the bottom of the fill region"),
        "fill_speed": Field("float", 0.1, 0.0, 10.0, "largest initial grain speed (random direction)", unit="m/s"),
        "settle_energy": Field("float", 1e-3, 0, 1.0, "filling ends when the mean kinetic energy per grain < this x m g d",
                               lo_open=True),
        "min_fill_time": Field("time", 0.1, 0.0, TIME_MAX, "shortest filling: the plate stays at least this long"),
        "max_fill_time": Field("time", 1.0, 0.0, TIME_MAX, "longest filling: the plate is removed then even if not settled",
                               lo_open=True),
        "clog_time": Field("time", 0.1, 0.0, TIME_MAX, "no grain exits for this long (and the rest test of clog_criterion "
                           "holds): a clog", lo_open=True),
        "rest_speed": Field("float", REST_SPEED, 0.0, SPEED_MAX, "clog_criterion = 'local': grains within one outlet diameter of "
                            "the outlet must be slower than this for a clog", lo_open=True, unit="m/s"),
        "clog_criterion": Field("str", "local", choices=("local", "global"),
                                doc="the rest test of a clog (docs/clog-criteria.md): 'local', the grains within one outlet "
                                    "diameter of the outlet slower than rest_speed; 'global', the mean kinetic energy per grain "
                                    "of the whole replica below clog_energy x m g d", omit_at_default=True),
        "clog_energy": Field("float", 1e-3, 0, 1.0, "clog_criterion = 'global': the mean kinetic energy per remaining grain "
                             "must be below this x m g d", lo_open=True, omit_at_default=True, unit="m g d"),
        "confirm_time": Field("time", 0.0, 0.0, TIME_MAX, "> 0: a detected clog is confirmed only if no grain exits for this "
                              "long after it (an exit is a restart and the run goes on); 0: off", omit_at_default=True),
        "max_discharge_time": Field("time", 5.0, 0.0, TIME_MAX, "a run still flowing this long after the opening is censored",
                                    lo_open=True),
        "exit_depth": Field("length", "0.5 d", 0.0, None, "a grain has exited when its centre is this far below the outlet"),
        "sink_depth": Field("length", "3 d", 0.0, None, "exited grains leave the simulation this far below the outlet", lo_open=True),
        "open_plate": Field("bool", True, doc="remove the plate after filling; false keeps it (a control run: nothing may exit)"),
        "seed": Field("int", 1, 0, SEED_MAX, "seed of the first run (run k uses seed + k); it picks runs of the "
                      "configuration, so run ids hold each run's seed, and the configuration digest never this one"),
    },
    "numerics": {
        "precision": Field("str", "float64", doc="floating-point precision of the device arithmetic (mixed: float32 "
                           "forces, float64 positions and velocities)", choices=("float64", "float32", "mixed")),
        "dt": Field("float|auto", "auto", 0, 1.0, "time step; 'auto' uses dt_rayleigh", lo_open=True, unit="s"),
        "dt_rayleigh": Field("float", 0.2, 0, 2.0, "time step as a fraction of the Rayleigh time (when dt = 'auto')", lo_open=True),
        "allow_large_dt": Field("bool", False, doc="insist on a dt above the Rayleigh-time limit"),
        "max_omega_dt": Field("float", 1.25, 0, 2.0, "a contact whose fastest mode has omega dt above this stops the run "
                              "(velocity Verlet is unstable at 2)", lo_open=True, omit_at_default=True),
        "skin": Field("length", "0.1 d", 0, None, "neighbour-list skin: pairs closer than 2 R + skin are listed", lo_open=True),
        "normal_force": Field("str", "attractive", doc="the damped normal force as written ('attractive', the model's) "
                              "or clamped at zero (no pull, as YADE)", choices=("attractive", "clamped")),
        "damping_map": Field("str", "paper", doc="how e becomes the damping ratio: the paper's formula, one "
                             "calibrated to give e exactly, or one calibrated for the integrator at this dt (step; "
                             "docs/model.md)", choices=("paper", "calibrated", "step")),
        "damping_speed": Field("float|auto", "auto", 0, 1000.0, "damping_map = 'step': the head-on impact speed at "
                               "which the step returns e ('auto': sqrt(2 g H), the free fall from the hopper's top)",
                               lo_open=True, unit="m/s", omit_at_default=True),
        "sliding": Field("str", "elastic_cap", doc="Coulomb rule of a sliding contact: elastic_cap (friction never "
                         "does positive work on the slip; docs/model-sliding.md) or yade (YADE's Mindlin law, whose "
                         "viscous shear may exceed mu |F_n| while sticking)",
                         choices=("elastic_cap", "yade"), omit_at_default=True),
        "tangential_spring": Field("str", "total", doc="the tangential spring's update: total (the total displacement, "
                                   "F_t = -k_t u_t), incremental (YADE's Mindlin law, dF_t = -k_t du_t) or rescaled "
                                   "(incremental, the force scaled as k_t while the overlap falls: no elastic impact "
                                   "gains energy); docs/model.md", choices=("total", "incremental", "rescaled"),
                                   omit_at_default=True),
        "poll_steps": Field("int", 200, 1, 1_000_000, "steps between protocol checks on the host"),
    },
    "walls": {
        "segments": Field("int", 0, 0, 4096, "> 0: the hopper's walls as triangle meshes of this many facets around "
                          "(the plate, and the bottom and cylinder as one body; docs/mesh-walls.md); 0: the exact "
                          "analytic walls", omit_at_default=True),
        "layout": Field("str", "revolution", doc="the facets of walls.segments: 'revolution' (rings of vertices on the "
                        "analytic walls) or 'yade' (validation/yade/hopper.py's: polygons of the circles' areas, the floor's "
                        "sectors and the cylinder's sides cut by YADE's diagonals; flat bottom only)",
                        choices=("revolution", "yade"), omit_at_default=True),
        "mesh": Field("str", "none", doc="an STL file (binary or ASCII) of the hopper's walls, all but the plate, as one "
                      "mesh (a path relative to the scene file's folder); it must hold the fill region (checked at load: "
                      "docs/mesh-walls.md); \"none\": the analytic walls",
                      omit_at_default=True),
        "plate": Field("str", "none", doc="an STL file of the plate closing the outlet during filling (with walls.mesh); "
                       "\"none\": a disk of diameter hopper.outlet at the outlet", omit_at_default=True),
        "mesh_sha256": Field("str", "none", doc="the SHA-256 of walls.mesh's bytes, written in at load (so a changed "
                             "file is another configuration, with other run ids); a scene that gives it is refused "
                             "if the file no longer matches", omit_at_default=True),
        "plate_sha256": Field("str", "none", doc="the SHA-256 of walls.plate's bytes, as walls.mesh_sha256",
                              omit_at_default=True),
        "units": Field("str", "m", doc="the length unit of the STL files", choices=("m", "cm", "mm", "um", "in"),
                       omit_at_default=True),
        "open": Field("bool", False, doc="the wall mesh is a sheet with a rim (an outlet, an open top): edges of one "
                      "triangle allowed; false: it must be closed", omit_at_default=True),
        "outlet_x": Field("length", 0.0, -LENGTH_MAX, LENGTH_MAX, "x of the outlet centre in the files' coordinates (moved to the "
                          "origin: the outlet region of the clog tests is a hole of diameter hopper.outlet there)",
                          omit_at_default=True),
        "outlet_y": Field("length", 0.0, -LENGTH_MAX, LENGTH_MAX, "y of the outlet centre in the files' coordinates",
                          omit_at_default=True),
        "outlet_z": Field("length", 0.0, -LENGTH_MAX, LENGTH_MAX, "z of the outlet plane in the files' coordinates",
                          omit_at_default=True),
        "plate_opening": Field("str", "remove", doc="how a mesh plate opens: removed at once, or slid away (a gate) at "
                               "plate_speed over plate_travel", choices=("remove", "slide"), omit_at_default=True),
        "plate_speed": Field("float", 0.1, 0.0, SPEED_MAX, "speed of a sliding plate", lo_open=True, unit="m/s",
                             omit_at_default=True),
        "plate_travel": Field("length", "10 d", 0.0, None, "distance a sliding plate moves", lo_open=True,
                              omit_at_default=True),
        "plate_direction": Field("str", "+x", doc="direction a sliding plate moves in", choices=("+x", "-x", "+y", "-y"),
                                 omit_at_default=True),
    },
    "output": {
        "snapshot_every": Field("int", 0, 0, STEPS_MAX, "steps between VTK snapshots (0: none)"),
        "snapshots_at_events": Field("bool", False, doc="VTK snapshots of the packing at opening and at the end, and the arch at a clog"),
        "arch_picture": Field("bool", False, doc="a PNG of the outlet region at the clog"),
        "directory": Field("str", "pyclog-output", doc="where snapshots and pictures go (seed<seed>/ in it): a folder "
                           "inside the one pyclog runs in (relative, no '..' out of it); pyclog run --snapshots DIR "
                           "names any other"),
        "checkpoint_minutes": Field("float", 10.0, 0.0, 10_080.0, "wall-clock minutes between checkpoints of a batch "
                                    "in progress, which a killed batch resumes from with the same result (0: none; "
                                    "docs/checkpoints.md); not part of the run id", omit_at_default=True,
                                    unit="min", in_run_id=False),
    },
}


RESOLVED_NOTE = "# resolved: "  # a note beside an "auto" value of a run's scene (run_scene_text): not in the digest
SEED_LINE_FOR_DIGEST = f"seed = {SCHEMA['protocol']['seed'].default}"


def scene_digest_text(scene_toml: str, *, seed_kept: bool = False) -> str:
    """The text of a scene (from HopperConfig.to_toml) that its run ids are made from: without the
    provenance comment, without the keys that never change a result (Field.in_run_id False) and
    without resolved notes; protocol.seed is written at its default, because a seed picks a run of a
    configuration, never the configuration (so `--seed 3` and a scene file saying seed = 3 give one
    configuration and one run id). seed_kept: the rule of stores written before that (the digest then
    held the scene's first seed), which pyclog.results.store_digests renews."""
    body = scene_toml.split("\n", 1)[1]
    kept, section = [], ""
    for line in body.split("\n"):
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
        elif line.startswith(RESOLVED_NOTE):
            continue
        else:
            key = line.split(" = ", 1)[0] if " = " in line else None
            f = SCHEMA.get(section, {}).get(key) if key else None
            if f is not None and not f.in_run_id:
                continue
            if (section, key) == ("protocol", "seed") and not seed_kept:
                line = SEED_LINE_FOR_DIGEST
        kept.append(line)
    return "\n".join(kept)


@functools.lru_cache(maxsize=64)
def _resolved_values(scene_toml: str) -> dict:
    """{(section, key): (name, value, unit)} of the notes run_scene_text writes: loaded and resolved once
    per configuration text (read_runs asks for every run of it)."""
    from pyclog.hopper.geometry import cone_height, damping_speed, hopper_dt, hopper_top

    cfg = load(scene_toml, is_text=True, fill_check=False)  # read back, not run: a scene stored before the fill check
    resolved = {("hopper", "height"): ("height", hopper_top(cfg) - cone_height(cfg), "m"),
                ("numerics", "dt"): ("dt", hopper_dt(cfg), "s")}
    if cfg["numerics"]["damping_map"] == "step" and cfg["numerics"]["damping_speed"] == "auto":
        # left out of the text at "auto": its note goes under the map that uses it
        resolved[("numerics", "damping_map")] = ("damping_speed", damping_speed(cfg), "m/s")
    return resolved


def run_scene_text(scene_toml: str, seed: int) -> str:
    """The scene of one run of a stored configuration: its text with protocol.seed set to the run's
    seed, and a resolved note under each "auto" value that a run resolves (hopper.height, m,
    numerics.dt, s, and numerics.damping_speed, m/s, of the step damping map). Its digest is the
    configuration's; loaded and run with no --seed, it repeats the run."""
    resolved = _resolved_values(scene_toml)
    out, section = [], ""
    for line in scene_toml.split("\n"):
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
        key = line.split(" = ", 1)[0] if " = " in line else None
        if (section, key) == ("protocol", "seed"):
            line = f"seed = {int(seed)}"
        out.append(line)
        if (section, key) in resolved and (line.endswith('= "auto"') or key == "damping_map"):
            name, value, unit = resolved[(section, key)]
            out.append(f"{RESOLVED_NOTE}{name} = {value!r} {unit}")
    return "\n".join(out)


def scene_text_digest(scene_toml: str, *, seed_kept: bool = False) -> str:
    """The configuration digest of a scene's text: the first 12 hex digits of the sha256 of
    scene_digest_text (the first part of every run id)."""
    return hashlib.sha256(scene_digest_text(scene_toml, seed_kept=seed_kept).encode()).hexdigest()[:12]


def config_digest(cfg: HopperConfig) -> str:
    """The configuration digest of a scene (scene_text_digest of its text)."""
    return scene_text_digest(cfg.to_toml())


KIND_UNITS = {"length": "m", "length|auto": "m", "time": "s", "angle": "deg"}


def unit_of(f: Field) -> str:
    """The SI unit a key's value is stored in ("" for a pure number, a flag or a name)."""
    return f.unit or KIND_UNITS.get(f.kind, "")


def _range_text(f: Field) -> str:
    if f.choices:
        return " | ".join(f.choices)
    if f.kind == "bool":
        return "true | false"
    if f.lo is None and f.hi is None:
        return ""
    lo = "-inf" if f.lo is None else f"{f.lo:g}"
    hi = _hi(f)
    hi = "inf" if hi is None else f"{hi:g}"
    text = f"{'(' if f.lo_open else '['}{lo}, {hi}]"
    return text + (" or 'auto'" if f.kind.endswith("|auto") else "")


def _default_text(f: Field) -> str:
    if isinstance(f.default, bool):
        return "true" if f.default else "false"
    if isinstance(f.default, str):
        return f'"{f.default}"'
    return f"{f.default:g}" if isinstance(f.default, float) else str(f.default)


def schema_rows() -> list[dict]:
    """Every scene key: key, kind, unit, range, default, meaning (what `pyclog schema` prints)."""
    return [{"key": f"{s}.{k}", "kind": f.kind, "unit": unit_of(f), "range": _range_text(f),
             "default": _default_text(f), "meaning": f.doc}
            for s, fields in SCHEMA.items() for k, f in fields.items()]


def parse_length(field: str, value, d: float) -> float:
    if isinstance(value, bool):
        raise ParameterError(field, value, "a length: a number in m or a string like '3 d', '1.5 mm'")
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*([a-zA-Z]+)\s*", value)
        if m:
            try:
                x = float(m.group(1))
            except ValueError:
                x = None
            unit = m.group(2)
            if x is not None and unit == "d":
                return x * d
            if x is not None and unit in LENGTH_UNITS:
                return x * LENGTH_UNITS[unit]
            if x is not None:
                raise ParameterError(field, value, f"unknown length unit {unit!r}: use d (grain diameters), "
                                     + ", ".join(LENGTH_UNITS))
    raise ParameterError(field, value, "a length: a number in m or a string like '3 d', '1.5 mm'")


def _hi(f: Field):
    """The upper bound of a key (lengths without their own: LENGTH_MAX)."""
    return LENGTH_MAX if f.hi is None and f.kind.startswith("length") else f.hi


def _check_range(name, x, f: Field):
    try:
        ok = math.isfinite(x)
    except OverflowError:  # an integer beyond any float (400 digits): out of every range
        ok = False
    if f.lo is not None:
        ok = ok and (x > f.lo if f.lo_open else x >= f.lo)
    if f.hi is not None:
        ok = ok and x <= f.hi
    if not ok:
        lo = "-inf" if f.lo is None else f"{f.lo:g}"
        hi = "inf" if f.hi is None else f"{f.hi:g}"
        bracket = "(" if f.lo_open else "["
        raise ParameterError(name, x, f"must lie in {bracket}{lo}, {hi}]" + (f" ({f.doc})" if f.doc else ""))


def _convert(name: str, raw, f: Field, d: float):
    kind = f.kind
    if kind.endswith("|auto"):
        if raw == "auto":
            return "auto"
        kind = kind.split("|")[0]
    if f.kind.endswith("|auto") and isinstance(raw, str) and raw.strip().lower() == "auto":
        raise ParameterError(name, raw, 'write "auto" exactly (lower case, no spaces), or a number'
                             + (" in s" if f.unit == "s" else ""))
    if kind == "length":
        x = parse_length(name, raw, d)
        _check_range(name, x, replace(f, hi=_hi(f)))
        return x
    if kind in ("float", "time", "angle"):
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            unit = {"time": " in s", "angle": " in degrees"}.get(kind, f" in {f.unit}" if f.unit else "")
            raise ParameterError(name, raw, f"must be a number{unit}" + (' or "auto"' if f.kind.endswith("|auto") else ""))
        _check_range(name, raw, f)
        return float(raw)
    if kind == "int":
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ParameterError(name, raw, "must be an integer")
        _check_range(name, raw, f)
        return int(raw)
    if kind == "bool":
        if not isinstance(raw, bool):
            raise ParameterError(name, raw, "must be true or false")
        return raw
    if kind == "str":
        if not isinstance(raw, str) or not raw.strip():
            raise ParameterError(name, raw, "must be a non-empty string" + (f", one of {list(f.choices)}" if f.choices else ""))
        if f.choices and raw not in f.choices:
            raise ParameterError(name, raw, f"must be one of {list(f.choices)}")
        return raw
    raise AssertionError(kind)


@dataclass(frozen=True)
class HopperConfig:
    """A validated hopper scene: ``values[section][key]`` in SI units (lengths in m)."""

    values: dict
    source: str = "<dict>"

    def __getitem__(self, section):
        return self.values[section]

    @property
    def d(self) -> float:
        return self.values["grains"]["diameter"]

    def to_toml(self) -> str:
        """The scene as TOML (written by tomli-w, so any string value parses back as it was): a one-line
        comment naming the source, then every section; keys that are left out at their default
        (Field.omit_at_default) are left out."""
        kept = {section: {key: v for key, v in fields.items()
                          if not ((f := SCHEMA.get(section, {}).get(key)) is not None and f.omit_at_default
                                  and v == _convert(f"{section}.{key}", f.default, f, self.d))}
                for section, fields in self.values.items()}
        kept = {section: fields for section, fields in kept.items() if fields}  # [walls] when all at default
        return f"# pyclog hopper scene (validated, SI units) from {one_line(self.source)}\n\n" + tomli_w.dumps(kept)

    def flat(self) -> dict:
        return {f"{s}.{k}": v for s, fields in self.values.items() for k, v in fields.items()}

    def with_changes(self, changes: dict) -> HopperConfig:
        """A new config with dotted keys replaced, e.g. {"hopper.outlet": "4 d"} (validated again)."""
        raw = {s: dict(f) for s, f in self.values.items()}
        for dotted, v in changes.items():
            if "." not in dotted:
                raise ParameterError(dotted, v, "override keys are written section.key, e.g. hopper.outlet")
            s, k = dotted.split(".", 1)
            raw.setdefault(s, {})[k] = v
        return load_dict(raw, self.source + " (changed)")


def one_line(text: str) -> str:
    """text with every character that is not printable (newlines, tabs, other controls) written as an
    escape: safe in a one-line comment, and one line whatever a file name holds."""
    return "".join(c if c.isprintable() else f"\\u{ord(c):04x}" for c in str(text))


def load_dict(raw: dict, source: str = "<dict>", *, fill_check: bool = True) -> HopperConfig:
    """Validate a nested dict against SCHEMA, fill defaults, convert units; check cross-field rules."""
    if "campaign" in raw and isinstance(raw["campaign"], dict):
        raise ParameterError("scene", source, "is a campaign file (it has a [campaign] section), not a scene",
                             "run it with `pyclog campaign FILE`")
    for section in raw:
        if section not in SCHEMA and not isinstance(raw[section], dict):
            raise ParameterError(section, raw[section], "a key outside any [section]: every key of a scene belongs "
                                 f"to one of {['[' + s + ']' for s in SCHEMA]}, e.g. [grains] then count = 150")
        if section not in SCHEMA:
            raise ParameterError(section, "[section]", f"unknown section; allowed: {list(SCHEMA)}")
        if not isinstance(raw[section], dict):
            raise ParameterError(section, raw[section], "must be a [section] table")
    gr = raw.get("grains", {})
    d_field = SCHEMA["grains"]["diameter"]
    d_raw = gr.get("diameter", d_field.default)
    if isinstance(d_raw, str) and re.fullmatch(r"\s*[-+0-9.eE]+\s*d\s*", d_raw):
        raise ParameterError("grains.diameter", d_raw, "the grain diameter cannot be given in units of d")
    d = parse_length("grains.diameter", d_raw, 1.0)
    _check_range("grains.diameter", d, d_field)
    values: dict = {}
    for section, fields in SCHEMA.items():
        given = raw.get(section, {})
        for key in given:
            if key not in fields:
                raise ParameterError(f"{section}.{key}", given[key], f"unknown key; allowed in [{section}]: {list(fields)}")
        values[section] = {key: _convert(f"{section}.{key}", given.get(key, f.default), f, d)
                           for key, f in fields.items()}
    check_output_directory("output.directory", values["output"]["directory"])
    cfg = HopperConfig(values, source)
    try:
        _cross_checks(cfg, fill_check)
    except (OverflowError, ZeroDivisionError) as exc:  # values each in range, together beyond floats
        raise ParameterError("scene", source, f"its lengths and counts together overflow floating point ({exc})",
                             "check hopper.diameter, grains.count and the other lengths") from None
    return cfg


def _cross_checks(cfg: HopperConfig, fill_check: bool = True):
    h, p, d = cfg["hopper"], cfg["protocol"], cfg.d
    if h["outlet"] >= h["diameter"]:
        raise ParameterError("hopper.outlet", h["outlet"], f"outlet D must be smaller than the hopper diameter D0 = {h['diameter']:g} m")
    if h["outlet"] < d:
        raise ParameterError("hopper.outlet", h["outlet"], f"outlet D must be at least one grain diameter ({d:g} m)")
    if h["diameter"] < 2 * d:
        raise ParameterError("hopper.diameter", h["diameter"], f"D0 must be at least 2 grain diameters ({2 * d:g} m)")
    if p["sink_depth"] <= p["exit_depth"]:
        raise ParameterError("protocol.sink_depth", p["sink_depth"], f"must be deeper than exit_depth = {p['exit_depth']:g} m")
    if p["max_fill_time"] < p["min_fill_time"]:
        raise ParameterError("protocol.max_fill_time", p["max_fill_time"], f"must be >= min_fill_time = {p['min_fill_time']:g} s")
    from pyclog.hopper.mesh_fill_check import check_fill
    from pyclog.hopper.mesh_walls import check_walls

    check_walls(cfg)  # reads and checks the mesh files, if any
    fill_region(cfg)  # raises when the grains do not fit
    if fill_check:  # mesh walls: the fill region inside them, clear of every triangle
        check_fill(cfg)
    hopper_dt(cfg)  # raises when dt is beyond the stability limit


def load(path_or_text: str | Path, *, is_text: bool = False, fill_check: bool = True) -> HopperConfig:
    """Load and validate a TOML scene file (or TOML text); fill_check = False leaves out the check that mesh
    walls hold the fill region (pyclog.hopper.mesh_fill: a stored run's scene read back, not run)."""
    if is_text:
        text, source = str(path_or_text), "<text>"
    else:
        path = Path(path_or_text)
        if not path.exists():
            raise ParameterError("scene", str(path), "file not found")
        if path.is_dir():
            raise ParameterError("scene", str(path), "is a folder: give a scene file (TOML)")
        text, source = read_toml_text(path, "scene"), str(path)
    text = text.removeprefix("\ufeff")  # a byte-order mark (some editors write one): not part of the TOML
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError("scene", source, f"is not valid TOML: {exc}") from exc
    if not raw and not is_text:
        raise ParameterError("scene", source, "is empty: a scene file needs at least one [section]",
                             "leave the scene out to run the embedded default scene")
    return load_dict(raw, source, fill_check=fill_check)


def read_toml_text(path: Path, what: str) -> str:
    """The text of a TOML file (UTF-8); a ParameterError naming what it is (scene, campaign) when it
    cannot be read or is not UTF-8."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ParameterError(what, str(path), f"cannot be read ({exc.strerror or exc})") from None
    if b"\x00" in data:  # no text editor writes NUL bytes
        raise ParameterError(what, str(path), f"is not a text file: a {what} file is TOML text")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ParameterError(what, str(path), f"is not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}): "
                             "a TOML file is UTF-8", "save it as UTF-8 in your editor") from None


def check_batch(name: str, batch: int, n_grains: int):
    """A batch of replicas of n_grains grains each must fit the device's int32 grain index."""
    if batch * n_grains > DEVICE_GRAINS_MAX:
        raise ParameterError(name, batch, f"a batch of {batch} replicas of {n_grains:,} grains is {batch * n_grains:,} "
                             f"grains; one batch holds at most {DEVICE_GRAINS_MAX:,} (the device indexes grains in "
                             "32-bit integers): make the batch smaller")


def check_output_directory(name: str, value: str) -> str:
    """A scene's output.directory stays inside the folder pyclog runs in: a relative path, no '..' that
    leaves it, no control characters (a scene file, perhaps someone else's, never chooses where files go
    outside the folder the user runs in; `pyclog run --snapshots DIR` names any folder)."""
    if any(not c.isprintable() for c in value):
        raise ParameterError(name, value, "a folder name without control characters (newlines, tabs)")
    p = PurePath(value)
    if p.is_absolute() or value.startswith("~") or PureWindowsPath(value).drive:
        raise ParameterError(name, value, "a folder relative to the folder pyclog runs in, not an absolute path",
                             "to write elsewhere give `pyclog run --snapshots DIR`")
    if ".." in PurePath(os.path.normpath(value)).parts:
        raise ParameterError(name, value, "a folder inside the folder pyclog runs in: no '..' that leads out of it",
                             "to write elsewhere give `pyclog run --snapshots DIR`")
    return value


def default_scene_text() -> str:
    """The embedded default scene (data/default.toml)."""
    from pyclog.datafiles import find

    return find("data", "default.toml").read_text()


def default_scene() -> HopperConfig:
    cfg = load(default_scene_text(), is_text=True)
    return HopperConfig(cfg.values, "embedded default scene")


# ---- changes given on the command line --------------------------------------------------------
def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_set(items) -> dict:
    """{"section.key": value} from `--set section.key=value` arguments (values read as TOML, else text)."""
    changes = {}
    for item in items or []:
        if "=" not in item:
            raise PyclogError(f"--set expects section.key=value, got {item!r}")
        k, v = item.split("=", 1)
        changes[k.strip()] = _parse_value(v.strip())
    return changes
