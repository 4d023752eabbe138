"""``python -m armnet_rl.lab.bench model``: cost of ArmNet's decisions, ANN vs sigma-delta.

Figures (one JSON object):
  threads, load_average_1min   torch's intra-op threads; the machine's load when the run started
  latency_ms        per decision at batch 1 through the TensorDict module (``module``) and the bare
                    network (``net``): ``ann`` (one frame), ``sd_fixed`` (5 frames from a zero state),
                    ``sd_variable`` (one frame, state from the TensorDict); median over ``--repeats``
  train_ms          forward + backward of a batch of 32 decisions: ``ann`` (32 frames), ``sd_fixed``
                    (32 x 5 frames), ``sd_variable`` (sequence mode on 32 slices of 5 steps)
  activity          per threshold, on frames that move slowly (``--step-cm`` per step over the
                    panel, or a synthetic smooth scene): synaptic operations per decision in the
                    variable and fixed modes vs the ANN's MACs (``ann_macs_per_decision``), split
                    into first frame and later frames; ``synops`` is Lava-DL's formula,
                    ``synops_exact`` each event times its true fan-out (= MACs when all inputs fire)
  masks_ms          one element-wise pass over conv1's output at batch 32 (``[32, 24, 19, 19]``),
                    with a bool mask and with a float 0/1 one: ``ge_bool`` (``a >= t``) vs
                    ``ge_float`` (``torch.ge(a, t, out=<float>)``), ``where_bool``
                    (``torch.where(m, a, b)``) vs ``addcmul_float`` (``b + a * m``); why the delta
                    encoder (``armnet_rl.sdnn._encode``) keeps its masks in float

The weights are random (variance-preserving init, seed 0) unless ``weights=`` loads an ArmNet
``state_dict``: the input layer's events depend only on the frames and the threshold, the deeper
layers' on the weights too, so a trained network's figures will differ.
"""
from __future__ import annotations

import os
import statistics
import time

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from ...camera import Camera
from ...errors import ConfigError, MissingFileError
from ...qnet import make_qnet
from ...scene import builtin_panel
from ..options import Option, parse


