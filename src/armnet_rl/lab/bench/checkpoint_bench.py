"""``python -m armnet_rl.lab.bench checkpoint``: what a run's checkpoints write to the disk.

Trains one run (``training.run``, the built-in far scene, no periodic evaluation) for ``--frames``
frames with a checkpoint every ``every`` frames, and reports:

  written_bytes        bytes the process wrote to the disk during the run (Linux ``/proc/self/io``
                       ``write_bytes``: checkpoints, the replay rows, metrics.csv, eval.json, ...)
  checkpoint_bytes     what ``checkpoints/`` holds at the end (last.pt, the buffer dump, its rows)
  final_buffer_bytes   the final replay buffer: stored transitions x bytes per transition
  written_over_buffer  written_bytes / final_buffer_bytes (issue #14's target: <= 1.5)
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from ...config import register
from ...errors import ConfigError
from ...models import KINDS
from ...task import SEQS
from ...overrides import CONF_DIR
from ...training import run
from ..options import Option, parse


def _written() -> int:
    try:
        with open("/proc/self/io") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("write_bytes"))
    except (OSError, StopIteration):
        raise ConfigError("bench checkpoint needs Linux's /proc/self/io (write_bytes) to count the bytes written") from None


def bench(model: str, seq: str, frames: int, every: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    register()
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"model={model}", f"seq={seq}", f"train.frames={frames}",
                                           f"train.checkpoint_every_frames={every}", "eval.every_frames=0",
                                           "eval.starts=16", "progress=false"])
    with tempfile.TemporaryDirectory(dir=os.environ.get("ARMNET_RL_BENCH_DIR")) as d:
        os.sync()  # what other processes left in the page cache is not ours to count
        before, t0 = _written(), time.perf_counter()
        result = run(cfg, d)
        os.sync()  # flush what the run wrote, so write_bytes counts it
        written, wall = _written() - before, time.perf_counter() - t0
        ckdir = Path(d) / "checkpoints"
        on_disk = sum(f.stat().st_size for f in ckdir.rglob("*") if f.is_file())
    # Every collected frame is a stored transition (the buffer holds them all below its capacity).
    final = min(frames, cfg.buffer.capacity) * result["buffer_bytes_per_transition"]
    return {"model": model, "seq": seq, "frames": frames, "checkpoint_every_frames": every,
            "written_bytes": written, "checkpoint_bytes": on_disk, "final_buffer_bytes": final,
            "written_over_buffer": round(written / final, 3), "wall_s": round(wall, 1)}


OPTIONS = {
    "model": Option("ann", choices=KINDS),
    "seq": Option("variable", choices=SEQS),
    "frames": Option(40_000, "frames of the run", minimum=1),
    "every": Option(10_000, "frames between checkpoints (the default's)", minimum=1),
    "threads": Option(1, "torch threads", minimum=1),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.lab.bench checkpoint", argv, OPTIONS)
    return bench(args.model, args.seq, args.frames, args.every, args.threads)
