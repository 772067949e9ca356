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
