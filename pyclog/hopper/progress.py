"""Progress on stderr that works on a terminal and in a log file.

Modes: "bar" is one line rewritten in place (tqdm), fitted to the terminal's width, with a bar where
the total work is known; "lines" writes a whole line every `every` seconds (a log file, a batch job:
nothing is lost to carriage returns); "none" is silent; "auto" is bar on a terminal, else lines. A
label ("run 2 of 5"), the ETA and the status text that the caller gives make up the line.

The ETA (RunWork, CampaignWork) blends the pre-run estimate with the rate measured so far: the
seconds per unit of work (a replica-step of a run, a run of a campaign) are

    (estimate x prior + measured seconds) / (prior + measured units),

so the estimate leads at the start and the measurement once a share of the work is done. A run
still going past its typical length is expected to last OVERRUN x its length so far, so the ETA
and the bar stay finite and move on instead of giving up.
"""

from __future__ import annotations

import shutil
import sys
import time

MODES = ("auto", "bar", "lines", "none")
DEFAULT_EVERY_S = 10.0
OVERRUN = 1.25  # a run past its typical length: expected to last this times its length so far
BAR_MIN_COLUMNS = 10  # narrower than this, the bar gives way to the text
BAR_REFRESH_S = 0.25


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


def terminal_columns(stream, fallback: int = 80) -> int:
    """The width of the terminal that stream writes to (columns), fallback when it is not one."""
    try:
        import os

        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, ValueError, OSError):
        return shutil.get_terminal_size((fallback, 24)).columns if stream in (sys.stderr, sys.stdout) else fallback


def blended_s_per_unit(estimate: float, prior: float, elapsed_s: float, done: float) -> float:
    """Seconds per unit: the estimate weighted as `prior` units of measurement, with the measured ones."""
    return (estimate * prior + elapsed_s) / (prior + done)


def report_batch(progress, t: float, steps: int, phases: list[str], exited: int, rate: float, lanes: int = 1):
    """The status line of a batch at time t (s) after `steps` steps: its replicas' phases (protocol.Phase
    values), the grains exited, the steps per second; `lanes`, when more than one (pyclog.hopper.lanes)."""
    if hasattr(progress, "advance"):  # a bar with a total (Progress) counts steps
        progress.advance(steps)
    progress.update(f"t = {t:.3f} s | filling {phases.count('filling')}, flowing {phases.count('flowing')}, "
                    f"done {phases.count('done')}/{len(phases)} | exited {exited} | {rate:,.0f} steps/s"
                    + (f" in {lanes} lanes" if lanes > 1 else ""))


class RunWork:
    """The work of a `pyclog run` command in replica-steps: finished batches, the running batch (its
    steps reported by run_batch through Progress.advance) and the runs still to come.

    typical_steps: the estimate's steps of a typical run; s_per_step: its wall seconds per step of one
    replica; runs_left: the runs after the running batch; finished_units / finished_s: the replica-steps
    and the wall seconds of this command's batches so far."""

    def __init__(self, typical_steps: float, s_per_step: float, batch: int, runs_left: int,
                 finished_units: float = 0.0, finished_s: float = 0.0):
        self.typical, self.s_per_step, self.batch, self.runs_left = typical_steps, s_per_step, batch, runs_left
        self.finished_units, self.finished_s = finished_units, finished_s
        self.prior = 0.25 * typical_steps  # the estimate weighs as a quarter of a typical run
        self.steps = 0

    def advance(self, steps: int):
        self.steps = steps

    def over(self) -> bool:
        """The running batch is past the estimate's typical run."""
        return self.steps > self.typical

    def state(self, batch_elapsed_s: float) -> tuple[float, float, float]:
        """(units done, units in all, seconds left) after batch_elapsed_s of the running batch."""
        running = self.batch * max(self.typical, OVERRUN * self.steps)
        done = self.finished_units + self.batch * self.steps
        total = self.finished_units + running + self.runs_left * self.typical
        rate = blended_s_per_unit(self.s_per_step, self.prior, self.finished_s + batch_elapsed_s, done)
        return done, total, max(total - done, 0.0) * rate


