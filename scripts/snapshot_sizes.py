"""Bytes of the snapshot files per 1000 grains per frame: one run of a preset with snapshots on,
each file written as pyclog writes it (binary, zlib) and again as ASCII VTK XML (the same data
through VTK's writer in its ASCII mode, which is what pyclog wrote before), and a bar figure.

    python scripts/snapshot_sizes.py [--preset small] [--every 2000] [--set KEY=VALUE ...]
                                     [--plot docs/snapshots/sizes.png] [--json docs/snapshots/sizes.json]
    python scripts/snapshot_sizes.py --replot docs/snapshots/sizes.json --plot docs/snapshots/sizes.png
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path


def ascii_size(path: Path, scratch: Path) -> int:
    """The size of the same data written by VTK's XML writer in ASCII mode (bytes)."""
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader, vtkXMLPolyDataWriter

    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    w = vtkXMLPolyDataWriter()
    w.SetFileName(str(scratch))
    w.SetInputData(reader.GetOutput())
    w.SetDataModeToAscii()
    w.SetCompressorTypeToNone()
    w.Write()
    return scratch.stat().st_size


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--every", type=int, default=2000, help="steps between frames")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    ap.add_argument("--plot")
    ap.add_argument("--json")
    ap.add_argument("--replot", metavar="JSON", help="only draw --plot again from the numbers of an earlier --json")
    args = ap.parse_args(argv)
    if args.replot:
        done = json.loads(Path(args.replot).read_text())
        figure(done["bytes_per_1000_grains_per_frame"], done["grains"], done["frames"], args.plot)
        return 0

    from pyclog.hopper import presets
    from pyclog.hopper.config import parse_set
    from pyclog.hopper.protocol import run_batch
    from pyclog.hopper.snapshots import OutputFiles

    cfg = presets.get(args.preset)
    if args.set:
        cfg = cfg.with_changes(parse_set(args.set))
    n = cfg["grains"]["count"]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "snaps"
        t0 = time.perf_counter()
        (res,) = run_batch(cfg, [1], hooks=OutputFiles(cfg, out, every=args.every, at_events=True), snapshot_every=args.every)
        wall = time.perf_counter() - t0
        d = out / "seed1"
        rows = {}
        for kind in ("grains", "contacts", "walls"):
            files = sorted(d.glob(f"{kind}_*.vtp"))
            binary = sum(p.stat().st_size for p in files)
            text = sum(ascii_size(p, Path(tmp) / "ascii.vtp") for p in files)
            rows[kind] = {"files": len(files), "bytes": binary, "ascii_bytes": text}
        frames = rows["grains"]["files"]
        per = {k: {"binary_zlib": v["bytes"] / frames / (n / 1000), "ascii": v["ascii_bytes"] / frames / (n / 1000)}
               for k, v in rows.items()}
    result = {"preset": args.preset, "set": args.set, "grains": n, "frames": frames, "every_steps": args.every,
              "run": {"steps": res.steps, "end_reason": res.end_reason, "avalanche_size": res.avalanche_size,
                      "wall_s": round(wall, 1)},
              "files": rows, "bytes_per_1000_grains_per_frame": per, "python": platform.python_version()}
    for k, v in per.items():
        print(f"{k:<9} {rows[k]['files']:>4} files  {v['binary_zlib'] / 1e3:8.1f} kB  (ASCII {v['ascii'] / 1e3:8.1f} kB) "
              "per 1000 grains per frame")
    print(f"{frames} frames of {n} grains; {res.steps} steps, {res.end_reason}, s = {res.avalanche_size}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    if args.plot:
        figure(per, n, frames, args.plot)
    return 0


def figure(per: dict, n: int, frames: int, path: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    kinds = list(per)
    x = np.arange(len(kinds))
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for k, (label, key) in enumerate((("ASCII VTK XML, the same arrays", "ascii"), ("binary, zlib (as written)", "binary_zlib"))):
        vals = [per[c][key] / 1e3 for c in kinds]
        bars = ax.bar(x + (k - 0.5) * 0.38, vals, 0.38, label=label)
        ax.bar_label(bars, fmt="%.0f", fontsize=8)
    ax.set_xticks(x, [f"{c}_*.vtp" for c in kinds])
    ax.set_ylabel("kB per 1000 grains per frame")
    ax.set_ylim(0, 1.3 * max(v["ascii"] for v in per.values()) / 1e3)  # room for the legend above the bars
    ax.set_title(f"snapshot size: one run of {n} grains, {frames} frames")
    ax.legend()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
