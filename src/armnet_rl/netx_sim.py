"""A fixed-point reference simulator of a netx file, in numpy: what Lava computes, bit for bit.

It reads only the HDF5 file (``armnet_rl.export.export_netx`` writes one; the layout is lava-dl
netx's: input, conv, flatten and dense layers with SDNN neurons and a sigma output) and never
calls the PyTorch layers, so comparing it with them checks the export, the weight scaling and
the fixed-point rounding; ``tools/check_lava.py`` compares it with Lava itself.

The arithmetic is that of the process models lava-dl netx 0.6 builds (lava-nc 0.10, the
``fixed_pt`` models; spike_exp = state_exp = 6):

- weights: the file's integers ``m = 64 x weight`` (8 bits, even);
- states (sigma, activation, residue) in *state units*, value x 4096; thresholds and biases
  are the file's values shifted left by 12; events (graded spikes) in *message units*, value x
  64: ``m x event`` is in state units again;
- input (``Delta``): ``a = frame << 12`` (the frame's integers are the values, grey levels);
  ``d = a - act + residue``; where ``|d| >= vth`` it sends ``d >> 6``, and the residue is 0,
  elsewhere it sends 0 and keeps ``d`` as residue; ``act = a``. The bits the shift drops are
  lost (Lava's model carries only what did not fire), so a receiver's sum may trail by them;
- sigma-delta layer: ``sigma += W * events_in``; ``act = relu(sigma + bias)``; the same delta
  rule on ``act``;
- conv synapses: the cross-correlation of the events, wrapped to 24 bits (Lava's conv clamps
  its output so); dense synapses: netx's weight optimisation (a left shift and a matching
  negative exponent) in int32; everything else wraps as Lava's int32 arrays do. ``overflows``
  counts the values that wrapped (a file whose states need more bits than that computes
  garbage in Lava, and so here);
- output (``Sigma``): ``sigma += W * events``; the Q-values are ``sigma / 4096`` plus the file's
  ``armnet_host_bias`` (netx's sigma output has no bias), in the file's scaled units.

Two clocks. ``step(frame)`` runs one frame through every layer at once, state carried, as the
PyTorch network and the robot's controller do: the per-frame network. ``tick(frame)`` is one
Lava time step: each synapse delivers what it computed on the previous step, so a frame's
Q-values come out ``delay`` ticks later (one per synapse layer, 5 for ArmNet) and, after a
reset, a hidden layer already sends its ``relu(bias)`` on the ticks before the frame reaches
it; ``tick`` reproduces Lava's output on every step. The two agree except where that early bias
event rounds differently from the one it is part of in ``step``.

Arithmetic is int64, with Lava's wrap-arounds applied where Lava has them; ``peak_state_bits``
says how many bits the largest |sigma| (before any wrap) needed, against Loihi 2's 24.
"""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .errors import ConfigError

__all__ = ["NetxSim", "STATE_EXP", "VALUE_SHIFT"]

STATE_EXP = 6  # state units -> message units: >> 6 (netx's state_exp)
VALUE_SHIFT = 12  # value -> state units: << spike_exp + state_exp
CONV_BITS = 24  # Lava's fixed-point conv wraps its output to 24 bits
INT_BITS = 32  # Lava's state arrays are int32


def _dense_shift(weight: np.ndarray) -> int:
    """The left shift netx's ``optimize_weight_bits`` gives a dense layer's weights (its exponent is minus it)."""
    wmax, wmin = int(weight.max()), int(weight.min())
    if wmax < 0:
        scale, signed = -256 / wmin, 0
    elif wmin >= 0:
        scale, signed = (255 / wmax if wmax > 0 else 1.0), 0
    else:
        scale, signed = min(127 / wmax, -128 / wmin), 1
    return int(np.floor(np.log2(scale))) + signed


