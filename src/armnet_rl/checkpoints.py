"""Checkpoints: everything a run needs to continue exactly where it was.

``checkpoints/last.pt`` holds the weights, the loss module (target network), the optimiser, the
exploration and collector state, the collector's carried tensordict, the numpy task (positions,
step counts, each episode's view, panel and camera gains, the env's generator) and the three global
generators (torch, numpy, Python). The replay buffer is dumped beside it as ``buffer-<frames>/``
(TorchRL's ``ReplayBuffer.dumps``: the sampler's priorities, the writer's cursor), and ``last.pt``
names it, so a kill between the two writes leaves the previous pair intact.

The buffer's rows are not rewritten at every checkpoint: :class:`RowSegments`, TorchRL's storage
checkpointer hook, writes only the rows added since the previous checkpoint, as one segment under
``checkpoints/buffer-rows/``, and the dump lists the segments that rebuild the storage. A 40k run
so writes its buffer once (it wrote the whole preallocated storage at each of its 4 checkpoints).
The frame ring behind the buffer (:mod:`armnet_rl.replay`) is checkpointed the same way, under
``checkpoints/frame-rows/`` (the stored-state learner's state ring under ``checkpoints/state-rows/``),
and its counters go into ``last.pt``.
``p`` below is a run's ``training.Parts``.
"""
from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data.replay_buffers.checkpointers import StorageCheckpointerBase

from .augment import EXTRA
from .errors import RunError
from .files import atomic_dir, save_torch, write_json

__all__ = ["CHECKPOINT_VERSION", "ROWS_DIR", "RowSegments", "save_checkpoint", "load_checkpoint", "restore",
           "last_weights", "drop_replay"]

CHECKPOINT_VERSION = 1
ROWS_DIR = "buffer-rows"  # under checkpoints/: the replay buffer's row segments
FRAME_ROWS_DIR = "frame-rows"  # under checkpoints/: the frame ring's (armnet_rl.replay)
STATE_ROWS_DIR = "state-rows"  # under checkpoints/: the state ring's (seq.learner=stored)


class RowSegments(StorageCheckpointerBase):
    """A replay storage checkpointer that writes only the rows added since its previous dump.

    Segment ``rows-<a>-<b>/`` under ``rows_dir`` holds the rows written a-th to (b-1)-th (counted
    by the buffer's writer since the run began), a TensorDict memmap in write order; row r sits
    at storage index ``r mod capacity``. ``dumps(storage, path)`` adds the segment of the new
    rows and writes ``path/segments.json``, the list that rebuilds the storage when replayed in
    order; ``loads`` replays it. Once the segments would hold more than twice the capacity (a
    buffer that wrapped around), one segment of the newest ``capacity`` rows replaces them, so
    the folder stays under 3 capacities. ``written``: the writer's row count, read at each dump.
    """

    def __init__(self, rows_dir: Path, written):
        self.rows_dir = Path(rows_dir)
        self.written = written
        self.segments: list[tuple[int, int]] = []  # (a, b) in replay order

    @staticmethod
    def name(a: int, b: int) -> str:
        return f"rows-{a}-{b}"

    def dumps(self, storage, path):
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        total, cap = int(self.written()), storage.max_size
        start = self.segments[-1][1] if self.segments else 0
        held = sum(b - a for a, b in self.segments)
        if held + total - start > 2 * cap:
            self.segments, start = [], max(0, total - cap)
        if total > start:
            rows = torch.arange(start, total) % cap
            with atomic_dir(self.rows_dir / self.name(start, total)) as tmp:
                storage._storage[rows].memmap(tmp)
            self.segments.append((start, total))
        write_json(path / "segments.json", {"segments": self.segments, "len": len(storage), "capacity": cap})

    def loads(self, storage, path):
        meta = json.loads((Path(path) / "segments.json").read_text())
        for a, b in meta["segments"]:
            seg = self.rows_dir / self.name(a, b)
            if not seg.is_dir():
                raise RunError(f"the checkpoint's replay rows {str(seg)!r} are missing: an exact resume needs them; "
                               "start a new run instead")
            storage.set(torch.arange(a, b) % meta["capacity"], TensorDict.load_memmap(seg), set_cursor=False)
        storage._len = meta["len"]
        self.segments = [tuple(s) for s in meta["segments"]]

    def remove_unlisted(self) -> None:
        """Delete segments the current list does not name (replaced ones, or a killed dump's)."""
        keep = {self.name(a, b) for a, b in self.segments}
        for seg in self.rows_dir.glob("rows-*"):
            if seg.name not in keep:
                shutil.rmtree(seg, ignore_errors=True)


