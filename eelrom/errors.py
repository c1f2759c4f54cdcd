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


class MissingArtifactError(EelromError):
    """An upstream artifact does not exist or is incomplete."""


class SimulationDiverged(EelromError):
    """The full-order simulation produced NaN/inf or inverted an element."""
