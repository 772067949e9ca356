"""The command line of `pyclog analyze RESULTS.h5 [RESULTS.h5 ...] [--out DIR]`: its options, the
results files checked before any work, and the summary line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pyclog.analysis.pipeline import analyze
from pyclog.analysis.records import load_records
from pyclog.datafiles import is_packaged, stored_campaigns
from pyclog.errors import in_range
from pyclog.hopper.estimate import plural

# ---- command line ---------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("results", nargs="+", help="results file(s): `pyclog run --out` files or a campaign store; "
                   f"or the name of a store shipped with pyclog ({', '.join(stored_campaigns()) or 'none'})")
    p.add_argument("--out", help="folder for report.md, analysis.json and the figures "
                                 "(default: <first results file>_analysis beside it)")
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap replicas per configuration (default 2000)")
    p.add_argument("--seed", type=in_range(int, 0, 2**32 - 1), default=1, help="seed of the bootstrap (default 1)")
    p.add_argument("--angle-threshold", type=in_range(int, 0, 10**8), default=None,
                   help="also count a clog after more than this many grains as 'no clog' for the critical angle")
    p.add_argument("--tail-threshold", type=in_range(int, 1, 10**8), default=None,
                   help="a tail size T (grains): the fraction of runs with s >= T is reported (and compared) beside N/3")
    p.add_argument("--compare", nargs="+", metavar="RESULTS", default=None,
                   help="a second set of results files: each configuration in both is compared (KS, Anderson-Darling, "
                        "tail fractions with Fisher's exact test, survival figures)")
    p.add_argument("--labels", nargs=2, default=("A", "B"), metavar=("FIRST", "SECOND"),
                   help="names of the two result sets in the comparison (default A B)")
    p.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    return p


def _stored_or_path(name: str) -> Path:
    """A results file, or the name of a campaign store shipped with pyclog (small-fig5, small-fig6)."""
    stored = stored_campaigns()
    return stored[name] if name in stored and not Path(name).exists() else Path(name)


def unreadable(path: str) -> str | None:
    """Why path is no results file to read (None when it may be one), in words, before any work."""
    p = Path(path)
    stored = ", ".join(stored_campaigns())
    if not p.exists():
        return (f"{path}: no such file (give a `pyclog run --out` file, a campaign store, or the name of a store "
                f"shipped with pyclog: {stored})")
    if p.is_dir():
        return f"{path} is a folder: give a results file (HDF5)"
    if not p.is_file():  # a FIFO or a device: opening it would wait for ever
        return f"{path} is not a regular file (a pipe or a device): give a results file (HDF5)"
    with p.open("rb") as f:
        if f.read(8) != b"\x89HDF\r\n\x1a\n":  # the HDF5 signature (at offset 0 in every pyclog store)
            return f"{path} is not an HDF5 file: give a `pyclog run --out` file or a campaign store"
    return None


BOOTSTRAP_MAX = 1_000_000  # bootstrap replicas per configuration
OUTPUT_FILES = ("report.md", "analysis.json")


def _output_problem(out: Path) -> str | None:
    """Why the output folder cannot take the report (None: it can): a file by that name, a folder
    where files cannot be created (read-only, no permission), or report files that are not files."""
    from pyclog.results.store import StoreError, check_writable_folder

    if out.exists() and not out.is_dir():
        return f"--out {out} is a file; the report, analysis.json and the figures go into a folder: give a folder name"
    try:
        check_writable_folder(out / "x", "--out")
    except StoreError as exc:
        return str(exc)
    for name in OUTPUT_FILES:
        p = out / name
        if (p.exists() or p.is_symlink()) and not p.is_file():
            return f"{p} exists and is not a regular file (a folder, a pipe, a device): move it away or give another --out"
    return None


def main(argv=None) -> int:
    """`pyclog analyze RESULTS.h5 [RESULTS.h5 ...] [--out DIR]`; returns the exit status."""
    args = add_arguments(argparse.ArgumentParser(prog="pyclog analyze", description=__doc__.splitlines()[0])) \
        .parse_args(argv)
    args.results = [str(_stored_or_path(r)) for r in args.results]
    first = Path(args.results[0])
    # beside the results file, unless that is a store shipped inside the package: then here
    out = Path(args.out) if args.out else (Path(first.stem + "_analysis") if is_packaged(first)
                                           else first.with_name(first.stem + "_analysis"))
    if args.tail_threshold is not None and args.tail_threshold < 1:
        print(f"pyclog analyze: --tail-threshold {args.tail_threshold}: must be a size of at least 1 grain", file=sys.stderr)
        return 2
    if not 1 <= args.bootstrap <= BOOTSTRAP_MAX:
        print(f"pyclog analyze: --bootstrap {args.bootstrap}: must be a number of replicas in [1, {BOOTSTRAP_MAX}]",
              file=sys.stderr)
        return 2
    for option, names in (("RESULTS", args.results), ("--compare", args.compare or [])):
        problem = next((unreadable(p) for p in names if unreadable(p)), None)
        if problem:
            print(f"pyclog analyze: {option}: {problem}", file=sys.stderr)
            return 2
    problem = _output_problem(out)
    if problem:
        print(f"pyclog analyze: {problem}", file=sys.stderr)
        return 2
    paths = list(args.results)
    try:
        records = load_records(paths)
        paths = list(args.compare or [])
        other = load_records(paths) if args.compare else None
    except (OSError, KeyError, ValueError) as exc:
        print(f"pyclog analyze: cannot read {', '.join(str(p) for p in paths)}: {exc}", file=sys.stderr)
        return 2
    try:
        res = analyze(records, out, n_boot=args.bootstrap, seed=args.seed, angle_threshold=args.angle_threshold,
                      tail_threshold=args.tail_threshold, compare_records=other, labels=tuple(args.labels))
    except OSError as exc:  # a full disk, a file system turned read-only meanwhile
        where = f" {exc.filename}" if getattr(exc, "filename", None) else f" into {out}"
        print(f"pyclog analyze: cannot write{where} ({exc.strerror or exc}); report.md and analysis.json are "
              "written whole or not at all: free some space and run it again", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res))
    else:
        n_fig = sum(1 for v in res["figures"].values() if v)
        print(f"{plural(res['input']['n_used'], 'run')} in {plural(res['input']['n_configurations'], 'configuration')}: "
              f"report {res['report']}, {plural(n_fig, 'figure')} in {out}")
    return 0

