"""The errors eelrom raises, in one hierarchy.

Every error the CLI reports as one sentence is an :class:`EelromError`; it prints the
message and exits with :attr:`EelromError.exit_code`. Anything else is a bug and keeps its
traceback. Below the root the errors say whose they are:

* what the user gave: :class:`ConfigError` (exit code 2) and :class:`RobotFileError`;
* the store: :class:`MissingArtifactError`, :class:`DamagedArtifactError`, :class:`StoreIOError`;
* the numerical packages (``fem``, ``rom``, ``estimation``, ``control``), for library users
  also the built-in kinds: :class:`InvalidArgument` (a ``ValueError``: shapes, bounds or counts
  a routine cannot use) and :class:`NumericalFailure` (a ``RuntimeError``: valid arguments, but
  the computation failed), with :class:`SimulationDiverged` and :class:`QPFailed` under it.
"""


class EelromError(Exception):
    """An error reported as one sentence; its message says what to change."""

    exit_code = 1


class ConfigError(EelromError):
    """A config key, type or value is not allowed."""

    exit_code = 2


class RobotFileError(ConfigError):
    """A robot file, or a file it names, describes a robot eelrom cannot build (open surface,
    chamber outside the body, parts that overlap, a fixed set that selects nothing, ...)."""


class RecordingError(ConfigError):
    """A recorded trial eelrom cannot import (missing arrays, wrong shapes, NaN, time that does
    not increase, a step that differs from the plan's dt)."""


class MissingArtifactError(EelromError):
    """An upstream artifact does not exist or is incomplete."""


class DamagedArtifactError(EelromError):
    """A complete artifact's files no longer match its manifest (removed, truncated or altered)."""


class StoreIOError(EelromError):
    """The operating system refused a read or write of the store (disk full, permissions, ...)."""


class InvalidArgument(EelromError, ValueError):
    """A numerical routine was given arguments it cannot use (a shape, bound or count)."""


class NumericalFailure(EelromError, RuntimeError):
    """A computation failed on valid arguments (no positive definite Hessian, poles that
    cannot be placed, a solve that does not converge)."""


class SimulationDiverged(NumericalFailure):
    """The full-order simulation produced NaN/inf or inverted an element."""


class QPFailed(NumericalFailure):
    """Neither the active-set method nor DAQP solved a step's QP."""


_OS_REASONS = {28: "no space is left on the device", 13: "permission is denied", 1: "the operation is not permitted",
               30: "the file system is read-only", 20: "a part of the path is a file, not a directory",
               21: "the path is a directory, not a file", 18: "the store cannot rename across file systems",
               122: "the disk quota is exceeded", 5: "an input/output error occurred", 2: "a file does not exist",
               36: "a file name is too long", 24: "too many files are open"}


def describe_os_error(exc: OSError) -> str:
    """One phrase for an operating-system error: what went wrong and where."""
    reason = _OS_REASONS.get(exc.errno or -1, (exc.strerror or str(exc)).lower())
    where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
    return f"{reason}{where}"
