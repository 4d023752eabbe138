"""Event-driven inference of a trained sigma-delta ArmNet: one frame at a time, in numpy.

What a neuromorphic chip does, on a CPU. Every layer keeps two things: the sums of its neurons
(the weighted events received so far) and its delta encoder's reference (what its receivers have
reconstructed). Layers pass *event lists* (unit indices and graded values), and a conv layer's
synapses compute only its *changed units*: the outputs whose receptive field received an event,
whose sums grow by the events under that field (a gather and a small matrix product). The
synaptic work therefore follows what changed, not the ANN's MACs. ``last_synops`` counts it as a
chip would (each event times its fan-out, what :class:`~armnet_rl.sdnn.ActivityCounter` counts);
the CPU computes each changed output's whole receptive field, a few times that, still far below
the dense layer. The neurons' activation and delta run over all of a layer's units, elementwise
(a few thousand floats, no synapses): on a CPU that is cheaper than picking the changed ones.

With motion compensation (``model.motion_compensation``), the camera's move shifts the input,
conv1 and conv2 references (4, 2, 1 px) and the conv sums they feed (2, 1, 1 px) before the
frame; the sums of the newly revealed output rows or columns are rebuilt from the shifted
reference (the ``conv*_fill`` cost of ``eval.json``), every other sum is carried as it is.

:class:`EventDrivenArmNet` computes what ``ArmNet`` computes step by step (the same Q-values up to
float rounding, which the tests bound), and exists for the controller's latency: the robot runs
one frame per decision, at batch 1, where a dense pass pays for every MAC and the event-driven
pass only for the events (``python -m armnet_rl.lab.bench deploy`` measures both).

Layout: channels last. A conv layer's units are ``[H * W, C]`` flattened (unit ``p * C + c`` for
position ``p = y * W + x``); its sums ``[H_out * W_out, C_out]``; frames come in ``[C, H, W]``
uint8 (40 x 40 px).
"""
from __future__ import annotations

import numpy as np
import torch

from .errors import ConfigError
from .models import SYNAPSES, ArmNet
from .sdnn import NO_MOVE, Conv, Delta

__all__ = ["EventDrivenArmNet"]

_CONVS = ("conv1", "conv2", "conv3")
#: The layer whose delta reference feeds each synapse layer.
_SENDER = {"conv1": "input", "conv2": "conv1", "conv3": "conv2", "dense1": "conv3", "output": "dense1"}


def _threshold(delta: Delta) -> float:
    th = delta.threshold
    return float(th.detach().clamp(min=0.0)) if isinstance(th, torch.Tensor) else float(th)


def _shift(a: np.ndarray, move: int, s: int) -> np.ndarray:
    """``a [H, W, ...]`` as the picture moves when the camera moves ``move`` by ``s`` px (as
    :func:`armnet_rl.sdnn.shift_frames`): the revealed strip is zero."""
    out = np.zeros_like(a)
    if move == 0:  # up: the picture moves down
        out[s:] = a[:-s]
    elif move == 1:
        out[:-s] = a[s:]
    elif move == 2:  # left: the picture moves right
        out[:, s:] = a[:, :-s]
    else:
        out[:, :-s] = a[:, s:]
    return out


