"""``python -m armnet_rl.lab.bench peer``: this project's DQN against Stable-Baselines3's, side by side.

Both train ArmNet's ANN shape (conv 24/36/36, dense 100 TanH, 4 Q-values: 197,088 parameters)
on the same task (the far view of the built-in panel, the same rewards and step limit) for the
same frames, with the same DQN settings (batch 32, one update per 10 frames, lr 1e-3 cosine to
0, gamma 0.95, Huber loss, gradient norm 10, a hard target copy every 500 frames, epsilon 1 to
0.05 over 20k frames, 1000 random frames first, a 100k buffer). They run at the same time, in
two processes with one torch thread each, so that the ratio compares them on the same machine
under the same load. Every ``eval_every`` frames each is evaluated greedily on the same
``--eval-starts`` random starts (this project's validation starts for its seed) with its
training clock stopped.

SB3 is an optional extra: ``pip install -e '.[peer]'``. Printed (one JSON object):

  sb3 / armnet_rl   train_s (wall clock of training, evaluations left out), frames_per_s,
                    curve [[frames, validation success], ...], frames_to_99 and train_s_to_99
                    (the first evaluation at >= 99%; null if none), peak_rss_mb, bytes_per_transition
  ratio_train_s     armnet_rl's train_s / SB3's (the target: <= 0.5)
  network_floor_s   the network's own work at the same schedule, measured after both sides on one
                    thread (total, updates, acting_batch1): (frames / 10) bare DQN updates of ArmNet's shape in plain torch (target
                    forward, forward and backward, gradient clip, Adam) on batches of 32 RGB frames,
                    plus a batch-1 forward per frame (acting). Neither side can train faster.
"""
from __future__ import annotations

import copy
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from torch import nn

from ...agent import make_scene, run_scenario
from ...config import register
from ...envs import PanelCenteringEnv, PanelCenteringVectorEnv
from ...errors import ConfigError
from ...files import write_json
from ...models import ArmNet
from ...overrides import CONF_DIR
from ...training import run, validation_starts
from ..options import Option, parse

SIDES = ("sb3", "armnet_rl")


def _settings(frames: int, eval_every: int, eval_starts: int, seed: int) -> list[str]:
    """This project's config for the comparison: the ANN, one frame per decision (what an ANN
    decision sees in either mode), no periodic checkpoints (SB3 writes none)."""
    return ["model=ann", "seq=variable", f"train.frames={frames}", f"eval.every_frames={eval_every}",
            f"eval.periodic_starts={eval_starts}", "eval.starts=64", "train.checkpoint_every_frames=1000000000",
            "train.checkpoint_buffer=false", "progress=false", f"seed={seed}"]


def _config(overrides: list[str]):
    register()
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=overrides)


def run_armnet_rl(frames: int, eval_every: int, eval_starts: int, seed: int) -> dict:
    cfg = _config(_settings(frames, eval_every, eval_starts, seed))
    with tempfile.TemporaryDirectory() as d:
        result = run(cfg, d)
        rows = [r.split(",") for r in (Path(d) / "metrics.csv").read_text().splitlines()]
    rows = [dict(zip(rows[0], r)) for r in rows[1:]]  # the first row is the header
    curve = [[int(r["frames"]), float(r["success_rate"]), float(r["train_s"])] for r in rows if r["success_rate"]]
    return {"train_s": float(rows[-1]["train_s"]), "frames": int(rows[-1]["frames"]), "curve": curve,
            "bytes_per_transition": result["buffer_bytes_per_transition"], "parameters": _count(_armnet())}


def _armnet():
    return ArmNet("ann")


