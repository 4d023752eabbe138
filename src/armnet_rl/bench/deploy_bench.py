"""``python -m armnet_rl.bench deploy``: the controller's latency per step at batch 1 on the CPU.

One step = preprocess a full camera frame (centre crop, INTER_AREA to 40 x 40) + one network
decision with the state carried. Untrained weights (latency does not depend on them, except
through the sigma-delta activity, which is reported by ``bench model``).
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch


def main(argv: list[str]) -> dict:
    from omegaconf import OmegaConf

    from ..config import Config
    from ..deploy import ArmController

    parser = argparse.ArgumentParser(prog="python -m armnet_rl.bench deploy")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--frame", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    if args.steps < 1 or min(args.frame) < 40 or args.threads < 1:
        parser.error(f"--steps and --threads must be >= 1 and --frame at least 40 x 40, got {args.steps}, "
                     f"{args.threads} and {args.frame}")
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    h, w = args.frame
    base = rng.integers(0, 256, (h + 200, w + 200, 3), dtype=np.uint8)
    frames = [np.ascontiguousarray(base[i % 50 : i % 50 + h, i % 50 : i % 50 + w]) for i in range(50)]
    out = {"frame": [h, w], "threads": args.threads, "load_average_1min": round(os.getloadavg()[0], 2)}
    for kind in ("ann", "sigma_delta"):
        cfg = OmegaConf.structured(Config)
        cfg.model.kind = kind
        ctl = ArmController.from_weights(cfg, None, max_steps=10**9)
        for f in frames[:10]:
            ctl.step(f)
        times = []
        for i in range(args.steps):
            t0 = time.perf_counter()
            ctl.step(frames[i % len(frames)])
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for i in range(args.steps):
            ctl.preprocess(frames[i % len(frames)])
        pre = (time.perf_counter() - t0) / args.steps
        out[kind] = {"ms_per_step_median": round(float(np.median(times)) * 1e3, 3),
                     "ms_per_step_p90": round(float(np.percentile(times, 90)) * 1e3, 3),
                     "ms_preprocess": round(pre * 1e3, 3)}
    return out
