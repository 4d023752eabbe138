"""ArmNet: the paper's Q-network, as a plain ANN or as a sigma-delta network, from one definition.

Layers (3x3 kernels, no padding; 40 x 40 input): conv 24 stride 2 (-> 19 x 19), conv 36
stride 2 (-> 9 x 9), conv 36 stride 1 (-> 7 x 7), flatten 1764, dense 100, dense 4 (Q-values).
ReLU after the convs, TanH after dense 100 (the paper's), or ReLU there too
(``dense_activation="relu"``: the variant Lava-DL netx can deploy, whose sigma-delta neurons are
ReLU only; see ``armnet_rl.export.export_netx``). 197,088 parameters, 1,612,120 MACs per RGB frame.

``ArmNet(kind="ann")`` and ``ArmNet(kind="sigma_delta", threshold=0.5)`` build the same modules
(``layers.conv1.synapse.weight``, ...), so a ``state_dict`` loads from one kind into the other.
Only a *learnable* threshold adds parameters (``layers.<name>.[neuron.]delta.threshold``); load
an ANN's ``state_dict`` into such a network with ``strict=False``.

``quantize_weights=True`` (quantisation-aware training, as slayer's ``pre_hook_fx``) runs the
forward pass with every weight and bias fake-quantised as the netx export stores them
(:meth:`ArmNet.quantized_parameters`), with a straight-through gradient; it adds no parameters.

``motion_compensation=True`` (ego-motion-compensated sigma-delta, beyond the paper): the camera's
move between two frames is known (the controller commanded it) and shifts the picture by
``move_px`` whole pixels, ``move_px / 2`` after conv1 and ``move_px / 4`` after conv2. Before each
frame, every reconstruction that feeds a conv layer (the input's, conv1's and conv2's delta
references) is shifted by the move in its own pixels, the newly revealed strip set to zero, and
the sums of the receiving layers follow. The deltas are then taken against the shifted picture,
so only the revealed strip and what truly changed send events. conv3's reference, which feeds the
dense layer, is not shifted: a dense layer has no geometry to shift. With threshold 0 the network
still computes exactly the ANN on every frame; it assumes a camera that moves by the commanded
amount (when it does not, the deltas send the difference, at a cost in events).

``local_norm_px=K`` (beyond the paper): before the first layer, each pixel less the mean of its
``K x K`` neighbourhood, over that neighbourhood's standard deviation (:func:`local_contrast_norm`).
A frame's contrast, exposure and light falling across it (a dim, hazy or unevenly lit panel)
then divide out, where without it the network has to learn each of them from augmentation. The
input layer then sees values mostly within -3..3 (its threshold is in those units), and a camera move
changes the normalised frame where it changes the frame plus ``K // 2`` px around that. The netx
export refuses it: the chip's input layer takes the camera's grey levels.
"""
from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .errors import ConfigError
from .sdnn import (NO_MOVE, WEIGHT_MANT, ActivityCounter, Conv, Dense, EventCost, Flatten, Input, Output, State,
                   NETX_MAX_VALUE_SCALE, bias_value, fake_quantize, threshold_value, revealed_fan_in, shift_frames, weight_factor, weight_mantissa,
                   changes, straight_through)

KINDS = ("ann", "sigma_delta")
DENSE_ACTIVATIONS = ("tanh", "relu")
#: The layers with a synapse (weights and bias), in order.
SYNAPSES = ("conv1", "conv2", "conv3", "dense1", "output")
#: The netx scaling's input factor: the network sees pixels p / 255; the file, grey levels p.
INPUT_SCALE = 255.0
#: Added to the local standard deviation of :func:`local_contrast_norm` (pixels in [0, 1]): texture
#: of 2 grey levels or less stays small instead of being blown up to the size of an edge.
LOCAL_NORM_EPS = 2.0 / 255.0


def _box_sums(x: Tensor, size: int) -> Tensor:
    """Sums of ``x`` ``[N, C, H, W]`` over the ``size x size`` window around each pixel, the part
    inside the frame: a box is separable, so a row of ones and then a column of ones, per channel
    (4x faster on a CPU than ``avg_pool2d`` over the square)."""
    c, pad = x.shape[1], size // 2
    row = torch.ones(c, 1, 1, size, dtype=x.dtype, device=x.device)
    x = F.conv2d(x, row, padding=(0, pad), groups=c)
    return F.conv2d(x, row.transpose(2, 3), padding=(pad, 0), groups=c)