def _count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def run_sb3(frames: int, eval_every: int, eval_starts: int, seed: int) -> dict:
    try:
        from stable_baselines3 import DQN
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.logger import Logger
        from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    except ImportError:
        raise ConfigError("bench peer needs Stable-Baselines3: pip install -e '.[peer]'") from None
    cfg = _config(_settings(frames, eval_every, eval_starts, seed))
    scene, scenario = make_scene(cfg.env.scene), run_scenario(cfg.env)
    starts = validation_starts(type("P", (), {"scene": scene})(), cfg)

    class ArmNetFeatures(BaseFeaturesExtractor):
        """ArmNet up to dense 100 (TanH); SB3's Q head, Linear(100, 4), is ArmNet's output layer."""

        def __init__(self, space):
            super().__init__(space, features_dim=100)
            c, h, w = space.shape
            self.net = nn.Sequential(nn.Conv2d(c, 24, 3, 2), nn.ReLU(), nn.Conv2d(24, 36, 3, 2), nn.ReLU(),
                                     nn.Conv2d(36, 36, 3, 1), nn.ReLU(), nn.Flatten())
            with torch.no_grad():
                n = self.net(torch.zeros(1, c, h, w)).shape[1]
            self.net.append(nn.Linear(n, 100))
            self.net.append(nn.Tanh())

        def forward(self, x):
            return self.net(x)

    def cosine(progress_remaining: float) -> float:  # this project's optim.lr_schedule=cosine
        return 0.5 * cfg.optim.lr * (1.0 + math.cos(math.pi * (1.0 - progress_remaining)))

    env = PanelCenteringEnv(scenario, scene=scene)
    env.reset(seed=seed)
    model = DQN(
        "MlpPolicy", env, learning_rate=cosine, buffer_size=cfg.buffer.capacity,
        learning_starts=cfg.collector.init_random_frames, batch_size=cfg.buffer.batch_size, gamma=cfg.loss.gamma,
        train_freq=cfg.optim.frames_per_update, gradient_steps=1,
        target_update_interval=cfg.loss.target_update_period * cfg.optim.frames_per_update,
        exploration_fraction=cfg.exploration.annealing_frames / frames, exploration_initial_eps=cfg.exploration.eps_start,
        exploration_final_eps=cfg.exploration.eps_end, max_grad_norm=cfg.optim.max_grad_norm, seed=seed, device="cpu",
        policy_kwargs={"features_extractor_class": ArmNetFeatures, "net_arch": [], "normalize_images": True},
    )
    # No log outputs: SB3's default logger makes a folder under the temp dir on every learn() and leaves it.
    model.set_logger(Logger(folder=None, output_formats=[]))
    probe = PanelCenteringVectorEnv(len(starts), scenario, scene=scene)

    def validate() -> float:
        obs, _ = probe.reset(options={"start_px": starts})
        done = np.zeros(len(starts), bool)
        success = np.zeros(len(starts), bool)
        while not done.all():
            actions, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = probe.step(np.where(done, 0, actions))
            ended = (terminated | truncated) & ~done
            success[ended] = info["success"][ended]
            done |= ended
        return float(success.mean())

    class Clock(BaseCallback):
        """The training clock, stopped while the validation runs."""

        def __init__(self):
            super().__init__()
            self.train_s, self.curve, self._t = 0.0, [], None

        def _on_training_start(self):
            self._t = time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every == 0:
                self.train_s += time.perf_counter() - self._t
                self.curve.append([self.num_timesteps, validate(), round(self.train_s, 2)])
                self._t = time.perf_counter()
            return True

        def _on_training_end(self):
            if self.num_timesteps % eval_every:
                self.train_s += time.perf_counter() - self._t

    clock = Clock()
    model.learn(total_timesteps=frames, callback=clock)
    rb = model.replay_buffer
    per_transition = (rb.observations[0].nbytes + rb.next_observations[0].nbytes + rb.actions[0].nbytes
                      + rb.rewards[0].nbytes + rb.dones[0].nbytes)
    return {"train_s": clock.train_s, "frames": frames, "curve": clock.curve, "bytes_per_transition": int(per_transition),
            "parameters": _count(model.q_net)}


