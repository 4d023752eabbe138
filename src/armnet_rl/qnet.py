"""ArmNet as a TorchRL Q-network: TensorDict modules that read frames and write ``action_value``.

``make_qnet(kind, seq, ...)`` is the one entry point the training pipeline needs. Observations
are uint8 ``[*B, 5, C, H, W]`` in fixed mode (frame -1 newest) and ``[*B, C, H, W]`` in variable
mode:

- ``("ann", "fixed")``: ``FrameQNet`` on the newest frame of the stack (``[..., -1, :, :, :]``).
  The ANN is a one-frame network; on the newest frame it is the exact counterpart of the
  sigma-delta network at threshold 0, whose Q after 5 frames equals the ANN's on frame 5.
- ``("ann", "variable")``: ``FrameQNet`` on the single frame.
- ``("sigma_delta", "fixed")``: ``FrameQNet`` running the 5 frames from a zero state; Q is the
  sigma output after the last (newest) frame.
- ``("sigma_delta", "variable")``: ``SigmaDeltaQNet``, one frame per call; the state comes from
  the TensorDict and goes back to it (TorchRL's recurrent convention).

With ``motion_compensation`` the modules also read the camera's moves (``armnet_rl.sdnn.NO_MOVE``
= -1 for none): ``"moves"`` ``[*B, 5]`` beside a fixed-mode stack (the move before each frame) and
``"move"`` ``[*B]`` beside a variable-mode frame (the move that led to it); the env writes both.

Every module writes ``"action_value"`` ``[*B, 4]`` and works inside ``QValueActor`` /
``QValueModule`` and beside ``EGreedyModule``; ``frames`` are uint8 as the env gives them.

State keys (``SigmaDeltaQNet`` only, listed in ``qnet.state_keys``), nested under ``"sd_state"``:
``("sd_state", "<layer>_<part>")`` for the network's state (``input_ref``, ``conv1_sigma``,
``conv1_ref``, ..., ``output_sigma``: 31,692 floats per env for RGB 40 x 40, about 127 kB, twice
per stored transition because of ``("next", ...)``) and ``("sd_state", "step")``, int64 ``[*B, 1]``,
the frames processed since the last reset. Exclude them from a replay buffer with
``td.exclude("sd_state", ("next", "sd_state"))``: training in sequence mode starts from the zero
state and does not need them.

Sequence mode (training on replay slices, variable mode): with a ``[B, T]`` tensordict
(observation ``[B, T, C, H, W]``, ``is_init`` ``[B, T, 1]``) call the module inside
``torchrl.modules.set_recurrent_mode(True)`` (TorchRL losses turn it on by themselves), or call
``qnet.forward_sequence(td)``. It starts from the zero state at ``t = 0``, resets wherever
``is_init`` is True and after every ``max_len`` steps, exactly as acting step by step does, and
writes ``action_value`` ``[B, T, 4]`` (no state keys). The stateless modules accept any batch
shape, so the same call works for them.

Activity counting (events, event rate, synaptic operations per layer, ANN MACs; first frame vs
later frames; per decision)::

    with qnet.count_activity() as counter:
        env.rollout(100, policy)
    stats = counter.summary()
    stats["per_decision"]["total"]["synops"], stats["per_decision"]["total"]["event_rate"]

See ``armnet_rl.sdnn.ActivityCounter`` for the fields. Outside the ``with`` nothing is counted.
"""
from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.data import Unbounded
from torchrl.envs.transforms import TensorDictPrimer
from torchrl.modules import recurrent_mode

from .errors import ConfigError
from .models import KINDS, ArmNet
from .sdnn import NO_MOVE, ActivityCounter, EventCost
from .task import SEQS

MOVE_KEY = "move"  # [*B] int64: the camera's move before this frame (-1: none)
MOVES_KEY = "moves"  # [*B, L] int64: the move before each frame of a stack or window
STATE_KEY = "sd_state"
STEP_KEY = (STATE_KEY, "step")

__all__ = ["FrameQNet", "MOVE_KEY", "MOVES_KEY", "SigmaDeltaQNet", "STATE_KEY", "make_qnet", "sequence_resets"]


