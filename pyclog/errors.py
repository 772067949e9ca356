"""Errors that name what went wrong and what to change."""


class PyclogError(Exception):
    """Base class of every error pyclog raises on purpose."""


class ParameterError(PyclogError, ValueError):
    """A scene or command-line value outside its allowed range.

    The message always names the field, the value given and the allowed range, so a user can fix the
    input without reading code. Raised before any work is done.
    """

    def __init__(self, field: str, value, allowed: str, hint: str | None = None):
        self.field, self.value, self.allowed = field, value, allowed
        shown = repr(value)
        if len(shown) > 80:  # a 400-digit integer, a pasted file: its start and its length
            shown = f"{shown[:40]}... ({len(shown)} characters)"
        message = f"{field} = {shown} is not allowed: {allowed}"
        if hint:
            message += f" ({hint})"
        super().__init__(message)


class InstabilityError(PyclogError):
    """A run left the range where its numbers mean anything (NaN, runaway overlap, energy blow-up)."""

    def __init__(self, reason: str, step: int, time_s: float, grains, advice: str):
        self.reason, self.step, self.time_s, self.grains = reason, step, time_s, list(grains)
        ids = ", ".join(str(g) for g in self.grains[:8])
        super().__init__(
            f"unstable run: {reason} at step {step} (t = {time_s:.6g} s), grain(s) {ids}. {advice}"
        )


class DeviceError(PyclogError):
    """No usable OpenCL device, or a device that lacks what the scene asks for."""


class PrecisionWarning(UserWarning):
    """The chosen floating-point precision cannot resolve part of the scene's physics (see pyclog.core.precision)."""


def in_range(kind: type, lo: float | None = None, hi: float | None = None, unit: str = ""):
    """An argparse `type=` that also checks the range [lo, hi] (None: unbounded on that side), so that a
    command-line number out of range is refused at parsing, before any work, with the option's name
    and the allowed range (argparse: "argument --steps: must be an integer in [1, 1e+09]")."""
    import argparse

    what = "an integer" if kind is int else "a number"
    def shown(v, none):
        return none if v is None else f"{int(v):,}" if kind is int else f"{v:g}"

    span = f"[{shown(lo, '-inf')}, {shown(hi, 'inf')}]" + (f" {unit}" if unit else "")

    def parse(text: str):
        try:
            value = kind(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}; must be {what} in {span}") from None
        if value != value or (lo is not None and value < lo) or (hi is not None and value > hi):  # NaN: never
            raise argparse.ArgumentTypeError(f"{text}: must be {what} in {span}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse
