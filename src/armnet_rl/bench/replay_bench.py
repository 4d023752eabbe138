"""``python -m armnet_rl.bench replay``: the memory of a full replay buffer, and the cost of sampling it.

Fills the replay buffer of a fixed-mode run (5-frame stacks, the built-in far scene) with
``capacity`` transitions collected by uniform random actions (the network is not run: the
buffer is what is measured), then samples it. Reports:

  rss_before_mb         the process's resident memory once the run's parts are built, buffer empty
  rss_full_mb           the same once the buffer holds ``capacity`` transitions (issue #14's target
                        for 100k: under 1200)
  buffer_resident_mb    rss_full_mb - rss_before_mb
  bytes_per_transition  ``Agent.bytes_per_transition`` (allocated bytes per transition of capacity;
                        target: <= 10 kB in fixed mode), and what the collector's stacks would take
                        stored whole (``stacks_bytes_per_transition``)
  sample_ms             median time of one ``buffer.sample()`` of ``buffer.batch_size`` transitions,
                        the frame stacks rebuilt (armnet_rl.replay)
"""
from __future__ import annotations

import statistics
import tempfile
import time

import psutil
import torch
from omegaconf import OmegaConf
from torchrl.collectors import Collector

from ..config import Config
from ..training import build
from .options import Option, parse


def _rss_mb() -> float:
    return psutil.Process().memory_info().rss / 2**20


def bench(capacity: int, threads: int, samples: int) -> dict:
    torch.set_num_threads(threads)
    cfg = OmegaConf.structured(Config)
    cfg.model.kind, cfg.seq.mode = "ann", "fixed"
    cfg.buffer.capacity = cfg.train.frames = capacity
    with tempfile.TemporaryDirectory() as tmp:
        p = build(cfg, tmp)
        collector = Collector(p.env, None, frames_per_batch=cfg.collector.frames_per_batch, total_frames=-1)
        before = _rss_mb()
        t0, stacks, it = time.perf_counter(), 0, iter(collector)
        try:
            while len(p.agent.buffer) < capacity:
                data = next(it)
                stacks = sum(data[0, 0][k].numel() for k in ("observation", ("next", "observation")))
                p.agent.store(data)
        finally:
            collector.shutdown()
        fill_s = time.perf_counter() - t0
        full = _rss_mb()
        times = []
        for _ in range(samples):
            t1 = time.perf_counter()
            p.agent.buffer.sample()
            times.append(time.perf_counter() - t1)
        per = p.agent.bytes_per_transition()
        row = per - p.agent.frames.frame_bytes() / capacity
    return {"capacity": capacity, "rss_before_mb": round(before, 1), "rss_full_mb": round(full, 1),
            "buffer_resident_mb": round(full - before, 1), "bytes_per_transition": per,
            "stacks_bytes_per_transition": int(row + stacks), "frames_written": p.agent.frames.written,
            "frame_ring_capacity": p.agent.frames.capacity, "fill_s": round(fill_s, 1),
            "sample_ms": round(1e3 * statistics.median(times), 3), "batch_size": cfg.buffer.batch_size,
            "threads": threads}


OPTIONS = {
    "capacity": Option(100_000, "transitions the buffer holds", minimum=1),
    "threads": Option(1, "torch threads", minimum=1),
    "samples": Option(200, "buffer.sample() calls timed", minimum=1),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.bench replay", argv, OPTIONS)
    return bench(args.capacity, args.threads, args.samples)