def sequence_resets(is_init: Tensor, max_len: int | None) -> Tensor:
    """Where a sequence of steps starts from the zero state, ``[N, T]`` bool.

    ``is_init`` is bool ``[N, T]``. Step 0 always starts (a slice carries no state); so does
    every ``is_init`` step and, with ``max_len``, every ``max_len``-th step after a start.
    """
    start = is_init.clone()
    start[:, 0] = True
    if max_len is None:
        return start
    steps = torch.arange(start.shape[1], device=start.device).expand_as(start)
    last_start = torch.where(start, steps, torch.zeros_like(steps)).cummax(dim=1).values
    return (steps - last_start) % max_len == 0


class _ArmQNet(TensorDictModuleBase):
    """What every ArmNet Q-module shares: the network, the keys, the activity counter."""

    def __init__(self, net: ArmNet, seq: str, observation_key="observation", action_value_key="action_value"):
        super().__init__()
        if seq not in SEQS:
            raise ConfigError(f"seq must be one of {SEQS}, got {seq!r}")
        self.net = net
        self.seq = seq
        self.observation_key = observation_key
        self.action_value_key = action_value_key
        self.counter: ActivityCounter | None = None
        self.cost: EventCost | None = None
        self.state_keys: list[tuple[str, str]] = []

    @property
    def kind(self) -> str:
        return self.net.kind

    @contextlib.contextmanager
    def count_activity(self) -> Iterator[ActivityCounter]:
        """Count events and synaptic operations of every call made inside the ``with``."""
        previous, self.counter = self.counter, ActivityCounter()
        try:
            yield self.counter
        finally:
            self.counter = previous

    @contextlib.contextmanager
    def measure_cost(self, count_synops: bool = True) -> Iterator[EventCost]:
        """Sum the event cost (a sparsity loss, with gradient) of every call made inside the ``with``;
        ``count_synops``: also the exact synops (a count for the log, no gradient)."""
        previous, self.cost = self.cost, EventCost(self.net.macs_per_frame(), count_synops)
        try:
            yield self.cost
        finally:
            self.cost = previous

    @property
    def motion_compensation(self) -> bool:
        return self.net.motion_compensation

    def _moves(self, td: TensorDictBase, key: str, shape) -> Tensor | None:
        """The moves ``key`` reshaped to ``shape``, or None when the network does not use them."""
        if not self.motion_compensation:
            return None
        moves = td.get(key, None)
        if moves is None:
            raise ValueError(f"motion compensation needs the camera's moves under {key!r} (make_env(..., motion=True) writes them)")
        return moves.reshape(shape).to(torch.int64)

    def _observation(self, td: TensorDictBase, frame_dims: int) -> Tensor:
        obs = td.get(self.observation_key)
        if obs.ndim != td.batch_dims + frame_dims or obs.shape[: td.batch_dims] != td.batch_size:
            layout = "5, C, H, W" if frame_dims == 4 else "C, H, W"
            raise ValueError(
                f"{self.observation_key!r} has shape {tuple(obs.shape)} in a tensordict of batch size "
                f"{tuple(td.batch_size)}; expected [*batch, {layout}] for seq={self.seq!r}"
            )
        return obs


class FrameQNet(_ArmQNet):
    """A stateless Q-module: the ANN (both modes) or the sigma-delta network in fixed mode.

    Fixed mode reads ``[*B, L, C, H, W]`` (frame -1 is the newest): the ANN uses only the newest
    frame, the sigma-delta network runs all ``L`` from a zero state and returns the Q-values
    after the last. Variable mode (ANN only) reads one frame ``[*B, C, H, W]``.
    in_keys ``[observation]``, out_keys ``[action_value]``.
    """

    def __init__(self, net: ArmNet, seq: str, observation_key="observation", action_value_key="action_value"):
        super().__init__(net, seq, observation_key, action_value_key)
        if net.kind == "sigma_delta" and seq == "variable":
            raise ValueError("a sigma-delta network in seq='variable' carries state: use SigmaDeltaQNet, not FrameQNet")
        self.in_keys = [observation_key] + ([MOVES_KEY] if net.motion_compensation else [])
        self.out_keys = [action_value_key]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if self.seq == "fixed":
            obs = self._observation(td, 4)
            if self.kind == "ann":
                obs = obs[..., -1:, :, :, :]
        else:
            obs = self._observation(td, 3).unsqueeze(-4)
        frames = obs.reshape(-1, *obs.shape[-4:])
        moves = self._moves(td, MOVES_KEY, frames.shape[:2])
        # A decision is the last step's Q: only its gradient is needed.
        q, _ = self.net(frames, moves=moves, counter=self.counter, cost=self.cost, grad_last_only=True)
        if self.counter is not None:
            self.counter.add_decisions(frames.shape[0])
        td.set(self.action_value_key, q[:, -1].reshape(*td.batch_size, -1))
        return td