class _ConvTables:
    """Index tables of one unpadded conv ``[H * W, C_in] -> [Ho * Wo, C_out]`` (kernel k, stride s).

    - ``targets [k*k, H*W]``: the output each input position reaches through each kernel offset,
      or ``Ho*Wo`` where that offset reaches none (a spare slot, never read).
    - ``patch [Ho*Wo, k*k*C_in]``: the input units under each output's receptive field, and
      ``weight [k*k*C_in, C_out]`` in the same order: ``sums[q] = inputs[patch[q]] @ weight``.
    - ``fan_out [H*W]``: synops of one event at each input position (outputs reached x C_out).
    """

    def __init__(self, weight: np.ndarray, in_hw: tuple[int, int], stride: int):
        c_out, c_in, k, _ = weight.shape
        H, W = in_hw
        Ho, Wo = (H - k) // stride + 1, (W - k) // stride + 1
        self.out_hw, self.c_in, self.c_out, self.n_out = (Ho, Wo), c_in, c_out, Ho * Wo
        y, x = np.divmod(np.arange(H * W), W)
        targets = np.full((k * k, H * W), Ho * Wo, dtype=np.int64)
        for ky in range(k):
            for kx in range(k):
                oy, ry = np.divmod(y - ky, stride)
                ox, rx = np.divmod(x - kx, stride)
                ok = (ry == 0) & (rx == 0) & (oy >= 0) & (oy < Ho) & (ox >= 0) & (ox < Wo)
                targets[ky * k + kx, ok] = oy[ok] * Wo + ox[ok]
        self.targets = targets
        self.fan_out = (targets < Ho * Wo).sum(0) * c_out
        oy, ox = np.divmod(np.arange(Ho * Wo), Wo)
        ky, kx, c = (a.ravel() for a in np.meshgrid(np.arange(k), np.arange(k), np.arange(c_in), indexing="ij"))
        self.patch = ((oy[:, None] * stride + ky) * W + ox[:, None] * stride + kx) * c_in + c
        self.weight = np.ascontiguousarray(weight.transpose(2, 3, 1, 0).reshape(k * k * c_in, c_out))
        self.revealed: list[np.ndarray] = []  # set by reveal()
        self.out_shift = 0

    def reveal(self, out_shift: int) -> None:
        """The outputs each move (0-3) reveals after a shift of ``out_shift`` output px."""
        (Ho, Wo), (rows, cols) = self.out_hw, np.divmod(np.arange(self.n_out), self.out_hw[1])
        self.out_shift = out_shift
        self.revealed = [np.flatnonzero(m) for m in
                         (rows < out_shift, rows >= Ho - out_shift, cols < out_shift, cols >= Wo - out_shift)]


