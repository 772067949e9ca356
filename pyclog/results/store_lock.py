"""The lock of a store (PATH.lock): one writer at a time, refused at once with the holder's PID and
host (fcntl.flock, dropped by the kernel when its holder exits, kill -9 included).
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from pathlib import Path

from pyclog.results.store_files import StoreError, StoreLocked, lock_path


class _Lock:
    def __init__(self, path: Path):
        self.path = lock_path(path)
        self.store = path
        self.fd = None

    def acquire(self):
        import fcntl

        for _ in range(20):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                why = ("it is a folder, not a file pyclog made: remove it" if self.path.is_dir() else
                       "give another --out, or make the folder writable")
                raise StoreError(f"{self.store}: cannot take the lock {self.path} ({exc.strerror or exc}); {why}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 400, 0).decode(errors="replace").split()
                os.close(fd)
                pid, host = (holder + ["?", "?"])[:2]
                since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(holder[2]))) if len(holder) > 2 else "?"
                raise StoreLocked(f"{self.store} is being written by another pyclog process (PID {pid} on host "
                                  f"{host}, since {since}); one writer at a time: wait for it to end or stop it "
                                  "(its lock goes with it, even if it is killed)") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the holder removed the file between our open and our lock: try again
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {socket.gethostname()} {time.time():.0f}\n".encode(), 0)
            self.fd = fd
            return
        raise StoreLocked(f"{self.store}: could not take the lock {self.path}")

    def release(self):
        if self.fd is not None:
            with contextlib.suppress(OSError):
                self.path.unlink()
            os.close(self.fd)  # closing drops the flock
            self.fd = None
