"""User-facing errors.

Every error a user can cause (bad config, missing artifact, impossible request,
diverging simulation, infeasible QP) is an :class:`EelromError`; the CLI prints
its message as one line and exits with :attr:`EelromError.exit_code`. Anything
else is a bug and keeps its traceback.
"""


class EelromError(Exception):
    """An error caused by the user's input; its message is one sentence."""

    exit_code = 1


class ConfigError(EelromError):
    """A config key, type or value is not allowed."""

    exit_code = 2


class RobotFileError(ConfigError):
    """A robot file, or a file it names, describes a robot eelrom cannot build (open surface,
    chamber outside the body, parts that overlap, a fixed set that selects nothing, ...)."""


class MissingArtifactError(EelromError):
    """An upstream artifact does not exist or is incomplete."""


class DamagedArtifactError(EelromError):
    """A complete artifact's files no longer match its manifest (removed, truncated or altered)."""


class SimulationDiverged(EelromError):
    """The full-order simulation produced NaN/inf or inverted an element."""


class StoreIOError(EelromError):
    """The operating system refused a read or write of the store (disk full, permissions, ...)."""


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
