"""The files of a store at PATH and the errors of the store (pyclog.results.store): PATH (the base),
PATH.journal, PATH.lock and PATH.tmp, the formats, and the two file-system helpers every part uses.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from pyclog.errors import PyclogError

FORMAT = "pyclog-store-2"
LEGACY_FORMATS = ("pyclog-runs-1", "pyclog-campaign-1")
KINDS = ("runs", "campaign")
_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


class StoreError(PyclogError):
    """A store that cannot be used as asked (wrong kind, another campaign, unreadable)."""


class StoreMismatch(StoreError):
    """The store at this path belongs to another campaign, or is of another kind."""


class StoreCorrupt(StoreError):
    """Stored bytes fail their checksum: the file was damaged after it was written."""


class StoreLocked(StoreError):
    """Another process is writing this store."""


class DiskFull(StoreError):
    """A commit could not be written for lack of disk space; nothing of it was kept."""


def store_path(path: str | Path) -> Path:
    """The store's own path: symbolic links resolved (os.path.realpath), so that the lock, the journal,
    PATH.tmp and the rename of a new base all name the one real file, whichever link a writer was given
    (a rename over a link would replace the link with a copy)."""
    return Path(os.path.realpath(path))


def journal_path(path: Path) -> Path:
    return path.with_name(path.name + ".journal")


def lock_path(path: Path) -> Path:
    return path.with_name(path.name + ".lock")


def tmp_path(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")



def _fsync_dir(path: Path):
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)



def _free_bytes(folder: Path) -> int:
    try:
        st = os.statvfs(folder)
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize
