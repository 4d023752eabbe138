"""ArmNet: the paper's geometry, one definition for both kinds, equivalence and its bound, gradients."""
import pytest
import torch
import torch.nn.functional as F

from armnet_rl.models import LOCAL_NORM_EPS, ArmNet, local_contrast_norm
from armnet_rl.sdnn import ActivityCounter


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def sliding_frames(B=2, T=6, step=1, channels=3, dtype=torch.uint8):
    """Frames of a random scene seen through a window that moves ``step`` px per frame."""
    scene = torch.randint(0, 256, (B, channels, 40 + step * T, 40 + step * T), dtype=torch.uint8)
    frames = torch.stack([scene[:, :, t * step : t * step + 40, t * step : t * step + 40] for t in range(T)], 1)
    return frames if dtype == torch.uint8 else frames.to(dtype) / 255


def pair(threshold=0.0, **kwargs):
    ann = ArmNet("ann", **kwargs)
    sd = ArmNet("sigma_delta", threshold=threshold, **kwargs)
    sd.load_state_dict(ann.state_dict())
    return ann, sd


def test_paper_geometry_parameters_and_macs():
    net = ArmNet("ann")
    assert sum(p.numel() for p in net.parameters()) == 197_088
    assert net.macs_per_frame() == 1_612_120
    shapes = ArmNet("sigma_delta").state_shapes()
    assert shapes["conv1_ref"] == (24, 19, 19)
    assert shapes["conv2_ref"] == (36, 9, 9)
    assert shapes["conv3_ref"] == (36, 7, 7)
    assert net.layers.dense1.synapse.in_features == 1764
    assert ArmNet("ann", in_channels=1).macs_per_frame() == 1_612_120 - 2 * 24 * 19 * 19 * 9


def test_counted_macs_of_one_frame_total_1612120():
    counter = ActivityCounter()
    ArmNet("sigma_delta")(sliding_frames(B=1, T=1), counter=counter)
    assert counter.summary()["per_frame"]["first"]["total"]["macs"] == 1_612_120


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_threshold_zero_equals_the_ann_at_every_step(dtype):
    ann, sd = pair(0.0)
    frames = sliding_frames(dtype=dtype)
    q_ann, no_state = ann(frames)
    q_sd, _ = sd(frames)
    assert q_ann.shape == (2, 6, 4) and no_state == {}
    torch.testing.assert_close(q_sd, q_ann, atol=1e-5, rtol=1e-4)


def test_uint8_frames_are_normalised_to_unit_range():
    net = ArmNet("ann")
    frames = sliding_frames()
    torch.testing.assert_close(net(frames)[0], net(frames.float() / 255)[0])


def test_local_contrast_norm_divides_out_contrast_exposure_and_a_shadow():
    """A frame dimmed to 0.4x contrast around a grey, under a shadow across it, is normalised to
    the frame itself up to the floor LOCAL_NORM_EPS puts under the local deviation."""
    frames = sliding_frames(B=2, T=1, dtype=torch.float32)[:, 0] * 0.8 + 0.1
    ramp = torch.linspace(1.0, 0.6, 40).view(1, 1, 1, 40)  # light falling off by 40% across the frame
    dim = (0.4 * (frames - 0.5) + 0.5) * ramp
    plain, dimmed = local_contrast_norm(frames, 9), local_contrast_norm(dim, 9)
    # They agree to what the floor (here 2/255 against a local deviation of about 0.05) and the
    # ramp's slope inside a 9 px window leave: 9% on average. Frames standardised as a whole
    # (contrast and exposure divided out, not the light across them) differ by 64%.
    def rel(a, b):
        return float((a - b).abs().mean() / a.abs().mean())
    assert rel(plain, dimmed) < 0.12 and (plain - dimmed).abs().max() < 0.25 * plain.abs().max()
    whole = [(x - x.mean(dim=(1, 2, 3), keepdim=True)) / x.std(dim=(1, 2, 3), keepdim=True) for x in (frames, dim)]
    assert rel(*whole) > 0.3
    flat = torch.full((1, 3, 40, 40), 0.5)
    flat[..., 20, 20] += 1 / 255  # one grey level on a flat frame stays below the size of an edge
    assert local_contrast_norm(flat, 9).abs().max() < 1 / 255 / LOCAL_NORM_EPS + 1e-6


