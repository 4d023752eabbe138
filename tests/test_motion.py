"""Ego-motion-compensated sigma-delta: exactness, where events go, gradients, counting, the env's moves."""
import math

import numpy as np
import pytest
import torch
from torchrl.modules import QValueActor

from armnet_rl.envs import make_env
from armnet_rl.models import ArmNet
from armnet_rl.sdnn import NO_MOVE, ActivityCounter, EventCost, revealed_fan_in, shift_frames

UP, DOWN, LEFT, RIGHT = range(4)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def camera_walk(moves, B=2, step=4):
    """Frames ``[B, T, 3, 40, 40]`` of a random scene seen by a camera that makes ``moves`` (one per
    frame after the first, image axes, y down) of ``step`` px, and the moves tensor ``[B, T]``."""
    scene = torch.rand(B, 3, 200, 200)
    y = x = 80
    frames, seq = [scene[:, :, y : y + 40, x : x + 40]], [NO_MOVE]
    for m in moves:
        y += {UP: -step, DOWN: step}.get(m, 0)
        x += {LEFT: -step, RIGHT: step}.get(m, 0)
        frames.append(scene[:, :, y : y + 40, x : x + 40])
        seq.append(m)
    return torch.stack(frames, 1), torch.tensor(seq).expand(B, -1).clone()


def twins(threshold, **kwargs):
    ann = ArmNet("ann", **kwargs)
    mc = ArmNet("sigma_delta", threshold=threshold, input_threshold=threshold, motion_compensation=True, **kwargs)
    mc.load_state_dict(ann.state_dict())
    return ann, mc


def test_at_threshold_zero_it_computes_the_ann_on_every_frame_whatever_the_moves():
    ann, mc = twins(0.0)
    frames, moves = camera_walk([RIGHT, RIGHT, UP, LEFT, DOWN, DOWN, LEFT])
    q_mc, _ = mc(frames, moves=moves)
    torch.testing.assert_close(q_mc, ann(frames)[0], atol=1e-5, rtol=1e-4)


def test_after_a_move_only_the_revealed_strips_send_events():
    _, mc = twins(1e-4)  # above float noise, far below any real change
    frames, moves = camera_walk([RIGHT])
    counter = ActivityCounter()
    mc(frames, moves=moves, counter=counter)
    later = counter.summary()["per_frame"]["later"]
    # The input's revealed strip is 4 of 40 columns; conv1's 2 of 19; conv2's 1 of 9 (its events feed conv3).
    assert later["conv1"]["event_rate"] == pytest.approx(4 / 40, abs=1e-6)
    assert later["conv2"]["event_rate"] <= 2 / 19 + 1e-6
    assert later["conv3"]["event_rate"] <= 1 / 9 + 1e-6
    # Without compensation almost every pixel changes when the picture moves by 4 px.
    plain = ArmNet("sigma_delta", threshold=1e-4, input_threshold=1e-4)
    plain.load_state_dict(mc.state_dict())
    counter = ActivityCounter()
    plain(frames, counter=counter)
    assert counter.summary()["per_frame"]["later"]["conv1"]["event_rate"] > 0.9


def test_the_shift_follows_the_camera_of_the_env():
    """The env's frames after a move are the previous frame shifted as ``shift_frames`` says."""
    # Starts well inside the panel (6798 x 5399 px) and away from the target, so that no move ends an episode.
    starts = np.array([[2000.0, 3000.0], [3500.5, 4000.0], [5000.0, 2500.25], [1200.0, 4500.0]])
    env = make_env("far", "variable", num_envs=4, motion=True, seed=0, start=starts)
    td = env.reset()
    for action in (UP, DOWN, LEFT, RIGHT):
        before = td["observation"].float()
        onehot = torch.zeros(4, 4, dtype=torch.bool)
        onehot[:, action] = True
        out = env.step(td.set("action", onehot))
        after = out["next", "observation"].float()
        assert (out["next", "move"] == action).all() and not out["next", "done"].any()
        shifted = shift_frames(before, out["next", "move"], 4)
        # The built-in panel's views are bit-exact shifts of each other: all but the revealed strip agree.
        kept = shift_frames(torch.ones_like(before), out["next", "move"], 4).bool()
        assert torch.equal(shifted[kept], after[kept])
        assert kept.float().mean() == pytest.approx(0.9)
        td = out["next"].clone()