class CampaignWork:
    """The runs of a campaign: total, done at the start, and estimate_s for the missing ones on one
    worker (None: no estimate; the ETA then waits for the first finished run)."""

    def __init__(self, total: int, done: int, estimate_s: float | None):
        self.total, self.done0, self.done = total, done, done
        left = total - done
        self.s_per_run = None if estimate_s is None or left == 0 else estimate_s / left
        self.done_at = 0.0

    def add(self, n: int, elapsed_s: float):
        self.done += n
        self.done_at = elapsed_s

    def advance(self, steps: int):  # a campaign counts runs, not steps
        pass

    def over(self) -> bool:
        return False

    def state(self, elapsed_s: float) -> tuple[float, float, float]:
        """(runs done, runs in all, seconds left; inf with neither an estimate nor a finished run)."""
        left, new = self.total - self.done, self.done - self.done0
        if left <= 0:
            return self.done, self.total, 0.0
        if self.s_per_run is None and not new:
            return self.done, self.total, float("inf")
        rate = (self.done_at / new if self.s_per_run is None else
                blended_s_per_unit(self.s_per_run, 1.0, self.done_at, new))
        since = elapsed_s - self.done_at  # the runs under way since the last one finished
        return self.done, self.total, (left - 1) * rate + max(rate, OVERRUN * since) - since


class Progress:
    """A status line. Progress(enabled) as before: True a bar, False silent, None a bar on a terminal
    and silent otherwise; Progress(mode="auto"|"bar"|"lines"|"none", every=seconds) for the rest.

    set_work(label, work) gives it a total (RunWork): a bar and a blended ETA; set_label(label,
    eta_s) a plain countdown; neither, the status text alone. width: the columns of the line in bar
    mode (default: the terminal's, read at each update)."""

    def __init__(self, enabled: bool | None = None, stream=None, mode: str | None = None,
                 every: float = DEFAULT_EVERY_S, clock=time.perf_counter, width: int | None = None):
        self.stream = stream or sys.stderr
        if mode is None:
            mode = "none" if enabled is False else "bar" if enabled else ("bar" if _isatty(self.stream) else "none")
        self.mode = resolve_mode(mode, self.stream)
        self.enabled = self.mode != "none"
        self.every, self.clock, self.width = float(every), clock, width
        self.label, self.eta_s, self.work = "", None, None
        self._eta_at = self._t0 = clock()
        self._last = None
        self._bar = None

    def set_label(self, label: str, eta_s: float | None = None):
        """What is running ("run 2 of 5") and the seconds left after it now (None: unknown)."""
        self.label, self.eta_s, self.work, self._eta_at = label, eta_s, None, self.clock()

    def set_work(self, label: str, work: RunWork | CampaignWork):
        """What is running and the work it is part of (the bar's total and the ETA follow it)."""
        self.label, self.eta_s, self.work, self._eta_at = label, None, work, self.clock()

    def advance(self, steps: int):
        """The running batch's step count (run_batch calls it at every poll)."""
        if self.work is not None:
            self.work.advance(steps)

    def _eta(self) -> tuple[str, float | None]:
        """The ETA text and the fraction done (None: no total)."""
        from pyclog.hopper.estimate import duration

        if self.work is not None:
            done, total, left = self.work.state(self.clock() - self._eta_at)
            note = " (run longer than typical)" if self.work.over() else ""
            return f"ETA {duration(left)}{note}", done / total if total > 0 else None
        if self.eta_s is None:
            return "", None
        left = self.eta_s - (self.clock() - self._eta_at)
        return (f"ETA {duration(left)}" if left > 0 else "ETA: over the estimate"), None

    def update(self, text: str, force=False):
        if not self.enabled:
            return
        now = self.clock()
        interval = BAR_REFRESH_S if self.mode == "bar" else self.every
        if not force and self._last is not None and now - self._last < interval:
            return
        self._last = now
        eta, fraction = self._eta()
        if self.mode == "bar":
            self._draw(eta, text, fraction)
            return
        from pyclog.hopper.estimate import duration

        line = " | ".join(p for p in (self.label, eta, text) if p)
        pct = "" if fraction is None else f"{100 * fraction:.0f}% | "
        self.stream.write(f"[{duration(now - self._t0)}] {pct}{line}\n")
        self.stream.flush()

    def _draw(self, eta: str, text: str, fraction: float | None):
        from tqdm import tqdm

        columns = (self.width or terminal_columns(self.stream)) - 1  # the last column would wrap on some terminals
        head = f"{self.label} " if self.label else ""
        parts = text.split(" | ")
        parts.sort(key=lambda q: not q.startswith(("exited", "runs ")))  # the counts first: they are kept longest
        tail = fit_parts([eta.replace(" (run longer than typical)", "+"), *parts],
                         columns - len(head) - (BAR_MIN_COLUMNS + 7 if fraction is not None else 0))
        def literal(t: str) -> str:
            return t.replace("{", "{{").replace("}", "}}")

        fmt = literal(head + tail) if fraction is None else literal(head) + "{percentage:3.0f}%|{bar}| " + literal(tail)
        n = 0 if fraction is None else min(int(1000 * fraction), 1000)
        if self._bar is None:  # tqdm draws the line, the bar sized to what the text leaves of the columns
            self._bar = tqdm(total=1000, initial=n, file=self.stream, ncols=columns, bar_format=fmt, leave=False,
                             mininterval=0, miniters=1, dynamic_ncols=False, smoothing=0)
            return
        bar = self._bar
        bar.ncols, bar.bar_format, bar.n = columns, fmt, n
        bar.refresh()

    def close(self):
        if self._bar is not None:
            self._bar.close()  # leave=False: the line is cleared for what the command prints next
            self._bar = None


