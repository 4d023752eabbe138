"""Sigma-delta layers in the style of Lava-DL slayer, in plain PyTorch, with explicit state.

A sigma-delta network sends only *changes*. Each neuron is split the way slayer splits it:

    synapse (linear) -> Sigma (running sum) -> activation -> Delta (send what changed)

- ``Delta`` compares its input ``x[t]`` with what the receiver has reconstructed so far,
  ``x_hat[t-1]``: ``d = x[t] - x_hat[t-1]``. Where ``|d| >= threshold`` it sends an event that
  carries the graded value ``d`` (of either sign); elsewhere it sends nothing and the
  difference waits (the residual). So ``|x[t] - x_hat[t]| < threshold`` always holds.
- ``Sigma`` is the receiver: the running sum of everything that arrived.

Because the synapse is linear, ``sigma(W * events) = W * x_hat``: with threshold 0 the network
computes exactly what the plain network computes, at every step.

Conventions (unlike slayer, time is the second axis, not the last):

- Sequences are ``[B, T, ...]``: ``[B, T, C, H, W]`` for conv layers, ``[B, T, F]`` for dense.
- State is explicit and has no time axis: ``[B, ...]``. Every stateful block takes its state as
  a ``dict[str, Tensor]`` (or ``None`` for the zero state, which *is* the reset) and returns the
  new one. Nothing is cached on the module, nothing depends on the batch size. States carry no
  gradient (they are detached on the way in and out), so they can be stored as they are.
- ``reset`` is an optional bool ``[B, T]``: where it is True the block starts from the zero
  state *at* that step (before processing it), as TorchRL's ``is_init`` means.
- The synapses run on all ``T`` steps in one call and sigma is a cumulative sum; only the
  thresholded delta loops over ``T``, because each step depends on what the previous one sent.
  From the zero state a network need not sum at all: ``Sigma(W * events) = W * x_hat``, so
  ``ArmNet`` runs each synapse on its sender's reconstruction (``Delta.reconstruct``), with the
  input's gradient (``straight_through``): the same network, with fewer element-wise passes.

Gradients: straight-through for the input, as slayer does: the backward of ``Delta`` is that of
the exact difference ``x[t] - x[t-1]``, so ``Sigma(Delta(x))`` has the identity as gradient and
a sigma-delta layer back-propagates like its plain counterpart. A learnable threshold gets the
surrogate ``scale_grad * exp(-(|d| - threshold) / tau_grad)`` in place of the Dirac delta of
``d * H(|d| - threshold)``, for the units that fired.

8-bit weights (``weight_factor``, ``weight_mantissa``, ``bias_value``, ``fake_quantize``): the
one rule by which the netx export stores a layer's weights and bias and by which
``ArmNet(quantize_weights=True)`` fake-quantises them in its forward pass (slayer's
``pre_hook_fx``), with a straight-through gradient, so that the trained net is the exported one.

Counting (``ActivityCounter``) is opt-in: pass a counter and each synapse block records the
events it received and the synaptic operations they cost; pass ``None`` and nothing is counted.
"""
from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from .errors import ConfigError

State = dict[str, Tensor]

__all__ = [
    "ActivityCounter",
    "Block",
    "EventCost",
    "NO_MOVE",
    "shift_frames",
    "changes",
    "straight_through",
    "Conv",
    "Delta",
    "Dense",
    "Flatten",
    "Input",
    "Output",
    "Sigma",
    "SigmaDelta",
    "WEIGHT_MANT",
    "WEIGHT_MAX",
    "NETX_MAX_VALUE_SCALE",
    "bias_value",
    "fake_quantize",
    "weight_factor",
    "weight_mantissa",
]


def _check_sequence(x: Tensor, min_dim: int, what: str) -> None:
    if x.ndim < min_dim:
        raise ValueError(f"{what} expects a sequence [B, T, ...] of at least {min_dim} dims, got shape {tuple(x.shape)}")


def _check_reset(reset: Tensor | None, x: Tensor) -> None:
    if reset is not None and (reset.dtype != torch.bool or tuple(reset.shape) != tuple(x.shape[:2])):
        raise ValueError(f"reset must be a bool tensor of shape {tuple(x.shape[:2])} ([B, T]), got {reset.dtype} {tuple(reset.shape)}")


class _StraightThrough(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, value: Tensor) -> Tensor:
        return value.view_as(value)

    @staticmethod
    def backward(ctx, grad: Tensor):
        return grad, None