@pytest.mark.parametrize("channels, size", [(3, 9), (1, 3), (3, 39)])
def test_local_contrast_norm_is_its_definition_over_the_window_inside_the_frame(channels, size):
    """The separable box sums against the square window of avg_pool2d, border pixels included."""
    x = torch.rand(4, channels, 40, 40)
    pad = size // 2
    mean = F.avg_pool2d(x, size, stride=1, padding=pad, count_include_pad=False)
    square = F.avg_pool2d(x * x, size, stride=1, padding=pad, count_include_pad=False)
    std = (square - mean * mean).mean(dim=1, keepdim=True).clamp_min(0.0).sqrt()
    torch.testing.assert_close(local_contrast_norm(x, size), (x - mean) / (std + LOCAL_NORM_EPS), atol=1e-4, rtol=1e-4)


def test_an_armnet_with_local_norm_gives_a_dimmed_frame_its_q_and_both_kinds_agree():
    ann, sd = pair(0.0, local_norm_px=9)
    frames = sliding_frames(dtype=torch.float32) * 0.8 + 0.1
    dim = 0.5 * (frames - 0.5) + 0.45
    q, q_dim = ann(frames)[0], ann(dim)[0]
    assert (q - q_dim).abs().max() < 0.05 * q.abs().max()
    plain = ArmNet("ann")
    plain.load_state_dict(ann.state_dict())
    # (what the norm takes away: 22% without it, 2% with it)
    assert (plain(frames)[0] - plain(dim)[0]).abs().max() > 0.15 * q.abs().max()
    torch.testing.assert_close(sd(frames)[0], q, atol=1e-5, rtol=1e-4)  # one definition: threshold 0 is the ANN
    with pytest.raises(ValueError, match=r"local_norm_px must be null or an odd number of px from 3 to image_size=40, got 8"):
        ArmNet("ann", local_norm_px=8)


def test_state_carries_across_calls_and_the_state_has_the_declared_shapes():
    _, sd = pair(0.3)
    frames = sliding_frames()
    q_whole, state_whole = sd(frames)
    q_head, state = sd(frames[:, :4])
    q_tail, state_tail = sd(frames[:, 4:], state)
    torch.testing.assert_close(torch.cat([q_head, q_tail], 1), q_whole)
    assert set(state_tail) == set(sd.state_names)
    for name, shape in sd.state_shapes().items():
        assert state_tail[name].shape == (2, *shape)
        torch.testing.assert_close(state_tail[name], state_whole[name])


