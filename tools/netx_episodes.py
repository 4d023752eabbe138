"""Record a sigma_delta_netx run's greedy episodes and what NetxSim computes on them (project venv).

    .venv/bin/python tools/netx_episodes.py RUN [--episodes N]

Exports ``RUN/armnet_netx.h5`` and writes ``RUN/netx_episodes.npz`` for ``tools/check_lava.py``
(run by the Lava venv, which has no torch of the project's): the frames of ``N`` (20) greedy
episodes from the evaluation grid played by the run's PyTorch policy in variable mode (state
reset per episode and after ``seq.max_len`` frames, as ``export check=N`` plays them), their
PyTorch Q-values, ``NetxSim.step``'s per-frame Q-values, and the Lava time-step schedule with
``NetxSim.tick``'s raw output sums and events per layer on every tick: each stretch of frames
between two resets is fed one frame per tick, then its last frame ``delay`` ticks more (so
its last Q-values come out), then every state is reset.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from armnet_rl.deploy import ArmController
from armnet_rl.export import export_netx, play_netx_episodes
from armnet_rl.netx_sim import NetxSim
from armnet_rl.reevaluate import load_run, trained_weights


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def _args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="a run directory of model=sigma_delta_netx (or sigma_delta_relu)")
    p.add_argument("--episodes", default="20", help="greedy episodes to record (default 20)")
    a = p.parse_args(argv)
    if not a.episodes.isdigit() or int(a.episodes) < 1:
        _fail(f"--episodes {a.episodes!r} is not valid: expected an integer >= 1")
    if not Path(a.run).is_dir():
        _fail(f"run {a.run!r} is not a directory: expected a training run (train.py's output folder)")
    return Path(a.run), int(a.episodes)


def record(run: Path, episodes: int) -> dict:
    cfg, payload = load_run(run)
    try:
        controller = ArmController.from_weights(cfg, trained_weights(run, cfg, payload))
    except RuntimeError as exc:
        _fail(f"run {str(run)!r}: {exc}")
    try:
        path = export_netx(controller.qnet.net, run / "armnet_netx.h5")
    except ValueError as exc:
        _fail(f"run {str(run)!r}: {exc}")
    recorded, centred, info = play_netx_episodes(cfg, controller.qnet, episodes)
    frames, resets, q_torch = [], [], []
    for steps in recorded:
        for t, (frame, reset, q) in enumerate(steps):
            frames.append(frame)
            resets.append(reset or t == 0)
            q_torch.append(q)
    frames, resets = np.stack(frames), np.array(resets)

    per_frame = NetxSim(path)
    q_step = []
    for frame, reset in zip(frames, resets):
        if reset:
            per_frame.reset()
        q_step.append(per_frame.step(frame))

    sim = NetxSim(path)
    starts = list(np.flatnonzero(resets)) + [len(frames)]
    tick_frame, tick_reset, frame_tick, sigma, events = [], [], [], [], []
    for lo, hi in zip(starts[:-1], starts[1:]):
        sim.reset()
        for j in list(range(lo, hi)) + [hi - 1] * sim.delay:
            if len(frame_tick) == j:  # the frame's own tick (the rest repeat the stretch's last frame)
                frame_tick.append(len(tick_frame))
            tick_reset.append(j == lo and frame_tick[j] == len(tick_frame))
            tick_frame.append(j)
            sim.tick(frames[j])
            sigma.append(sim.sigma_q.copy())
            events.append(list(sim.events))
    return {
        "frames": frames, "resets": resets, "q_torch": np.stack(q_torch), "q_step": np.stack(q_step),
        "tick_frame": np.array(tick_frame), "tick_reset": np.array(tick_reset), "frame_tick": np.array(frame_tick),
        "sigma_tick": np.stack(sigma), "events_tick": np.array(events), "delay": sim.delay,
        "episodes": info["episodes"], "centred": centred, "scenario": info["scenario"],
        # -1: seq.max_len=null (seq=robot, never reset inside an episode); None would need pickling.
        "max_len": -1 if info["max_len"] is None else info["max_len"],
        "step_peak_state_bits": per_frame.peak_state_bits, "step_overflows": per_frame.overflows,
        "tick_peak_state_bits": sim.peak_state_bits, "tick_overflows": sim.overflows,
    }


def main(argv=None) -> int:
    run, episodes = _args(sys.argv[1:] if argv is None else argv)
    torch.set_num_threads(1)
    data = record(run, episodes)
    out = run / "netx_episodes.npz"
    with tempfile.NamedTemporaryFile(dir=run, suffix=".npz", delete=False) as tmp:
        np.savez(tmp, **data)
    os.replace(tmp.name, out)
    print(f"{out}: {len(data['frames'])} frames of {data['episodes']} episodes, {len(data['tick_frame'])} Lava ticks "
          f"(delay {data['delay']}); NetxSim states {data['step_peak_state_bits']} bits")
    return 0


if __name__ == "__main__":
    sys.exit(main())