class SigmaDeltaQNet(_ArmQNet):
    """The sigma-delta network in variable mode: one frame per call, state in the TensorDict.

    Follows TorchRL's recurrent-module convention (as ``LSTMModule``):

    - in_keys ``[observation, *state_keys, "is_init"]``, out_keys
      ``[action_value, *(("next", *k) for k in state_keys)]``;
    - ``make_tensordict_primer()`` declares the state, so a ``Collector`` built with
      ``auto_register_policy_transforms=True`` adds the primer and ``InitTracker`` by itself;
    - the state resets where ``is_init`` is True and after ``max_len`` frames (``None``: never),
      the paper's growing-then-capped sequence;
    - under ``set_recurrent_mode(True)`` (or ``default_recurrent_mode=True``) it runs a
      ``[B, T]`` tensordict in sequence mode, see ``forward_sequence``.
    """

    def __init__(
        self,
        net: ArmNet,
        *,
        max_len: int | None = 5,
        observation_key="observation",
        action_value_key="action_value",
        default_recurrent_mode: bool = False,
    ):
        super().__init__(net, "variable", observation_key, action_value_key)
        if net.kind != "sigma_delta":
            raise ValueError(f"SigmaDeltaQNet needs a sigma-delta ArmNet, got kind={net.kind!r}")
        if max_len is not None and max_len < 1:
            raise ConfigError(f"max_len must be >= 1 or None, got {max_len!r}")
        self.max_len = max_len
        self.default_recurrent_mode = bool(default_recurrent_mode)
        self._state_shapes = net.state_shapes()
        self.state_keys = [(STATE_KEY, name) for name in net.state_names] + [STEP_KEY]
        self.in_keys = [observation_key, *self.state_keys, "is_init"] + ([MOVE_KEY] if net.motion_compensation else [])
        self.out_keys = [action_value_key, *(("next", *key) for key in self.state_keys)]

    @property
    def recurrent_mode(self) -> bool:
        mode = recurrent_mode()
        return self.default_recurrent_mode if mode is None else bool(mode)

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The primer that puts the zero state into the env's reset tensordict."""
        specs = {(STATE_KEY, name): Unbounded(shape=shape) for name, shape in self.net.state_shapes().items()}
        specs[STEP_KEY] = Unbounded(shape=(1,), dtype=torch.int64)
        return TensorDictPrimer(specs, expand_specs=True)

    def _is_init(self, td: TensorDictBase) -> Tensor:
        is_init = td.get("is_init", None)
        if is_init is None:
            raise ValueError("the tensordict has no 'is_init': add torchrl.envs.InitTracker (the Collector adds it with auto_register_policy_transforms=True)")
        return is_init.to(torch.bool)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if self.recurrent_mode:
            return self.forward_sequence(td)
        obs = self._observation(td, 3)
        batch = td.batch_size
        frames = obs.reshape(-1, 1, *obs.shape[-3:])
        n = frames.shape[0]
        reset = self._is_init(td).reshape(n)
        stored = [td.get(key, None) for key in self.state_keys]
        if any(value is None for value in stored):
            # No state yet (a call outside an env with the primer): every sample starts.
            state, steps = None, torch.zeros(n, dtype=torch.int64, device=frames.device)
            reset = torch.ones_like(reset)
        else:
            state = {key[1]: value.reshape(n, *self._state_shapes[key[1]]) for key, value in zip(self.state_keys[:-1], stored[:-1])}
            steps = stored[-1].reshape(n)
            if self.max_len is not None:
                reset = reset | (steps >= self.max_len)
        moves = self._moves(td, MOVE_KEY, (n, 1))
        q, new_state = self.net(frames, state, reset.unsqueeze(1), moves=moves, counter=self.counter, cost=self.cost)
        if self.counter is not None:
            self.counter.add_decisions(n)
        td.set(self.action_value_key, q[:, 0].reshape(*batch, -1))
        for name, value in new_state.items():
            td.set(("next", STATE_KEY, name), value.reshape(*batch, *value.shape[1:]))
        steps = torch.where(reset, torch.ones_like(steps), steps + 1)
        td.set(("next", *STEP_KEY), steps.reshape(*batch, 1))
        return td

    def forward_sequence(self, td: TensorDictBase) -> TensorDictBase:
        """Sequence mode on a ``[B, T]`` tensordict (time is the last batch dim, as TorchRL's).

        Reads ``observation`` ``[B, T, C, H, W]`` and ``is_init`` ``[B, T, 1]``; ignores any stored
        state; writes ``action_value`` ``[B, T, 4]``. More leading batch dims are allowed.
        A flat ``[N]`` batch is refused: its samples are not consecutive steps.
        """
        if td.batch_dims < 2:
            raise ValueError(
                f"sequence mode needs a [B, T] tensordict (time last), got batch size {tuple(td.batch_size)}; "
                "reshape replay samples to [num_slices, slice_len]"
            )
        obs = self._observation(td, 3)
        moves = self._moves(td, MOVE_KEY, obs.shape[:-3])
        q = self.q_sequence(obs, self._is_init(td), moves)
        td.set(self.action_value_key, q)
        return td

    def q_sequence(self, observation: Tensor, is_init: Tensor, moves: Tensor | None = None,
                   grad_last_only: bool = False) -> Tensor:
        """Tensor-level sequence mode: ``[*B, T, C, H, W]``, ``[*B, T(, 1)]`` and, with motion
        compensation, the moves ``[*B, T]`` -> ``[*B, T, n_actions]``. ``grad_last_only``: only
        the last step's Q will be back-propagated (``ArmNet.forward``)."""
        batch_t = observation.shape[:-3]
        T = batch_t[-1]
        frames = observation.reshape(-1, T, *observation.shape[-3:])
        reset = sequence_resets(is_init.to(torch.bool).reshape(frames.shape[0], T), self.max_len)
        if moves is not None:
            moves = moves.reshape(frames.shape[0], T).to(torch.int64)
        elif self.motion_compensation:
            moves = torch.full((frames.shape[0], T), NO_MOVE, dtype=torch.int64, device=frames.device)
        q, _ = self.net(frames, None, reset, moves=moves, counter=self.counter, cost=self.cost, grad_last_only=grad_last_only)
        if self.counter is not None:
            self.counter.add_decisions(frames.shape[0] * T)
        return q.reshape(*batch_t, -1)