def test_a_zero_state_is_the_reset():
    _, sd = pair(0.3)
    frames = sliding_frames()
    torch.testing.assert_close(sd(frames, sd.zero_state(2))[0], sd(frames)[0])
    _, old_state = sd(sliding_frames())  # a state from other frames, to be forgotten
    reset = torch.zeros(2, 6, dtype=torch.bool)
    reset[0, 0] = True
    reset[1, 3] = True
    q, _ = sd(frames, old_state, reset)
    torch.testing.assert_close(q[:1], sd(frames[:1])[0])
    torch.testing.assert_close(q[1:, 3:], sd(frames[1:, 3:])[0])
    assert not torch.allclose(q[1:, :3], sd(frames[1:, :3])[0])  # before its reset, sample 1 kept its state
    state = old_state
    for t in range(6):  # one step per call, as when acting
        q_t, state = sd(frames[:, t : t + 1], state, reset[:, t : t + 1])
        torch.testing.assert_close(q_t[:, 0], q[:, t], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("threshold,input_levels", [(0.5, 0.5), (0.5, 4), (0.0, 0)])
def test_from_the_zero_state_all_steps_at_once_is_the_layer_by_layer_network(threshold, input_levels):
    """From the zero state ArmNet runs each synapse on its sender's reconstruction over all steps
    at once; from a given state, layer by layer on the weighted events with running sums. The
    same network: Q, state, counted events and the event cost's gradient agree to float rounding."""
    from armnet_rl.sdnn import EventCost

    torch.manual_seed(0)
    net = ArmNet("sigma_delta", threshold=threshold, input_threshold=input_levels / 255)
    frames = torch.randint(0, 256, (8, 5, 3, 40, 40), dtype=torch.uint8)
    reset = torch.zeros(8, 5, dtype=torch.bool)
    reset[3, 2] = True  # a reset inside the sequence
    runs = []
    for state in (None, net.zero_state(8)):
        counter, cost = ActivityCounter(), EventCost(net.macs_per_frame())
        q, new_state = net(frames, state, reset, counter=counter, cost=cost)
        net.zero_grad()
        (q.square().sum() + 100 * cost.penalty()).backward()
        runs.append((q.detach(), new_state, counter.summary(), float(cost.synops),
                     [p.grad.clone() for p in net.parameters()]))
    (q1, s1, c1, e1, g1), (q2, s2, c2, e2, g2) = runs
    torch.testing.assert_close(q1, q2, atol=2e-6, rtol=1e-5)
    assert set(s1) == set(s2) == set(net.state_names)
    for name in s1:
        torch.testing.assert_close(s1[name], s2[name], atol=1e-5, rtol=1e-5)
    # Every layer's events and synops (a given state marks no first frame, so only the totals compare).
    assert c1["per_decision"] == c2["per_decision"] and c1["per_decision"]["total"]["synops_exact"] > 0 and e1 == e2
    counter = ActivityCounter()  # counting alone (an evaluation): only where the events were sent
    with torch.no_grad():
        net(frames, None, reset, counter=counter)
    assert counter.summary()["per_decision"] == c1["per_decision"]
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b, atol=1e-4 * float(b.abs().max()), rtol=1e-4)


@pytest.mark.parametrize("input_levels", [0.5, 0])
def test_the_last_steps_gradient_alone_is_the_whole_backward_pass_of_the_last_step(input_levels):
    """``grad_last_only``: the same Q at every step, and the gradient of a loss on the last
    step's Q that the full backward pass gives."""
    torch.manual_seed(0)
    net = ArmNet("sigma_delta", threshold=0.5, input_threshold=input_levels / 255)
    frames = torch.randint(0, 256, (8, 5, 3, 40, 40), dtype=torch.uint8)
    reset = torch.zeros(8, 5, dtype=torch.bool)
    reset[2, 3] = True
    runs = []
    for last_only in (False, True):
        net.zero_grad()
        q, state = net(frames, None, reset, grad_last_only=last_only)
        (q[:, -1] * torch.arange(1.0, 5.0)).sin().sum().backward()
        runs.append((q.detach(), state, [p.grad.clone() for p in net.parameters()]))
    (q1, s1, g1), (q2, s2, g2) = runs
    assert torch.equal(q1, q2) and all(torch.equal(s1[k], s2[k]) for k in s1)
    assert all(float(g.abs().max()) > 0 for g in g1)  # every parameter gets a gradient
    for a, b in zip(g1, g2):
        torch.testing.assert_close(b, a, atol=1e-5 * float(a.abs().max()), rtol=1e-5)