class _EventGradient(torch.autograd.Function):
    """The events ``sent [B, T, ...]`` in the forward pass, with ``Delta``'s gradients in the backward
    one (what autograd would build from ``sent + (exact - exact.detach())`` and the threshold's
    surrogate term, in a few passes instead of a dozen):

    - ``x``: straight-through, the gradient of the exact change ``x[t] - x[t-1]`` (``x[t-1]`` is
      the detached reference at ``t = 0`` and zero where ``reset``): ``g[t] - g[t+1]``.
    - ``th`` (a learnt threshold; ``None`` otherwise): ``d(d H(|d| - th)) / d th = -d dirac(|d| - th)``
      with the surrogate ``scale_grad exp(-(|d| - th) / tau_grad)`` for the dirac, on the units that
      fired, where the event is ``d``. Elsewhere the event is 0 and so is the term (the clamp
      keeps its exponential finite there; where ``d`` fired the exponent is <= 0 anyway).
    """

    @staticmethod
    def forward(ctx, x, th, sent, reset, th_value, scale_grad, tau_grad):
        ctx.save_for_backward(sent, reset)
        ctx.surrogate = (th_value, scale_grad, tau_grad)
        return sent.view_as(sent)

    @staticmethod
    def backward(ctx, grad):
        sent, reset = ctx.saved_tensors
        grad_x = grad
        if grad.shape[1] > 1:  # x[t] is also the previous value of step t + 1
            later = grad[:, 1:] if reset is None else grad[:, 1:].masked_fill(_per_step_mask(reset[:, 1:], grad), 0.0)
            grad_x = torch.cat([grad[:, :-1] - later, grad[:, -1:]], dim=1)
        grad_th = None
        if ctx.needs_input_grad[1]:
            th_value, scale_grad, tau_grad = ctx.surrogate
            surrogate = -sent * scale_grad * torch.exp(((th_value - sent.abs()) / tau_grad).clamp(max=0.0))
            grad_th = (grad * surrogate).sum()
        return grad_x, grad_th, None, None, None, None, None


def _per_step_mask(reset: Tensor, like: Tensor) -> Tensor:
    """View a ``[B, T]`` mask so that it broadcasts over ``like [B, T, ...]``."""
    return reset.view(*reset.shape, *([1] * (like.ndim - 2)))


def straight_through(x: Tensor, value: Tensor) -> Tensor:
    """``value`` in the forward pass, with the gradient of ``x`` (the identity): what a layer's
    receiver reconstructs from its events, back-propagated as the exact input (slayer's rule)."""
    return _StraightThrough.apply(x, value)


def changes(x: Tensor, reset: Tensor | None = None) -> Tensor:
    """The exact changes ``x[t] - x[t-1]`` of ``x [B, T, ...]`` from the zero state (``x[t]`` where
    ``reset``)."""
    return x - _previous(x, torch.zeros_like(x[:, 0]), reset)


def _per_step(mask: Tensor, like: Tensor) -> Tensor:
    """View a ``[B]`` mask so that it broadcasts over one step ``[B, ...]`` of ``like``."""
    return mask.view(mask.shape[0], *([1] * (like.ndim - 1)))


def _previous(x: Tensor, start: Tensor, reset: Tensor | None) -> Tensor:
    """``x[t-1]`` for every step of ``x [B, T, ...]``: ``start`` at t=0 and 0 where ``reset``."""
    prev = torch.cat([start.unsqueeze(1), x[:, :-1]], dim=1)
    if reset is not None:
        prev = prev.masked_fill(_per_step_mask(reset, x), 0.0)
    return prev


