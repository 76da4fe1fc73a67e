"""Errors that the CLI reports as one line with exit status 2 (bad input, never a traceback)."""


class ExoctrlError(Exception):
    """Base of every error exoctrl raises on purpose."""


class InputError(ExoctrlError, ValueError):
    """Bad input: a file, key, column or value that cannot be used. The message names it."""


class NotFittedError(InputError, AttributeError):
    """An estimator used before ``fit`` (as scikit-learn's: both a ValueError and an AttributeError)."""


class FaultError(ExoctrlError, RuntimeError):
    """A run stopped on a fault (unstable simulation, bus-off, ...); the message says when and why."""