def _row_segments(storage, rows_dir: Path, written) -> RowSegments:
    """``storage``'s :class:`RowSegments` (writing under ``rows_dir``), installed on first use."""
    if not isinstance(storage.checkpointer, RowSegments):
        storage.checkpointer = RowSegments(rows_dir, written)
    return storage.checkpointer


def _buffers(p, ckdir: Path) -> list[tuple[object, RowSegments, str]]:
    """The transition buffer, the frame ring and the state ring (if any), each with its
    :class:`RowSegments` and the subfolder of the dump that holds it."""
    writer, frames, states = p.agent.buffer._writer, p.agent.frames, p.agent.states
    out = [(p.agent.buffer, _row_segments(p.agent.buffer.storage, ckdir / ROWS_DIR, lambda: writer._write_count), "."),
           (frames.ring, _row_segments(frames.ring.storage, ckdir / FRAME_ROWS_DIR, lambda: frames.written), "frames")]
    if states is not None:
        out.append((states.ring, _row_segments(states.ring.storage, ckdir / STATE_ROWS_DIR, lambda: states.written), "states"))
    return out


def _task(env):
    """The numpy task inside the TorchRL env (positions, step counts, start cursor)."""
    return env.base_env._env.task


def _vector_env(env):
    return env.base_env._env


def save_checkpoint(p, run_dir: Path, frames: int, clock: dict | None = None) -> Path:
    """Write ``checkpoints/last.pt`` atomically (and the replay buffer beside it). ``clock``: the
    run's seconds so far, ``{"time_s", "validation_s"}``, from which a resumed run's clocks go on."""
    ckdir = run_dir / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    task, vec = _task(p.env), _vector_env(p.env)
    payload = {
        "version": CHECKPOINT_VERSION,
        "model_kind": str(p.cfg.model.kind),
        "seq": str(p.cfg.seq.mode),
        "frames": frames,
        "updates": p.agent.updates,
        "config": OmegaConf.to_container(p.cfg, resolve=True, enum_to_str=True),
        "model": p.qnet.net.state_dict(),
        "loss": p.agent.loss.state_dict(),
        "optim": p.agent.optim.state_dict(),
        "target_counter": p.agent.target.counter,
        "egreedy": p.egreedy.state_dict(),
        "collector": p.collector.state_dict(),
        "carrier": p.collector._carrier.clone(),
        "task": {"positions": task.positions.copy(), "steps": task.steps.copy(), "grid_cursor": task.grid_cursor,
                 "gains": task.gains.copy(), "moves": task.moves.copy(), "view": task.view.copy(),
                 "panel": task.panel.copy(), "faulty": task.faulty.copy(),
                 "rng": vec.np_random.bit_generator.state},
        "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},
        "buffer_dir": None,
        "best": p.best,
        "clock": dict(clock or {}),
        # eval.ema_decay: the weights' moving average, AveragedModel's state ("module.*", "n_averaged").
        "average": p.agent.average.state_dict() if p.agent.average is not None else None,
    }
    if p.cfg.train.checkpoint_buffer:
        name = f"buffer-{frames}"
        buffers = _buffers(p, ckdir)
        with atomic_dir(ckdir / name) as tmp:
            for buffer, _, sub in buffers:
                buffer.dumps(tmp / sub)
        payload["buffer_dir"] = name
        payload["frames_state"] = p.agent.frames.state_dict()
        if p.agent.states is not None:
            payload["states_state"] = p.agent.states.state_dict()
        if p.agent.multistep is not None:
            # Each env's last n steps, which wait for the next batch (TorchRL keeps no public handle on them).
            payload["multistep_pending"] = p.agent.multistep._buffer
    save_torch(payload, ckdir / "last.pt")
    # Older buffers and replaced row segments go only once last.pt points past them.
    for old in ckdir.glob("buffer-*"):
        if old.name not in (payload["buffer_dir"], ROWS_DIR):
            shutil.rmtree(old, ignore_errors=True)
    if p.cfg.train.checkpoint_buffer:
        for _, rows, _ in buffers:
            rows.remove_unlisted()
    return ckdir / "last.pt"


