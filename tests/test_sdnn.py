"""Sigma-delta layers: semantics of Delta/Sigma, equivalence at threshold 0, state, gradients, counting."""
import math

import pytest
import torch
from torch import nn

from armnet_rl.sdnn import ActivityCounter, Conv, Delta, Dense, Flatten, Input, Output, Sigma


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def random_walk(B=3, T=12, shape=(4, 5, 5), step=0.2):
    return (torch.randn(B, T, *shape) * step).cumsum(1)


def plain_steps(block, x):
    """The ANN: ``block.plain`` on every step of ``x [B, T, ...]`` on its own."""
    return block.plain(x.flatten(0, 1)).unflatten(0, x.shape[:2])


# ----- Delta -----------------------------------------------------------------------------
def test_delta_threshold_zero_sends_exact_changes():
    x = random_walk()
    events, state = Delta(0.0)(x)
    torch.testing.assert_close(events[:, 0], x[:, 0])
    torch.testing.assert_close(events[:, 1:], x[:, 1:] - x[:, :-1])
    torch.testing.assert_close(state["ref"], x[:, -1])


def test_delta_reconstruction_stays_within_threshold_and_events_have_both_signs():
    th = 0.3
    x = random_walk(step=0.15)
    events, state = Delta(th)(x)
    reconstruction = events.cumsum(1)
    assert (x - reconstruction).abs().max() <= th + 1e-6
    sent = events != 0
    assert sent.any() and not sent.all(), "a threshold of 0.3 on steps of ~0.15 must hold some changes back"
    assert (events[sent].abs() >= th).all()
    assert (events > 0).any() and (events < 0).any()
    torch.testing.assert_close(state["ref"], reconstruction[:, -1])


def test_delta_holds_back_changes_until_they_add_up():
    # Steps of 0.2 under a threshold of 0.5: nothing, nothing, then 0.6 at once.
    x = torch.tensor([0.2, 0.4, 0.6, 0.6]).view(1, 4, 1)
    events, _ = Delta(0.5)(x)
    torch.testing.assert_close(events.flatten(), torch.tensor([0.0, 0.0, 0.6, 0.0]))


def test_delta_state_carries_across_calls():
    x = random_walk()
    delta = Delta(0.25)
    whole, whole_state = delta(x)
    head, state = delta(x[:, :5])
    tail, tail_state = delta(x[:, 5:], state)
    torch.testing.assert_close(torch.cat([head, tail], 1), whole)
    torch.testing.assert_close(tail_state["ref"], whole_state["ref"])


@pytest.mark.parametrize("threshold", [0.0, 0.25])
def test_delta_reset_starts_from_zero_state(threshold):
    x = random_walk()
    reset = torch.zeros(x.shape[:2], dtype=torch.bool)
    reset[0, 4] = True
    reset[2, 7] = True
    delta = Delta(threshold)
    events, _ = delta(x, {"ref": torch.randn_like(x[:, 0])}, reset)
    for b, t in [(0, 4), (2, 7)]:
        fresh, _ = delta(x[b : b + 1, t:])
        torch.testing.assert_close(events[b : b + 1, t:], fresh)


def test_delta_input_gradient_is_straight_through():
    # Through Sigma(Delta(x)), the gradient at step t reaches x at step t only, as identity.
    x = random_walk(B=2, T=6).requires_grad_()
    events, _ = Delta(0.3)(x)
    s, _ = Sigma()(events)
    weights = torch.randn_like(s)
    (s * weights).sum().backward()
    torch.testing.assert_close(x.grad, weights)


def test_learnable_threshold_gets_the_surrogate_gradient_of_fired_units():
    th, scale, tau = 0.5, 1.5, 0.7
    delta = Delta(th, learnable=True, scale_grad=scale, tau_grad=tau)
    x = torch.tensor([0.2, 0.7, -0.9, -0.4]).view(1, 1, 4)
    w = torch.tensor([1.0, 2.0, 3.0, 4.0])
    events, _ = delta(x)
    (events.flatten() * w).sum().backward()
    d = x.flatten()
    fired = d.abs() >= th
    expected = (w * -d * scale * torch.exp(-(d.abs() - th) / tau))[fired].sum()
    torch.testing.assert_close(delta.threshold.grad, expected)
    assert "threshold" in dict(delta.named_parameters())