class Delta(nn.Module):
    """Delta encoder: sends ``d = x[t] - x_hat[t-1]`` where ``|d| >= threshold``.

    Args:
        threshold: in the units of the input (for ArmNet: activations; pixels in [0, 1]).
            The paper uses 0.5. A fixed threshold is a plain float, not in the ``state_dict``.
        learnable: make the threshold a scalar ``nn.Parameter`` (shared by all units, as slayer's
            ``shared_param=True``) trained through the surrogate gradient.
        scale_grad, tau_grad: shape of the threshold's surrogate gradient (paper: scale 1.5).
            With a fixed threshold they change nothing.

    State: ``{"ref": x_hat}`` ``[B, ...]``, the receiver's reconstruction (the sum of all events
    sent since the reset). Zero is the reset.
    """

    state_names = ("ref",)

    def __init__(self, threshold: float = 0.0, *, learnable: bool = False, scale_grad: float = 1.5, tau_grad: float = 1.0):
        super().__init__()
        if not (isinstance(threshold, (int, float)) and math.isfinite(threshold) and threshold >= 0):
            raise ConfigError(f"threshold must be a finite number >= 0, got {threshold!r}")
        if tau_grad <= 0:
            raise ConfigError(f"tau_grad must be > 0, got {tau_grad!r}")
        self.learnable = bool(learnable)
        self.scale_grad = float(scale_grad)
        self.tau_grad = float(tau_grad)
        if self.learnable:
            self.threshold = nn.Parameter(torch.tensor(float(threshold)))
        else:
            self.threshold = float(threshold)

    def extra_repr(self) -> str:
        th = float(self.threshold) if self.learnable else self.threshold
        return f"threshold={th:g}, learnable={self.learnable}"

    def forward(self, x: Tensor, state: Mapping[str, Tensor] | None = None, reset: Tensor | None = None,
                threshold: Tensor | float | None = None) -> tuple[Tensor, State]:
        """Encode ``x [B, T, ...]`` into events ``[B, T, ...]`` (zero where nothing is sent).

        ``threshold``: use this one instead of the encoder's own (``ArmNet(quantize_weights=True)``
        passes it rounded on the netx file's grid, with the own one's gradient).
        Returns ``(events, {"ref": x_hat[T-1]})``.
        """
        _check_sequence(x, 3, "Delta")
        _check_reset(reset, x)
        ref = torch.zeros_like(x[:, 0]) if state is None else state["ref"].detach().to(x.dtype)
        if threshold is None:
            threshold = self.threshold.clamp(min=0.0) if self.learnable else self.threshold
        if not self.learnable and float(threshold) == 0.0:
            # Nothing is held back: the events are the exact changes, no loop needed.
            return x - _previous(x, ref, reset), {"ref": x[:, -1].detach()}

        th = threshold
        th_value = th.detach() if isinstance(th, Tensor) else th
        needs_grad = torch.is_grad_enabled() and (x.requires_grad or (isinstance(th, Tensor) and th.requires_grad))
        x_hat, sent = _encode(x.detach(), ref, reset, th_value)
        new_ref = x_hat[:, -1]
        if not needs_grad:
            # Nothing here takes a gradient (a DQN loss's target pass): the events are all.
            return sent, {"ref": new_ref}
        grad_th = th if self.learnable else None
        return _EventGradient.apply(x, grad_th, sent, reset, th_value, self.scale_grad, self.tau_grad), {"ref": new_ref}


    def reconstruct(self, x: Tensor, reset: Tensor | None = None, threshold: Tensor | float | None = None,
                    events: bool = False) -> tuple[Tensor, Tensor | None]:
        """What the receiver reconstructs from the events of ``x [B, T, ...]`` from the zero
        state: ``x_hat [B, T, ...]`` (no gradient), and the events themselves if ``events``
        (zero where nothing is sent; ``None`` otherwise). A fixed threshold only.

        Since a synapse is linear, ``Sigma(W * events)`` is ``W * x_hat``: a network can run its
        next synapse on ``x_hat`` over all steps at once instead of summing weighted events
        (``ArmNet``'s sequence path). The final reference is ``x_hat[:, -1]``.
        """
        _check_sequence(x, 3, "Delta")
        _check_reset(reset, x)
        if self.learnable:
            raise ValueError("Delta.reconstruct needs a fixed threshold (a learnt one takes its gradient through the events)")
        th = self.threshold if threshold is None else threshold
        th = th.detach() if isinstance(th, Tensor) else th
        x = x.detach()
        if not isinstance(th, Tensor) and float(th) == 0.0:
            # Nothing is held back: the receiver has the input itself.
            return x, (changes(x, reset) if events else None)
        x_hat, sent = _encode(x, torch.zeros_like(x[:, 0]), reset, th, events=events)
        return x_hat, sent


def _encode(x: Tensor, ref: Tensor, reset: Tensor | None, th, events: bool = True) -> tuple[Tensor, Tensor | None]:
    """The delta encoder's loop over the steps of ``x [B, T, ...]`` (no gradient) from the
    reference ``ref [B, ...]``: the reconstruction after each step ``x_hat [B, T, ...]`` and the
    events sent (if ``events``; zero where nothing is sent).

    The masks are float 0/1, never bool: on the CPU a comparison into a bool tensor is 3-4x and a
    ``torch.where`` on one 13-14x slower than the same element-wise pass in float (``python -m
    armnet_rl.lab.bench model``'s ``masks_ms``), and this loop is most of a sigma-delta update's
    element-wise work. ``ref + d * fire`` is ``ref + d`` where it fires and ``ref`` elsewhere, to
    the bit (grey levels tie at the threshold: the same rounding matters).
    """
    x_hat = torch.empty_like(x)
    sent = torch.empty_like(x) if events else None
    fire = torch.empty_like(x[:, 0])
    keep = None if reset is None else (~reset).to(x.dtype)
    for t in range(x.shape[1]):
        if keep is not None:
            ref = ref * _per_step(keep[:, t], ref)
        d = x[:, t] - ref
        torch.ge(d.abs(), th, out=fire)
        event = torch.mul(d, fire, out=sent[:, t]) if events else d.mul_(fire)
        ref = torch.add(ref, event, out=x_hat[:, t])
    return x_hat, sent