def test_with_a_threshold_every_layer_is_the_ann_on_reconstructions_within_the_threshold():
    """The bound, layer by layer: each delta's reconstruction ``*_ref`` is within ``threshold`` of
    what the ANN layer computes from the previous reconstruction, and Q is the output layer on
    the last one. The network-level bound follows by propagation (next test)."""
    th = 0.05
    ann, sd = pair(th)
    frames = sliding_frames(dtype=torch.float32)
    q_sd, state = sd(frames)
    L = ann.layers
    x = frames[:, -1]
    assert (state["input_ref"] - x).abs().max() <= th + 1e-6
    received = state["input_ref"]
    for name in ("conv1", "conv2", "conv3"):
        assert (state[f"{name}_ref"] - L[name].plain(received)).abs().max() <= th + 1e-5
        received = state[f"{name}_ref"]
    received = L["dense1"].plain(received.flatten(1))
    assert (state["dense1_ref"] - received).abs().max() <= th + 1e-5
    torch.testing.assert_close(q_sd[:, -1], L["output"].plain(state["dense1_ref"]), atol=1e-5, rtol=1e-4)
    assert (q_sd - ann(frames)[0]).abs().max() > 1e-4, "a threshold of 0.05 must change something"


def lipschitz_bound(net, threshold):
    """|q_sd - q_ann| <= this: every delta adds at most ``threshold`` of error per unit, every layer
    multiplies the error by its largest row sum of |W| (ReLU and TanH are 1-Lipschitz)."""
    err = threshold
    for name in ("conv1", "conv2", "conv3", "dense1"):
        err = net.layers[name].synapse.weight.abs().flatten(1).sum(1).max().item() * err + threshold
    return net.layers.output.synapse.weight.abs().sum(1).max().item() * err


@pytest.mark.parametrize("threshold", [0.01, 0.5])
def test_with_a_threshold_the_q_difference_is_within_the_lipschitz_bound(threshold):
    ann, sd = pair(threshold)
    frames = sliding_frames()
    diff = (sd(frames)[0] - ann(frames)[0]).abs().max().item()
    assert 0 < diff <= lipschitz_bound(sd, threshold)


def test_state_dicts_load_across_kinds_both_ways():
    ann, sd = ArmNet("ann"), ArmNet("sigma_delta", threshold=0.5)
    assert list(ann.state_dict()) == list(sd.state_dict())
    sd.load_state_dict(ann.state_dict())
    ann2 = ArmNet("ann")
    ann2.load_state_dict(sd.state_dict())
    for a, b in zip(ann.state_dict().values(), ann2.state_dict().values()):
        assert torch.equal(a, b)


def test_the_relu_variant_has_relu_after_dense1_the_same_keys_and_a_he_init():
    tanh, relu = ArmNet("sigma_delta"), ArmNet("sigma_delta", dense_activation="relu")
    assert isinstance(tanh.layers.dense1.neuron.activation, torch.nn.Tanh)
    assert isinstance(relu.layers.dense1.neuron.activation, torch.nn.ReLU)
    assert list(tanh.state_dict()) == list(relu.state_dict())
    std = relu.layers.dense1.synapse.weight.std().item() * 1764 ** 0.5
    assert abs(std - 2 ** 0.5) < 0.02 and abs(tanh.layers.dense1.synapse.weight.std().item() * 1764 ** 0.5 - 5 / 3) < 0.02
    relu.load_state_dict(tanh.state_dict())
    frames = sliding_frames(T=2)
    assert not torch.allclose(relu(frames)[0], tanh(frames)[0])  # same weights, another function