def test_fixed_threshold_is_not_a_parameter():
    assert dict(Delta(0.5).state_dict()) == {}


@pytest.mark.parametrize("bad", [-0.1, float("nan"), "0.5"])
def test_delta_rejects_bad_threshold(bad):
    with pytest.raises(ValueError, match="threshold"):
        Delta(bad)


def test_delta_rejects_a_frame_without_time_axis():
    with pytest.raises(ValueError, match=r"\[B, T, \.\.\.\]"):
        Delta(0.1)(torch.zeros(4, 5))


# ----- Sigma -----------------------------------------------------------------------------
def test_sigma_restarts_its_sum_at_resets_and_adds_the_state_before():
    z = torch.randn(2, 7, 3)
    acc = torch.randn(2, 3)
    reset = torch.zeros(2, 7, dtype=torch.bool)
    reset[0, 3] = True
    reset[0, 5] = True
    s, state = Sigma()(z, {"acc": acc}, reset)
    expected = torch.empty_like(z)
    for b in range(2):
        running = acc[b].clone()
        for t in range(7):
            running = (0 if reset[b, t] else running) + z[b, t]
            expected[b, t] = running
    torch.testing.assert_close(s, expected)
    torch.testing.assert_close(state["acc"], expected[:, -1])


def test_sigma_rejects_a_reset_of_the_wrong_shape():
    with pytest.raises(ValueError, match="reset"):
        Sigma()(torch.zeros(2, 3, 4), None, torch.zeros(2, 4, dtype=torch.bool))


# ----- blocks at threshold 0 equal the ANN at every step ------------------------------------
def test_blocks_at_threshold_zero_equal_the_plain_network_at_every_step():
    x = torch.rand(2, 6, 3, 11, 11)
    blocks = [
        Input(0.0),
        Conv(3, 5, 3, 2, activation=nn.ReLU()),
        Conv(5, 4, 3, 1, activation=nn.ReLU()),
        Flatten(),
        Dense(4 * 3 * 3, 7, activation=nn.Tanh()),
        Output(7, 2),
    ]
    plain, sd = x, x
    for block in blocks:
        plain = plain_steps(block, plain)
        sd, _ = block(sd)
    torch.testing.assert_close(sd, plain, atol=1e-5, rtol=1e-5)


def test_conv_block_state_carries_across_calls():
    conv = Conv(2, 3, 3, 2, activation=nn.ReLU(), threshold=0.1)
    x = torch.randn(2, 6, 2, 9, 9)
    whole, whole_state = conv(x)
    head, state = conv(x[:, :2])
    tail, tail_state = conv(x[:, 2:], state)
    torch.testing.assert_close(torch.cat([head, tail], 1), whole)
    for key in whole_state:
        torch.testing.assert_close(tail_state[key], whole_state[key])


def test_sigma_delta_weight_gradients_equal_the_ann_at_threshold_zero():
    conv = Conv(2, 3, 3, 2, activation=nn.Tanh())
    x = torch.randn(2, 4, 2, 9, 9)
    target = torch.randn(2, 4, 3, 4, 4)
    events, _ = Input(0.0)(x)
    out, _ = conv(events)
    (out.cumsum(1) * target).sum().backward()
    sd_grads = [p.grad.clone() for p in conv.parameters()]
    conv.zero_grad()
    (plain_steps(conv, x) * target).sum().backward()
    for sd_grad, p in zip(sd_grads, conv.parameters()):
        torch.testing.assert_close(sd_grad, p.grad, atol=1e-4, rtol=1e-4)