class NetxSim:
    """Runs a netx file frame by frame (``step``) or Lava time step by time step (``tick``), in fixed point.

    ``step(frame)`` / ``tick(frame)``: ``frame`` uint8 ``[C, H, W]`` (grey levels, as the camera
    gives it; the file's ``input`` shape) -> Q-values ``[n_actions]`` float64 in the PyTorch
    network's units (for ``tick``: those of the frame ``delay`` ticks back). ``scaled_q`` holds
    the last Q-values in the file's units (``q_scale`` times larger), ``sigma_q`` the output's
    raw sum (state units, what Lava's output port sends). ``events[i]``: the number of nonzero
    events layer ``i`` sent in the last step or tick. ``reset()`` starts from the zero state.
    """

    def __init__(self, path: str | Path):
        self.layers: list[dict] = []
        with h5py.File(path, "r") as f:
            self.q_scale = float(f.attrs.get("armnet_q_scale", 1.0))
            group = f["layer"]
            for i in range(len(group)):
                self.layers.append(self._read(group[str(i)], i))
        if not self.layers[-1].get("sigma_output"):
            raise ConfigError("the file has no sigma output layer: expected the last layer to have neuron/sigma_output")
        self.in_shape = self.layers[0]["shape"]
        self.delay = sum(layer["type"] in ("conv", "dense") for layer in self.layers)
        self.peak = 0  # the largest |sigma| so far, in state units, over all frames and resets
        self.overflows = 0  # values that wrapped (Lava's int32 states, its conv's 24 bits)
        self.reset()

    @staticmethod
    def _read(g, i: int) -> dict:
        kind = g["type"][0].decode("ascii")
        if kind not in ("input", "conv", "dense", "flatten"):
            raise ConfigError(f"layer {i}: type {kind!r} is not supported: expected input, conv, dense or flatten")
        layer = {"type": kind, "shape": tuple(int(v) for v in g["shape"][()])}
        if kind in ("conv", "dense"):
            layer["weight"] = g["weight"][()].astype(np.int64)
            n_out = layer["weight"].shape[0]
            # Without a bias dataset the neuron has none.
            layer["bias"] = (g["bias"][()].astype(np.int64) if "bias" in g else np.zeros(n_out, np.int64)) << VALUE_SHIFT
            layer["sigma_output"] = "sigma_output" in g["neuron"]
            layer["host_bias"] = np.asarray(g.attrs.get("armnet_host_bias", np.zeros(n_out)), dtype=np.float64)
        if kind == "dense":
            layer["shift"] = _dense_shift(layer["weight"])
        if kind == "conv":
            layer["stride"] = tuple(int(v) for v in g["stride"][()])
            layer["padding"] = tuple(int(v) for v in g["padding"][()])
            if tuple(g["dilation"][()]) != (1, 1) or int(g["groups"][()]) != 1:
                raise ConfigError(f"layer {i}: dilation {tuple(g['dilation'][()])} and groups {int(g['groups'][()])} "
                                 "are not supported: expected (1, 1) and 1")
            layer["bias"] = layer["bias"].reshape(-1, 1, 1)  # per channel
        if kind == "input" and ("weight" in g or "bias" in g):
            raise ConfigError(f"layer {i}: an input weight/bias (netx's unused input transform) is not supported: "
                             "the input neuron is fed the frame's integers as they are (re-export the file)")
        if kind == "input" or (kind in ("conv", "dense") and not layer["sigma_output"]):
            layer["vth"] = int(g["neuron/vThMant"][()]) << VALUE_SHIFT
        return layer

    def reset(self) -> None:
        """The zero state: sigmas, activations, residues, the output's sum and the synapses' pending sums all 0."""
        zeros = [np.zeros(layer["shape"], np.int64) for layer in self.layers]
        self.state = [{"sigma": z, "act": z, "residue": z} for z in zeros]
        self.pending = zeros  # tick: what each synapse delivers on the next tick (never changed in place)
        self.events = [0] * len(self.layers)
        self.scaled_q = None
        self.sigma_q = None

    @property
    def peak_state_bits(self) -> int:
        """Bits (with sign) the largest |sigma| so far needed, in 1/4096 units (Loihi 2 has 24)."""
        return int(self.peak).bit_length() + 1

    def _wrap(self, x, bits: int = INT_BITS):
        """``x`` wrapped into a signed ``bits``-bit integer, as Lava's arrays wrap; counts what wrapped."""
        half = 1 << (bits - 1)
        outside = np.count_nonzero((x < -half) | (x >= half))
        if outside:
            self.overflows += int(outside)
            x = (x + half) % (1 << bits) - half
        return x

    def _delta(self, i: int, act: np.ndarray) -> np.ndarray:
        """Lava's delta rule on layer ``i``'s new activation (state units) -> events (message units)."""
        st, vth = self.state[i], self.layers[i]["vth"]
        d = self._wrap(act - st["act"] + st["residue"])
        fire = np.abs(d) >= vth
        st["residue"] = np.where(fire, 0, d)
        st["act"] = act
        events = np.where(fire, d, 0) >> STATE_EXP  # rounds down; the dropped bits are lost
        self.events[i] = int(np.count_nonzero(events))
        return events

    def _synapse(self, layer: dict, x: np.ndarray) -> np.ndarray:
        """Events of the layer below -> this layer's dendritic sum (state units)."""
        w = layer["weight"]
        if layer["type"] == "dense":
            s = layer["shift"]
            return self._wrap((w @ x) << s) >> s if s > 0 else self._wrap(w @ x)
        (ph, pw), (sh, sw) = layer["padding"], layer["stride"]
        if ph or pw:
            x = np.pad(x, ((0, 0), (ph, ph), (pw, pw)))
        windows = sliding_window_view(x, w.shape[2:], axis=(1, 2))[:, ::sh, ::sw]  # [C_in, H', W', kH, kW]
        return self._wrap(np.tensordot(w, windows, axes=([1, 2, 3], [0, 3, 4])), CONV_BITS)

    def _neuron(self, i: int, inc) -> np.ndarray | None:
        """Layer ``i``'s neuron on its dendritic sum: its events, or None for the sigma output (sets the Q-values)."""
        layer, st = self.layers[i], self.state[i]
        st["sigma"] = self._wrap(st["sigma"] + inc)
        self.peak = max(self.peak, int(np.abs(st["sigma"]).max()))
        if layer["sigma_output"]:
            self.sigma_q = st["sigma"]
            self.scaled_q = self.sigma_q / float(1 << VALUE_SHIFT) + layer["host_bias"]
            return None
        return self._delta(i, np.maximum(self._wrap(st["sigma"] + layer["bias"]), 0))

    def _input(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.shape != self.in_shape or frame.dtype != np.uint8:
            raise ConfigError(f"frame must be uint8 {list(self.in_shape)}, got {frame.dtype} {list(frame.shape)}")
        return self._delta(0, frame.astype(np.int64) << VALUE_SHIFT)

    def step(self, frame: np.ndarray) -> np.ndarray:
        """One frame ``[C, H, W]`` uint8 through all layers -> Q-values ``[n_actions]`` (PyTorch's units)."""
        x = self._input(frame)
        for i, layer in enumerate(self.layers[1:], 1):
            if layer["type"] == "flatten":
                x = x.reshape(-1)
                continue
            x = self._neuron(i, self._synapse(layer, x))
        return self.scaled_q / self.q_scale

    def tick(self, frame: np.ndarray) -> np.ndarray:
        """One Lava time step with ``frame`` at the input -> the output's Q-values now (PyTorch's units).

        Each neuron takes what its synapse computed on the previous tick (0 after a reset); the
        frame fed ``delay`` ticks ago is the latest the Q-values include.
        """
        x = self._input(frame)
        for i, layer in enumerate(self.layers[1:], 1):
            if layer["type"] == "flatten":
                x = x.reshape(-1)
                continue
            inc, self.pending[i] = self.pending[i], self._synapse(layer, x)
            x = self._neuron(i, inc)
        return self.scaled_q / self.q_scale