@pytest.mark.parametrize("kind", ["ann", "sigma_delta"])
def test_quantize_weights_runs_the_8bit_weights_with_straight_through_gradients(kind):
    """quantize_weights=True: no new parameters or buffers; both forwards (sigma-delta and plain) use
    weights on the export's 8-bit grid (even mantissas in [-256, 254] after the layer's factor k,
    the largest 8-bit factor that keeps the value scale c within netx's 24-bit states) and hidden
    biases on its 1/c grid; the gradient is that of the quantised net."""
    import copy

    from armnet_rl.qnet import make_qnet
    from armnet_rl.sdnn import NETX_MAX_VALUE_SCALE, WEIGHT_MAX, bias_value

    kw = dict(dense_activation="relu", **({"threshold": 0.5} if kind == "sigma_delta" else {}))
    ref = ArmNet(kind, **kw)
    with torch.no_grad():
        for name in ("conv1", "conv2", "conv3", "dense1", "output"):
            ref.layers[name].synapse.bias.normal_(0, 0.1)
    qat = ArmNet(kind, quantize_weights=True, **kw)
    assert list(qat.state_dict()) == list(ref.state_dict()) and list(qat.buffers()) == []
    qat.load_state_dict(ref.state_dict())
    params = qat.quantized_parameters()
    with torch.no_grad():
        c_prev = 255.0
        for name, (k, c) in qat.netx_factors().items():
            w, own = params[name]["weight"].double(), qat.layers[name].synapse.weight.double()
            full = WEIGHT_MAX / float(own.abs().max())
            assert float(k) == pytest.approx(min(full, NETX_MAX_VALUE_SCALE / c_prev), rel=1e-12)
            assert float(c) == pytest.approx(c_prev * float(k), rel=1e-12) and float(c) <= NETX_MAX_VALUE_SCALE * (1 + 1e-12)
            c_prev = float(c)
            mant = (w * 64 * k).round()
            assert torch.allclose(w * 64 * k, mant, rtol=0, atol=1e-3) and torch.all(mant % 2 == 0)
            assert mant.abs().max() <= 254 and mant.min() >= -256
            assert (w - own).abs().max() <= 1 / (64 * k) + 1e-7  # nearest on the grid
            b, own_b = params[name]["bias"], qat.layers[name].synapse.bias
            if name == "output":
                assert b is own_b  # the host adds the Q-values' bias in float
            else:
                assert torch.equal(b, (bias_value(own_b, c) / c).float())
            # The quantised values become a plain net's parameters.
            ref.layers[name].synapse.weight.copy_(params[name]["weight"])
            ref.layers[name].synapse.bias.copy_(params[name]["bias"])
    if kind == "sigma_delta":
        # The delta thresholds as the file holds them: vThMant / c (the input's on whole grey levels).
        thresholds = qat.quantized_thresholds()
        factors = qat.netx_factors()
        assert thresholds["input"] == 127.5 / 255  # the file's ceil(0.5 x 255) = 128 grey levels, less half a level
        for name in ("conv1", "conv2", "conv3", "dense1"):
            c = float(factors[name][1])
            assert thresholds[name] == round(0.5 * c) / c
        for name, th in thresholds.items():
            (ref.layers[name].delta if name == "input" else ref.layers[name].neuron.delta).threshold = th
    float_net = copy.deepcopy(qat)
    float_net.quantize_weights = False
    frames = sliding_frames(T=4)
    q = qat(frames)[0]
    assert torch.equal(q, ref(frames)[0]) and not torch.equal(q, float_net(frames)[0])
    assert torch.equal(qat._plain(frames.float() / 255, None), ref._plain(frames.float() / 255, None))
    target = torch.randn_like(q)
    F.mse_loss(q, target).backward()
    F.mse_loss(ref(frames)[0], target).backward()
    for (name, p), p_ref in zip(qat.named_parameters(), ref.parameters()):
        assert p.grad is not None and p.grad.abs().sum() > 0, name
        torch.testing.assert_close(p.grad, p_ref.grad, rtol=1e-5, atol=1e-8)  # straight-through
    assert make_qnet(kind, "variable", quantize_weights=True).net.quantize_weights
    assert not make_qnet(kind, "variable").net.quantize_weights


def test_learnable_thresholds_are_the_only_extra_parameters():
    ann, sd = ArmNet("ann"), ArmNet("sigma_delta", threshold=0.5, learnable_threshold=True)
    result = sd.load_state_dict(ann.state_dict(), strict=False)
    assert result.unexpected_keys == []
    assert sorted(result.missing_keys) == sorted(
        ["layers.input.delta.threshold"] + [f"layers.{n}.neuron.delta.threshold" for n in ("conv1", "conv2", "conv3", "dense1")]
    )