# ----- counting --------------------------------------------------------------------------
def test_synops_of_a_tiny_conv_by_hand():
    # 1 -> 2 channels, 2x2 kernel, stride 1, 3x3 input -> 2x2 output. Fan-out per input
    # position: corners 1, edges 2, centre 4 (times 2 output channels).
    conv = Conv(1, 2, 2, 1, activation=nn.ReLU())
    x = torch.zeros(1, 2, 1, 3, 3)
    x[0, 0, 0, 0, 0] = 0.5  # corner
    x[0, 0, 0, 1, 1] = -0.5  # centre (negative events count too)
    x[0, 1, 0, 0, 1] = 1.0  # edge, at a later step
    first = torch.tensor([[True, False]])
    counter = ActivityCounter()
    counter.add_frames(first)
    conv.count(x, first, counter, "conv")
    counter.add_decisions(1)
    stats = counter.summary()
    first_row = stats["per_frame"]["first"]["conv"]
    later_row = stats["per_frame"]["later"]["conv"]
    assert first_row["events"] == 2 and later_row["events"] == 1
    assert first_row["event_rate"] == pytest.approx(2 / 9)
    assert first_row["synops"] == 2 * 2 * 4 / 1  # events * C_out * kernel area / stride area
    assert first_row["synops_exact"] == (1 + 4) * 2
    assert later_row["synops_exact"] == 2 * 2
    assert first_row["macs"] == 2 * 2 * 2 * 1 * 4  # outputs * C_in * kernel area
    assert stats["per_decision"]["conv"]["synops_exact"] == (1 + 4 + 2) * 2


def test_synops_of_a_strided_conv_and_a_dense_layer_by_hand():
    conv = Conv(1, 3, 2, 2, activation=nn.ReLU())  # 4x4 -> 2x2: every input reaches one output
    dense = Dense(6, 5, activation=nn.Tanh())
    x = torch.zeros(1, 1, 1, 4, 4)
    x[..., 0, 0] = x[..., 3, 3] = x[..., 2, 1] = 1.0
    v = torch.tensor([[[0.0, 1.0, 0.0, -2.0, 0.0, 3.0]]])
    first = torch.ones(1, 1, dtype=torch.bool)
    counter = ActivityCounter()
    conv.count(x, first, counter, "conv")
    dense.count(v, first, counter, "dense")
    counter.add_frames(first)
    rows = counter.summary()["per_frame"]["first"]
    assert rows["conv"]["synops"] == rows["conv"]["synops_exact"] == 3 * 3 * 4 / 4
    assert rows["dense"]["synops"] == rows["dense"]["synops_exact"] == 3 * 5
    assert rows["dense"]["macs"] == 6 * 5
    assert rows["total"]["synops"] == 9 + 15


def test_exact_synops_equal_macs_when_every_input_is_active():
    conv = Conv(3, 4, 3, 2, activation=nn.ReLU())
    x = torch.ones(1, 1, 3, 10, 10)
    counter = ActivityCounter()
    first = torch.ones(1, 1, dtype=torch.bool)
    counter.add_frames(first)
    conv.count(x, first, counter, "conv")
    row = counter.summary()["per_frame"]["first"]["conv"]
    out_h = (10 - 3) // 2 + 1
    assert row["macs"] == 4 * out_h * out_h * 3 * 9
    assert row["synops_exact"] == row["macs"]
    assert row["synops"] > row["macs"]  # the PilotNet formula ignores the unpadded border
    assert math.isclose(row["event_rate"], 1.0)


def test_returned_state_carries_no_autograd_graph():
    x = torch.randn(2, 3, 2, 9, 9, requires_grad=True)
    for block in (Conv(2, 3, 3, 2, activation=nn.ReLU(), threshold=0.1), Conv(2, 3, 3, 2, activation=nn.ReLU())):
        _, state = block(x)
        assert all(v.grad_fn is None and not v.requires_grad for v in state.values())
    _, state = Output(4, 2)(torch.randn(2, 3, 4))
    assert state["sigma"].grad_fn is None