@pytest.mark.parametrize("shift", [1, 2, 4])
def test_shift_frames_moves_each_sample_by_its_own_move(shift):
    """A batch of mixed moves: each sample is its own picture shifted by hand, the revealed strip zero."""
    x = torch.rand(6, 3, 9, 11) + 1.0  # no zeros: a revealed pixel is told from a kept one
    moves = torch.tensor([NO_MOVE, UP, DOWN, LEFT, RIGHT, UP])
    out = shift_frames(x, moves, shift)
    s = shift
    expected = torch.zeros_like(x)
    expected[0] = x[0]
    expected[1, :, s:] = x[1, :, :-s]  # the camera moves up: the picture moves down
    expected[2, :, :-s] = x[2, :, s:]
    expected[3, :, :, s:] = x[3, :, :, :-s]
    expected[4, :, :, :-s] = x[4, :, :, s:]
    expected[5, :, s:] = x[5, :, :-s]
    assert torch.equal(out, expected)
    assert shift_frames(x, torch.full((6,), NO_MOVE), shift) is x


def test_without_moves_it_equals_the_plain_sigma_delta_network_with_resets():
    plain = ArmNet("sigma_delta", threshold=0.5)
    mc = ArmNet("sigma_delta", threshold=0.5, motion_compensation=True)
    mc.load_state_dict(plain.state_dict())
    frames = torch.rand(3, 6, 3, 40, 40)
    reset = torch.zeros(3, 6, dtype=torch.bool)
    reset[1, 3] = True
    q_plain, s_plain = plain(frames, reset=reset)
    q_mc, s_mc = mc(frames, reset=reset)
    torch.testing.assert_close(q_mc, q_plain, atol=1e-5, rtol=1e-4)
    assert set(s_mc) == {k for k in s_plain if k.endswith("_ref")}  # its sums follow from the references
    for key in s_mc:
        torch.testing.assert_close(s_mc[key], s_plain[key], atol=1e-5, rtol=1e-4)


def test_state_carried_across_calls_equals_one_call():
    _, mc = twins(0.3)
    frames, moves = camera_walk([RIGHT, UP, UP, LEFT])
    q_all, s_all = mc(frames, moves=moves)
    q_a, s_a = mc(frames[:, :2], moves=moves[:, :2])
    q_b, s_b = mc(frames[:, 2:], s_a, moves=moves[:, 2:])
    torch.testing.assert_close(torch.cat([q_a, q_b], 1), q_all)
    for key in s_all:
        torch.testing.assert_close(s_b[key], s_all[key])


def test_gradients_at_threshold_zero_equal_the_ann_on_the_last_frame():
    ann, mc = twins(0.0)
    frames, moves = camera_walk([RIGHT, DOWN, LEFT])
    ann(frames[:, -1:])[0].square().sum().backward()
    mc(frames, moves=moves)[0][:, -1].square().sum().backward()
    for (name, p_ann), p_mc in zip(ann.named_parameters(), mc.parameters()):
        torch.testing.assert_close(p_mc.grad, p_ann.grad, atol=1e-4, rtol=1e-3, msg=name)


def test_revealed_fan_in_by_hand():
    # 5 x 5 input, 3 x 3 kernel, stride 1: 3 x 3 outputs; a move right reveals output column 2,
    # fed by input columns 2-4, each input row by as many of its 3 rows as overlap.
    hits = revealed_fan_in((5, 5), (3, 3), 3, 1, 1)[RIGHT]
    rows = torch.tensor([1.0, 2, 3, 2, 1]).view(5, 1)
    assert torch.equal(hits[:, 2:], rows.expand(5, 3))
    assert torch.equal(hits[:, :2], torch.zeros(5, 2))
    # A move up reveals output row 0, fed by input rows 0-2.
    assert torch.equal(revealed_fan_in((5, 5), (3, 3), 3, 1, 1)[UP], revealed_fan_in((5, 5), (3, 3), 3, 1, 1)[LEFT].T)