def local_contrast_norm(x: Tensor, size: int) -> Tensor:
    """Local contrast normalisation of frames ``[N, C, H, W]`` (pixels in [0, 1]): each pixel less
    the mean of its ``size x size`` neighbourhood (per channel), over the neighbourhood's standard
    deviation (the channels' variances averaged, so colour stays) plus :data:`LOCAL_NORM_EPS`. At
    the border the neighbourhood is the part inside the frame. Invariant to ``a * x + b`` where the
    local deviation is well above ``LOCAL_NORM_EPS / a``, and so, nearly, to light that varies
    slowly across ``size`` px."""
    count = _box_sums(torch.ones_like(x[:1, :1]), size)
    mean, square = (_box_sums(torch.cat([x, x * x], dim=1), size) / count).chunk(2, dim=1)
    var = (square - mean * mean).mean(dim=1, keepdim=True).clamp_min(0.0)
    return (x - mean) / (var.sqrt() + LOCAL_NORM_EPS)


def _synapse(layer, x: Tensor, weight: Tensor) -> Tensor:
    """A synapse block's linear map, without bias, on ``[B, T, ...]`` or one step ``[B, ...]``."""
    if isinstance(layer, Conv):
        if x.ndim == 5:
            return F.conv2d(x.flatten(0, 1), weight, None, layer.synapse.stride).unflatten(0, x.shape[:2])
        return F.conv2d(x, weight, None, layer.synapse.stride)
    return F.linear(x, weight)