def fit_parts(parts: list[str], columns: int) -> str:
    """The parts joined by " | ", the last ones left out until the text fits in columns (the first
    part is kept, cut short if need be)."""
    parts = [p for p in parts if p]
    while len(parts) > 1 and len(" | ".join(parts)) > columns:
        parts.pop()
    text = " | ".join(parts)
    return text if len(text) <= columns else text[: max(columns - 1, 0)] + "~"


class CampaignProgress:
    """Runs done / total with a bar and the ETA, runs per hour, the running task's own status
    (in-process executor) and runs per worker: a bar on a terminal, whole lines every `every`
    seconds in a log.

    The interface of pyclog.results.run_campaign's progress: add(n, worker) as runs are committed,
    task_progress() for run_batch, enabled, close()."""

    def __init__(self, total: int, done: int, stream=None, mode: str = "auto", every: float = DEFAULT_EVERY_S,
                 estimate_s: float | None = None, clock=time.perf_counter, width: int | None = None):
        self.status = Progress(stream=stream, mode=mode, every=every, clock=clock, width=width)
        self.enabled = self.status.enabled
        self.work = CampaignWork(total, done, estimate_s)
        self.status.set_work("", self.work)
        self.clock, self.t0 = clock, clock()
        self.per_worker: dict[str, int] = {}
        self.task = ""

    def add(self, n: int, worker: str):
        self.work.add(n, self.clock() - self.t0)
        self.per_worker[worker] = self.per_worker.get(worker, 0) + n
        self.task = ""
        self.status.update(self.line(), force=True)

    def task_status(self, text: str):
        """The running task's status line (from run_batch): shown after the campaign's counts."""
        self.task = text
        self.status.update(self.line())

    def line(self) -> str:
        w = self.work
        elapsed = self.clock() - self.t0
        new = w.done - w.done0
        rate = new / elapsed * 3600 if elapsed > 0 and new else 0.0
        workers = ", ".join(f"{k}: {n}" for k, n in sorted(self.per_worker.items()))
        parts = [f"runs {w.done}/{w.total}", f"{rate:,.0f} runs/h" if rate else "",
                 f"task: {self.task.replace(' | ', ', ')}" if self.task else "", workers]
        return " | ".join(p for p in parts if p)

    def task_progress(self):
        """A progress object for run_batch that feeds task_status()."""
        return _TaskStatus(self)

    def close(self):
        self.status.close()


class _TaskStatus:
    enabled = True

    def __init__(self, campaign_progress: CampaignProgress):
        self.cp = campaign_progress

    def update(self, text: str, force=False):
        self.cp.task_status(text)

    def close(self):
        pass
