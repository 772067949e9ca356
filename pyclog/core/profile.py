"""Where a Simulation's time goes: device time per kernel and host time per task, split by phase.

Simulation(profile=True) runs its queue with OpenCL profiling events: every launch of the step loop
records its kernel's device time (event end - start), collected once per block of steps when the
host reads the flags anyway (so profiling adds no synchronisation inside a block). Host tasks that
stop the step loop (host-side neighbour-list builds, memory reorderings, work-list refreshes, the
flag reads) are timed on the host. Everything is filed under the current phase, `profile.phase`,
which the caller sets (bench/profile.py: "fill" until the last replica opens, then "discharge").

Idle launches count too: the two build kernels run every step and return at once unless the step's
drift asked for a build, so a build's own cost is estimated as the build kernels' time beyond what
their idle launches cost (the median launch, as most steps do not build).
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np

# kernels whose launches are idle unless the step builds the neighbour lists
BUILD_KERNELS = ("bin_grains", "build_neighbours", "link_pairs")


class StepProfile:
    """Device time per kernel and host time per task, per phase (see the module)."""

    def __init__(self):
        self.phase = "run"
        self._pending: list[tuple[str, object]] = []
        self.launches: dict = defaultdict(list)  # (phase, kernel) -> device seconds of each launch
        self.host_s: dict = defaultdict(float)  # (phase, task) -> host seconds
        self.steps: dict = defaultdict(int)  # phase -> steps
        self.rebuilds: dict = defaultdict(int)  # phase -> neighbour-list builds
        self.wall_s: dict = defaultdict(float)  # phase -> wall seconds inside Simulation.step

    def launched(self, name: str, event):
        self._pending.append((name, event))

    def collect(self):
        """File the finished launches' device times (call after a blocking read: all are complete)."""
        for name, ev in self._pending:
            self.launches[(self.phase, name)].append((ev.profile.end - ev.profile.start) * 1e-9)
        self._pending.clear()

    @contextmanager
    def host(self, task: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.host_s[(self.phase, task)] += time.perf_counter() - t0

    def counted(self, steps: int, rebuilds: int, wall_s: float):
        self.steps[self.phase] += steps
        self.rebuilds[self.phase] += rebuilds
        self.wall_s[self.phase] += wall_s

    def phases(self) -> list[str]:
        return list(dict.fromkeys([p for p, _ in self.launches] + list(self.steps)))

    def summary(self) -> dict:
        """{phase: {"steps", "rebuilds", "wall_s", "device_s", "kernels": {name: {launches, s, share,
        s_per_step}}, "host": {task: s}, "build_s_per_rebuild"}} and a "total" phase of all of them."""
        out = {}
        for phase in [*self.phases(), "total"]:
            pick = (lambda p: True) if phase == "total" else (lambda p, ph=phase: p == ph)
            kernels: dict = defaultdict(list)
            for (p, name), times in self.launches.items():
                if pick(p):
                    kernels[name].extend(times)
            device = sum(sum(t) for t in kernels.values())
            steps = sum(v for p, v in self.steps.items() if pick(p))
            rebuilds = sum(v for p, v in self.rebuilds.items() if pick(p))
            rows = {name: {"launches": len(t), "s": float(sum(t)), "share": float(sum(t) / device) if device else 0.0,
                           "s_per_step": float(sum(t) / steps) if steps else 0.0} for name, t in kernels.items()}
            build_extra = 0.0
            for name in BUILD_KERNELS:
                if name in kernels and kernels[name]:
                    t = np.asarray(kernels[name])
                    build_extra += float(t.sum() - np.median(t) * t.size)
            host = defaultdict(float)
            for (p, task), s in self.host_s.items():
                if pick(p):
                    host[task] += s
            out[phase] = {"steps": steps, "rebuilds": rebuilds,
                          "steps_per_rebuild": steps / rebuilds if rebuilds else None,
                          "wall_s": sum(v for p, v in self.wall_s.items() if pick(p)), "device_s": device,
                          "kernels": dict(sorted(rows.items(), key=lambda kv: -kv[1]["s"])), "host": dict(host),
                          "build_s_per_rebuild": build_extra / rebuilds if rebuilds else None}
        return out


def format_summary(summary: dict, title: str = "") -> str:
    """The summary as text: per phase, steps and builds, then each kernel's share of device time."""
    lines = [title] if title else []
    for phase, s in summary.items():
        spr = f", a build every {s['steps_per_rebuild']:.1f} steps" if s["steps_per_rebuild"] else ""
        per = s["build_s_per_rebuild"]
        lines.append(f"[{phase}] {s['steps']} steps, {s['rebuilds']} builds{spr}; wall {s['wall_s']:.3f} s in step(), "
                     f"device {s['device_s']:.3f} s"
                     + (f"; a build's own device time {per * 1e3:.3f} ms" if per is not None else ""))
        for name, k in s["kernels"].items():
            lines.append(f"    {name:<20} {100 * k['share']:6.1f} %  {k['s']:9.4f} s  {k['launches']:>8} launches  "
                         f"{k['s_per_step'] * 1e6:9.2f} us/step")
        for task, t in sorted(s["host"].items(), key=lambda kv: -kv[1]):
            lines.append(f"    host: {task:<14} {t:9.4f} s")
    return "\n".join(lines)
