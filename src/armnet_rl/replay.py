"""The replay buffer's camera frames, each stored once.

A fixed-mode observation is the last N camera frames, ``[N, C, H, W]`` uint8 (N = ``seq.frames``;
a 40 x 40 px RGB frame is 4.8 kB). Stored as the collector hands them over, a transition holds
2N frames (its observation and its next observation) and each camera frame sits in 2N
transitions: 48 kB per transition at N = 5. Here each frame goes once into a *frame ring*, a
TorchRL storage of single frames ``[C, H, W]``, and a transition keeps the numbers of its N + 1
frames in ``"frame_ids"`` ``[N + 1]`` int64: the observation's N frames, oldest first, then the
next observation's newest. The buffer's :class:`StackFrames` transform rebuilds both stacks when
a batch is sampled (observation: frames ``ids[:N]``, next observation: ``ids[1:]``), bit for bit
the stacks the collector gave, since an observation is the previous one shifted by one frame and
an episode's first is its reset frame repeated N times (``CatFrames(padding="same")``).

The same serves the variable mode's learner window (key ``"frames"``, N = the window) and
single-frame observations (N = 1; the frame has no time dimension), where each frame is shared
by the transition it ends and the one it starts.

A frame's number counts the frames the ring was given since the run began; its place in the
ring is that number modulo the ring's capacity, since the ring is written in order. The ring
holds the transition buffer's capacity in frames (each transition brings one new frame, its
next observation's), plus ``reserve`` x capacity for episode starts (a reset frame is no
transition's next frame) and ``(N + 1)`` collector batches for the frames of transitions in
flight (one more per step that n-step transitions wait). A run whose episodes average fewer than ``1 / reserve`` steps over a whole buffer would
overwrite frames that stored transitions still use: :meth:`FrameStore.check` stops it with a
message instead (``buffer.frame_reserve``).

With n-step returns (``loss.n_steps`` > 1) a transition's next observation is the one up to n steps
on, no longer its observation shifted by one frame: :func:`n_step_rows` runs TorchRL's
``MultiStepTransform`` on the numbered transitions, and a transition then keeps ``2N`` numbers,
its observation's N frames and its next observation's N (``FRAME_IDS`` ``[2N]``; for N = 1 the two
layouts are the same), and the stored-state learner's next state is the one n steps on.

The stored-state learner's states (``seq.learner=stored``) live in a second ring of the same
kind, the *state ring* (key ``"sd_state"``, N = 1, numbers in ``"state_ids"``): a transition's
state is the previous step's next state, so each state is stored once where a transition's row
held two. An episode's first state is the zero state (the primer's, and the network resets there
anyway), so it takes no place in the ring: its number is ``ZERO`` (-1), and sampling gives zeros
(``zero_starts=True``). The ring then needs no reserve for episode starts.

This module knows nothing of the config, the network or the env: only TensorDict keys.
"""
from __future__ import annotations

import math
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Transform

from .errors import RunError

__all__ = ["FRAME_IDS", "FrameStore", "STATE_IDS", "StackFrames", "ZERO", "n_step_rows"]

FRAME_IDS = "frame_ids"
STATE_IDS = "state_ids"
ZERO = -1  # the number of the zero item, which a ring with zero_starts does not store
_NONE_NEEDED = torch.iinfo(torch.int64).max


