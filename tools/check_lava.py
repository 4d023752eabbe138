"""Run a netx export in Lava's fixed-point simulation and compare it with NetxSim (Lava venv).

    .venv-lava/bin/python tools/check_lava.py RUN [--max-dq X] [--min-same-action F]

Reads ``RUN/armnet_netx.h5`` and ``RUN/netx_episodes.npz`` (``tools/netx_episodes.py``, project
venv), builds ``lava.lib.dl.netx.hdf5.Network`` from the file and runs it on Lava's CPU with the
``fixed_pt`` process models, as lava-dl's own ``test_hdf5.py`` does: a ``RingBuffer`` source of
the frames (``[W, H, C]``, grey levels) into ``net.in_layer.neuron.a_in``, ``RingBuffer`` sinks on
every layer's output. The schedule is the recorded one: one frame per time step, each stretch
between two resets followed by ``delay`` steps of its last frame, then every neuron's and
synapse's state set to 0 (Lava's SDNN neurons have no reset of their own).

It compares (1) Lava's raw output sums on every time step with ``NetxSim.tick`` (the same
clock): they must be equal, bit for bit; (2) per frame, Lava's Q-values ``delay`` steps after the
frame (the host adds ``armnet_host_bias`` and divides by ``armnet_q_scale``) with
``NetxSim.step``'s (one frame through all layers at once, as the PyTorch policy runs): the
largest |dQ| must be at most ``--max-dq`` (default 0: to the last bit) and the actions the same
on at least ``--min-same-action`` (default 1.0) of the frames. The delay used is the one that
matches best among 0..8 (expected: one per synapse layer). Writes ``RUN/lava_check.json``
(atomically) and exits 1 when a check fails, 2 on bad arguments.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np
from lava.lib.dl import netx
from lava.magma.core.run_conditions import RunSteps
from lava.magma.core.run_configs import RunConfig
from lava.proc import io
from lava.proc.conv import utils as conv_utils

conv_utils.TORCH_IS_AVAILABLE = False  # Lava's integer conv, as lava-dl's tests run it

STATE_VARS = ("sigma", "act", "residue", "error")  # a neuron's state (those it has)
SYNAPSE_VARS = ("a_buf", "a_buff")  # what a conv / dense synapse delivers on the next step
LOIHI2_STATE_BITS = 24


class FixedPtCfg(RunConfig):
    """Selects the ``fixed_pt`` process model of every process (lava-dl's ``TestRunConfig``)."""

    def __init__(self) -> None:
        super().__init__(custom_sync_domains=None)

    def select(self, _, proc_models):
        for pm in proc_models:
            if "fixed_pt" in pm.tags:
                return pm
        raise AssertionError("no fixed_pt process model")


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def _fraction(text: str, name: str, upper: float | None) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value >= 0 and (upper is None or value <= upper)):
        _fail(f"{name} {text!r} is not valid: expected a number >= 0" + (f" and <= {upper:g}" if upper else ""))
    return value


def _args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="a run directory holding armnet_netx.h5 and netx_episodes.npz")
    p.add_argument("--max-dq", default="0", help="largest |dQ| per frame allowed against NetxSim.step (default 0)")
    p.add_argument("--min-same-action", default="1", help="smallest fraction of frames with the same action (default 1)")
    a = p.parse_args(argv)
    run = Path(a.run)
    for name in ("armnet_netx.h5", "netx_episodes.npz"):
        if not (run / name).is_file():
            _fail(f"{run / name} does not exist: expected a run prepared by tools/netx_episodes.py")
    return run, _fraction(a.max_dq, "--max-dq", None), _fraction(a.min_same_action, "--min-same-action", 1.0)


def _zero(var) -> None:
    var.set(np.zeros(var.shape))


