"""Ctrl-C during a batch: the first one stops the batch at the end of its next poll, after its
checkpoint is saved there (so a rerun resumes from that moment, not from the last periodic save);
a second Ctrl-C stops at once. Without a checkpoint to save, the first one stops at once.
"""

from __future__ import annotations

import signal
import sys
import threading


class Interrupted(KeyboardInterrupt):
    """A stop by Ctrl-C; its text says what was kept and how to go on."""


class SaveOnInterrupt:
    """Installs the SIGINT handler for its `with` block (main thread only; elsewhere it does nothing)."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.requested = False
        self.saved = None  # the checkpoint file written at the interrupt
        self.deferrable = False  # a checkpoint is armed: the first Ctrl-C waits for it
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None
        return False

    def _handler(self, signum, frame):
        if self.requested or not self.deferrable:
            raise KeyboardInterrupt
        self.requested = True
        self.stream.write("\npyclog: stopping at the next poll, after saving the batch's checkpoint "
                          "(Ctrl-C again to stop at once)\n")
        self.stream.flush()

    def checkpoint(self, inner):
        """inner (a BatchCheckpoint, or None) made to save and stop when Ctrl-C was pressed."""
        self.deferrable = inner is not None
        return None if inner is None else _Saving(inner, self)


class _Saving:
    """A BatchCheckpoint that is due at once after Ctrl-C, and stops the batch once saved."""

    def __init__(self, inner, interrupt: SaveOnInterrupt):
        self._inner, self._interrupt = inner, interrupt

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def due(self) -> bool:
        return self._interrupt.requested or self._inner.due()

    def save(self, tag: dict, protocol: dict, arrays: dict):
        self._inner.save(tag, protocol, arrays)
        if self._interrupt.requested:
            self._interrupt.saved = None if self._inner.failed else self._inner.path
            raise KeyboardInterrupt