def _side(name: str, args) -> dict:
    torch.set_num_threads(1)
    fn = run_sb3 if name == "sb3" else run_armnet_rl
    out = fn(args.frames, args.eval_every, args.eval_starts, args.seed)
    out["frames_per_s"] = round(out["frames"] / out["train_s"], 1)
    first = next((c for c in out["curve"] if c[1] >= 0.99), None)
    out["frames_to_99"], out["train_s_to_99"] = (first[0], first[2]) if first else (None, None)
    out["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    out["train_s"] = round(out["train_s"], 2)
    return out


OPTIONS = {
    "frames": Option(40_000, "frames each side trains", minimum=1),
    "eval_every": Option(5_000, "frames between validations (clock stopped)", minimum=1),
    "eval_starts": Option(256, "starts per validation", minimum=1),
    "seed": Option(0),
    "side": Option(None, "run one side in this process (used by the bench)", kind=str, choices=SIDES),
    "out": Option(None, "with side=: also write the side's JSON to this file", kind=str),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.lab.bench peer", argv, OPTIONS)
    if args.side:
        result = _side(args.side, args)
        if args.out:
            write_json(args.out, result)
        return result
    # Both sides at once, each in a process of its own with one thread: the same machine, the same load.
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "armnet_rl.lab.bench", "peer", f"frames={args.frames}", f"eval_every={args.eval_every}",
           f"eval_starts={args.eval_starts}", f"seed={args.seed}"]
    out = {}
    with tempfile.TemporaryDirectory() as d:
        procs = {s: subprocess.Popen(cmd + [f"side={s}", f"out={d}/{s}.json"], env=env, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True) for s in SIDES}
        for s, p in procs.items():
            _, stderr = p.communicate()
            if p.returncode != 0:
                raise RuntimeError(f"bench peer side={s} failed (exit {p.returncode}):\n{stderr[-3000:]}")
            out[s] = json.loads(Path(f"{d}/{s}.json").read_text())
    out["ratio_train_s"] = round(out["armnet_rl"]["train_s"] / out["sb3"]["train_s"], 3)
    out["network_floor_s"] = network_floor_s(args.frames)
    out["settings"] = {"frames": args.frames, "eval_every": args.eval_every, "eval_starts": args.eval_starts,
                       "seed": args.seed, "threads": 1}
    return out


def network_floor_s(frames: int, frames_per_update: int = 10, batch: int = 32, timed: int = 200) -> dict:
    """Seconds of bare network work that ``frames`` frames of either side's DQN need (module doc)."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(3, 24, 3, 2), nn.ReLU(), nn.Conv2d(24, 36, 3, 2), nn.ReLU(), nn.Conv2d(36, 36, 3, 1),
                        nn.ReLU(), nn.Flatten(), nn.Linear(1764, 100), nn.Tanh(), nn.Linear(100, 4))
    target = copy.deepcopy(net)
    optim = torch.optim.Adam(net.parameters(), lr=1e-3)
    obs = torch.randint(0, 256, (batch, 3, 40, 40), dtype=torch.uint8)
    action = torch.randint(0, 4, (batch, 1))
    reward = torch.rand(batch)

    def update():
        with torch.no_grad():
            y = reward + 0.95 * target(obs.float() / 255).max(1).values
        q = net(obs.float() / 255).gather(1, action).squeeze(1)
        loss = nn.functional.smooth_l1_loss(q, y)
        optim.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        optim.step()

    def act():
        with torch.no_grad():
            net(obs[:1].float() / 255)

    def seconds(fn, n):
        for _ in range(10):
            fn()
        best = math.inf
        for _ in range(3):  # the best of three: the floor, not the noise
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best = min(best, (time.perf_counter() - t0) / n)
        return best

    updates, acting = seconds(update, timed) * frames / frames_per_update, seconds(act, timed) * frames
    return {"total": round(updates + acting, 1), "updates": round(updates, 1), "acting_batch1": round(acting, 1)}