class Sigma(nn.Module):
    """Sigma decoder: the running sum of what arrives, ``s[t] = acc + sum_{u<=t} z[u]``.

    State: ``{"acc": s[T-1]}`` ``[B, ...]``. Zero is the reset; where ``reset[:, t]`` the sum
    restarts at step t.
    """

    state_names = ("acc",)

    def forward(self, z: Tensor, state: Mapping[str, Tensor] | None = None, reset: Tensor | None = None) -> tuple[Tensor, State]:
        """Sum ``z [B, T, ...]`` over time; returns ``(s [B, T, ...], {"acc": s[:, -1]})``."""
        _check_sequence(z, 3, "Sigma")
        _check_reset(reset, z)
        total = z.cumsum(dim=1)
        if reset is None:
            s = total if state is None else total + state["acc"].detach().unsqueeze(1)
            return s, {"acc": s[:, -1].detach()}
        B, T = reset.shape
        feature_dims = [1] * (z.ndim - 2)
        steps = torch.arange(T, device=z.device).expand(B, T)
        # For each step, the index of the latest reset at or before it (-1: none yet).
        last_reset = torch.where(reset, steps, torch.full_like(steps, -1)).cummax(dim=1).values
        before = torch.cat([torch.zeros_like(total[:, :1]), total[:, :-1]], dim=1)
        index = last_reset.clamp(min=0).view(B, T, *feature_dims).expand_as(total)
        s = total - before.gather(1, index)
        if state is not None:
            never_reset = (last_reset < 0).view(B, T, *feature_dims)
            s = s + never_reset * state["acc"].detach().unsqueeze(1)
        return s, {"acc": s[:, -1].detach()}


class SigmaDelta(nn.Module):
    """Sigma-delta neuron: ``Sigma`` -> ``activation(sigma + bias)`` -> ``Delta``.

    The bias is added after the sum, as slayer does, so it is not resent at every step.
    State: ``{"sigma": ..., "ref": ...}`` (the sigma accumulator and the delta reconstruction).
    """

    state_names = ("sigma", "ref")

    def __init__(self, activation: nn.Module, threshold: float = 0.0, **delta_kwargs):
        super().__init__()
        self.sigma = Sigma()
        self.activation = activation
        self.delta = Delta(threshold, **delta_kwargs)

    def forward(self, z: Tensor, bias: Tensor | None, state: Mapping[str, Tensor] | None = None, reset: Tensor | None = None,
                threshold: Tensor | float | None = None) -> tuple[Tensor, State]:
        """``z [B, T, ...]``: synapse outputs of the incoming events. Returns ``(events, state)``.
        ``threshold``: the delta encoder's, if not its own (:meth:`Delta.forward`)."""
        s, sigma_state = self.sigma(z, None if state is None else {"acc": state["sigma"]}, reset)
        if bias is not None:
            s = s + bias
        events, delta_state = self.delta(self.activation(s), None if state is None else {"ref": state["ref"]}, reset,
                                         threshold)
        return events, {"sigma": sigma_state["acc"], "ref": delta_state["ref"]}


