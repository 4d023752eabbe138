"""Command-line error handling shared by ``train.py``, ``evaluate.py`` and the tools.

A user error (:class:`armnet_rl.errors.UserError`: a bad config value, a missing file, a
checkpoint that does not fit), or a config that Hydra refuses before the task starts, prints one
line on stderr and exits with code 2. Anything else is a bug and keeps its traceback, OmegaConf's
errors included: where a user's value reaches OmegaConf (an override of a saved run's config),
the caller turns its error into a :class:`~armnet_rl.errors.ConfigError` (``overrides.py``).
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
    (unknown group option, wrong type or choice, unknown key), which Hydra reports itself in
    several lines and ends with exit code 1, end with one line and code 2 as well; a bug inside
    the task keeps Hydra's traceback and code 1.
    With ``job_dir`` (a multirun job), the error is written to ``job_dir/FAILED`` and the job
    returns instead of exiting, so that the sweep goes on with the other jobs;
    :class:`FailedJobs` ends the sweep with exit code 2.
    """
    global _task_started
    held = None
    if hydra_errors:
        # A new Hydra call: no task of it has started (a process that ran an earlier one, as a
        # test session does, would otherwise take Hydra's refusal for a bug in that task).
        _task_started = False
        held = sys.stderr = _HeldStderr(sys.stderr)
    else:
        _task_started = True  # the inner guard, inside the task function
        if isinstance(sys.stderr, _HeldStderr):
            sys.stderr.release()
    try:
        yield
    except SystemExit as exc:
        if hydra_errors and exc.code == 1 and not _task_started and "Traceback" not in held.text:
            line, held.text = _hydra_line(held.text), ""
            print(f"error: {line}", file=held.stream)
            sys.exit(EXIT_USAGE)
        raise
    except UserError as exc:
        message = _one_line(exc)
        print(f"error: {message}", file=sys.stderr)
        if job_dir is not None:
            write_text(Path(job_dir) / "FAILED", message + "\n")
            return
        sys.exit(EXIT_USAGE)
    finally:
        if held is not None:
            held.release()
            sys.stderr = held.stream


class _HeldStderr:
    """stderr that holds what is written until the task starts: what Hydra writes about a config
    it cannot compose is then shown as one line (:func:`_hydra_line`), anything else as written."""

    def __init__(self, stream):
        self.stream, self.text, self.holding = stream, "", True

    def write(self, text: str) -> int:
        if self.holding:
            self.text += text
            return len(text)
        return self.stream.write(text)

    def release(self) -> None:
        """Pass everything through from now on (the task has started: nothing of it is held)."""
        if self.holding:
            self.holding = False
            self.stream.write(self.text)
            self.text = ""

    def flush(self) -> None:
        self.stream.flush()

    def __getattr__(self, name):
        return getattr(self.stream, name)


# Lines of OmegaConf's and Hydra's messages that repeat the key or only point elsewhere.
_NOISE = ("full_key:", "reference_type=", "object_type=", "Set the environment variable HYDRA_FULL_ERROR")


def _hydra_line(text: str) -> str:
    """Hydra's multi-line report of a config it could not compose, as one line: its sentences
    joined by ": ", a tab-indented list (the options of a group) by ", "; the search path dropped."""
    line, listing = "", False
    for raw in text.split("Config search path:")[0].splitlines():
        part = raw.strip().rstrip(".:")
        if not part or part.startswith(_NOISE):
            continue
        item = raw.startswith("\t")
        line += (", " if item and listing else ": " if line else "") + part
        listing = item
    return _shorten(line or "the config could not be composed")


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OmegaConfBaseException) and getattr(exc, "full_key", None) and getattr(exc, "msg", None):
        # OmegaConf puts the key on a line of its own below the message; name it first.
        return _shorten(f"{exc.full_key}: {' '.join(exc.msg.split())}")
    text = str(exc).strip() or type(exc).__name__
    return _shorten(" ".join(part.strip() for part in text.splitlines() if part.strip()))


def _shorten(line: str, limit: int = 400) -> str:
    return line if len(line) <= limit else line[: limit - 3] + "..."
