"""Errors that the CLI reports as one line with exit status 2 (bad input, never a traceback)."""


class ExoctrlError(Exception):
    """Base of every error exoctrl raises on purpose.

    The command line prints such an error as one line and exits with status 2.
    """


class InputError(ExoctrlError, ValueError):
    """Bad input: a file, key, column or value that cannot be used.

    The message names it (file, row, column, subject, phase or parameter). Also a ``ValueError``, so callers
    that catch ``ValueError`` keep working.
    """


class NotFittedError(InputError, AttributeError):
    """An estimator used before ``fit``.

    Raised by ``predict``, ``transform`` and the like of an unfitted estimator, naming it. As scikit-learn's
    ``NotFittedError``: both an ``InputError`` (hence a ``ValueError``) and an ``AttributeError``, so code that
    catches either keeps working.
    """


class FaultError(ExoctrlError, RuntimeError):
    """A run stopped on a fault (unstable simulation, bus-off, ...).

    The message says when and why. Also a ``RuntimeError``.
    """