class ActivityCounter:
    """Sums, per synapse layer, the events it received and what they cost.

    For each layer and each step of a sequence:

    - ``events``: inputs with ``|event| > 0`` (both signs); ``units``: inputs that could fire;
      ``event_rate = events / units``.
    - ``synops``: synaptic operations as Lava-DL's PilotNet tutorial counts them:
      conv ``events * C_out * kernel_area / stride_area``, dense ``events * out_features``.
    - ``synops_exact``: each event times its true fan-out (a border input of an unpadded conv
      reaches fewer outputs than ``kernel_area / stride_area``). With every input active it
      equals ``macs``, so ``synops_exact / macs`` is the honest fraction of the ANN's work.
    - ``macs``: the plain network's multiply-accumulates for the same layer and frame.

    Steps are split into ``first`` (the step starts from a zero state: the first frame of a
    sequence, or a reset) and ``later``. ``add_decisions(n)`` counts decisions, so that
    ``summary()`` can report the cost per decision (a fixed-mode decision runs 5 frames, a
    variable-mode one a single frame). Sums are kept as tensors; nothing is synchronised until
    ``summary()``.
    """

    FIELDS = ("events", "units", "synops", "synops_exact", "macs")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything counted so far."""
        self._sums: dict[str, dict[str, dict[str, Tensor | float]]] = {"first": {}, "later": {}}
        self._frames = {"first": 0, "later": 0}
        self.decisions = 0

    def add_frames(self, first: Tensor) -> None:
        """Count the steps of one call: ``first`` is bool ``[B, T]``."""
        n_first = int(first.sum())
        self._frames["first"] += n_first
        self._frames["later"] += first.numel() - n_first

    def add_decisions(self, n: int) -> None:
        """Count ``n`` decisions (one Q-value vector each)."""
        self.decisions += int(n)

    def add(self, layer: str, first: Tensor, **per_step: Tensor | float) -> None:
        """Add per-step counts (each ``[B, T]`` or a per-step constant) of ``layer``."""
        for group, mask in (("first", first), ("later", ~first)):
            sums = self._sums[group].setdefault(layer, {})
            for key, value in per_step.items():
                total = (value * mask).sum() if isinstance(value, Tensor) else value * int(mask.sum())
                sums[key] = sums.get(key, 0.0) + total

    @staticmethod
    def _finish(sums: Mapping[str, Tensor | float], divisor: int) -> dict[str, float]:
        out = {key: float(sums.get(key, 0.0)) / max(divisor, 1) for key in ActivityCounter.FIELDS}
        out["event_rate"] = out["events"] / out["units"] if out["units"] else 0.0
        return out

    def _table(self, groups: tuple[str, ...], divisor: int) -> dict[str, dict[str, float]]:
        layers = list(dict.fromkeys(name for g in groups for name in self._sums[g]))
        table = {}
        for name in layers:
            merged: dict[str, Tensor | float] = {}
            for g in groups:
                for key, value in self._sums[g].get(name, {}).items():
                    merged[key] = merged.get(key, 0.0) + value
            table[name] = self._finish(merged, divisor)
        total = {key: sum(row[key] for row in table.values()) for key in self.FIELDS}
        total["event_rate"] = total["events"] / total["units"] if total["units"] else 0.0
        table["total"] = total
        return table

    def summary(self) -> dict:
        """Means as plain floats: per first frame, per later frame, and per decision.

        Returns ``{"frames": {"first": n, "later": n}, "decisions": n,
        "per_frame": {"first": {layer: row, ..., "total": row}, "later": {...}},
        "per_decision": {layer: row, ..., "total": row}}`` where each row has
        ``events, units, event_rate, synops, synops_exact, macs``. ``macs`` per decision is what
        the plain network would spend on the same frames; one ANN decision costs one frame's
        ``macs``.
        """
        return {
            "frames": dict(self._frames),
            "decisions": self.decisions,
            "per_frame": {g: self._table((g,), self._frames[g]) for g in ("first", "later")},
            "per_decision": self._table(("first", "later"), self.decisions),
        }


class EventCost:
    """The event cost of the forward passes that train the network: a loss term and a count.

    For every synapse block, each call adds ``sum(|event| x fan-out)`` of the events it receives
    (graded values, with their straight-through gradient: Lava-DL's event-rate loss, weighted by
    what each event costs) and the exact synops ``sum((event != 0) x fan-out)`` (no gradient).
    ``ArmNet.forward`` adds only the passes that train its weights: a DQN loss's target pass, which
    runs with autograd on but with the target's detached weights, adds nothing (it used to, which
    halved the penalty's gradient per frame: README, Sparse by training).
    ``penalty()`` is the L1 cost per frame as a fraction of the ANN's MACs per frame,
    ``synops_per_frame()`` the exact count per frame.
    """

    def __init__(self, macs_per_frame: int, count_synops: bool = True) -> None:
        self.macs_per_frame = float(macs_per_frame)
        # The exact count is only logged; an update that does not log it need not count it.
        self.count_synops = bool(count_synops)
        self.l1: Tensor | float = 0.0
        self.synops: Tensor | float = 0.0
        self.frames = 0

    def add_frames(self, n: int) -> None:
        self.frames += int(n)

    def add(self, events: Tensor, fan_out: Tensor) -> None:
        """``events [B, T, ...]`` received by a block whose inputs each reach ``fan_out`` outputs
        (``[H, W]`` per position for a conv, a scalar for a dense layer)."""
        self.l1 = self.l1 + (events.abs() * fan_out).sum()
        if self.count_synops:
            fired = torch.ne(events.detach(), 0.0, out=torch.empty_like(events, dtype=torch.float32))  # float: see count()
            self.synops = self.synops + (fired * fan_out).sum()

    def penalty(self) -> Tensor:
        """``sum(|event| x fan-out)`` per frame over the ANN's MACs per frame (0 if nothing ran)."""
        if not isinstance(self.l1, Tensor) or self.frames == 0:
            return torch.zeros(())
        return self.l1 / (self.frames * self.macs_per_frame)

    def synops_per_frame(self) -> float:
        """The exact synops per frame; nan if nothing ran or ``count_synops`` was off."""
        return float(self.synops) / self.frames if self.frames and self.count_synops else float("nan")


# ------------------------------------------------------------------------------ ego-motion
#: ``moves`` value of a frame that follows no move (the first frame, or a camera that stood still).
NO_MOVE = -1


def shift_frames(x: Tensor, moves: Tensor, shift: int) -> Tensor:
    """Shift each sample of ``x [B, C, H, W]`` the way the picture moves when the camera moves.

    ``moves [B]`` int: 0 up, 1 down, 2 left, 3 right (the camera's move, image axes, y down) or
    ``NO_MOVE``; ``shift``: the move in ``x``'s pixels. A camera that moves right by ``s`` px sees
    the picture move left: ``out[..., j] = x[..., j + s]``. The newly revealed strip is zero.
    """
    if shift == 0 or not bool((moves >= 0).any()):
        return x
    B, C, H, W = x.shape
    # One gather from the zero-padded picture, each sample at its move's offset (a table row per
    # move), in place of a copy of each move's samples into place.
    index = _shift_index(H, W, shift, x.device)[moves + 1]  # [B, H * W]
    padded = F.pad(x, (shift, shift, shift, shift)).flatten(2)
    return padded.gather(2, index.unsqueeze(1).expand(B, C, H * W)).view(B, C, H, W)


