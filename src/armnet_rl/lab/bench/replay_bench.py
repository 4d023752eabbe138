"""``python -m armnet_rl.lab.bench replay``: the memory of a full replay buffer, and the cost of sampling it.

Fills the replay buffer of a run on the built-in far scene with ``capacity`` transitions
collected by uniform random actions, then samples it. ``learner=fixed`` (the default): a
fixed-mode run's 5-frame stacks, the network not run (the buffer is what is measured).
``learner=stored``: the robot mode's stored-state learner (``+experiment=robot_far
model.motion_compensation=true``), whose policy runs to give each transition its state. Reports:

  rss_before_mb         the process's resident memory once the run's parts are built, buffer empty
  rss_full_mb           the same once the buffer holds ``capacity`` transitions (issue #14's target
                        for 100k: under 1200)
  buffer_resident_mb    rss_full_mb - rss_before_mb
  bytes_per_transition  ``Agent.bytes_per_transition`` (allocated bytes per transition of capacity;
                        target: <= 10 kB in fixed mode), and what the collector's stacks (and
                        states) would take stored whole (``stacks_bytes_per_transition``)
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
from tensordict import TensorDictBase
from torchrl.collectors import Collector

from ...config import Config
from ...training import build, collect
from ..options import Option, parse


def _rss_mb() -> float:
    return psutil.Process().memory_info().rss / 2**20


def _config(learner: str, capacity: int):
    cfg = OmegaConf.structured(Config)
    if learner == "stored":  # +experiment=robot_far model.motion_compensation=true
        cfg.model.kind, cfg.model.motion_compensation = "sigma_delta", True
        cfg.seq.mode, cfg.seq.max_len, cfg.seq.learner, cfg.seq.window = "variable", None, "stored", 8
    else:
        cfg.model.kind, cfg.seq.mode = "ann", "fixed"
    # Every frame collected at random (eps = 1: the stored-state policy acts, with random actions).
    cfg.buffer.capacity = cfg.train.frames = cfg.collector.init_random_frames = capacity
    return cfg


def _whole_bytes(td) -> int:
    """Bytes of one transition's frame stacks (and states), as the collector gives them."""
    total = 0
    for key in ("observation", "sd_state"):
        for value in (td.get(key, None), td.get(("next", key), None)):
            leaves = value.values(True, True) if isinstance(value, TensorDictBase) else [value]
            total += sum(x.numel() * x.element_size() for x in leaves if x is not None)
    return total


def bench(capacity: int, threads: int, samples: int, learner: str = "fixed") -> dict:
    torch.set_num_threads(threads)
    cfg = _config(learner, capacity)
    with tempfile.TemporaryDirectory() as tmp:
        p = build(cfg, tmp)
        collector = p.collector if learner == "stored" else \
            Collector(p.env, None, frames_per_batch=cfg.collector.frames_per_batch, total_frames=-1)
        before = _rss_mb()
        t0, stacks, it, frames = time.perf_counter(), 0, iter(collector), 0
        try:
            while len(p.agent.buffer) < capacity:
                data = collect(p, it, frames) if learner == "stored" else next(it)
                frames += data.numel()
                stacks = _whole_bytes(data[0, 0])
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
        row = per - sum(ring.frame_bytes() for ring in p.agent.rings()) / capacity
    return {"learner": learner, "capacity": capacity, "rss_before_mb": round(before, 1), "rss_full_mb": round(full, 1),
            "buffer_resident_mb": round(full - before, 1), "bytes_per_transition": per,
            "stacks_bytes_per_transition": int(row + stacks), "frames_written": p.agent.frames.written,
            "frame_ring_capacity": p.agent.frames.capacity, "fill_s": round(fill_s, 1),
            "sample_ms": round(1e3 * statistics.median(times), 3), "batch_size": cfg.buffer.batch_size,
            "threads": threads}


OPTIONS = {
    "capacity": Option(100_000, "transitions the buffer holds", minimum=1),
    "threads": Option(1, "torch threads", minimum=1),
    "samples": Option(200, "buffer.sample() calls timed", minimum=1),
    "learner": Option("fixed", "fixed: 5-frame stacks; stored: the robot mode's stored states", choices=("fixed", "stored")),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.lab.bench replay", argv, OPTIONS)
    return bench(args.capacity, args.threads, args.samples, args.learner)
