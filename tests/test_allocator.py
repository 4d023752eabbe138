"""glibc's malloc as armnet_rl.allocator sets it: large blocks from the heap, kept for reuse."""
from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from armnet_rl.allocator import tune_malloc
from armnet_rl.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
glibc = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt and mallinfo2 are glibc's")

# In a fresh process: how many bytes glibc holds in mmapped blocks before and while a 64 MB
# block is allocated (mallinfo2's hblkhd), after tune_malloc() or not.
PROBE = """
import ctypes
from armnet_rl.allocator import tune_malloc
class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Info
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
tuned = tune_malloc()
before = libc.mallinfo2().hblkhd
block = libc.malloc(64 << 20)
during = libc.mallinfo2().hblkhd
libc.free(block)
print(tuned, during - before)
"""


def _probe(**env) -> tuple[bool, int]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    r = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env={**clean, **env}, check=True)
    tuned, mmapped = r.stdout.split()
    return tuned == "True", int(mmapped)


@glibc
def test_tuned_malloc_serves_large_blocks_from_the_heap():
    assert _probe(ARMNET_RL_MALLOC="tuned") == (True, 0)
    # glibc's defaults map such a block on its own: what the tuning avoids.
    tuned, mmapped = _probe(ARMNET_RL_MALLOC="system")
    assert not tuned and mmapped >= 64 << 20


@glibc
def test_a_malloc_variable_the_user_set_wins():
    tuned, mmapped = _probe(MALLOC_ARENA_MAX="2")
    assert not tuned and mmapped >= 64 << 20


# In a fresh process: resident memory (MB) after a 256 MB block, touched and freed with a small
# block still alive above it (a fragment, as an evaluation chunk leaves), and after
# release_free_memory().
TRIM_PROBE = """
import ctypes
from armnet_rl.allocator import release_free_memory, tune_malloc
libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
def rss_mb():
    return int(open("/proc/self/statm").read().split()[1]) * 4096 >> 20
tuned = tune_malloc()
block = libc.malloc(256 << 20)
ctypes.memset(block, 1, 256 << 20)
fragment = libc.malloc(4096)
libc.free(block)
kept = rss_mb()
released = release_free_memory()
print(tuned, released, kept, rss_mb())
"""


@glibc
@pytest.mark.parametrize("choice", ["tuned", "system"])
def test_release_free_memory_gives_the_kept_heap_back(choice):
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    r = subprocess.run([sys.executable, "-c", TRIM_PROBE], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env={**clean, "ARMNET_RL_MALLOC": choice}, check=True)
    tuned, released, kept, after = r.stdout.split()
    assert tuned == released == str(choice == "tuned")
    if choice == "tuned":
        assert int(kept) - int(after) >= 200, r.stdout  # the freed block's pages went back
    else:
        assert int(kept) - int(after) < 50, r.stdout  # glibc had unmapped it already: nothing to give


def test_a_bad_choice_is_a_one_line_error(monkeypatch):
    monkeypatch.setenv("ARMNET_RL_MALLOC", "fast")
    with pytest.raises(ConfigError, match=r"ARMNET_RL_MALLOC='fast' is not valid: expected one of tuned, system"):
        tune_malloc()


def test_train_py_rejects_a_bad_choice_with_exit_code_2(tmp_path):
    r = subprocess.run([sys.executable, "train.py", f"hydra.run.dir={tmp_path}"], cwd=ROOT, capture_output=True,
                       text=True, timeout=120, env=dict(os.environ, ARMNET_RL_MALLOC="fast"))
    assert r.returncode == 2, r.stderr[-1500:]
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert "ARMNET_RL_MALLOC='fast' is not valid" in lines[-1] and "Traceback" not in r.stderr
