"""Regenerating the stored YADE references (data/yade/) with the scripts of validation/yade/
(`pyclog validate --regenerate`; needs YADE on PATH and the clone, not the wheel)."""

from __future__ import annotations

import shutil
import subprocess
import time

from pyclog.validation.common import DATA, HOPPER_SCENES, REPO, YADE_SCRIPTS


# ---- regenerating the YADE references ----------------------------------------------------------------------
def yade_jobs(quick: bool):
    jobs = [("normal_force.json", ["normal_force.py"]), ("restitution.json", ["restitution.py"])]
    if not quick:
        jobs.append(("oblique_impact.json", ["oblique_impact.py"]))
        # elastic (e = 1) impacts of aluminium oxide at every degree: the energy balance of the springs
        jobs.append(("oblique_elastic.json", ["oblique_impact.py"], ["--e", "1", "--materials", "aluminium_oxide",
                                                                     "--angles", ",".join(str(a) for a in range(1, 90))]))
        for sc in HOPPER_SCENES:
            scene = ["hopper.py", str(sc.toml.relative_to(REPO))]
            seeds = ["--seeds", f"{sc.seeds[0]}:{sc.seeds[1]}"]
            jobs.append((sc.yade_json, scene, seeds))
            if sc.yade_own_fill_json:
                jobs.append((sc.yade_own_fill_json, scene, [*seeds, "--fill", "yade"]))
    unique = {}
    for job in jobs:  # scenes that share YADE's runs (the facet walls: the small hopper's) make them once
        unique.setdefault(job[0], job)
    return list(unique.values())


def regenerate(quick: bool, log=print) -> dict:
    """Rerun the YADE scripts (headless, one thread) and refresh data/yade/ in place. Needs `yade` on PATH.
    The hopper script rewrites its file after every run (an interrupted job keeps its finished runs;
    `validation/yade/hopper.py ... --resume` continues it)."""
    yade = shutil.which("yade")
    if yade is None:
        raise RuntimeError("--regenerate needs YADE 2023.02a on PATH (`yade`, e.g. Debian's `apt-get install yade`); "
                           "the stored references in data/yade/ are used otherwise")
    times = {}
    for job in yade_jobs(quick):
        name, script = job[0], job[1]
        extra = job[2] if len(job) > 2 else []
        target = DATA / name
        cmd = [yade, "-n", "-j1", "-x", str((YADE_SCRIPTS / script[0]).relative_to(REPO)), *script[1:],
               str(target.relative_to(REPO)), *extra]
        log("regenerating " + name + ": " + " ".join(["yade", *cmd[1:]]))
        t0 = time.perf_counter()
        before = target.stat().st_mtime if target.exists() else None
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
        if proc.returncode != 0 or not target.exists() or target.stat().st_mtime == before:
            raise RuntimeError(f"YADE failed on {script[0]} (exit {proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
        times[name] = time.perf_counter() - t0
        log(f"  {name}: {times[name]:.1f} s")
    return times
