"""The engine's PrecisionWarnings about scenes a command chose itself (the float32 checks of
`pyclog validate`, the float32 rows of `pyclog bench`): expected there, so shown as one short note
instead of raw warning lines with the package's file paths. Every other warning passes as usual."""

from __future__ import annotations

import contextlib
import sys
import warnings

from pyclog.errors import PrecisionWarning


@contextlib.contextmanager
def noted_precision_warnings(what: str, stream=None):
    """Within the block, PrecisionWarnings are counted, not shown; at its end one line says how many
    and why they are expected (what: whose scenes, e.g. "the float32 benchmark beds")."""
    kept = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                yield
            finally:
                kept = list(caught)
    finally:  # outside the recording, even when the block failed: the other warnings shown as usual
        for w in kept:
            if not issubclass(w.category, PrecisionWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        mine = sum(issubclass(w.category, PrecisionWarning) for w in kept)
        if mine:
            print(f"note: {mine} float32 precision warning{'s' if mine > 1 else ''} about {what} "
                  "(expected: float32 resolves neither these resting overlaps nor the slowest motion; the "
                  "float64 results are the reference)", file=stream or sys.stderr)