class EventDrivenArmNet:
    """A trained sigma-delta :class:`~armnet_rl.models.ArmNet`, run event by event at batch 1.

    ``step(frame, move)`` takes one frame ``[C, H, W]`` uint8 and the camera's move just before
    it (0 up, 1 down, 2 left, 3 right, ``NO_MOVE``; used only with motion compensation) and
    returns the Q-values ``[n_actions]`` (float32). ``reset()`` starts from the zero state.
    ``last_synops`` holds the frame's synaptic operations per layer (events x fan-out; and
    ``conv*_fill`` for the rebuilt sums after a move), the count ``eval.json`` reports.

    The weights are the ones the network runs with (the 8-bit ones with ``quantize_weights``),
    read once; later changes to ``net`` are not seen.
    """

    def __init__(self, net: ArmNet):
        if net.kind != "sigma_delta":
            raise ConfigError(f"event-driven inference needs a sigma-delta ArmNet, got kind={net.kind!r}")
        with torch.no_grad():
            if net.quantize_weights:
                params = net.quantized_parameters()
            else:
                params = {n: {"weight": net.layers[n].synapse.weight, "bias": net.layers[n].synapse.bias} for n in SYNAPSES}
            f32 = {n: {k: v.detach().float().numpy().copy() for k, v in p.items()} for n, p in params.items()}
        self.motion_compensation = net.motion_compensation
        self.in_shape = (net.in_channels, net.image_size, net.image_size)
        self.dense_activation = net.dense_activation
        self.thresholds = {"input": _threshold(net.layers["input"].delta)}
        self.thresholds.update({n: _threshold(net.layers[n].neuron.delta) for n in (*_CONVS, "dense1")})
        if net.quantize_weights:  # as ArmNet's forward: the thresholds on the netx file's grid
            with torch.no_grad():
                self.thresholds = {n: float(th) for n, th in net.quantized_thresholds().items()}
        self.bias = {n: f32[n]["bias"] for n in SYNAPSES}
        self.tables: dict[str, _ConvTables] = {}
        shape = self.in_shape
        for n in _CONVS:
            layer: Conv = net.layers[n]
            self.tables[n] = _ConvTables(f32[n]["weight"], shape[1:], layer.synapse.stride[0])
            shape = layer.out_shape(shape)
        # dense1 reads conv3's units channels last; ArmNet flattens them channels first.
        c, h, w = shape
        order = np.arange(c * h * w).reshape(c, h * w).T.ravel()  # channels-last unit -> channels-first index
        self.dense_t = {"dense1": np.ascontiguousarray(f32["dense1"]["weight"].T[order]),  # [F_in, F_out]
                        "output": np.ascontiguousarray(f32["output"]["weight"].T)}
        # Motion compensation: each reference's shift in its own px, and each conv sum's.
        self.ref_shift = {"input": net.move_px, "conv1": net.move_px // 2, "conv2": net.move_px // 4}
        for n in _CONVS:
            self.tables[n].reveal(self.ref_shift[_SENDER[n]] // net.layers[n].synapse.stride[0])
        self.reset()

    def reset(self) -> None:
        """The zero state: every reference and every sum zero (as after ``ArmNet``'s reset)."""
        C, H, W = self.in_shape
        self.refs = {"input": np.zeros((H, W, C), np.float32)}
        self.sums = {}
        for n, t in self.tables.items():
            self.refs[n] = np.zeros((*t.out_hw, t.c_out), np.float32)
            self.sums[n] = np.zeros((*t.out_hw, t.c_out), np.float32)
        self.refs["dense1"] = np.zeros(self.dense_t["dense1"].shape[1], np.float32)
        self.sums["dense1"] = np.zeros(self.dense_t["dense1"].shape[1], np.float32)
        self.sums["output"] = np.zeros(self.dense_t["output"].shape[1], np.float32)
        self.last_synops: dict[str, float] = {}

    # ----- one frame ---------------------------------------------------------------------
    def step(self, frame: np.ndarray, move: int = NO_MOVE) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.shape != self.in_shape or frame.dtype != np.uint8:
            raise ConfigError(f"frame must be {list(self.in_shape)} uint8, got shape {list(frame.shape)} dtype {frame.dtype}")
        if move not in (NO_MOVE, 0, 1, 2, 3):
            raise ConfigError(f"move must be -1 (none) or 0-3 (up, down, left, right), got {move!r}")
        synops: dict[str, float] = {}
        if self.motion_compensation and move != NO_MOVE:
            self._compensate(move, synops)
        # As ArmNet: a division (so that thresholds at whole grey levels compare alike), channels last.
        x = frame.transpose(1, 2, 0).astype(np.float32) / np.float32(255.0)
        d = (x - self.refs["input"]).reshape(-1)
        idx = np.flatnonzero(np.abs(d) >= self.thresholds["input"])
        val = d[idx]
        self.refs["input"].reshape(-1)[idx] += val
        for n in _CONVS:
            idx, val = self._conv(n, idx, val, synops)
        idx, val = self._dense("dense1", idx, val, synops)
        synops["output"] = float(idx.size * self.dense_t["output"].shape[1])
        if idx.size:
            self.sums["output"] += val @ self.dense_t["output"][idx]
        self.last_synops = synops
        return self.sums["output"] + self.bias["output"]

    def _fire(self, name: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The neurons of a layer: activation of the sums with bias ``z``, delta against the
        reference (updated here); returns the events (flat unit indices, values)."""
        act = np.tanh(z) if name == "dense1" and self.dense_activation == "tanh" else np.maximum(z, 0.0)
        ref = self.refs[name].reshape(-1)
        d = act.reshape(-1) - ref
        idx = np.flatnonzero(np.abs(d) >= self.thresholds[name])
        val = d[idx]
        ref[idx] += val
        return idx, val

    def _conv(self, name, idx, val, synops) -> tuple[np.ndarray, np.ndarray]:
        """Events ``(idx, val)`` of the sender's units in; this layer's events out."""
        t = self.tables[name]
        sums = self.sums[name].reshape(t.n_out, t.c_out)
        if idx.size:
            pos = idx // t.c_in
            changed = np.zeros(t.n_out + 1, bool)
            changed[t.targets[:, pos]] = True
            changed[t.n_out] = False
            touched = np.flatnonzero(changed)  # the outputs whose receptive field got an event
            inputs = np.zeros(t.targets.shape[1] * t.c_in, np.float32)
            inputs[idx] = val
            sums[touched] += inputs[t.patch[touched]] @ t.weight
            synops[name] = float(t.fan_out[pos].sum())
        else:
            synops[name] = 0.0
        return self._fire(name, sums + self.bias[name])

    def _dense(self, name, idx, val, synops) -> tuple[np.ndarray, np.ndarray]:
        w = self.dense_t[name]
        synops[name] = float(idx.size * w.shape[1])
        if idx.size:
            self.sums[name] += val @ w[idx]
        return self._fire(name, self.sums[name] + self.bias[name])

    def _compensate(self, move: int, synops: dict) -> None:
        """Shift the references and the conv sums by the move; rebuild the revealed sums."""
        for n, s in self.ref_shift.items():
            self.refs[n] = _shift(self.refs[n], move, s)
        for n, t in self.tables.items():
            sums = _shift(self.sums[n], move, t.out_shift)
            q = t.revealed[move]
            patches = self.refs[_SENDER[n]].reshape(-1)[t.patch[q]]
            sums.reshape(t.n_out, t.c_out)[q] = patches @ t.weight
            self.sums[n] = sums
            synops[f"{n}_fill"] = float(np.count_nonzero(patches) * t.c_out)
