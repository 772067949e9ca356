"""The checks every command makes of its options before any work (exit 2 with a message naming the
option), shared by `pyclog run`, `fill` and `campaign`: the scene, counts and intervals, output
folders, the device, and the confirmation of long work."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from pyclog.errors import ParameterError, PyclogError
from pyclog.hopper.config import parse_set

DEFAULT_CONFIRM_ABOVE = "1 h"  # work estimated over this asks for --yes (or a 'y' on a terminal)
CONFIRM_ABOVE_MAX_S = 10 * 86400.0
PROGRESS_EVERY_S = (0.1, 86400.0)  # the range of --progress-every, s
LARGE_SCENE = 20_000  # grains from which the measurement itself is announced


def load_config(args, bed=None):
    """The scene of the command: a file, a preset, the bed's own scene (--from-bed), else the default;
    then --set and --precision."""
    from pyclog.hopper import config, presets

    if args.scene and args.preset:
        raise PyclogError("give a scene file or --preset, not both")
    if args.preset:
        cfg = presets.get(args.preset)
    elif args.scene:
        cfg = config.load(args.scene)
    elif bed is not None:
        cfg = bed.config()
    else:
        cfg = config.default_scene()
    changes = parse_set(args.set)
    if args.precision:
        changes["numerics.precision"] = args.precision
    if changes:
        cfg = cfg.with_changes(changes)
    return cfg


def confirm_above(args) -> float:
    from pyclog.hopper.estimate import parse_duration

    given = args.confirm_above if args.confirm_above is not None else os.environ.get("PYCLOG_CONFIRM_ABOVE")
    name = "--confirm-above" if args.confirm_above is not None else "PYCLOG_CONFIRM_ABOVE"
    text = given if given and given.strip() else DEFAULT_CONFIRM_ABOVE
    try:
        seconds = parse_duration(text)
    except ValueError:
        seconds = None
    if seconds is None or not 0 <= seconds <= CONFIRM_ABOVE_MAX_S:
        raise ParameterError(name, text, "a duration from 0 to 10 days, like '90 s', '30 min', '2 h', '1 day'")
    return seconds


def ask_to_go_on(what: str, seconds: float, args) -> None:
    """Work estimated over --confirm-above goes on with --yes, with a 'y' on a terminal, or not at all."""
    from pyclog.hopper.estimate import duration

    limit = confirm_above(args)
    if seconds <= limit or args.yes:
        return
    why = (f"{what} estimated at {duration(seconds)}, over the confirmation threshold of {duration(limit)} "
           "(--confirm-above, PYCLOG_CONFIRM_ABOVE)")
    if sys.stdin is not None and sys.stdin.isatty() and sys.stderr.isatty():
        sys.stderr.write(f"pyclog: {why}. Go on? [y/N] ")
        sys.stderr.flush()
        if sys.stdin.readline().strip().lower() in ("y", "yes"):
            return
        raise PyclogError("not started")
    raise PyclogError(f"{why}; add --yes to run it anyway, or make it smaller")


class NamedFiles:
    """Names on stderr, once, each file written under a folder (new or rewritten since the last look)."""

    def __init__(self, folder, quiet=False):
        self.folder, self.quiet = Path(folder), quiet
        self.seen = self._stamp()

    def _stamp(self) -> dict:
        if not self.folder.is_dir():
            return {}
        return {p: p.stat().st_mtime_ns for p in self.folder.rglob("*") if p.is_file()}

    def report(self):
        now = self._stamp()
        new = sorted(p for p, m in now.items() if self.seen.get(p) != m)
        self.seen = now
        if self.quiet or not new:
            return
        groups: dict = {}
        for p in new:
            groups.setdefault((p.parent, p.suffix), []).append(p)
        for (parent, suffix), files in sorted(groups.items()):
            if len(files) == 1:
                print(f"wrote {files[0]}", file=sys.stderr)
            else:
                print(f"wrote {len(files)} {suffix or 'extension-less'} files in {parent}/", file=sys.stderr)


SEED_MAX = 2**62  # protocol.seed's range
RUNS_MAX = 10_000_000  # the bound of every count without its own (--runs)


def check_every(args):
    """--progress-every: seconds between progress lines, finite and in PROGRESS_EVERY_S."""
    lo, hi = PROGRESS_EVERY_S
    if not lo <= args.progress_every <= hi:  # NaN fails both comparisons
        raise ParameterError("--progress-every", args.progress_every, f"must be a number of seconds in [{lo:g}, {hi:g}]")


def check_count(name: str, value, lo: int = 1, hi: int | None = None):
    if value is None:
        return
    hi = RUNS_MAX if hi is None else hi
    if not lo <= value <= hi:
        raise ParameterError(name, value, f"must be an integer in [{lo}, {hi}]")


def check_run_options(args, cfg) -> list[int]:
    """The seeds of `pyclog run`, every option checked (a ParameterError names the first bad one)."""
    from pyclog.hopper.config import BATCH_MAX, check_batch

    check_count("--runs", args.runs)
    check_count("--batch", args.batch, 1, BATCH_MAX)
    check_count("--seed", args.seed, 0, SEED_MAX)
    check_every(args)
    confirm_above(args)
    check_batch("--batch", min(args.batch, args.runs), cfg["grains"]["count"])
    if args.snapshots is not None and not args.snapshots.strip():
        raise ParameterError("--snapshots", args.snapshots, "must name a folder (the snapshots and pictures go there)")
    if args.replace and args.keep_both:
        raise PyclogError("give --replace or --keep-both, not both")
    seed0 = cfg["protocol"]["seed"] if args.seed is None else args.seed
    if seed0 + args.runs - 1 > SEED_MAX:
        raise ParameterError("--runs", args.runs, f"the last seed {seed0} + runs - 1 must be <= {SEED_MAX}")
    return list(range(seed0, seed0 + args.runs))


def check_output_folder(option: str, folder) -> None:
    from pathlib import Path

    from pyclog.results.store import check_writable_folder

    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise PyclogError(f"{option} {path} is a file; snapshots and pictures go into a folder: give a folder name")
    check_writable_folder(path / "x", option)


def check_device(spec):
    """The OpenCL device is found (and builds kernels) before any work; DeviceError otherwise."""
    from pyclog.core.device import select_device

    return select_device(spec)
