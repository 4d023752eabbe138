"""Command-line error handling shared by ``train.py``, ``evaluate.py`` and the tools.

A user error (:class:`armnet_rl.errors.UserError`: a bad config value, a missing file, a
checkpoint that does not fit) or a config that OmegaConf/Hydra refuses prints one line on
stderr and exits with code 2. Anything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf.errors import OmegaConfBaseException

from .errors import UserError
from .files import write_text

EXIT_USAGE = 2
# Set once a Hydra task function has started: Hydra ends with exit code 1 both for a config it
# cannot compose (a user error) and for an exception in the task (a bug); only the first is 2.
_task_started = False


class FailedJobs(Callback):
    """Ends a multirun with exit code 2 and one line when some of its jobs wrote ``FAILED``.

    A failed job returns normally (see :func:`exit_on_user_error`), so Hydra runs the others;
    this callback runs in the launching process after the sweep, whatever the launcher, and
    reads the ``FAILED`` files the jobs left in their directories.
    """

    def on_multirun_end(self, config, **kwargs) -> None:
        failed = sorted(Path(config.hydra.sweep.dir).glob("*/FAILED"))
        if failed:
            first = failed[0].read_text().strip()
            print(f"error: {len(failed)} job(s) of the sweep failed, the first in {failed[0].parent.name}: {first}",
                  file=sys.stderr)
            sys.exit(EXIT_USAGE)


@contextlib.contextmanager
def exit_on_user_error(hydra_errors: bool = False, job_dir=None):
    """Turn user errors into ``error: <message>`` and exit code 2.

    With ``hydra_errors`` (around ``@hydra.main``), Hydra's own failures before the task starts
    (unknown group option, wrong type, unknown key), which Hydra reports itself and ends with exit
    code 1, end with code 2 as well; a bug inside the task keeps Hydra's traceback and code 1.
    With ``job_dir`` (a multirun job), the error is written to ``job_dir/FAILED`` and the job
    returns instead of exiting, so that the sweep goes on with the other jobs;
    :class:`FailedJobs` ends the sweep with exit code 2.
    """
    global _task_started
    if not hydra_errors:
        _task_started = True  # the inner guard, inside the task function
    try:
        yield
    except SystemExit as exc:
        if hydra_errors and exc.code == 1 and not _task_started:
            sys.exit(EXIT_USAGE)
        raise
    except (UserError, OmegaConfBaseException) as exc:
        message = _one_line(exc)
        print(f"error: {message}", file=sys.stderr)
        if job_dir is not None:
            write_text(Path(job_dir) / "FAILED", message + "\n")
            return
        sys.exit(EXIT_USAGE)


def _one_line(exc: BaseException, limit: int = 400) -> str:
    text = str(exc).strip() or type(exc).__name__
    line = " ".join(part.strip() for part in text.splitlines() if part.strip())
    return line if len(line) <= limit else line[: limit - 3] + "..."
