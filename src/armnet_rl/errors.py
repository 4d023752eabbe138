"""The errors a user can cause; every other exception is a bug and keeps its traceback.

The command lines (``train.py``, ``evaluate.py``, ``python -m armnet_rl.<tool>``) turn a
:class:`UserError` into one line on stderr and exit code 2 (:func:`armnet_rl.cli.exit_on_user_error`).
Each type also derives from the builtin a Python caller expects (``ValueError`` for a bad value,
``FileNotFoundError`` for a missing file), so library code that catches those keeps working.
This module imports nothing of the project: any module may raise these.
"""
from __future__ import annotations

__all__ = ["UserError", "ConfigError", "MissingFileError", "RunError", "DivergedError"]


class UserError(Exception):
    """Something the user asked for that cannot be done; the message names the value and what was expected."""


class ConfigError(UserError, ValueError):
    """A value given by the user (a config key, an argument, a file's contents) is not valid."""


class MissingFileError(UserError, FileNotFoundError):
    """A file the user named does not exist."""


class RunError(UserError, RuntimeError):
    """A run that cannot go on as asked (a resume without a checkpoint, weights that do not fit the model)."""


class DivergedError(RunError, FloatingPointError):
    """Training produced non-finite values (usually a learning rate too high for the reward scale)."""