class ArmNet(nn.Module):
    """The paper's ArmNet, as an ANN (``kind="ann"``) or a sigma-delta network (``"sigma_delta"``).

    Args:
        kind: ``"ann"`` or ``"sigma_delta"``.
        in_channels: 3 (RGB) or 1 (grey).
        image_size: frame height = width in pixels (40 in the paper).
        n_actions: number of Q-values (4).
        threshold: sigma-delta threshold of every delta encoder (paper: 0.5), in the units of
            what it encodes (activations; the input layer sees pixels in [0, 1]).
        input_threshold: threshold of the input layer if it should differ; ``None``: ``threshold``.
        learnable_threshold: train one scalar threshold per delta encoder (sigma-delta only).
        scale_grad, tau_grad: the learnable threshold's surrogate gradient (paper: scale 1.5).
        dense_activation: ``"tanh"`` (the paper) or ``"relu"`` after dense 100. With ReLU every
            hidden activation is positively homogeneous, which the netx export needs. The
            ``state_dict`` is the same either way, so weights load across, but a net trained
            with one activation computes something else with the other.
        motion_compensation: shift the delta references by the camera's move before each frame
            (sigma-delta only; see the module doc). ``forward`` then takes ``moves``.
        move_px: the camera's move in input pixels (4: a tenth of a 40 px view); a multiple of 4,
            so that it stays a whole number of pixels after both stride-2 convs.
        reference_state: the state is the delta references alone, and each sum is recomputed
            from the sender's reference with the current weights (the compensated path, without
            shifting; implied by ``motion_compensation``). With fixed weights it is the same
            network (linearity); a stored state then stays valid when the weights change, where
            stored running sums would hold what the older weights summed (see
            ``agent.StoredStateQNet``).
        quantize_weights: quantisation-aware training: every forward pass (sigma-delta and plain)
            uses the weights and biases the netx export will store (8-bit weights per layer,
            :meth:`quantized_parameters`), with a straight-through gradient to the float
            parameters, which stay the ones trained and saved. The ``state_dict`` is unchanged.
            With ``dense_activation="relu"`` the exported file then computes this network.
        netx_value_scale: the netx file's largest value scale (:meth:`netx_factors`), which the
            export and ``quantize_weights`` share: lower it when the states overflow 24 bits.
        local_norm_px: ``None`` (the paper: pixels / 255) or an odd size ``K`` (px, 3 to
            ``image_size``): frames go through :func:`local_contrast_norm` over ``K x K`` first.

    ``forward(frames, state=None, reset=None, *, counter=None) -> (q, new_state)``:

    - ``frames``: ``[B, T, C, H, W]``, uint8 in [0, 255] (divided by 255 here) or float in [0, 1].
    - ``q``: ``[B, T, n_actions]``, the Q-values after every step. The ANN processes each frame on
      its own; the sigma-delta network runs the steps in order, from ``state``.
    - ``state``: ``None`` (the zero state) or a dict with the tensors named in
      ``state_names``, each ``[B, *state_shapes()[name]]``. The ANN has no state (``{}``).
    - ``reset``: optional bool ``[B, T]``; the network starts from the zero state at those steps.
    - ``counter``: an ``ActivityCounter`` to record events and synaptic operations into. For the
      ANN, "events" are the nonzero inputs of each layer (what a zero-skipping ANN would compute)
      and every frame counts as a first frame.
    - ``moves``: with ``motion_compensation``, int ``[B, T]``: the camera's move just before each
      frame (0 up, 1 down, 2 left, 3 right; ``NO_MOVE`` = -1 for none); ``None``: no moves.
    - ``cost``: an ``EventCost`` that sums the events' L1 cost (with gradient) for a sparsity loss,
      in a pass that trains the weights only (autograd on and the weights requiring gradient).
    - ``grad_last_only``: only the last step's Q will be back-propagated (the earlier steps'
      values carry no gradient): from the zero state, the backward pass then runs on the last
      step alone, a ``T``-th of the work, with the same gradient.
    """

    def __init__(
        self,
        kind: str = "ann",
        *,
        in_channels: int = 3,
        image_size: int = 40,
        n_actions: int = 4,
        threshold: float = 0.5,
        input_threshold: float | None = None,
        learnable_threshold: bool = False,
        scale_grad: float = 1.5,
        tau_grad: float = 1.0,
        dense_activation: str = "tanh",
        quantize_weights: bool = False,
        netx_value_scale: float = NETX_MAX_VALUE_SCALE,
        motion_compensation: bool = False,
        move_px: int = 4,
        reference_state: bool = False,
        local_norm_px: int | None = None,
    ):
        super().__init__()
        if kind not in KINDS:
            raise ConfigError(f"kind must be one of {KINDS}, got {kind!r}")
        if dense_activation not in DENSE_ACTIVATIONS:
            raise ConfigError(f"dense_activation must be one of {DENSE_ACTIVATIONS}, got {dense_activation!r}")
        if kind == "ann" and learnable_threshold:
            raise ConfigError("learnable_threshold=True needs kind='sigma_delta', got kind='ann'")
        if kind == "ann" and motion_compensation:
            raise ConfigError("motion_compensation=True needs kind='sigma_delta', got kind='ann'")
        if kind == "ann" and reference_state:
            raise ConfigError("reference_state=True needs kind='sigma_delta', got kind='ann'")
        if motion_compensation and (isinstance(move_px, bool) or not isinstance(move_px, int) or move_px < 4 or move_px % 4):
            raise ConfigError(f"motion_compensation needs a move of a whole multiple of 4 input px (two stride-2 convs), got move_px={move_px!r}")
        if in_channels < 1:
            raise ConfigError(f"in_channels must be >= 1, got {in_channels!r}")
        if image_size < 15:  # the smallest frame that leaves the last conv a 1 x 1 output
            raise ConfigError(f"image_size must be >= 15 for ArmNet's three unpadded convs, got {image_size!r}")
        if local_norm_px is not None and (isinstance(local_norm_px, bool) or not isinstance(local_norm_px, int)
                                          or local_norm_px < 3 or local_norm_px % 2 == 0 or local_norm_px > image_size):
            raise ConfigError(f"local_norm_px must be null or an odd number of px from 3 to image_size={image_size}, "
                              f"got {local_norm_px!r}")
        self.local_norm_px = local_norm_px
        self.kind = kind
        self.in_channels = in_channels
        self.image_size = image_size
        self.n_actions = n_actions
        self.threshold = float(threshold)
        self.dense_activation = dense_activation
        self.quantize_weights = bool(quantize_weights)
        if not (isinstance(netx_value_scale, (int, float)) and math.isfinite(netx_value_scale) and netx_value_scale > 0):
            raise ConfigError(f"netx_value_scale must be a finite number > 0, got {netx_value_scale!r}")
        self.netx_value_scale = float(netx_value_scale)
        self.motion_compensation = bool(motion_compensation)
        self.reference_state = bool(reference_state) or self.motion_compensation
        self.move_px = int(move_px)
        delta = dict(learnable=learnable_threshold, scale_grad=scale_grad, tau_grad=tau_grad)
        th_in = self.threshold if input_threshold is None else float(input_threshold)

        layers: dict[str, nn.Module] = {
            "input": Input(th_in, **delta),
            "conv1": Conv(in_channels, 24, 3, 2, activation=nn.ReLU(), threshold=threshold, **delta),
            "conv2": Conv(24, 36, 3, 2, activation=nn.ReLU(), threshold=threshold, **delta),
            "conv3": Conv(36, 36, 3, 1, activation=nn.ReLU(), threshold=threshold, **delta),
            "flatten": Flatten(),
        }
        shape = (in_channels, image_size, image_size)
        for layer in layers.values():
            shape = layer.out_shape(shape)  # 1764 for 40 x 40 frames
        dense_act = nn.Tanh() if dense_activation == "tanh" else nn.ReLU()
        layers["dense1"] = Dense(shape[0], 100, activation=dense_act, threshold=threshold, **delta)
        layers["output"] = Output(100, n_actions)
        self.layers = nn.ModuleDict(layers)
        self._state_names = () if kind == "ann" else tuple(f"{n}_{p}" for n, layer in layers.items() for p in layer.state_names)
        if self.reference_state:
            # The compensated path computes every sum from the sender's reference (linearity), so
            # its state is the references alone: 18,244 floats for RGB 40 x 40, not 31,692.
            self._state_names = tuple(n for n in self._state_names if n.endswith("_ref"))
        # Motion compensation: the references shifted before each frame, by how many of their px;
        # and for each conv layer fed by one, how many revealed outputs each input feeds (the cost
        # of rebuilding their sums, counted by _count_fill).
        self._mc_shifts = {"input": self.move_px, "conv1": self.move_px // 2, "conv2": self.move_px // 4}
        self._fill_fan_in: dict[str, Tensor] = {}
        if self.motion_compensation:
            shape = (in_channels, image_size, image_size)
            for sender, name in (("input", "conv1"), ("conv1", "conv2"), ("conv2", "conv3")):
                conv, out = self.layers[name], self.layers[name].out_shape(shape)
                out_shift = self._mc_shifts[sender] // conv.synapse.stride[0]
                self._fill_fan_in[name] = revealed_fan_in(shape[1:], out[1:], conv.synapse.kernel_size[0],
                                                          conv.synapse.stride[0], out_shift)
                shape = out
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Variance-preserving init: normal weights of std ``gain / sqrt(fan_in)``, zero biases.

        Gains: sqrt(2) before ReLU (He; dense 1 too in the ReLU variant), 5/3 before TanH, 1 for
        the Q-values. Each layer's
        activations then keep the size of its input. PyTorch's default init shrinks them about
        2.5x per layer, which leaves a sigma-delta net at threshold 0.5 dead at the start (no
        events past conv2, no gradient for the last weights). Both kinds share this init.
        """
        dense_gain = 5 / 3 if self.dense_activation == "tanh" else math.sqrt(2)
        gains = {"conv1": math.sqrt(2), "conv2": math.sqrt(2), "conv3": math.sqrt(2), "dense1": dense_gain, "output": 1.0}
        for name, gain in gains.items():
            synapse = self.layers[name].synapse
            nn.init.normal_(synapse.weight, 0.0, gain / math.sqrt(synapse.weight[0].numel()))
            nn.init.zeros_(synapse.bias)

    # ----- 8-bit weights ------------------------------------------------------------------
    def netx_factors(self, max_value_scale: float | None = None) -> dict[str, tuple[Tensor, Tensor]]:
        """The netx export's positive factors ``{layer: (k, c)}``, float64 0-dim tensors, no grad.

        Layer l's weights are multiplied by ``k_l`` and its values (bias, threshold, states) by
        ``c_l = c_{l-1} k_l`` (``c_input = 255``: the input works in grey levels). ``k_l`` is the
        largest factor that keeps the layer's largest |weight| in the 8-bit range,
        ``(254/64) / max|W_l|``, *and* ``c_l <= max_value_scale``: netx has no per-layer weight
        exponent, so every factor above 1 multiplies the values of all later layers, and
        full-range factors made the states 41 bits wide (Lava wraps at 24 and 32). At the default
        (256) ``k_conv1 = 256/255`` and the later factors are 1 unless a layer's weights exceed the
        8-bit range. The one rule behind both :func:`armnet_rl.export.export_netx` and
        ``quantize_weights``, so that the file holds the trained network's weights.
        ``max_value_scale``: None for the network's own ``netx_value_scale``.
        """
        if max_value_scale is None:
            max_value_scale = self.netx_value_scale
        factors, c = {}, torch.tensor(INPUT_SCALE, dtype=torch.float64)
        for name in SYNAPSES:
            k = torch.minimum(weight_factor(self.layers[name].synapse.weight), max_value_scale / c)
            c = c * k
            factors[name] = (k, c)
        return factors

    def quantized_parameters(self) -> dict[str, dict[str, Tensor]]:
        """``{layer: {"weight": w, "bias": b}}``: the values the netx file holds, in this net's units.

        ``w = mantissa / (64 k)`` with the file's 8-bit mantissa, ``b = round(c b) / c`` for the
        hidden layers (the file's bias in netx's value units; the Q-values' bias stays float, as
        the file keeps it for the host). Straight-through: the gradient reaches the float
        parameters as is.
        """
        out = {}
        for name, (k, c) in self.netx_factors().items():
            syn = self.layers[name].synapse
            w = fake_quantize(syn.weight, weight_mantissa(syn.weight, k), WEIGHT_MANT * k)
            b = syn.bias if name == "output" else fake_quantize(syn.bias, bias_value(syn.bias, c), c)
            out[name] = {"weight": w, "bias": b}
        return out

    def quantized_thresholds(self) -> dict[str, Tensor | float]:
        """``{layer: threshold}`` of every delta encoder as the netx file holds it, in this net's
        units: ``vThMant / c`` (:func:`~armnet_rl.sdnn.threshold_value`; the input's, on whole grey
        levels, ``(vThMant - 0.5) / 255``). A learnable threshold keeps its gradient (straight-through). Without this, QAT
        trained thresholds the file then rounded by up to half a step of ``1 / c``: at value
        scale 64 the simulator took the model's action on 92.0% of a check's steps, 98.9% with
        the thresholds rounded."""
        factors = self.netx_factors()
        scales = {"input": (INPUT_SCALE, True), **{n: (float(factors[n][1]), False) for n in SYNAPSES if n != "output"}}
        out = {}
        for name, (c, integers) in scales.items():
            block = self.layers[name]
            delta = block.delta if name == "input" else block.neuron.delta
            th = delta.threshold.clamp(min=0.0) if delta.learnable else max(float(delta.threshold), 0.0)
            v = threshold_value(float(th), c, integers)
            # The input's frames are whole grey levels: halfway below the file's integer threshold
            # fires on the same changes and leaves float rounding a margin (at it, it would not).
            q = (max(v - 0.5, 0.0) if integers else v) / c
            out[name] = torch.tensor(q, dtype=th.dtype) + (th - th.detach()) if delta.learnable else q
        return out

    # ----- state ---------------------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the state tensors, ``"<layer>_<part>"``: e.g. ``conv1_sigma``, ``conv1_ref``.

        ``ref`` is a delta encoder's reconstruction (what the next layer has received in sum),
        ``sigma`` a layer's running sum of its weighted inputs. Empty for the ANN; the references
        alone with ``reference_state`` or motion compensation (each sum is recomputed from them).
        """
        return self._state_names

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        """Shape of each state tensor for one sample (no batch dim)."""
        shapes = {}
        in_shape = (self.in_channels, self.image_size, self.image_size)
        for name, layer in self.layers.items():
            out = layer.out_shape(in_shape)
            for part in layer.state_names:
                # The input layer's reconstruction has the frame's shape; every other state
                # has the shape of its layer's output.
                shapes[f"{name}_{part}"] = in_shape if name == "input" else out
            in_shape = out
        return {k: v for k, v in shapes.items() if k in self.state_names}

    def zero_state(self, batch_size: int, device=None, dtype=torch.float32) -> State:
        """The reset state for ``batch_size`` samples (``forward`` also accepts ``None``)."""
        return {k: torch.zeros(batch_size, *s, device=device, dtype=dtype) for k, s in self.state_shapes().items()}

    def macs_per_frame(self) -> int:
        """Multiply-accumulates of one ANN pass over one frame (1,612,120 for RGB 40 x 40)."""
        total, shape = 0, (self.in_channels, self.image_size, self.image_size)
        for layer in self.layers.values():
            if hasattr(layer, "synapse"):
                total += layer._macs(shape)
            shape = layer.out_shape(shape)
        return total

    # ----- forward -------------------------------------------------------------------------
    def _frames(self, frames: Tensor) -> Tensor:
        expected = (self.in_channels, self.image_size, self.image_size)
        if frames.ndim != 5 or tuple(frames.shape[2:]) != expected:
            raise ValueError(f"frames must be [B, T, {expected[0]}, {expected[1]}, {expected[2]}], got shape {tuple(frames.shape)}")
        if frames.dtype == torch.uint8:
            frames = frames.float() / 255.0
        elif not frames.is_floating_point():
            raise ValueError(f"frames must be uint8 or floating point, got {frames.dtype}")
        if self.local_norm_px is None:
            return frames
        return local_contrast_norm(frames.flatten(0, 1), self.local_norm_px).unflatten(0, frames.shape[:2])

    def forward(
        self,
        frames: Tensor,
        state: Mapping[str, Tensor] | None = None,
        reset: Tensor | None = None,
        *,
        moves: Tensor | None = None,
        counter: ActivityCounter | None = None,
        cost: EventCost | None = None,
        grad_last_only: bool = False,
    ) -> tuple[Tensor, State]:
        x = self._frames(frames)
        if cost is not None and not (torch.is_grad_enabled() and self.layers["conv1"].synapse.weight.requires_grad):
            # A pass whose weights take no gradient (a DQN loss's target pass, with the target's
            # detached copy of them, or any pass under no_grad) trains nothing: not the cost.
            cost = None
        if cost is not None:
            cost.add_frames(x.shape[0] * x.shape[1])
        B, T = x.shape[:2]
        if reset is not None and (reset.dtype != torch.bool or tuple(reset.shape) != (B, T)):
            raise ValueError(f"reset must be a bool tensor of shape {(B, T)} ([B, T]), got {reset.dtype} {tuple(reset.shape)}")
        if moves is not None and (moves.shape != (B, T) or moves.dtype.is_floating_point):
            raise ValueError(f"moves must be an integer tensor of shape {(B, T)} ([B, T]), got {moves.dtype} {tuple(moves.shape)}")
        if self.kind == "ann":
            return self._plain(x, counter, cost), {}
        if state is not None:
            missing = [k for k in self.state_names if k not in state]
            if missing:
                raise ValueError(f"state lacks {missing}; expected the keys {list(self.state_names)}")

        if counter is not None:
            first = torch.zeros(B, T, dtype=torch.bool, device=x.device) if reset is None else reset.clone()
            if state is None:
                first[:, 0] = True
            counter.add_frames(first)
        if reset is not None and state is not None:
            # A reset at the first step is the zero state: fold it into the state, so that a
            # one-step call (acting) needs no reset inside the layers.
            keep = ~reset[:, 0]
            if not bool(keep.all()):  # (a multiply of every state tensor otherwise)
                state = {k: v * keep.view(B, *([1] * (v.ndim - 1))) for k, v in state.items()}
        params = self.quantized_parameters() if self.quantize_weights else {}
        if self.quantize_weights:  # the delta encoders' thresholds on the file's grid too
            for name, th in self.quantized_thresholds().items():
                params.setdefault(name, {})["threshold"] = th
        if self.reference_state:
            if moves is None or not self.motion_compensation:  # no shift: the references stay put
                moves = torch.full((B, T), NO_MOVE, dtype=torch.int64, device=x.device)
            return self._forward_compensated(x, state, reset, moves, counter, first if counter is not None else None,
                                             params, cost)
        layer_reset = None if reset is None or T == 1 else reset
        if state is None and not self.layers["input"].delta.learnable:
            return self._forward_reconstructed(x, layer_reset, counter, first if counter is not None else None, params, cost,
                                               grad_last_only)
        new_state: State = {}
        for name, layer in self.layers.items():
            if counter is not None:
                layer.count(x, first, counter, name)
            if cost is not None and hasattr(layer, "synapse"):
                cost.add(x, layer.fan_out(x.shape[2:], x.device))
            layer_state = None if state is None or not layer.state_names else {p: state[f"{name}_{p}"] for p in layer.state_names}
            x, out_state = layer(x, layer_state, layer_reset, **params.get(name, {}))
            new_state.update({f"{name}_{p}": v for p, v in out_state.items()})
        return x, new_state

    def _forward_reconstructed(self, x, reset, counter, first, params, cost, grad_last_only=False) -> tuple[Tensor, State]:
        """From the zero state, each layer on all ``T`` steps at once (fixed thresholds).

        Each synapse runs on its sender's reconstruction ``x_hat``, which equals the running sum
        of its weighted events, by linearity (``Sigma(W * events) = W * x_hat``): no layer sums
        over time and only the delta encoders step through ``T``. ``x_hat`` carries the input's
        gradient (straight-through, as the events do in :meth:`forward`'s layer-by-layer path).
        The state it returns is the one that path returns: sums without bias, and references.

        ``grad_last_only``: the caller needs the gradient of the last step's Q alone (a fixed-mode
        decision, a learner's window). The straight-through gradient of step t reaches step t
        of every layer and no other, so the steps are computed without autograd and the last one
        again with it, on ``B`` frames: the backward pass does a ``T``-th of the work, exactly.
        """
        B, T = x.shape[:2]
        # Not in a pass whose weights take no gradient (a DQN loss's target pass).
        split = grad_last_only and T > 1 and cost is None and torch.is_grad_enabled() and \
            self.layers["conv1"].synapse.weight.requires_grad
        want_events = counter is not None or cost is not None
        new: State = {}
        received = events = last = None  # the next synapse's input: x_hat [B, T, ...], events, last step with gradient
        for name, layer in self.layers.items():
            if isinstance(layer, Flatten):
                received, last = received.flatten(2), None if last is None else last.flatten(1)
                events = None if events is None else events.flatten(2)
                continue
            given = params.get(name, {})
            if isinstance(layer, Input):
                h, h_last, delta = x, None, layer.delta  # the frames carry no gradient
            else:
                if counter is not None:
                    layer.count(events, first, counter, name)
                if cost is not None:
                    cost.add(events, layer.fan_out(events.shape[2:], events.device))
                w, b = layer._params(given.get("weight"), given.get("bias"))
                z_bias = b.view(-1, 1, 1) if isinstance(layer, Conv) else b
                with torch.set_grad_enabled(torch.is_grad_enabled() and not split):
                    z = _synapse(layer, received, w)
                z_last = _synapse(layer, last, w) + z_bias if split else None
                new[f"{name}_sigma"] = z[:, -1].detach()
                if isinstance(layer, Output):
                    q = z + z_bias
                    if split:  # the values of the steps, the gradient of the last one's
                        q = torch.cat([q[:, :-1], straight_through(z_last, q[:, -1]).unsqueeze(1)], dim=1)
                    return q, new
                h = layer.neuron.activation(z + z_bias)
                h_last = layer.neuron.activation(z_last) if split else None
                delta = layer.neuron.delta
            x_hat, sent = delta.reconstruct(h, reset, given.get("threshold"), events=want_events)
            new[f"{name}_ref"] = x_hat[:, -1]
            if split:
                received = x_hat
                last = x_hat[:, -1] if h_last is None else straight_through(h_last, x_hat[:, -1])
            else:
                received = straight_through(h, x_hat)
            if cost is not None:  # the events with the exact changes' gradient, for the sparsity loss
                exact = changes(h, reset)
                sent = sent + (exact - exact.detach())
            events = sent
        raise AssertionError("ArmNet ends with its Output layer")

    # ----- motion compensation --------------------------------------------------------------
    def _forward_compensated(self, x, state, reset, moves, counter, first, params, cost) -> tuple[Tensor, State]:
        """Frame by frame (each frame's shift depends on the state the last one left)."""
        B, T = x.shape[:2]
        state = self.zero_state(B, x.device, x.dtype) if state is None else {k: v.detach() for k, v in state.items()}
        qs = []
        for t in range(T):
            move = moves[:, t]
            if reset is not None and bool(reset[:, t].any()):
                keep = ~reset[:, t]
                state = {k: v * keep.view(B, *([1] * (v.ndim - 1))) for k, v in state.items()}
                move = torch.where(reset[:, t], torch.full_like(move, NO_MOVE), move)
            step_first = None if first is None else first[:, t : t + 1]
            q, state = self._compensated_step(x[:, t], state, move, counter, step_first, params, cost)
            qs.append(q)
        return torch.stack(qs, dim=1), state

    def _compensated_step(self, frame, state, move, counter, first, params, cost) -> tuple[Tensor, State]:
        """One frame ``[B, C, H, W]`` after the move ``move [B]``.

        Each sum is computed from the receiver's reconstruction, ``synapse(x_hat) + bias`` (it
        equals the running sum of the weighted events, by linearity), so that shifting the
        references is all a move needs and the state is the references alone. ``x_hat`` carries
        the events' straight-through gradient.
        """
        new: State = {}
        moved = move >= 0
        x, events, old = frame, None, None  # old: the sender's shifted reference, before this frame's events
        for name, layer in self.layers.items():
            if isinstance(layer, Flatten):
                x, events = x.flatten(1), events.flatten(2)
                continue
            if not isinstance(layer, Input):
                # A synapse block: count what it receives, then its sum from the reconstruction.
                if counter is not None:
                    layer.count(events, first, counter, name)
                    if name in self._fill_fan_in:
                        self._count_fill(name, old, move, moved, first, counter)
                if cost is not None:
                    cost.add(events, layer.fan_out(events.shape[2:], events.device))
                w, b = layer._params(params.get(name, {}).get("weight"), params.get(name, {}).get("bias"))
                if isinstance(layer, Conv):
                    z = F.conv2d(x, w, None, layer.synapse.stride)
                    z_bias = b.view(-1, 1, 1)
                else:
                    z, z_bias = F.linear(x, w), b
                if isinstance(layer, Output):
                    return z + z_bias, new
                x = layer.neuron.activation(z + z_bias)
                delta = layer.neuron.delta
            else:
                delta = layer.delta
            ref = state[f"{name}_ref"]
            if name in self._mc_shifts:
                ref = shift_frames(ref, move, self._mc_shifts[name])
            old = ref
            events, out = delta(x.unsqueeze(1), {"ref": ref}, threshold=params.get(name, {}).get("threshold"))
            new[f"{name}_ref"] = out["ref"]
            # What the next layer has reconstructed, with the events' gradient (straight-through).
            x = straight_through(events[:, 0], out["ref"]) if events.requires_grad else out["ref"]
        raise AssertionError("ArmNet ends with its Output layer")

    def _count_fill(self, name, old_ref, move, moved, first, counter) -> None:
        """Synops to rebuild the revealed outputs' sums of ``name`` from the shifted reconstruction
        ``old_ref`` (what it held before this frame's events, which are counted as events)."""
        fan_in = self._fill_fan_in[name].to(old_ref.device)[move.clamp(min=0)]  # [B, H, W]
        nonzero = torch.ne(old_ref, 0.0, out=torch.empty_like(old_ref)).sum(1)  # [B, H, W]; float mask: see sdnn's count()
        fill = (nonzero * fan_in).flatten(1).sum(1) * moved * self.layers[name].synapse.out_channels
        counter.add(f"{name}_fill", first, synops=fill.unsqueeze(1), synops_exact=fill.unsqueeze(1))

    def _plain(self, x: Tensor, counter: ActivityCounter | None, cost: EventCost | None = None) -> Tensor:
        B, T = x.shape[:2]
        h = x.flatten(0, 1)
        if counter is not None:
            # Every ANN frame is computed from scratch, like a first frame.
            first = torch.ones(B, T, dtype=torch.bool, device=x.device)
            counter.add_frames(first)
        params = self.quantized_parameters() if self.quantize_weights else {}
        for name, layer in self.layers.items():
            if counter is not None:
                layer.count(h.unflatten(0, (B, T)), first, counter, name)
            if cost is not None and hasattr(layer, "synapse"):
                cost.add(h, layer.fan_out(h.shape[1:], h.device))
            h = layer.plain(h, **params.get(name, {}))
        return h.unflatten(0, (B, T))
