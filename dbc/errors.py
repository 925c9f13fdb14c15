"""Errors a user can cause. The CLI prints them as one line and exits with status 2."""


class EhpvError(Exception):
    """Base of every error that names a bad input and what was expected."""


class ConfigError(EhpvError):
    """A parameter, scenario or firmware configuration is missing, unknown or out of range."""


class DataError(EhpvError):
    """A data file (CSV, MDF4, CAN log) is broken, truncated or has the wrong channels/units."""


class SignalError(EhpvError):
    """A run was stopped by a signal (SIGINT, SIGTERM); the CLI exits with 128 + its number."""

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.signum = signum


class DivergenceError(EhpvError):
    """A simulation produced a non-finite state; carries the time and the state."""
