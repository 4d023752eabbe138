"""The machine a benchmark or a results table ran on: its CPU in words, and one measured number.

Under KVM every generation of AMD EPYC reports the model name "AMD EPYC", and a first-generation
core (Zen, two 128-bit FMA units) does half the float work per cycle of a later one: the same code
ran the training loop 2.5-3.2x slower on one than on the other (results/timings.md, 2026-12-23).
The family and model numbers tell them apart, and a one-thread matrix product says how fast a core
does the network's kind of work now, under whatever load the machine has.
"""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import torch


def cpu_name(cpuinfo: str | os.PathLike = "/proc/cpuinfo") -> str:
    """The CPU's model name with its family and model numbers, e.g. ``AMD EPYC (family 23, model 1)``,
    from the first processor's block of ``cpuinfo``; where that file is missing, ``platform``'s name."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        text = ""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            if fields:  # the first processor's block ends at its blank line
                break
            continue
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or platform.processor() or platform.machine() or "unknown CPU"
    if "cpu family" in fields and "model" in fields:
        name += f" (family {fields['cpu family']}, model {fields['model']})"
    return name


def cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def matmul_gflops(size: int = 1024, repeats: int = 20) -> float:
    """fp32 GFLOP/s of a ``size`` x ``size`` matrix product on one torch thread, the best of
    ``repeats`` (about 1.5 s on a 2 GHz first-generation EPYC core, whose peak is 32 GFLOP/s)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a = torch.randn(size, size, generator=torch.Generator().manual_seed(0))
        a @ a  # the first call allocates
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            a @ a
            best = min(best, time.perf_counter() - t0)
    finally:
        torch.set_num_threads(threads)
    return round(2 * size**3 / best / 1e9, 1)


def describe() -> dict:
    """What a benchmark's JSON says of its machine: CPU, cores and the one-thread matmul rate now."""
    return {"cpu": cpu_name(), "cores": cores(), "matmul_gflops_1thread": matmul_gflops()}