def test_rebuilding_the_revealed_sums_is_counted():
    _, mc = twins(1e-4)
    frames, moves = camera_walk([LEFT])
    counter = ActivityCounter()
    mc(frames, moves=moves, counter=counter)
    later = counter.summary()["per_frame"]["later"]
    for name in ("conv1", "conv2", "conv3"):
        assert later[f"{name}_fill"]["synops_exact"] > 0
    assert later["total"]["synops_exact"] == pytest.approx(sum(r["synops_exact"] for k, r in later.items() if k != "total"))
    # A frame without a move rebuilds nothing.
    counter = ActivityCounter()
    mc(frames, moves=torch.full_like(moves, NO_MOVE), counter=counter)
    assert all(row["synops_exact"] == 0 for key, row in counter.summary()["per_frame"]["later"].items() if key.endswith("_fill"))


def test_the_event_cost_gradient_makes_the_network_sparser():
    mc = ArmNet("sigma_delta", threshold=0.1, input_threshold=0.01, motion_compensation=True, learnable_threshold=True)
    frames, moves = camera_walk([RIGHT, UP, LEFT, DOWN], B=4)
    optim = torch.optim.Adam(mc.parameters(), lr=3e-3)
    synops = []
    for _ in range(25):
        cost = EventCost(mc.macs_per_frame())
        mc(frames, moves=moves, cost=cost)
        synops.append(cost.synops_per_frame())
        optim.zero_grad()
        cost.penalty().backward()
        optim.step()
    assert synops[-1] < 0.7 * synops[0]
    # Without the exact count the penalty is the same, bit for bit; only the logged count is missing.
    counted, uncounted = EventCost(mc.macs_per_frame()), EventCost(mc.macs_per_frame(), count_synops=False)
    mc(frames, moves=moves, cost=counted)
    mc(frames, moves=moves, cost=uncounted)
    assert torch.equal(counted.penalty(), uncounted.penalty()) and counted.synops_per_frame() > 0
    assert math.isnan(uncounted.synops_per_frame())
    # Nothing is counted without autograd.
    cost = EventCost(mc.macs_per_frame())
    with torch.no_grad():
        mc(frames, moves=moves, cost=cost)
    assert cost.frames == 0 and float(cost.penalty()) == 0.0


def test_bad_moves_and_settings_are_value_errors():
    with pytest.raises(ValueError, match="multiple of 4"):
        ArmNet("sigma_delta", motion_compensation=True, move_px=2)
    with pytest.raises(ValueError, match="needs kind='sigma_delta'"):
        ArmNet("ann", motion_compensation=True)
    mc = ArmNet("sigma_delta", motion_compensation=True)
    with pytest.raises(ValueError, match=r"moves must be an integer tensor of shape \(2, 3\)"):
        mc(torch.rand(2, 3, 3, 40, 40), moves=torch.zeros(2, 2, dtype=torch.int64))


@pytest.mark.parametrize("seq", ["fixed", "variable"])
def test_the_env_moves_reach_the_q_module_aligned_with_the_frames(seq):
    """Rolled out in the env with the moves it writes, the compensated network sends input events
    only for the revealed strips: a move off by one frame would make nearly every pixel change."""
    from armnet_rl.qnet import make_qnet

    qnet = make_qnet("sigma_delta", seq, threshold=1e-4, input_threshold=1e-4, motion_compensation=True,
                     max_len=None)
    starts = np.array([[2000.0, 3000.0], [3500.5, 4000.0], [5000.0, 2500.25], [1200.0, 4500.0]])
    env = make_env("far", seq, num_envs=4, motion=True, seed=0, start=starts)
    if seq == "variable":
        env.append_transform(qnet.make_tensordict_primer())
    actor = QValueActor(qnet, in_keys=list(qnet.in_keys), spec=env.action_spec, action_space="one_hot")
    with torch.no_grad(), qnet.count_activity() as counter:
        data = env.rollout(6, actor, break_when_any_done=False)  # episodes that end restart (no move)
    later = counter.summary()["per_frame"]["later"]
    assert counter.summary()["frames"]["later"] > 0
    assert later["conv1"]["event_rate"] <= 0.1 + 1e-6
    assert (data["move"] >= 0).any()