def _state_vars(net) -> list:
    out = []
    for block in net.layers:
        out += [getattr(block.neuron, n) for n in STATE_VARS if hasattr(block.neuron, n)]
        syn = getattr(block, "synapse", None)
        out += [getattr(syn, n) for n in SYNAPSE_VARS if syn is not None and hasattr(syn, n)]
    return out


def run_lava(path: Path, rec) -> tuple[np.ndarray, list[np.ndarray], dict]:
    """Lava's output sums ``[ticks, n_actions]`` and events per layer ``[ticks]``, on the recorded schedule."""
    net = netx.hdf5.Network(net_config=str(path))
    frames = rec["frames"]
    data = frames[rec["tick_frame"]].astype(np.int32).transpose(3, 2, 1, 0)  # [W, H, C, ticks]
    ticks = data.shape[-1]
    source = io.source.RingBuffer(data=data)
    source.s_out.connect(net.in_layer.neuron.a_in)
    sinks = []
    for block in net.layers:
        sink = io.sink.RingBuffer(shape=block.out.shape, buffer=ticks)
        block.out.connect(sink.a_in)
        sinks.append(sink)
    state = _state_vars(net)
    resets = list(np.flatnonzero(rec["tick_reset"])) + [ticks]
    cfg = FixedPtCfg()
    t0 = time.perf_counter()
    try:
        for k, (lo, hi) in enumerate(zip(resets[:-1], resets[1:])):
            if k:
                for var in state:
                    _zero(var)
            net.run(condition=RunSteps(num_steps=int(hi - lo)), run_cfg=cfg)
        outs = [s.data.get() for s in sinks]
    finally:
        net.stop()
    seconds = time.perf_counter() - t0
    sigma = outs[-1].reshape(-1, ticks).T  # [ticks, n_actions]
    events = [np.count_nonzero(o.reshape(-1, ticks), axis=0) for o in outs[:-1]]
    info = {"lava_run_s": round(seconds, 1), "lava_layers": [type(b).__name__ for b in net.layers],
            "lava_table": str(net).splitlines()}
    return sigma, events, info


