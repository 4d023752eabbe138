"""The event-driven engine computes what ArmNet computes, frame by frame, and counts its synops."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from armnet_rl.events import EventDrivenArmNet
from armnet_rl.models import ArmNet
from armnet_rl.sdnn import NO_MOVE, ActivityCounter

_STEP = {0: (0, -4), 1: (0, 4), 2: (-4, 0), 3: (4, 0)}  # camera move -> (dx, dy) px of the 40 px view


def _walk(n: int, seed: int, channels: int = 3):
    """Frames of a camera walking over a random picture by 4 px moves: [(frame, move before it)]."""
    rng = np.random.default_rng(seed)
    picture = rng.integers(0, 256, (channels, 120, 120), dtype=np.uint8)
    pos, move, out = np.array([40, 40]), NO_MOVE, []
    for _ in range(n):
        out.append((np.ascontiguousarray(picture[:, pos[1] : pos[1] + 40, pos[0] : pos[0] + 40]), move))
        move = int(rng.integers(4))
        new = pos + _STEP[move]
        if new.min() < 0 or new.max() > 80:  # stay on the picture: a move that could not happen is no move
            move = NO_MOVE
        else:
            pos = new
    return out


@pytest.mark.parametrize("options", [
    dict(),
    dict(motion_compensation=True),
    dict(motion_compensation=True, learnable_threshold=True, dense_activation="relu", quantize_weights=True),
    dict(in_channels=1, threshold=0.1),
])
def test_the_engine_gives_armnets_q_values_and_synops_on_every_frame(options):
    torch.manual_seed(0)
    channels = options.pop("in_channels", 3)
    net = ArmNet("sigma_delta", in_channels=channels, threshold=options.pop("threshold", 0.05),
                 input_threshold=4 / 255, **options).eval()
    engine = EventDrivenArmNet(net)
    counter, state, engine_synops = ActivityCounter(), None, {}
    walk = _walk(25, seed=1, channels=channels)
    for frame, move in walk:
        with torch.no_grad():
            moves = torch.tensor([[move]]) if net.motion_compensation else None
            q, state = net(torch.from_numpy(frame)[None, None], state, moves=moves, counter=counter)
        q_events = engine.step(frame, move)
        assert np.allclose(q_events, q[0, 0].numpy(), atol=1e-5)
        for name, value in engine.last_synops.items():
            engine_synops[name] = engine_synops.get(name, 0.0) + value
    counter.add_decisions(len(walk))
    counted = counter.summary()["per_decision"]
    assert set(engine_synops) == set(counted) - {"total"}
    for name, value in engine_synops.items():
        assert value / len(walk) == pytest.approx(counted[name]["synops_exact"], rel=1e-6), name
    # Sparse after the first frame: far below the dense network on a 4 px walk.
    if net.motion_compensation:
        assert counted["total"]["synops_exact"] < net.macs_per_frame() / 2


def test_reset_is_the_zero_state_and_the_moves_matter():
    torch.manual_seed(0)
    net = ArmNet("sigma_delta", threshold=0.05, motion_compensation=True).eval()
    engine = EventDrivenArmNet(net)
    walk = _walk(6, seed=2)
    first = [engine.step(f, m).copy() for f, m in walk]
    engine.reset()
    again = [engine.step(f, m).copy() for f, m in walk]
    assert np.array_equal(np.stack(first), np.stack(again))
    # The same frames with the moves withheld: a different (uncompensated) computation.
    engine.reset()
    blind = [engine.step(f, NO_MOVE).copy() for f, _ in walk]
    moved = [i for i, (_, m) in enumerate(walk) if m != NO_MOVE]
    assert moved and not np.allclose(np.stack(blind)[moved], np.stack(first)[moved], atol=1e-4)


def test_bad_input_is_refused_with_what_was_expected():
    with pytest.raises(ValueError, match="sigma-delta"):
        EventDrivenArmNet(ArmNet("ann"))
    engine = EventDrivenArmNet(ArmNet("sigma_delta"))
    with pytest.raises(ValueError, match=r"\[3, 40, 40\] uint8"):
        engine.step(np.zeros((40, 40, 3), np.uint8))
    with pytest.raises(ValueError, match="move must be"):
        engine.step(np.zeros((3, 40, 40), np.uint8), 7)
