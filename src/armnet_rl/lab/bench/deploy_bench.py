"""``python -m armnet_rl.lab.bench deploy``: the controller's latency per frame at batch 1 on the CPU.

Trained policies in closed loop: each run's :class:`~armnet_rl.deploy.ArmController` steers a
simulated arm (clean camera, 240 x 240 px frames) from the same random starts on its panel, up to
``--steps`` decisions each, and only ``controller.step`` is timed (preprocess + the network; the
camera and the arm are not). A sigma-delta run is timed with both engines, ``events``
(event-driven: only the events' synapses) and ``dense`` (PyTorch, every layer in full), and the
ANN run with ``dense``: the dense latency the event-driven path is held against. The engines
are timed in turns, start by start, so that a load on the machine falls on all of them alike.
``ann_dense_floor`` times the ANN's five layers as bare ``torch.nn.functional`` calls on a
preprocessed frame: the least a dense pass costs at batch 1 in PyTorch, no controller around it.
``--threads`` limits torch and numpy's BLAS alike (threadpoolctl): small products on two
threads are slower than on one.

Defaults: the shipped ``pretrained/far_ann`` and ``pretrained/far_variable_sparse``.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from threadpoolctl import threadpool_limits

from ...agent import make_scene
from ...deploy import ArmController, SimulatedArm, SimulatedCamera
from ..options import Option, parse

ROOT = Path(__file__).resolve().parents[4]
DEFAULT_RUNS = (ROOT / "pretrained" / "far_ann", ROOT / "pretrained" / "far_variable_sparse")


def _approach(ctl: ArmController, scene, start: np.ndarray, view_cm: float) -> tuple[list[float], list[float]]:
    """One closed-loop approach: the seconds of each ``ctl.step`` and the synops of each frame
    (event-driven engine only)."""
    arm = SimulatedArm(scene, start.astype(np.float64))
    cam = SimulatedCamera(arm, view_cm)
    ctl.reset()
    times, synops = [], []
    while True:
        frame = cam.read()
        t0 = time.perf_counter()
        d = ctl.step(frame)
        times.append(time.perf_counter() - t0)
        if ctl.events is not None:
            synops.append(sum(ctl.events.last_synops.values()))
        if d.centred or d.done:
            return times, synops
        arm.move(d.direction, d.step_cm)


@torch.no_grad()
def _dense_floor_ms(net, obs: np.ndarray, repeats: int = 300) -> float:
    """Median ms of the ANN's layers as bare functional calls on one ``[C, H, W]`` uint8 frame."""
    p = {n: (net.layers[n].synapse.weight, net.layers[n].synapse.bias) for n in ("conv1", "conv2", "conv3", "dense1", "output")}
    act = torch.tanh if net.dense_activation == "tanh" else torch.relu
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        h = torch.from_numpy(obs)[None].float() / 255.0
        h = torch.relu(F.conv2d(h, *p["conv1"], stride=2))
        h = torch.relu(F.conv2d(h, *p["conv2"], stride=2))
        h = torch.relu(F.conv2d(h, *p["conv3"]))
        q = F.linear(act(F.linear(h.flatten(1), *p["dense1"])), *p["output"])
        q.numpy()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


OPTIONS = {
    "runs": Option([str(r) for r in DEFAULT_RUNS], "trained run directories, comma-separated", kind=list),
    "starts": Option(40, "random starts per run", minimum=1),
    "steps": Option(20, "decisions per approach at most", minimum=1),
    "threads": Option(1, "torch and BLAS threads", minimum=1),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.lab.bench deploy", argv, OPTIONS)
    args.runs = [Path(r) for r in args.runs]
    torch.set_num_threads(args.threads)
    with threadpool_limits(limits=args.threads):
        return _measure(args)


def _measure(args) -> dict:
    out: dict = {"threads": args.threads, "starts": args.starts, "max_steps": args.steps, "camera_px": 240}
    load = os.getloadavg()[0]
    for run in args.runs:
        probe = ArmController(run, max_steps=args.steps)
        engines = ("events", "dense") if probe.cfg.model.kind == "sigma_delta" else ("dense",)
        ctls = {e: ArmController(run, max_steps=args.steps, engine=e) for e in engines}
        scene = make_scene(probe.cfg.env.scene)
        w, h = scene.size_px
        rng = np.random.default_rng(0)
        starts = np.stack([rng.uniform(0, w, args.starts), rng.uniform(0, h, args.starts)], 1).round()
        times = {e: [] for e in engines}
        synops: list[float] = []
        for e, ctl in ctls.items():  # warm-up: the first calls pay for allocations
            _approach(ctl, scene, starts[0], probe.scenario.view_cm)
        for start in starts:
            for e, ctl in ctls.items():
                t, s = _approach(ctl, scene, start, probe.scenario.view_cm)
                times[e] += t
                synops += s
        frame = SimulatedCamera(SimulatedArm(scene, starts[0].astype(np.float64)), probe.scenario.view_cm).read()
        t0 = time.perf_counter()
        for _ in range(200):
            probe.preprocess(frame)
        row = {"model": probe.cfg.model.kind, "frames": len(times[engines[0]]),
               "ms_preprocess": round((time.perf_counter() - t0) / 200 * 1e3, 3)}
        for e in engines:
            row[e] = {"ms_per_step_median": round(float(np.median(times[e])) * 1e3, 3),
                      "ms_per_step_p90": round(float(np.percentile(times[e], 90)) * 1e3, 3),
                      "ms_per_step_mean": round(float(np.mean(times[e])) * 1e3, 3)}
        if synops:
            row["events"]["synops_per_frame_mean"] = round(float(np.mean(synops)))
        if probe.cfg.model.kind == "ann":
            row["ann_dense_floor_ms"] = round(_dense_floor_ms(probe.qnet.net, probe.preprocess(frame)), 3)
        out[str(run.relative_to(ROOT) if run.is_relative_to(ROOT) else run)] = row
    rows = [r for k, r in out.items() if isinstance(r, dict)]
    dense_ann = [r["dense"]["ms_per_step_median"] for r in rows if r["model"] == "ann"]
    events = [r["events"]["ms_per_step_median"] for r in rows if "events" in r]
    if dense_ann and events:
        out["events_over_ann_dense_median"] = round(events[0] / dense_ann[0], 3)
        floor = [r["ann_dense_floor_ms"] for r in rows if r["model"] == "ann"][0]
        out["events_over_ann_dense_floor"] = round(events[0] / floor, 3)
    out["load_average_1min"] = [round(load, 2), round(os.getloadavg()[0], 2)]
    return out
