"""Where pyclog's files are: the OpenCL kernels and the data (scenes, campaigns, YADE references, stores).

An installed wheel holds them in the package, as ``pyclog/clkernels/`` and ``pyclog/data/`` (folders
without ``__init__.py``, so namespace packages: ``importlib.resources.files()`` gives a MultiplexedPath
for them, whose str() is not a path). A clone holds them beside the package, as ``clkernels/`` and
``data/``. find() looks in the installed package first, then in the clone.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

CLONE = Path(__file__).resolve().parent.parent


def _candidates(top: str) -> list[Path]:
    try:
        spec = importlib.util.find_spec(f"pyclog.{top}")
    except (ModuleNotFoundError, ValueError):
        spec = None
    found = [Path(p) for p in (spec.submodule_search_locations or [])] if spec else []
    return [*found, CLONE / top]


def find(top: str, *parts: str) -> Path:
    """The path of top/parts (top: "clkernels" or "data"), e.g. find("data", "yade", "restitution.json").

    The first candidate where it exists; if none has it, the installed one (or the clone's), so that
    the error which follows names a real place."""
    rel = Path(*parts)
    places = _candidates(top)
    for d in places:
        if (d / rel).exists():
            return d / rel
    return places[0] / rel


def shown(path: str | Path) -> str:
    """A path as reports record it: relative to the clone or to the installed package when it lies in
    one (data/campaigns/results/small-fig5.h5), so that a report names no machine's folders."""
    p = Path(path).resolve()
    for root in (CLONE, Path(__file__).resolve().parent):
        try:
            return str(p.relative_to(root))
        except ValueError:
            continue
    return str(path)


def is_packaged(path: Path) -> bool:
    """Whether path lies inside the installed package (site-packages: not a place to write into)."""
    try:
        Path(path).resolve().relative_to(Path(__file__).resolve().parent)
        return True
    except ValueError:
        return False


def stored_campaigns() -> dict[str, Path]:
    """name -> path of the campaign stores shipped with pyclog (data/campaigns/results/NAME.h5)."""
    d = find("data", "campaigns", "results")
    return {p.stem: p for p in sorted(d.glob("*.h5"))}
