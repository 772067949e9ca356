"""What a run records of the code and the device that computed it, from a clone and from a wheel."""

from __future__ import annotations

import re
import subprocess

from tiny_hopper import tiny

from pyclog.hopper import protocol
from pyclog.hopper.protocol import run_batch


def test_outside_a_repository_the_commit_is_a_digest_of_the_installed_code(monkeypatch):
    """A wheel has no git: the run records source-<digest>, the same for the same code, another for other code."""
    def no_git(*args, **kwargs):
        raise OSError("git: not found")

    protocol.git_commit.cache_clear()  # read once per process: read again here
    try:
        monkeypatch.setattr(protocol.subprocess, "run", no_git)
        first = protocol.git_commit()
        assert re.fullmatch(r"source-[0-9a-f]{16}", first) and first == f"source-{protocol.source_digest()}"
        protocol.git_commit.cache_clear()
        monkeypatch.setattr(protocol, "source_digest", lambda: "0123456789abcdef")
        assert protocol.git_commit() == "source-0123456789abcdef"
    finally:
        protocol.git_commit.cache_clear()


def test_a_run_records_its_device_with_the_driver_version(device):
    result = run_batch(tiny(discharge=0.05, open_plate="false"), [1], device=device)[0]
    assert result.device.endswith(f", driver {device.driver_version.strip()}")
    assert result.git_commit and result.git_commit != "unknown"
    assert subprocess.run(["true"]).returncode == 0  # the patch above did not leak