def main(argv=None) -> int:
    run, max_dq, min_same = _args(sys.argv[1:] if argv is None else argv)
    path = run / "armnet_netx.h5"
    rec = dict(np.load(run / "netx_episodes.npz"))
    with h5py.File(path, "r") as f:
        q_scale = float(f.attrs["armnet_q_scale"])
        layers = f["layer"]
        names = [layers[str(i)].attrs["armnet_layer"] for i in range(len(layers))]
        host_bias = np.asarray(layers[str(len(layers) - 1)].attrs["armnet_host_bias"], np.float64)
        max_value_scale = float(f.attrs.get("armnet_max_value_scale", np.nan))
        factors = {layers[str(i)].attrs["armnet_layer"]: float(layers[str(i)].attrs["armnet_weight_factor"])
                   for i in range(len(layers)) if "armnet_weight_factor" in layers[str(i)].attrs}
    sigma, events, info = run_lava(path, rec)

    # (1) the same clock: every tick's raw output sum.
    tick_diff = np.abs(sigma - rec["sigma_tick"].astype(np.float64))
    ticks_equal = bool(tick_diff.max() == 0)

    # (2) per frame, after the pipeline delay: the host's Q-values against NetxSim.step's.
    def frame_q(shift: int) -> np.ndarray:
        at = np.minimum(rec["frame_tick"] + shift, len(sigma) - 1)
        return (sigma[at] / 4096.0 + host_bias) / q_scale

    q_step, q_torch = rec["q_step"], rec["q_torch"]
    by_delay = {d: float(np.abs(frame_q(d) - q_step).max()) for d in range(9)}
    delay = min(by_delay, key=by_delay.get)
    q_lava = frame_q(delay)
    dq = np.abs(q_lava - q_step).max(1)
    same = float((q_lava.argmax(1) == q_step.argmax(1)).mean())
    same_torch = float((q_lava.argmax(1) == q_torch.argmax(1)).mean())

    # Events per layer per frame: layer l (0 = input) handles frame s on tick frame_tick[s] + depth(l).
    neuron_names = [n for n in names if n != "flatten"]
    per_frame, per_tick = {}, {}
    for depth, (name, ev) in enumerate(zip(neuron_names, events)):
        at = np.minimum(rec["frame_tick"] + depth, len(ev) - 1)
        per_frame[name] = round(float(ev[at].mean()), 1)
        per_tick[name] = round(float(ev.mean()), 1)
    first = rec["resets"]
    bits = int(rec["tick_peak_state_bits"])
    report = {
        "file": str(path),
        "lava": {"lava-dl": metadata.version("lava-dl"), "lava-nc": metadata.version("lava-nc"),
                 "process_models": "fixed_pt (CPU)", **info},
        "episodes": int(rec["episodes"]),
        "frames": int(len(q_step)),
        "ticks": int(len(sigma)),
        "resets": int(first.sum()),
        "delay": int(delay),
        "expected_delay": int(rec["delay"]),
        "ticks_bit_exact": ticks_equal,
        "max_abs_tick_sigma_diff": float(tick_diff.max()),
        "steps_compared": int(len(q_step)),
        "max_abs_dq": float(dq.max()),
        "frames_bit_exact": float((dq == 0).mean()),
        "same_action": same,
        "same_action_vs_pytorch": same_torch,
        "max_abs_q": float(np.abs(q_step).max()),
        "tolerance": {"max_abs_dq": max_dq, "min_same_action": min_same, "ticks": "bit-exact"},
        "events_per_frame": per_frame,
        "events_per_frame_first_after_reset": {
            name: round(float(ev[np.minimum(rec["frame_tick"][first] + d, len(ev) - 1)].mean()), 1)
            for d, (name, ev) in enumerate(zip(neuron_names, events))},
        "events_per_tick": per_tick,
        "peak_state_bits": bits,
        "loihi2_state_bits": LOIHI2_STATE_BITS,
        "fits_loihi2_state": bits <= LOIHI2_STATE_BITS,
        "netxsim_overflows": int(rec["tick_overflows"]),
        "max_value_scale": max_value_scale,
        "weight_factors": factors,
        "q_scale": q_scale,
        "for_the_chip": [
            "the output's bias (armnet_host_bias, scaled Q units) is added on the host: netx's sigma output has none",
            f"states need {bits} bits of Loihi 2's {LOIHI2_STATE_BITS} with the value scale capped at "
            f"{max_value_scale:g}; full-range 8-bit factors per layer would need ~41 bits, and finer weights "
            "per-layer weight exponents, which netx 0.6 does not write and Lava's fixed-point conv ignores",
            "feed the frame's grey levels (integers, [W, H, C]) to the input neuron; Lava's SDNN neurons have no reset: "
            "the host zeroes the states (here: Var.set) at each new approach",
            f"a frame's Q-values leave the chip {delay} time steps after it enters (one per synapse layer)",
        ],
    }
    ok = ticks_equal and dq.max() <= max_dq and same >= min_same
    report["ok"] = bool(ok)
    out = run / "lava_check.json"
    with tempfile.NamedTemporaryFile("w", dir=run, suffix=".json", delete=False) as tmp:
        json.dump(report, tmp, indent=2)
    os.replace(tmp.name, out)
    print(f"{out}: Lava {'agrees with' if ok else 'DISAGREES with'} NetxSim: {report['ticks']} ticks "
          f"{'bit-exact' if ticks_equal else f'max |d sigma| {tick_diff.max():g}'}; {len(q_step)} frames of "
          f"{report['episodes']} episodes at delay {delay}: same action {same:.2%}, max |dQ| {dq.max():.3g} "
          f"(tolerance {max_dq:g}); states {bits} bits (Loihi 2: {LOIHI2_STATE_BITS}); Lava ran {info['lava_run_s']} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
