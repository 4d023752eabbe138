"""glibc's malloc set for large, short-lived tensors: freed memory is kept and reused.

A sigma-delta pass over a batch allocates tensors of tens to hundreds of MB (a fixed-mode
evaluation's conv1 output ``[1024, 5, 24, 18, 18]`` float32 is 159 MB) and frees them a few
milliseconds later. glibc serves every block above its mmap threshold (32 MB at most on 64-bit
Linux) with a fresh ``mmap`` and unmaps it on ``free``, so the kernel zero-fills each of its
pages again on first touch: ``make train`` took 19.8 million page faults and 76 s of system
time, and a grid evaluation spent 70 of its 100 s in the kernel. With ``M_MMAP_MAX = 0`` every
block comes from the heap, and with ``M_TOP_PAD`` = 512 MB the heap grows and shrinks in large
steps, so freed blocks are reused instead of returned and faulted in again (README, Benchmarks).
The price is memory that a process keeps after it freed it: up to a fifth more peak resident
memory (``make train``: 5.1-5.6 GB against 4.6), 1% where the replay buffer dominates.

Two things let an evaluation's memory pile up, chunk after chunk of starts (the robot mode, 1024
starts stepped together, 12 GB resident over the seven grids of a run's final evaluation):
a chunk's env and its tensors sit in reference cycles that only Python's cycle collector frees,
on its own schedule (in use after two chunks: 0.18 -> 0.90 -> 1.50 GB); and the heap keeps what
is freed (free after six chunks: 3.1 GB). The evaluation collects after each chunk and then calls
:func:`release_free_memory` (``malloc_trim``), which hands the heap's free pages back to the
system, so that each chunk starts again from the live memory (README, Memory).

``ARMNET_RL_MALLOC=system`` keeps glibc's defaults; so does any ``MALLOC_*`` variable
(``MALLOC_ARENA_MAX``, ``MALLOC_TOP_PAD_``, ...) or ``GLIBC_TUNABLES`` that the user set (their
setting wins). Elsewhere than glibc (macOS, musl) nothing changes.
"""
from __future__ import annotations

import ctypes
import os
import platform

from .errors import ConfigError

__all__ = ["release_free_memory", "tune_malloc", "TOP_PAD_BYTES"]

ENV = "ARMNET_RL_MALLOC"
CHOICES = ("tuned", "system")
TOP_PAD_BYTES = 512 << 20
# mallopt's parameters (glibc's malloc.h)
_M_TOP_PAD = -2
_M_MMAP_MAX = -4
_tuned = False  # whether tune_malloc() set this process's malloc


def _user_set_malloc() -> bool:
    return "GLIBC_TUNABLES" in os.environ or any(k.startswith("MALLOC_") for k in os.environ)


def tune_malloc() -> bool:
    """Set glibc's malloc as the module doc says, for this process; True if it was set.

    Call it once at the start of a command (later calls change nothing). It affects the blocks
    allocated after it, never the arithmetic: a run's numbers are the same either way.
    """
    choice = os.environ.get(ENV, "tuned")
    if choice not in CHOICES:
        raise ConfigError(f"{ENV}={choice!r} is not valid: expected one of {', '.join(CHOICES)}")
    if choice == "system" or _user_set_malloc() or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL("libc.so.6")
    # mallopt returns 1 on success; glibc checks both values, so a refusal is a bug here.
    if libc.mallopt(_M_MMAP_MAX, 0) != 1 or libc.mallopt(_M_TOP_PAD, TOP_PAD_BYTES) != 1:
        raise RuntimeError("glibc's mallopt refused M_MMAP_MAX=0 or M_TOP_PAD")
    global _tuned
    _tuned = True
    return True


def release_free_memory() -> bool:
    """Give the free pages of the heap back to the system (glibc's ``malloc_trim(0)``), where
    :func:`tune_malloc` set this process's malloc; True if it did.

    Call it where no large tensor is alive (between chunks of an evaluation): it costs a few
    milliseconds, and the pages the next chunk touches are faulted in once more.
    """
    if not _tuned:
        return False
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    return True