class FrameStore:
    """The frame ring of one replay buffer, and each env's frames carried between collector batches.

    Args:
        key: the observation key whose frames are stored (``"observation"`` or ``"frames"``);
            ``("next", key)`` goes with it.
        frames: N, frames per observation (1 for a single frame).
        stacked: whether the observation has a time dimension (``[..., N, C, H, W]``) or is
            one frame (``[..., C, H, W]``, N = 1).
        capacity: the transition buffer's capacity (transitions).
        frames_per_batch: transitions per collector batch (for the in-flight margin).
        reserve: extra frames for episode starts, a fraction of ``capacity``.
        scratch_dir: a folder for a memory-mapped ring (``buffer.storage=memmap``); None keeps
            it in memory.
        ids_key: the key of the transitions' numbers (``"frame_ids"``; the state ring's ``"state_ids"``).
        zero_starts: an episode's first item is zeros: not stored, numbered ``ZERO`` (one item
            per observation only, ``frames=1``), and no reserve is needed.
        lag: steps a transition waits before it is stored (n with n-step returns,
            :func:`n_step_rows`): its frames must stay that much longer.
    """

    def __init__(self, key, frames: int, stacked: bool, capacity: int, frames_per_batch: int,
                 reserve: float = 0.25, scratch_dir: Path | None = None, ids_key: str = FRAME_IDS,
                 zero_starts: bool = False, lag: int = 0):
        if not stacked and frames != 1:
            raise ValueError(f"a single-frame observation has 1 frame, got frames={frames}")
        if zero_starts and frames != 1:
            raise ValueError(f"zero_starts needs one item per observation, got frames={frames}")
        self.key, self.n, self.stacked, self.ids_key, self.zero_starts = key, frames, stacked, ids_key, zero_starts
        self.reserve = 0.0 if zero_starts else reserve
        # A batch brings at most frames_per_batch frames, so frames_per_batch per step of lag is ample.
        self.capacity = capacity + math.ceil(self.reserve * capacity) + (frames + 1 + lag) * frames_per_batch
        storage = (LazyTensorStorage(self.capacity) if scratch_dir is None
                   else LazyMemmapStorage(self.capacity, scratch_dir=scratch_dir))
        self.ring = TensorDictReplayBuffer(storage=storage)
        self.written = 0  # frames given to the ring since the run began
        self.carried: torch.Tensor | None = None  # [E, N]: each env's observation frames for its next step
        self.oldest = torch.full((capacity,), _NONE_NEEDED)  # per buffer row: its oldest frame

    # ------------------------------------------------------------------ writing
    def add(self, data: TensorDictBase) -> TensorDictBase:
        """Put the new frames of a collector batch ``[E, T]`` into the ring and return the batch
        flattened to ``[E * T]``, with ``"frame_ids"`` instead of the two frame stacks.

        Per env, the observation of a step is the previous one's frames shifted by one, with the
        previous step's next frame last; at an episode's first step (``"is_init"``) it is the
        reset frame N times (with ``zero_starts``: ``ZERO``, nothing stored). Only reset frames
        and next frames are new.
        """
        E, T = data.batch_size
        obs, nxt = data.get(self.key), data.get(("next", self.key))
        start = data.get("is_init").reshape(E, T).clone()
        count, new, ids = self.written, [], torch.empty(E, T, self.n + 1, dtype=torch.int64)
        carried = self.carried
        if carried is None:  # the run's first batch (or a resume without the buffer): each env's whole stack
            first = obs[:, 0] if self.stacked else obs[:, 0].unsqueeze(1)
            new.append(first.flatten(0, 1))
            carried = torch.arange(count, count + E * self.n).reshape(E, self.n)
            count += E * self.n
            start[:, 0] = False
        if self.stacked:
            obs, nxt = obs[:, :, -1], nxt[:, :, -1]  # the newest frame of each stack
        for t in range(T):  # T steps of all E envs at once (10 with the defaults)
            s = start[:, t]
            k = int(s.sum())
            if k and self.zero_starts:
                carried = carried.clone()
                carried[s] = ZERO
            elif k:
                carried = carried.clone()
                carried[s] = torch.arange(count, count + k).unsqueeze(1).expand(k, self.n)
                new.append(obs[s, t])
                count += k
            next_ids = torch.arange(count, count + E)
            new.append(nxt[:, t])
            count += E
            ids[:, t, :self.n] = carried
            ids[:, t, self.n] = next_ids
            carried = torch.cat([carried[:, 1:], next_ids.unsqueeze(1)], dim=1)
        frames = torch.cat(new)
        self.ring.extend(TensorDict({"frame": frames}, batch_size=[frames.shape[0]]))
        self.written, self.carried = count, carried
        rows = data.exclude(self.key, ("next", self.key)).reshape(-1)
        rows.set(self.ids_key, ids.reshape(E * T, self.n + 1))
        return rows

    def check(self, index: torch.Tensor, rows: TensorDictBase) -> None:
        """Note the buffer rows ``index`` just written with ``rows``; stop the run if any stored
        transition now needs a frame the ring has overwritten."""
        ids = rows.get(self.ids_key)
        self.oldest[index] = ids.masked_fill(ids == ZERO, _NONE_NEEDED).min(dim=1).values
        carried = self.carried.masked_fill(self.carried == ZERO, _NONE_NEEDED)
        needed = min(int(self.oldest.min()), int(carried.min()))
        if needed < self.written - self.capacity:
            raise RunError(
                f"the replay buffer's frame ring overwrote frames that stored transitions need: the buffer held more "
                f"episode starts than buffer.frame_reserve={self.reserve} x its capacity; start again with a larger "
                f"buffer.frame_reserve (episodes of k steps on average need 1/k)")

    # ------------------------------------------------------------------ reading
    def stacks(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The observations and next observations of transitions with frame numbers ``ids``
        ``[B, N + 1]`` (or ``[B, 2N]``, n-step: :func:`n_step_rows`): two ``[B, N, C, H, W]``
        (``[B, C, H, W]`` unstacked) uint8 tensors."""
        flat = ids.reshape(-1)
        frames = self.ring.storage[flat.clamp(min=0) % self.capacity].get("frame")
        if self.zero_starts:
            zero = flat == ZERO
            frames = frames.apply(lambda x: _zero_rows(x, zero)) if isinstance(frames, TensorDictBase) else _zero_rows(frames, zero)
        frames = frames.reshape(*ids.shape, *frames.shape[1:])
        obs, nxt = (frames[:, :self.n], frames[:, self.n:]) if ids.shape[1] == 2 * self.n else (frames[:, :-1], frames[:, 1:])
        return (obs, nxt) if self.stacked else (obs[:, 0], nxt[:, 0])

    def frame_bytes(self) -> int:
        """Bytes the ring holds (allocated: all its capacity)."""
        if len(self.ring) == 0:
            return 0
        one = self.ring.storage[0].get("frame")
        leaves = one.values(True, True) if isinstance(one, TensorDictBase) else [one]
        return self.capacity * sum(x.numel() * x.element_size() for x in leaves)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {"written": self.written, "carried": self.carried, "oldest": self.oldest.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.written, self.carried = state["written"], state["carried"]
        self.oldest = state["oldest"].clone()


_AT_END = {key: f"{key}_at_end" for key in ("done", "terminated", "truncated")}


def n_step_rows(multistep, rows: TensorDictBase, ids_keys=(FRAME_IDS, STATE_IDS)) -> TensorDictBase | None:
    """The n-step transitions of a collector batch of numbered transitions ``rows`` ``[E, T]``
    (:meth:`FrameStore.add`, reshaped), flat, ready for the buffer; None while every one still waits
    for its n-th step (the run's first batch, when T <= n).

    ``multistep`` is TorchRL's ``MultiStepTransform``: it keeps each env's last n steps until the
    next batch brings their future, sums the discounted rewards into ``("next", "reward")``, moves
    every other ``"next"`` entry n - 1 steps on (fewer at an episode's end) and writes
    ``"steps_to_next_obs"``, from which the DQN loss's TD(0) target takes ``gamma ** steps``. It
    leaves the done flags at step t; the target needs those of the window's last step (a
    transition whose window reaches a termination must not bootstrap), so they travel as ordinary
    ``"next"`` entries and are put back. The next observation's numbers travel the same way, in
    each ring's key of ``ids_keys`` that the rows hold: ``[N + 1]`` numbers become ``[2N]``, the
    observation's N and the next observation's N (the frames; the stored-state learner's state
    and next state, N = 1, keep their layout of two).
    """
    keys = [key for key in ids_keys if key in rows.keys()]
    rows = rows.clone(False)
    for key in keys:
        rows.set(("next", f"n_step_{key}"), rows.get(key)[..., 1:])
    for key, end in _AT_END.items():
        rows.set(("next", end), rows.get(("next", key)))
    out = multistep.inv(rows)
    if out is None:
        return None
    for key, end in _AT_END.items():
        out.set(("next", key), out.get(("next", end)))
    for key in keys:
        ids = out.get(key)
        out.set(key, torch.cat([ids[..., : ids.shape[-1] - 1], out.get(("next", f"n_step_{key}"))], dim=-1))
    # What the loss does not read: TorchRL's bookkeeping of the transform (the loss takes the
    # discount from steps_to_next_obs).
    drop = [*[("next", f"n_step_{key}") for key in keys], *[("next", end) for end in _AT_END.values()],
            ("next", "original_reward"), "gamma", "nonterminal"]
    return out.exclude(*drop).reshape(-1)


def _zero_rows(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """``x [R, ...]`` with the rows where ``rows [R]`` is True set to zero, in place (``x`` is a
    gathered copy)."""
    # Only the listed rows are written (a broadcast bool mask would pass over every element).
    index = rows.nonzero().squeeze(1)
    return x.index_fill_(0, index, 0) if index.numel() else x


class StackFrames(Transform):
    """The replay buffer's transform: a sampled batch gets its observation and next observation
    (or state and next state) back from its numbers (:meth:`FrameStore.stacks`)."""

    def __init__(self, store: FrameStore):
        super().__init__(in_keys=[], out_keys=[])
        self.store = store

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs, nxt = self.store.stacks(td.get(self.store.ids_key))
        td.set(self.store.key, obs)
        td.set(("next", self.store.key), nxt)
        return td