_SHIFT_INDEX: dict[tuple, Tensor] = {}


def _shift_index(H: int, W: int, s: int, device) -> Tensor:
    """``[5, H * W]``: for ``NO_MOVE`` and each move 0-3, where in the picture padded by ``s`` px
    (``[H + 2s, W + 2s]``, flattened) each output pixel comes from."""
    key = (H, W, s, str(device))
    if key not in _SHIFT_INDEX:
        ys, xs = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
        # out[i, j] = x[i - dy, j - dx]: up (0) shows the picture moving down, right (3) moving left.
        offsets = ((0, 0), (s, 0), (-s, 0), (0, s), (0, -s))
        _SHIFT_INDEX[key] = torch.stack([((ys - dy + s) * (W + 2 * s) + xs - dx + s).flatten()
                                         for dy, dx in offsets]).to(device)
    return _SHIFT_INDEX[key]


def revealed_fan_in(in_shape: tuple[int, int], out_shape: tuple[int, int], kernel: int, stride: int, out_shift: int) -> Tensor:
    """Per move (0-3), how many newly revealed outputs each input position feeds: ``[4, H, W]``.

    After a move of ``out_shift`` output px, the outputs in the revealed strip of the output
    (``out_shift`` rows or columns) have no past: their sums must be built from the whole
    reconstruction under their receptive fields, which costs each nonzero input this many
    synaptic operations per output channel.
    """
    (H, W), (Ho, Wo) = in_shape, out_shape
    rows, cols = torch.arange(Ho).view(-1, 1), torch.arange(Wo).view(1, -1)
    masks = torch.stack([
        (rows < out_shift).expand(Ho, Wo),  # up: the picture moves down, the top rows are new
        (rows >= Ho - out_shift).expand(Ho, Wo),
        (cols < out_shift).expand(Ho, Wo),
        (cols >= Wo - out_shift).expand(Ho, Wo),
    ]).float().unsqueeze(1)
    hits = F.conv_transpose2d(masks, torch.ones(1, 1, kernel, kernel), stride=stride)[:, 0]
    return F.pad(hits, (0, W - hits.shape[-1], 0, H - hits.shape[-2]))


# ------------------------------------------------------------------------------ 8-bit weights
#: netx stores a weight as ``64 x weight``, an even integer in [-256, 254] (8 bits).
WEIGHT_MANT = 64
#: The largest scaled weight, 254 / 64: each layer's largest |weight| is scaled to it.
WEIGHT_MAX = 254 / WEIGHT_MANT


def weight_factor(weight: Tensor) -> Tensor:
    """A layer's weight factor ``k = (254/64) / max|weight|`` (1 for all-zero weights), float64 0-dim, no grad."""
    top = weight.detach().double().abs().max()
    # A tensor over a tensor: a true division (``float / tensor`` multiplies by the reciprocal, 1 ulp off).
    return torch.where(top > 0, torch.full_like(top, WEIGHT_MAX) / top, torch.ones_like(top))


def weight_mantissa(weight: Tensor, k: Tensor | float) -> Tensor:
    """The stored weights: ``k x weight x 64`` rounded to an even integer in [-256, 254] (float64, no grad).

    Rounds half to even (``torch.round``), in float64, so it gives the same integers however it is called.
    """
    return (2 * torch.round(weight.detach().double() * k * WEIGHT_MANT / 2)).clamp(-256, 254)


#: The largest value scale ``c_l`` of any layer in the netx file: netx keeps a state as
#: ``value x 2**12`` (its spike_exp 6 + state_exp 6), so a 24-bit state (Loihi 2; Lava's fixed-point
#: conv clamps its dendritic sums to 24 bits) holds values up to 2**11 = 2048. At ``c = 256`` a
#: pre-activation of 8 model units (3 on a trained ArmNet) still fits.
NETX_MAX_VALUE_SCALE = 256.0


def bias_value(bias: Tensor, c: Tensor | float) -> Tensor:
    """The stored bias: ``c x bias`` rounded to the nearest integer, netx's value units (float64, no grad)."""
    return torch.round(bias.detach().double() * c)


def threshold_value(threshold: float, c: float, integers: bool = False) -> int:
    """netx's ``vThMant`` of a delta threshold (model units) at value scale ``c``: ``round(c t)``.
    ``integers``: the input's, which compares whole grey levels: ``ceil(c t)`` (on integers,
    ``|d| >= ceil(t)`` is ``|d| >= t``; the tolerance keeps ``0.5 x 255 / 255`` at 1)."""
    threshold = max(float(threshold), 0.0)
    return max(0, math.ceil(threshold * c - 1e-9)) if integers else int(math.floor(threshold * c + 0.5))


