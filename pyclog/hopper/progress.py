"""Progress on stderr that works on a terminal and in a log file.

Modes: "bar" rewrites one line in place (a terminal), "lines" writes a whole line every `every`
seconds (a log file, a batch job: nothing is lost to carriage returns), "none" is silent, and
"auto" is bar on a terminal, else lines. A label ("run 2 of 5") and an ETA go in front of the
status text that the caller gives.
"""

from __future__ import annotations

import sys
import time

MODES = ("auto", "bar", "lines", "none")
DEFAULT_EVERY_S = 10.0


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def resolve_mode(mode: str, stream) -> str:
    if mode not in MODES:
        raise ValueError(f"progress mode {mode!r}: must be one of {list(MODES)}")
    if mode == "auto":
        return "bar" if _isatty(stream) else "lines"
    return mode


class Progress:
    """A status line. Progress(enabled) as before: True a bar, False silent, None a bar on a terminal
    and silent otherwise; Progress(mode="auto"|"bar"|"lines"|"none", every=seconds) for the rest."""

    def __init__(self, enabled: bool | None = None, stream=None, mode: str | None = None,
                 every: float = DEFAULT_EVERY_S, clock=time.perf_counter):
        self.stream = stream or sys.stderr
        if mode is None:
            mode = "none" if enabled is False else "bar" if enabled else ("bar" if _isatty(self.stream) else "none")
        self.mode = resolve_mode(mode, self.stream)
        self.enabled = self.mode != "none"
        self.every, self.clock = float(every), clock
        self.label, self.eta_s = "", None
        self._eta_at = self._t0 = clock()
        self._last = None
        self._dirty = False

    def set_label(self, label: str, eta_s: float | None = None):
        """What is running ("run 2 of 5") and the seconds left after it now (None: unknown)."""
        self.label, self.eta_s, self._eta_at = label, eta_s, self.clock()

    def _eta(self) -> str:
        from pyclog.hopper.estimate import duration

        if self.eta_s is None:
            return ""
        left = self.eta_s - (self.clock() - self._eta_at)
        return f"ETA {duration(left)}" if left > 0 else "ETA ? (past the estimate)"

    def update(self, text: str, force=False):
        if not self.enabled:
            return
        now = self.clock()
        interval = 0.25 if self.mode == "bar" else self.every
        if not force and self._last is not None and now - self._last < interval:
            return
        self._last = now
        line = " | ".join(p for p in (self.label, self._eta(), text) if p)
        if self.mode == "bar":
            self.stream.write("\r\033[K" + line)
            self._dirty = True
        else:
            from pyclog.hopper.estimate import duration

            self.stream.write(f"[{duration(now - self._t0)}] {line}\n")
        self.stream.flush()

    def close(self):
        if self.mode == "bar" and self._dirty:
            self.stream.write("\n")
            self.stream.flush()
            self._dirty = False
