"""A one-node SLURM cluster on this machine for the tests: munged, slurmctld and slurmd, started and
stopped by PID (no systemd). Needs root and Debian's `slurm-wlm` and `munge` packages (.ci/run installs
them). The configuration lives in a folder of the caller's (SLURM_CONF points there), so the machine's
own /etc/slurm is never read or changed; munge uses its system key (/etc/munge/munge.key, made if
missing). docs/cluster.md has the same setup for a user.

    cluster = SlurmCluster(folder).start()   # waits until the node is idle
    ...                                      # sbatch, squeue, scancel with cluster.env
    cluster.stop()                           # the daemons it started, by PID
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

DAEMONS = ("/usr/sbin/munged", "/usr/sbin/slurmctld", "/usr/sbin/slurmd")
MUNGE_KEY = Path("/etc/munge/munge.key")
MUNGE_RUN = Path("/run/munge")
PARTITION = "debug"

CONF = """\
ClusterName=pyclog-test
SlurmctldHost={host}
AuthType=auth/munge
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SlurmUser=root
SlurmdUser=root
StateSaveLocation={folder}/state
SlurmdSpoolDir={folder}/spool
SlurmctldPidFile={folder}/slurmctld.pid
SlurmdPidFile={folder}/slurmd.pid
SlurmctldLogFile={folder}/slurmctld.log
SlurmdLogFile={folder}/slurmd.log
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=2
MessageTimeout=30
KillWait=5
NodeName={host} CPUs={cpus} RealMemory=20000 State=UNKNOWN
PartitionName={partition} Nodes={host} Default=YES MaxTime=INFINITE State=UP
"""


def missing() -> str | None:
    """Why no cluster can be started here (None: it can)."""
    if os.geteuid() != 0:
        return "the SLURM daemons need root"
    absent = [d for d in DAEMONS if not os.access(d, os.X_OK)]
    if absent or not shutil.which("sbatch"):
        return f"slurm-wlm and munge are not installed ({', '.join(absent) or 'sbatch'} missing)"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("", 0))
        return s.getsockname()[1]


class SlurmCluster:
    def __init__(self, folder: str | Path, cpus: int = 2):
        self.folder = Path(folder)
        self.host = socket.gethostname().split(".")[0]
        self.cpus = cpus
        self.conf = self.folder / "slurm.conf"
        self.env = dict(os.environ, SLURM_CONF=str(self.conf))
        self.pids: dict[str, int] = {}

    def run(self, *cmd: str, check: bool = True, timeout: float = 30) -> str:
        done = subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=timeout)
        if check and done.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: exit {done.returncode}: {done.stderr.strip()}")
        return done.stdout

    def start(self, timeout: float = 60) -> SlurmCluster:
        why = missing()
        if why:
            raise RuntimeError(why)
        for sub in ("state", "spool"):
            (self.folder / sub).mkdir(parents=True, exist_ok=True)
        self.conf.write_text(CONF.format(host=self.host, folder=self.folder, cpus=self.cpus, partition=PARTITION,
                                         ctld_port=_free_port(), d_port=_free_port()))
        self._start_munge()
        for name in ("slurmctld", "slurmd"):
            subprocess.run([f"/usr/sbin/{name}", "-f", str(self.conf)], env=self.env, check=True, timeout=30,
                           capture_output=True)
            self.pids[name] = self._pid(self.folder / f"{name}.pid")
        self.wait_idle(timeout)
        return self

    def _start_munge(self):
        if not MUNGE_KEY.exists():  # a random key (the package makes one; a bare machine may lack it)
            MUNGE_KEY.parent.mkdir(parents=True, exist_ok=True)
            MUNGE_KEY.write_bytes(os.urandom(1024))
            shutil.chown(MUNGE_KEY, "munge", "munge")
            MUNGE_KEY.chmod(0o400)
        MUNGE_RUN.mkdir(parents=True, exist_ok=True)
        shutil.chown(MUNGE_RUN, "munge", "munge")
        if subprocess.run(["munge", "-n"], capture_output=True, timeout=10).returncode == 0:
            return  # a munged is running already (the machine's own): used, and left running
        subprocess.run(["su", "-s", "/bin/sh", "munge", "-c", "/usr/sbin/munged"], check=True, timeout=30,
                       capture_output=True)
        self.pids["munged"] = self._pid(MUNGE_RUN / "munged.pid")

    @staticmethod
    def _pid(path: Path, timeout: float = 10) -> int:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            # IndexError: the daemon has made the file but not yet written its PID
            with contextlib.suppress(FileNotFoundError, ValueError, IndexError):
                return int(path.read_text().split()[0])
            time.sleep(0.1)
        raise RuntimeError(f"no PID file {path}: the daemon did not start")

    def wait_idle(self, timeout: float = 60):
        end = time.monotonic() + timeout
        state = ""
        while time.monotonic() < end:
            state = self.run("sinfo", "-h", "-N", "-o", "%T", check=False).strip()
            if state == "idle":
                return
            time.sleep(0.5)
        log = (self.folder / "slurmctld.log").read_text()[-2000:] if (self.folder / "slurmctld.log").exists() else ""
        raise RuntimeError(f"the SLURM node is {state or 'not seen'} after {timeout:.0f} s, not idle\n{log}")

    def jobs(self, name: str | None = None) -> list[tuple[str, str]]:
        """(job id, state) of the queued and running jobs (of this job name)."""
        cmd = ["squeue", "-h", "-o", "%i %T"] + (["--name", name] if name else [])
        return [tuple(line.split()) for line in self.run(*cmd).splitlines() if line.strip()]

    def stop(self):
        """Cancel every job, then stop the daemons this object started, by PID (munged last)."""
        with contextlib.suppress(Exception):
            self.run("scancel", "--full", "--user", "root", check=False)
        for name in ("slurmd", "slurmctld", "munged"):
            pid = self.pids.pop(name, None)
            if pid is None:
                continue
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
            end = time.monotonic() + 15
            while time.monotonic() < end:
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                time.sleep(0.1)
            else:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


if __name__ == "__main__":  # a cluster by hand: python tests/slurm_cluster.py FOLDER; Ctrl-C stops it
    import sys

    c = SlurmCluster(sys.argv[1] if len(sys.argv) > 1 else "/var/tmp/pyclog-slurm").start()
    print(f"SLURM up: export SLURM_CONF={c.conf}; Ctrl-C stops it", flush=True)
    try:
        signal.pause()
    except KeyboardInterrupt:
        pass
    finally:
        c.stop()