def fake_quantize(value: Tensor, mantissa: Tensor, unit: Tensor | float) -> Tensor:
    """``mantissa / unit`` in ``value``'s dtype, with the gradient of ``value`` (straight-through).

    The forward value is exactly the quantised one (not ``value + (q - value)``, which rounds).
    """
    return (mantissa / unit).to(value.dtype) + (value - value.detach())


class Block(nn.Module):
    """A layer of the network, runnable two ways with the same parameters.

    - ``plain(x)``: the ANN, on a batch of frames ``[N, ...]``.
    - ``forward(x, state, reset)``: sigma-delta, on a sequence ``[B, T, ...]`` of incoming
      events; returns ``(outgoing events, new state)``.

    Synapse blocks take ``weight=``/``bias=`` in both, to run with other values than their own
    parameters (``ArmNet(quantize_weights=True)`` passes the fake-quantised ones); ``None``: their own.

    ``state_names`` lists the block's state tensors; ``state_shape(in_shape)`` their shapes.
    Synapse blocks also implement ``count(x, first, counter, name)``.
    """

    state_names: tuple[str, ...] = ()

    def plain(self, x: Tensor) -> Tensor:
        raise NotImplementedError

    def out_shape(self, in_shape: tuple[int, ...]) -> tuple[int, ...]:
        """Shape of one frame's output (no batch/time dims) for one frame's input shape."""
        return in_shape

    def count(self, x: Tensor, first: Tensor, counter: ActivityCounter, name: str) -> None:
        """Record the events ``x [B, T, ...]`` that this block receives (none for non-synapse blocks)."""


class Input(Block):
    """Input layer: a delta encoder only (the frames enter the network as changes)."""

    state_names = ("ref",)

    def __init__(self, threshold: float = 0.0, **delta_kwargs):
        super().__init__()
        self.delta = Delta(threshold, **delta_kwargs)

    def plain(self, x: Tensor) -> Tensor:
        return x

    def forward(self, x, state=None, reset=None, *, threshold=None):
        return self.delta(x, state, reset, threshold)


class Flatten(Block):
    """Flattens one frame's features: ``[B, T, C, H, W] -> [B, T, C*H*W]``. Stateless."""

    def plain(self, x: Tensor) -> Tensor:
        return x.flatten(1)

    def out_shape(self, in_shape):
        return (math.prod(in_shape),)

    def forward(self, x, state=None, reset=None):
        return x.flatten(2), {}


class _Synapse(Block):
    """Shared part of the blocks that own a synapse (``self.synapse``: ``nn.Conv2d``/``nn.Linear``)."""

    synapse: nn.Module

    def _params(self, weight: Tensor | None, bias: Tensor | None) -> tuple[Tensor, Tensor]:
        """The weight and bias to use: the given ones (e.g. fake-quantised) or the synapse's own."""
        return (self.synapse.weight if weight is None else weight), (self.synapse.bias if bias is None else bias)

    def _fan_out(self, in_shape: tuple[int, ...]) -> Tensor:
        """Outputs reached by one event at each input position, ``[*spatial]``, times out channels."""
        raise NotImplementedError

    def _mean_fan_out(self) -> float:
        raise NotImplementedError

    def fan_out(self, in_shape: tuple[int, ...], device=None) -> Tensor:
        """``_fan_out(in_shape)`` on ``device``, computed once per shape and device (counting and
        the event cost ask for it on every call)."""
        cache = self.__dict__.setdefault("_fan_out_cache", {})
        key = (tuple(in_shape), str(device))
        if key not in cache:
            cache[key] = self._fan_out(tuple(in_shape)).to(device)
        return cache[key]

    def _macs(self, in_shape: tuple[int, ...]) -> int:
        return int(self._fan_out(in_shape).sum()) * (in_shape[0] if len(in_shape) == 3 else 1)

    def count(self, x: Tensor, first: Tensor, counter: ActivityCounter, name: str) -> None:
        # 1.0 where an event arrived, as a float mask (a bool one is several times slower to
        # make and to sum on the CPU); the counts are small integers, exact in float32.
        active = torch.ne(x.detach(), 0.0, out=torch.empty_like(x, dtype=torch.float32))
        in_shape = tuple(x.shape[2:])
        fan_out = self.fan_out(in_shape, x.device)
        if active.ndim == 5:  # conv: the fan-out depends on the position, not the channel
            per_position = active.sum(2)
            events = per_position.flatten(2).sum(-1).to(torch.int64)
            exact = (per_position * fan_out).flatten(2).sum(-1)
        else:
            events = active.flatten(2).sum(-1).to(torch.int64)
            exact = events * fan_out.reshape(())
        counter.add(
            name,
            first,
            events=events,
            units=float(math.prod(in_shape)),
            synops=events * self._mean_fan_out(),
            synops_exact=exact,
            macs=float(self._macs(in_shape)),
        )