def drop_replay(run_dir: Path) -> None:
    """Delete a run's replay checkpoint: the buffer's dumps and the row segments of its buffer,
    frame ring and state ring. The weights (``last.pt``, ``best.pt``) stay."""
    ck = Path(run_dir) / "checkpoints"
    for d in [*ck.glob("buffer-*"), ck / FRAME_ROWS_DIR, ck / STATE_ROWS_DIR]:  # buffer-* takes buffer-rows/ too
        shutil.rmtree(d, ignore_errors=True)


def last_weights(payload: dict, averaged: bool = True) -> dict:
    """The weights of a run's last checkpoint: their moving average if the run kept one
    (``eval.ema_decay``, the final evaluation's "last, moving average") and ``averaged``, else
    the network's own."""
    avg = payload.get("average")
    if avg is None or not averaged:
        return payload["model"]
    return {k.removeprefix("module."): v for k, v in avg.items() if k.startswith("module.")}


def load_checkpoint(path: Path) -> dict:
    if not path.is_file():
        raise RunError(f"cannot resume: no checkpoint at {str(path)!r}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: say so in one line
        raise RunError(f"cannot resume: {str(path)!r} is not a readable checkpoint ({type(exc).__name__})") from None
    if not isinstance(payload, dict) or payload.get("version") != CHECKPOINT_VERSION:
        raise RunError(f"cannot resume: {str(path)!r} is not an armnet_rl checkpoint of version {CHECKPOINT_VERSION}")
    return payload


def restore(p, payload: dict, run_dir: Path) -> int:
    """Put a run back where ``payload`` was saved; returns the frames collected so far."""
    if payload["model_kind"] != p.cfg.model.kind or payload["seq"] != p.cfg.seq.mode:
        raise RunError(
            f"checkpoint is of model={payload['model_kind']} seq={payload['seq']}, "
            f"the config asks for model={p.cfg.model.kind} seq={p.cfg.seq.mode}"
        )
    p.agent.loss.load_state_dict(payload["loss"])
    p.agent.optim.load_state_dict(payload["optim"])
    p.agent.target.counter = payload["target_counter"]
    p.agent.updates = payload["updates"]
    p.egreedy.load_state_dict(payload["egreedy"])
    p.collector.load_state_dict(payload["collector"])
    p.collector._carrier = payload["carrier"]
    task, vec = _task(p.env), _vector_env(p.env)
    t = payload["task"]
    task.positions, task.steps, task.grid_cursor = t["positions"].copy(), t["steps"].copy(), t["grid_cursor"]
    task.gains, task.moves = t["gains"].copy(), t["moves"].copy()
    missing = task.camera.channels + EXTRA - task.gains.shape[1]
    if missing > 0:  # saved before the uneven light or the shadow band: none of them
        task.gains = np.concatenate([task.gains, np.zeros((len(task.gains), missing))], axis=1)
    task.view = t.get("view", task.view).copy()  # each episode's view (varying scenario)
    task.panel = t.get("panel", task.panel).copy()  # each episode's panel (env.scene.panels)
    task.faulty = t.get("faulty", task.faulty).copy()  # whether each episode has the faults (env.augment_share)
    vec.np_random.bit_generator.state = t["rng"]
    if payload["buffer_dir"]:
        dump = run_dir / "checkpoints" / payload["buffer_dir"]
        if p.agent.states is not None and "states_state" not in payload:
            raise RunError("cannot resume: the checkpoint's replay buffer holds each transition's state and next state "
                           "(written before the state ring); start a new run instead")
        if not dump.is_dir():
            raise RunError(f"the checkpoint's replay buffer {str(dump)!r} is missing (a run deletes it once it has "
                           "finished, unless train.keep_replay=true): an exact resume needs it; start a new run instead")
        for buffer, _, sub in _buffers(p, run_dir / "checkpoints"):
            buffer.loads(dump / sub)
        p.agent.frames.load_state_dict(payload["frames_state"])
        if p.agent.states is not None:
            p.agent.states.load_state_dict(payload["states_state"])
        if p.agent.multistep is not None:
            p.agent.multistep._buffer = payload["multistep_pending"]
    p.best = payload.get("best")
    if p.agent.average is not None:
        if payload.get("average") is None:
            raise RunError("cannot resume with eval.ema_decay > 0: the checkpoint has no moving average of the weights "
                           "(it was written without it); start a new run instead")
        p.agent.average.load_state_dict(payload["average"])
    r = payload["rng"]
    torch.set_rng_state(r["torch"])
    np.random.set_state(r["numpy"])
    random.setstate(r["python"])
    return payload["frames"]
