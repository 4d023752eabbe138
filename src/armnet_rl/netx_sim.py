"""A fixed-point reference simulator of a netx file, in numpy: what the chip would compute.

It reads only the HDF5 file (``armnet_rl.export.export_netx`` writes one; the layout is lava-dl
netx's: input, conv, flatten and dense layers with SDNN neurons and a sigma output) and runs
frames one at a time, the state carried from frame to frame as on the robot (variable mode);
``reset()`` starts a new approach from the zero state. It never calls the PyTorch layers, so
comparing the two checks the export, the weight scaling and the fixed-point rounding.

Fixed point, as Lava's fixed-point SigmaDelta model with netx's exponents (6 and 6):

- weights: the file's integers ``m = 64 x weight`` (8 bits, even);
- events (graded spikes): integers in *message units*, 1/64 of a value; ``m x event`` is then
  in *state units*, 1/4096, in which sigma, the activation, the delta encoder's
  reconstruction, the thresholds (``vThMant << 6``) and the biases (``bias << 6``) are kept;
- sigma-delta layer, each frame: ``sigma += W * events_in``; ``a = relu(sigma + bias)``;
  ``d = a - ref``; where ``|d| >= vth`` it sends ``d >> 6`` (a right shift: rounds down) and
  ``ref += event << 6``. The bits the shift drops stay in ``a - ref`` (the residual) and go
  out with a later event, as Lava's corrected model does;
- input layer: a delta encoder on ``2 weight x - weight + bias`` (netx's transform, in message
  units) of the uint8 frame ``x``, shifted to state units;
- output: ``sigma += W * events``; the Q-values are ``sigma / 4096`` plus the file's
  ``armnet_host_bias`` (netx's sigma output has no bias), in the file's scaled units;
  ``step`` divides them by ``armnet_q_scale`` to give the PyTorch network's units.

Arithmetic is int64 (the scaled states exceed the chip's 24 bits; ``peak_state_bits`` says by
how much). Convs use a strided window view (im2col without a copy) and one tensordot.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = ["NetxSim"]

STATE_EXP = 6  # message units -> state units: << 6


class NetxSim:
    """Runs a netx file frame by frame in fixed point.

    ``step(frame)``: ``frame`` uint8 ``[C, H, W]`` (grey levels, as the camera gives it; the
    file's ``input`` shape) -> Q-values ``[n_actions]`` float64 in the PyTorch network's units.
    ``scaled_q`` holds the last Q-values in the file's units (``q_scale`` times larger).
    ``events[i]``: the number of nonzero events layer ``i`` sent in the last frame.
    """

    def __init__(self, path: str | Path):
        import h5py

        self.layers: list[dict] = []
        with h5py.File(path, "r") as f:
            self.q_scale = float(f.attrs.get("armnet_q_scale", 1.0))
            group = f["layer"]
            for i in range(len(group)):
                self.layers.append(self._read(group[str(i)], i))
        self.in_shape = self.layers[0]["shape"]
        self.peak = 0  # the largest |sigma| so far, in state units, over all frames and resets
        self.reset()

    @staticmethod
    def _read(g, i: int) -> dict:
        kind = g["type"][0].decode("ascii")
        layer = {"type": kind, "shape": tuple(int(v) for v in g["shape"][()])}
        if kind in ("conv", "dense"):
            layer["weight"] = g["weight"][()].astype(np.int64)
            # Without a bias dataset the neuron has none.
            n_out = layer["weight"].shape[0]
            layer["bias"] = (g["bias"][()].astype(np.int64) if "bias" in g else np.zeros(n_out, np.int64)) << STATE_EXP
            layer["sigma_output"] = "sigma_output" in g["neuron"]
            layer["host_bias"] = np.asarray(g.attrs.get("armnet_host_bias", np.zeros(n_out)), dtype=np.float64)
        if kind == "conv":
            layer["stride"] = tuple(int(v) for v in g["stride"][()])
            layer["padding"] = tuple(int(v) for v in g["padding"][()])
            if tuple(g["dilation"][()]) != (1, 1) or int(g["groups"][()]) != 1:
                raise ValueError(f"layer {i}: dilation {tuple(g['dilation'][()])} and groups {int(g['groups'][()])} "
                                 "are not supported: expected (1, 1) and 1")
            layer["bias"] = layer["bias"].reshape(-1, 1, 1)  # per channel
        if kind == "input":
            layer["weight"], layer["bias"] = int(g["weight"][()]), int(g["bias"][()])
        if kind in ("input", "conv", "dense") and not layer.get("sigma_output"):
            layer["vth"] = int(g["neuron/vThMant"][()]) << STATE_EXP
        if kind not in ("input", "conv", "dense", "flatten"):
            raise ValueError(f"layer {i}: type {kind!r} is not supported: expected input, conv, dense or flatten")
        return layer

    def reset(self) -> None:
        """The zero state: sigma, reconstructions and the output's sum all 0."""
        self.state = [{"sigma": 0, "ref": 0} for _ in self.layers]
        self.events = [0] * len(self.layers)
        self.scaled_q = None

    @property
    def peak_state_bits(self) -> int:
        """Bits (with sign) the largest |sigma| so far needed, in 1/4096 units (Loihi 2 has 24)."""
        return int(self.peak).bit_length() + 1

    def _delta(self, i: int, a: np.ndarray) -> np.ndarray:
        """Delta encoder of layer ``i`` on ``a`` (state units) -> events (message units)."""
        st, vth = self.state[i], self.layers[i]["vth"]
        d = a - st["ref"]
        events = np.where(np.abs(d) >= vth, d >> STATE_EXP, 0)
        st["ref"] = st["ref"] + (events << STATE_EXP)
        self.events[i] = int(np.count_nonzero(events))
        return events

    @staticmethod
    def _conv(layer: dict, x: np.ndarray) -> np.ndarray:
        """``[C_in, H, W]`` events -> ``[C_out, H', W']``: a cross-correlation, as PyTorch's."""
        w = layer["weight"]
        (ph, pw), (sh, sw) = layer["padding"], layer["stride"]
        if ph or pw:
            x = np.pad(x, ((0, 0), (ph, ph), (pw, pw)))
        windows = sliding_window_view(x, w.shape[2:], axis=(1, 2))[:, ::sh, ::sw]  # [C_in, H', W', kH, kW]
        return np.tensordot(w, windows, axes=([1, 2, 3], [0, 3, 4]))

    def step(self, frame: np.ndarray) -> np.ndarray:
        """One frame ``[C, H, W]`` uint8 -> Q-values ``[n_actions]`` (PyTorch's units)."""
        frame = np.asarray(frame)
        if frame.shape != self.in_shape or frame.dtype != np.uint8:
            raise ValueError(f"frame must be uint8 {list(self.in_shape)}, got {frame.dtype} {list(frame.shape)}")
        x = None
        for i, layer in enumerate(self.layers):
            kind = layer["type"]
            if kind == "input":
                message = 2 * layer["weight"] * frame.astype(np.int64) - layer["weight"] + layer["bias"]
                x = self._delta(i, message << STATE_EXP)
            elif kind == "flatten":
                x = x.reshape(-1)
            else:
                st = self.state[i]
                st["sigma"] = st["sigma"] + (self._conv(layer, x) if kind == "conv" else layer["weight"] @ x)
                self.peak = max(self.peak, int(np.abs(st["sigma"]).max()))
                if layer["sigma_output"]:
                    self.scaled_q = st["sigma"] / float(1 << (2 * STATE_EXP)) + layer["host_bias"]
                    return self.scaled_q / self.q_scale
                x = self._delta(i, np.maximum(st["sigma"] + layer["bias"], 0))
        raise ValueError("the file has no sigma output layer: expected the last layer to have neuron/sigma_output")
