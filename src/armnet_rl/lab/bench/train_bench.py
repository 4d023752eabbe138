"""``python -m armnet_rl.lab.bench train``: frames/s of the training loop per model x seq, and where the time goes.

For each combination it runs the real loop of :func:`armnet_rl.training.run` (collector,
replay buffer, ``Agent.update``) on the built-in far scene for ``--frames`` frames after the
random warm-up, and reports:

  frames_per_s      collected frames per second of the whole loop (updates included)
  network_share     time in ArmNet's forward (acting and loss) and backward / loop time
  rest_share        1 - network_share: collection, buffer, bookkeeping (target: <= 0.30)

Combinations: ``ann`` and ``sigma_delta`` in ``fixed`` and ``variable`` (the paper's modes, the
defaults otherwise), and ``sigma_delta/robot``: the state carried through the episode with the
stored-state learner, motion compensation, learnt thresholds and the synops loss 0.25 (issue
#16's chosen point, ``+experiment=robot_far model.motion_compensation=true
loss.synops_weight=0.25 model.learnable_threshold=true``).
"""
from __future__ import annotations

import os
import time

import torch
from omegaconf import OmegaConf

from ...agent import updates_per_batch
from ...config import Config
from ...models import KINDS
from ...task import SEQS
from ...training import build
from ..options import Option, parse


def _timed(fn, acc: list):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[0] += time.perf_counter() - t0
    return wrapper


def bench_one(model: str, seq: str, frames: int, threads: int, num_envs: int | None = None) -> dict:
    torch.set_num_threads(threads)
    cfg = OmegaConf.structured(Config)
    if seq == "robot":  # issue #16's chosen point: the state carried, the stored-state learner
        seq = "variable"
        cfg.seq.max_len, cfg.seq.learner, cfg.seq.window = None, "stored", 8
        cfg.model.motion_compensation, cfg.model.learnable_threshold, cfg.loss.synops_weight = True, True, 0.25
    cfg.model.kind, cfg.seq.mode = model, seq
    if num_envs:
        cfg.env.num_envs = num_envs
    cfg.train.frames = frames + cfg.collector.frames_per_batch
    cfg.collector.init_random_frames = cfg.collector.frames_per_batch
    p = build(cfg, "/tmp/armnet_rl_bench")
    net_time = [0.0]
    p.qnet.net.forward = _timed(p.qnet.net.forward, net_time)
    orig_backward = torch.Tensor.backward
    torch.Tensor.backward = _timed(orig_backward, net_time)
    try:
        it = iter(p.collector)
        data = next(it)  # the random warm-up batch fills the buffer
        p.agent.store(data)
        n_updates = updates_per_batch(cfg)
        net_time[0] = 0.0
        done, t0 = 0, time.perf_counter()
        while done < frames:
            data = next(it)
            done += data.numel()
            p.egreedy.step(data.numel())
            p.agent.store(data)
            for i in range(n_updates):
                p.agent.update(measure=i == n_updates - 1)  # as training.run
        total = time.perf_counter() - t0
    finally:
        torch.Tensor.backward = orig_backward
        p.collector.shutdown()
    share = net_time[0] / total
    return {"frames_per_s": round(done / total, 1), "network_share": round(share, 3), "rest_share": round(1 - share, 3),
            "frames": done, "updates_per_frame": n_updates / cfg.collector.frames_per_batch}


COMBOS = [(m, s) for m in KINDS for s in SEQS] + [("sigma_delta", "robot")]
OPTIONS = {
    "frames": Option(1600, "frames timed per combination", minimum=1),
    "threads": Option(torch.get_num_threads(), "torch threads", minimum=1),
    "num_envs": Option(None, "default: the config's env.num_envs", kind=int, minimum=1),
    "only": Option(None, "comma-separated, e.g. ann/fixed,sigma_delta/variable", kind=list,
                   choices=tuple(f"{m}/{s}" for m, s in COMBOS)),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.lab.bench train", argv, OPTIONS)
    combos = [tuple(c.split("/")) for c in args.only] if args.only else COMBOS
    out = {f"{m}/{s}": bench_one(m, s, args.frames, args.threads, args.num_envs) for m, s in combos}
    out["threads"] = args.threads
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    return out