@pytest.mark.parametrize("kind, learnable", [("ann", False), ("sigma_delta", False), ("sigma_delta", True)])
def test_gradients_reach_every_parameter(kind, learnable):
    net = ArmNet(kind, threshold=0.5, learnable_threshold=learnable) if kind == "sigma_delta" else ArmNet(kind)
    q, _ = net(sliding_frames(T=5))
    F.mse_loss(q, torch.randn_like(q)).backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_static_frames_send_no_events_after_the_first():
    _, sd = pair(0.0)
    frames = sliding_frames(T=1).expand(2, 4, 3, 40, 40)
    counter = ActivityCounter()
    sd(frames, counter=counter)
    stats = counter.summary()
    assert stats["frames"] == {"first": 2, "later": 6}
    assert stats["per_frame"]["first"]["total"]["events"] > 0
    assert stats["per_frame"]["later"]["total"]["events"] == 0
    assert stats["per_frame"]["later"]["total"]["macs"] == 1_612_120


def test_the_ann_counts_nonzero_activations_with_every_frame_a_first_frame():
    counter = ActivityCounter()
    ArmNet("ann")(sliding_frames(T=3), counter=counter)
    stats = counter.summary()
    assert stats["frames"] == {"first": 6, "later": 0}
    rows = stats["per_frame"]["first"]
    assert 0 < rows["conv2"]["event_rate"] < 1  # ReLU zeros are not events
    assert rows["total"]["synops_exact"] < rows["total"]["macs"]


@pytest.mark.parametrize(
    "make, frames, match",
    [
        (lambda: ArmNet("cnn"), None, "kind"),
        (lambda: ArmNet("ann", learnable_threshold=True), None, "learnable_threshold"),
        (lambda: ArmNet("ann", image_size=10), None, "image_size"),
        (lambda: ArmNet("sigma_delta", dense_activation="sigmoid"), None, r"dense_activation .*'sigmoid'"),
        (lambda: ArmNet("ann"), torch.zeros(2, 3, 40, 40), r"frames must be \[B, T, 3, 40, 40\]"),
        (lambda: ArmNet("ann", in_channels=1), torch.zeros(1, 1, 3, 40, 40), "frames must be"),
        (lambda: ArmNet("ann"), torch.zeros(1, 1, 3, 40, 40, dtype=torch.int32), "uint8 or floating"),
        (lambda: ArmNet("sigma_delta"), "partial-state", "state lacks"),
    ],
)
def test_user_errors_are_value_errors(make, frames, match):
    with pytest.raises(ValueError, match=match):
        net = make()
        if isinstance(frames, str):
            net(sliding_frames(T=1), {"input_ref": torch.zeros(2, 3, 40, 40)})
        elif frames is not None:
            net(frames)


def test_a_reference_state_is_the_same_network_and_stays_valid_when_the_weights_change():
    """The stored-state learner's premise. With fixed weights the references-only state computes
    what the running sums compute; after a weight change, one step from a state built with the
    old weights gives (at threshold 0) the new weights' ANN on that frame, where the running
    sums still hold what the old weights summed."""
    ann, sums = pair(0.0)
    refs = ArmNet("sigma_delta", threshold=0.0, reference_state=True)
    refs.load_state_dict(ann.state_dict())
    assert set(refs.state_names) == {n for n in sums.state_names if n.endswith("_ref")}
    frames = sliding_frames(T=5)
    with torch.no_grad():
        q_sums, s_sums = sums(frames[:, :4])
        q_refs, s_refs = refs(frames[:, :4])
        assert torch.allclose(q_refs, q_sums, atol=1e-4)
        changed = {k: v + 0.05 * torch.randn_like(v) for k, v in ann.state_dict().items()}  # the learner's next steps
        for net in (ann, sums, refs):
            net.load_state_dict(changed)
        want = ann(frames[:, 4:])[0]
        assert torch.allclose(refs(frames[:, 4:], s_refs)[0], want, atol=1e-4)
        assert (sums(frames[:, 4:], s_sums)[0] - want).abs().max() > 0.05
