"""Errors a user can act on.

Every error the command line reports is a :class:`StafError`; its message is
one line naming the file, pixel or frame at fault.
"""


class StafError(Exception):
    """Base class of errors reported to the user as a one-line reason."""


class InputError(StafError):
    """Input data or files are missing, malformed or inconsistent."""


class FitError(StafError):
    """A model cannot be fitted to otherwise well-formed data."""


class DeviceError(StafError):
    """Capture hardware (or its simulator) failed or stopped answering."""


class ValidationError(StafError):
    """What a step wrote fails validation (a publish's version): nothing was integrated."""