class Conv(_Synapse):
    """Conv synapse + sigma-delta neuron. ``[B, T, C_in, H, W] -> [B, T, C_out, H', W']``.

    No padding (as ArmNet). Parameters: ``synapse.weight``, ``synapse.bias`` (an ``nn.Conv2d``),
    plus ``neuron.delta.threshold`` when the threshold is learnable.
    """

    state_names = SigmaDelta.state_names

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1, *, activation: nn.Module, threshold: float = 0.0, **delta_kwargs):
        super().__init__()
        self.synapse = nn.Conv2d(in_channels, out_channels, kernel_size, stride=stride)
        self.neuron = SigmaDelta(activation, threshold, **delta_kwargs)

    def plain(self, x: Tensor, *, weight: Tensor | None = None, bias: Tensor | None = None) -> Tensor:
        w, b = self._params(weight, bias)
        return self.neuron.activation(F.conv2d(x, w, b, self.synapse.stride))

    def out_shape(self, in_shape):
        c, h, w = in_shape
        k, s = self.synapse.kernel_size[0], self.synapse.stride[0]
        return (self.synapse.out_channels, (h - k) // s + 1, (w - k) // s + 1)

    def forward(self, x, state=None, reset=None, *, weight=None, bias=None, threshold=None):
        _check_sequence(x, 5, "Conv")
        w, b = self._params(weight, bias)
        # Linear synapse: one conv over all B*T event frames, no bias (it joins after sigma).
        z = F.conv2d(x.flatten(0, 1), w, None, self.synapse.stride).unflatten(0, x.shape[:2])
        return self.neuron(z, b.view(-1, 1, 1), state, reset, threshold)

    def _fan_out(self, in_shape):
        _, h, w = in_shape
        _, ho, wo = self.out_shape(in_shape)
        k, s = self.synapse.kernel_size[0], self.synapse.stride[0]
        # Transposed conv of ones: how many output positions each input position feeds.
        hits = F.conv_transpose2d(torch.ones(1, 1, ho, wo), torch.ones(1, 1, k, k), stride=s)[0, 0]
        hits = F.pad(hits, (0, w - hits.shape[1], 0, h - hits.shape[0]))
        return hits * self.synapse.out_channels

    def _mean_fan_out(self):
        k, s = self.synapse.kernel_size[0], self.synapse.stride[0]
        return self.synapse.out_channels * k * k / (s * s)


class _Linear(_Synapse):
    """Geometry shared by the dense blocks: every event reaches all ``out_features``."""

    def out_shape(self, in_shape):
        return (self.synapse.out_features,)

    def _fan_out(self, in_shape):
        return torch.tensor(float(self.synapse.out_features))

    def _mean_fan_out(self):
        return float(self.synapse.out_features)

    def _macs(self, in_shape):
        return self.synapse.in_features * self.synapse.out_features


class Dense(_Linear):
    """Dense synapse + sigma-delta neuron. ``[B, T, F_in] -> [B, T, F_out]``."""

    state_names = SigmaDelta.state_names

    def __init__(self, in_features: int, out_features: int, *, activation: nn.Module, threshold: float = 0.0, **delta_kwargs):
        super().__init__()
        self.synapse = nn.Linear(in_features, out_features)
        self.neuron = SigmaDelta(activation, threshold, **delta_kwargs)

    def plain(self, x: Tensor, *, weight: Tensor | None = None, bias: Tensor | None = None) -> Tensor:
        return self.neuron.activation(F.linear(x, *self._params(weight, bias)))

    def forward(self, x, state=None, reset=None, *, weight=None, bias=None, threshold=None):
        _check_sequence(x, 3, "Dense")
        w, b = self._params(weight, bias)
        return self.neuron(F.linear(x, w), b, state, reset, threshold)


class Output(_Linear):
    """Dense synapse + sigma only: the output is the reconstructed value, not events.

    ``[B, T, F_in] -> [B, T, F_out]``; at threshold 0 it equals ``synapse(x)`` at every step.
    State: ``{"sigma": ...}``.
    """

    state_names = ("sigma",)

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        self.synapse = nn.Linear(in_features, out_features)
        self.sigma = Sigma()

    def plain(self, x: Tensor, *, weight: Tensor | None = None, bias: Tensor | None = None) -> Tensor:
        return F.linear(x, *self._params(weight, bias))

    def forward(self, x, state=None, reset=None, *, weight=None, bias=None):
        _check_sequence(x, 3, "Output")
        w, b = self._params(weight, bias)
        s, acc = self.sigma(F.linear(x, w), None if state is None else {"acc": state["sigma"]}, reset)
        return s + b, {"sigma": acc["acc"]}