def make_qnet(kind: str, seq: str, *, max_len: int | None = 5, observation_key: str = "observation",
              **net_kwargs) -> FrameQNet | SigmaDeltaQNet:
    """Build ArmNet wrapped as a TensorDict Q-module writing ``"action_value"``.

    Args:
        kind: ``"ann"`` or ``"sigma_delta"``.
        seq: ``"fixed"`` (observation ``[*B, 5, C, H, W]``, a 5-frame stack, frame -1 newest; the
            ANN uses the newest frame) or ``"variable"`` (observation ``[*B, C, H, W]``; the
            sigma-delta network carries its state in the TensorDict).
        max_len: variable sigma-delta mode only: reset the state after this many frames
            (``None``: only at ``is_init``).
        net_kwargs: ``ArmNet``'s keywords (``in_channels``, ``image_size``, ``n_actions``,
            ``threshold``, ...), passed to it as they are: one definition, no relay.

    The returned module exposes ``.net`` (the ``ArmNet``), ``.state_keys`` (empty unless
    stateful), ``.count_activity()`` and, when stateful, ``.make_tensordict_primer()`` and
    ``.forward_sequence(td)``.
    """
    if kind not in KINDS:
        raise ConfigError(f"kind must be one of {KINDS}, got {kind!r}")
    if seq not in SEQS:
        raise ConfigError(f"seq must be one of {SEQS}, got {seq!r}")
    net = ArmNet(kind, **net_kwargs)
    if kind == "sigma_delta" and seq == "variable":
        return SigmaDeltaQNet(net, max_len=max_len, observation_key=observation_key)
    return FrameQNet(net, seq, observation_key=observation_key)