def _median_ms(fn, repeats: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return round(1e3 * statistics.median(times), 3)


def _synthetic_scene(size: int, generator: torch.Generator) -> torch.Tensor:
    """A smooth RGB scene ``[3, size, size]`` uint8: coarse blobs plus finer texture."""
    coarse = F.interpolate(torch.rand(1, 3, 8, 8, generator=generator), size=(size, size), mode="bicubic", align_corners=False)
    fine = F.interpolate(torch.rand(1, 3, size // 6, size // 6, generator=generator), size=(size, size), mode="bilinear", align_corners=False)
    scene = 0.7 * coarse + 0.3 * fine
    scene = (scene - scene.min()) / (scene.max() - scene.min())
    return (255 * scene[0]).to(torch.uint8)


def _moving_frames(source: str, episodes: int, steps: int, step_cm: float, channels: int, seed: int) -> torch.Tensor:
    """``[episodes, steps, C, 40, 40]`` uint8 views that move ``step_cm`` per step in a random direction."""
    g = torch.Generator().manual_seed(seed)
    angle = 2 * torch.pi * torch.rand(episodes, generator=g)
    direction = torch.stack([angle.cos(), angle.sin()], -1)
    if source == "panel":
        scene = builtin_panel()
        camera = Camera(scene, 40.0, grey=channels == 1)
        w, h = scene.size_px
        start = torch.rand(episodes, 2, generator=g) * torch.tensor([w, h])
        path = start[:, None] + direction[:, None] * step_cm * scene.px_per_cm * torch.arange(steps)[None, :, None]
        views = camera.observe(path.reshape(-1, 2).numpy().astype(np.float64))
        return torch.from_numpy(views).reshape(episodes, steps, channels, 40, 40)
    # Synthetic: a 40 cm view is 40 px, so one px per cm.
    margin = int(step_cm * steps) + 2
    size = 40 + 2 * margin
    frames = []
    for e in range(episodes):
        scene = _synthetic_scene(size, g)[:channels]
        offsets = (margin + direction[e] * step_cm * torch.arange(steps)[:, None]).round().long()
        offsets = offsets.clamp(0, size - 40)
        frames.append(torch.stack([scene[:, y : y + 40, x : x + 40] for x, y in offsets.tolist()]))
    return torch.stack(frames)


def _activity(qnets: dict, frames: torch.Tensor) -> dict:
    """Synops per decision of the variable and fixed modes over ``frames [E, T, C, H, W]``."""
    E, T = frames.shape[:2]
    out = {}
    variable, fixed = qnets["variable"], qnets["fixed"]
    with torch.no_grad(), variable.count_activity() as counter:
        td = TensorDict(batch_size=[E])
        for t in range(T):
            td = td.set("observation", frames[:, t]).set("is_init", torch.full((E, 1), t == 0))
            td = variable(td)["next"].clone()
    out["variable"] = _rows(counter.summary(), max_len=variable.max_len)
    with torch.no_grad(), fixed.count_activity() as counter:
        # One decision per step from step 5 on, each on the last 5 frames (as the env stacks them).
        stacks = frames.unfold(1, 5, 1).permute(0, 1, 5, 2, 3, 4)  # [E, T-4, 5, C, H, W]
        fixed(TensorDict(observation=stacks, batch_size=stacks.shape[:2]))
    out["fixed"] = _rows(counter.summary())
    return out


def _rows(summary: dict, **extra) -> dict:
    total = summary["per_decision"]["total"]
    first = summary["per_frame"]["first"]["total"]
    later = summary["per_frame"]["later"]["total"]
    macs_per_frame = first["macs"] or later["macs"]
    row = {
        **extra,
        "decisions": summary["decisions"],
        "synops_per_decision": round(total["synops"]),
        "synops_exact_per_decision": round(total["synops_exact"]),
        "synops_exact_vs_ann_macs": round(total["synops_exact"] / macs_per_frame, 4),
        "event_rate": round(total["event_rate"], 4),
        "first_frame": {"synops": round(first["synops"]), "synops_exact": round(first["synops_exact"]), "event_rate": round(first["event_rate"], 4)},
        "later_frame": {"synops": round(later["synops"]), "synops_exact": round(later["synops_exact"]), "event_rate": round(later["event_rate"], 4)},
        "event_rate_per_layer": {k: round(v["event_rate"], 4) for k, v in summary["per_decision"].items() if k != "total"},
    }
    return row


OPTIONS = {
    "threshold": Option(0.5, "threshold of the latency/training figures", minimum=0),
    "thresholds": Option(["0", "0.1", "0.5"], "comma-separated thresholds for the activity figures", kind=list),
    "repeats": Option(100, "timed calls per latency figure", minimum=1),
    "train_repeats": Option(10, "timed forward+backward passes per figure", minimum=1),
    "scene": Option("panel", choices=("panel", "synthetic")),
    "step_cm": Option(1.0, "view movement per step (a 40 cm view: 1 px per cm)"),
    "episodes": Option(8, minimum=1),
    "steps": Option(20, minimum=5),
    "max_len": Option(5, "variable mode: reset after this many frames (0: never)", minimum=0),
    "in_channels": Option(3, choices=(1, 3)),
    # One thread by default: batch-1 acting gains nothing from more, and on a shared 2-core
    # machine torch's spinning worker threads turn any other load into 10-100x slower timings.
    "threads": Option(1, "torch intra-op threads (0: torch's default)", minimum=0),
    "weights": Option(None, "an ArmNet state_dict (torch.save) to load instead of random weights", kind=str),
}


def main(argv: list[str]) -> dict:
    args = parse("python -m armnet_rl.lab.bench model", argv, OPTIONS)
    try:
        thresholds = [float(t) for t in args.thresholds]
    except ValueError:
        raise ConfigError(f"thresholds={','.join(args.thresholds)!r} is not valid: expected comma-separated numbers, "
                          "e.g. 0.1,0.5") from None
    max_len = args.max_len or None
    C = args.in_channels

    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    reference = make_qnet("ann", "variable", in_channels=C)
    if args.weights:
        if not os.path.isfile(args.weights):
            raise MissingFileError(f"weights={args.weights!r}: no such file")
        payload = torch.load(args.weights, map_location="cpu", weights_only=False)
        # A run's checkpoint (checkpoints/last.pt) holds the state_dict under "model".
        state = payload.get("model", payload) if isinstance(payload, dict) else payload
        try:
            reference.net.load_state_dict(state)
        except (RuntimeError, TypeError, AttributeError) as exc:
            raise ConfigError(f"weights={args.weights!r} is not an ArmNet state_dict for {C} input "
                             f"channel(s): {str(exc).splitlines()[0]}") from None
    weights = reference.net.state_dict()

    def build(kind, seq, threshold=args.threshold):
        qnet = make_qnet(kind, seq, in_channels=C, threshold=threshold, max_len=max_len)
        qnet.net.load_state_dict(weights, strict=False)
        return qnet

    frames = _moving_frames(args.scene, max(args.episodes, 32), args.steps, args.step_cm, C, seed=0)
    # Timings on a shared machine mean little under load: record the load next to them.
    out: dict = {"threads": torch.get_num_threads(), "load_average_1min": round(os.getloadavg()[0], 2), "threshold": args.threshold, "scene": args.scene, "step_cm": args.step_cm}

    # ----- latency at batch 1 ----------------------------------------------------------------
    qnets = {"ann": build("ann", "variable"), "sd_fixed": build("sigma_delta", "fixed"), "sd_variable": build("sigma_delta", "variable")}
    one = frames[:1]
    inputs = {
        "ann": TensorDict(observation=one[:, 4], batch_size=[1]),
        "sd_fixed": TensorDict(observation=one[:, :5], batch_size=[1]),
    }
    # The variable mode steps on from a state that has seen four frames already.
    td = TensorDict(batch_size=[1])
    for t in range(4):
        td = qnets["sd_variable"](td.set("observation", one[:, t]).set("is_init", torch.tensor([[t == 0]])))["next"].clone()
    inputs["sd_variable"] = td.set("observation", one[:, 4]).set("is_init", torch.tensor([[False]]))
    net_inputs = {"ann": (one[:, 4:5],), "sd_fixed": (one[:, :5],)}
    state = {k[1]: v for k, v in td.items(True, True) if isinstance(k, tuple) and k[0] == "sd_state" and k[1] != "step"}
    net_inputs["sd_variable"] = (one[:, 4:5], state)
    latency: dict = {"module": {}, "net": {}}
    with torch.no_grad():
        for name, qnet in qnets.items():
            latency["module"][name] = _median_ms(lambda: qnet(inputs[name].clone(recurse=False)), args.repeats)
            latency["net"][name] = _median_ms(lambda: qnet.net(*net_inputs[name]), args.repeats)
    out["latency_ms"] = latency

    # ----- forward + backward, batch 32 ------------------------------------------------------
    batch = frames[:32]
    train_inputs = {
        "ann": TensorDict(observation=batch[:, 4], batch_size=[32]),
        "sd_fixed": TensorDict(observation=batch[:, :5], batch_size=[32]),
        "sd_variable": TensorDict(observation=batch[:, :5], is_init=torch.zeros(32, 5, 1, dtype=torch.bool), batch_size=[32, 5]),
    }
    train: dict = {}
    for name, qnet in qnets.items():
        def step(qnet=qnet, td=train_inputs[name]):
            qnet.zero_grad(set_to_none=True)
            q = qnet(td.clone(recurse=False))["action_value"] if name != "sd_variable" else qnet.forward_sequence(td.clone(recurse=False))["action_value"]
            F.mse_loss(q, torch.zeros_like(q)).backward()

        train[name] = _median_ms(step, args.train_repeats, warmup=2)
    out["train_ms"] = {"batch": 32, "frames_per_decision": {"ann": 1, "sd_fixed": 5, "sd_variable": 1}, **train}

    # ----- synaptic operations on slowly moving frames ---------------------------------------
    moving = frames[: args.episodes]
    activity: dict = {"ann_macs_per_decision": reference.net.macs_per_frame(), "episodes": args.episodes, "steps": args.steps}
    with torch.no_grad(), reference.count_activity() as counter:
        reference(TensorDict(observation=moving.flatten(0, 1), batch_size=[moving.shape[0] * moving.shape[1]]))
    ann = counter.summary()["per_decision"]["total"]
    activity["ann_nonzero_inputs"] = {"synops_exact_per_decision": round(ann["synops_exact"]), "event_rate": round(ann["event_rate"], 4)}
    for threshold in thresholds:
        activity[f"threshold_{threshold:g}"] = _activity({"variable": build("sigma_delta", "variable", threshold), "fixed": build("sigma_delta", "fixed", threshold)}, moving)
    out["activity"] = activity

    # ----- bool against float masks, one pass over conv1's output ---------------------------
    a = torch.rand(32, 24, 19, 19, generator=torch.Generator().manual_seed(1)) - 0.5
    b, mask_bool = torch.rand_like(a), a.abs() >= 0.25
    mask_float, out_float = mask_bool.float(), torch.empty_like(a)
    out["masks_ms"] = {
        "shape": list(a.shape),
        "ge_bool": _median_ms(lambda: a >= 0.25, args.repeats),
        "ge_float": _median_ms(lambda: torch.ge(a, 0.25, out=out_float), args.repeats),
        "where_bool": _median_ms(lambda: torch.where(mask_bool, a, b), args.repeats),
        "addcmul_float": _median_ms(lambda: torch.addcmul(b, a, mask_float), args.repeats),
    }
    return out
