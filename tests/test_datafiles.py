"""Finding the kernels and data as installed from a wheel (namespace folders inside the package) and
in a clone (folders beside it)."""

from __future__ import annotations

import sys
from importlib import resources

import pytest

import pyclog
from pyclog import datafiles


@pytest.fixture
def installed_layout(tmp_path, monkeypatch):
    """A second portion of the pyclog package holding clkernels/ and data/ as a wheel lays them out."""
    root = tmp_path / "site-packages" / "pyclog"
    (root / "clkernels").mkdir(parents=True)
    (root / "clkernels" / "common.h").write_text("/* installed */\n")
    (root / "data" / "yade").mkdir(parents=True)
    (root / "data" / "yade" / "normal_force.json").write_text("{}")
    monkeypatch.setattr(pyclog, "__path__", [*pyclog.__path__, str(root)])
    for name in ("pyclog.clkernels", "pyclog.data"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    yield root
    for name in ("pyclog.clkernels", "pyclog.data"):
        sys.modules.pop(name, None)


def test_installed_files_are_found_although_resources_gives_a_multiplexed_path(installed_layout):
    # what broke the wheel: str() of a namespace package's files() is not a path on Python 3.11
    text = str(resources.files("pyclog.clkernels"))
    assert "MultiplexedPath" in text  # not a path: Path(text) / "common.h" does not exist
    assert datafiles.find("clkernels", "common.h") == installed_layout / "clkernels" / "common.h"
    assert datafiles.find("data", "yade", "normal_force.json") == installed_layout / "data" / "yade" / "normal_force.json"
    from pyclog.core.device import kernel_dir

    assert kernel_dir() == installed_layout / "clkernels"


def test_the_clone_is_the_fallback_and_packaged_paths_are_recognised(installed_layout):
    # not in the installed portion: the clone's copy
    assert datafiles.find("data", "presets", "small.toml") == datafiles.CLONE / "data" / "presets" / "small.toml"
    assert datafiles.is_packaged(pyclog.__path__[0] + "/data/x.h5")
    assert not datafiles.is_packaged(datafiles.CLONE / "data" / "campaigns")
    assert set(datafiles.stored_campaigns()) >= {"small-fig5", "small-fig6"}


def test_reports_record_shipped_files_relative_to_the_clone_or_package(tmp_path):
    """A report (the tradeoff's reference store, ...) names no machine's folders: a shipped file is
    shown relative to where pyclog lies; a file elsewhere keeps the path it was given."""
    store = datafiles.find("data", "campaigns", "results", "small-fig5.h5")
    assert datafiles.shown(store) == "data/campaigns/results/small-fig5.h5"
    assert datafiles.shown(datafiles.find("clkernels", "common.h")) == "clkernels/common.h"
    elsewhere = tmp_path / "mine.h5"
    assert datafiles.shown(elsewhere) == str(elsewhere)


def test_the_tradeoff_reference_names_its_store_relative(tmp_path):
    from pyclog.hopper import presets
    from pyclog.tradeoff.sweep import REFERENCE_STORE, reference_sizes

    ref = reference_sizes(str(REFERENCE_STORE), presets.get("small"))
    assert ref["source"] == "data/campaigns/results/small-fig5.h5"
    assert reference_sizes(str(tmp_path / "gone.h5"), presets.get("small"))["source"] == f"{tmp_path / 'gone.h5'} (missing)"
