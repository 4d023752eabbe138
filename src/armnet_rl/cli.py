"""Command-line error handling shared by ``train.py``, ``evaluate.py`` and the tools.

A user error (a bad config value, a missing file, a checkpoint that does not fit) prints one
line on stderr and exits with code 2; bugs keep their traceback.
"""
from __future__ import annotations

import contextlib
import sys

USER_ERRORS = (ValueError, FileNotFoundError, RuntimeError)
EXIT_USAGE = 2


@contextlib.contextmanager
def exit_on_user_error(hydra_errors: bool = False):
    """Turn user errors into ``error: <message>`` and exit code 2.

    With ``hydra_errors``, Hydra's own failures (unknown group option, wrong type, unknown
    key), which Hydra reports itself and ends with exit code 1, end with code 2 as well.
    """
    from omegaconf.errors import OmegaConfBaseException

    from .config import ConfigError
    from .training import RunError

    try:
        yield
    except SystemExit as exc:
        if hydra_errors and exc.code == 1:
            sys.exit(EXIT_USAGE)
        raise
    except (ConfigError, RunError, FileNotFoundError, OmegaConfBaseException) as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        sys.exit(EXIT_USAGE)
    except ValueError as exc:
        # Scene, camera and env checks raise ValueError with a one-line message.
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        sys.exit(EXIT_USAGE)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return " ".join(line.strip() for line in text.splitlines() if line.strip())
