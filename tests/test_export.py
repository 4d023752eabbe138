"""Export round trips: ONNX of the ANN kind (onnxruntime); netx of the sigma-delta ReLU kind, run
by the fixed-point reference simulator on recorded episodes of the real task, for a net trained
in float (model=sigma_delta_relu) and one trained with its weights fake-quantised as the file
stores them (model=sigma_delta_netx)."""
from __future__ import annotations

import copy

import h5py
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from armnet_rl.camera import Camera
from armnet_rl.export import NETX_LAYERS, export_netx, main, netx_reference, netx_scaling
from armnet_rl.models import ArmNet
from armnet_rl.netx_sim import NetxSim
from armnet_rl.onnx_export import check_onnx, export_onnx
from armnet_rl.sdnn import NETX_MAX_VALUE_SCALE
from armnet_rl.task import PanelTask, scenario_from

SYNAPSES = ("conv1", "conv2", "conv3", "dense1", "output")


@pytest.mark.parametrize("local_norm_px", [None, 9])
def test_onnx_export_matches_pytorch(tmp_path, local_norm_px):
    pytest.importorskip("onnx")
    torch.manual_seed(0)
    net = ArmNet("ann", local_norm_px=local_norm_px)
    path = export_onnx(net, tmp_path / "armnet.onnx")
    frames = np.random.default_rng(0).integers(0, 256, (5, 3, 40, 40), dtype=np.uint8)
    res = check_onnx(path, net, frames)
    if res["max_abs_diff"] is not None:
        assert res["ok"] and res["same_action"] == 1.0, res
    # The same weights run as a sigma-delta net refuse a plain-graph export, with the way out.
    sd = ArmNet("sigma_delta")
    sd.load_state_dict(net.state_dict())
    with pytest.raises(ValueError, match="kind='ann'"):
        export_onnx(sd, tmp_path / "sd.onnx")


# ------------------------------------------------------------------------------ netx
def _relu_net(**kw) -> ArmNet:
    return ArmNet("sigma_delta", dense_activation="relu", threshold=0.5, input_threshold=0.5 / 255, **kw)


def _oracle(task: PanelTask, positions: np.ndarray) -> np.ndarray:
    """The move that closes the larger of the two offsets to the target (0 up, 1 down, 2 left, 3 right)."""
    d = np.asarray(task.scene.target_px, float) - positions
    return np.where(np.abs(d[:, 0]) > np.abs(d[:, 1]), np.where(d[:, 0] > 0, 3, 2), np.where(d[:, 1] > 0, 1, 0))


def _train_and_play(scene, **net_kw) -> tuple[ArmNet, list[np.ndarray], int]:
    """A ReLU sigma-delta net with decisive Q-values, and 40 greedy episodes it played.

    A random net's Q-values are near ties, so any rounding flips its argmax. Supervised
    training on the oracle move (300 Adam steps on single frames through the sigma-delta net,
    about 7 s) gives a policy that centres and Q-values a margin apart; the test is about the
    export, not about DQN. One thread: the two cores are shared and a net this small trains
    faster without contention. The same data, seed and steps whatever ``net_kw`` says.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        scenario = scenario_from("far")
        task = PanelTask(scene, scenario, 1, Camera(scene, scenario.view_cm), start="random")
        rng = np.random.default_rng(0)
        positions = rng.uniform((0, 0), scene.size_px, (4096, 2))
        frames, labels = torch.from_numpy(task.camera.observe(positions)), torch.from_numpy(_oracle(task, positions))
        torch.manual_seed(0)
        net = _relu_net(**net_kw)
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        for _ in range(300):
            idx = torch.randint(0, len(frames), (32,))
            loss = F.cross_entropy(net(frames[idx][:, None])[0][:, 0], labels[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        net.eval()
        episodes, successes = [], 0
        with torch.no_grad():
            for _ in range(40):
                task.reset(np.ones(1, bool), task.draw_starts(1, rng))
                state, seen = None, []
                for _ in range(scenario.max_steps):
                    seen.append(task.observe()[0])
                    q, state = net(torch.from_numpy(seen[-1])[None, None], state)  # variable mode: state carried
                    _, terminated, truncated = task.step(np.array([int(q[0, 0].argmax())]))
                    if terminated[0] or truncated[0]:
                        successes += bool(task.info()["success"][0])
                        break
                episodes.append(np.stack(seen))
        return net, episodes, successes
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def trained(small_scene):
    """Trained in float (``model=sigma_delta_relu``): the export rounds its weights to 8 bits."""
    return _train_and_play(small_scene)


@pytest.fixture(scope="module")
def trained_qat(small_scene):
    """Trained with ``quantize_weights=True`` (``model=sigma_delta_netx``): it computes with the
    file's 8-bit weights, in training and in the episodes it played."""
    return _train_and_play(small_scene, quantize_weights=True)


def _torch_q(net: ArmNet, episodes) -> np.ndarray:
    """PyTorch's Q-values, every episode from the zero state with the state carried, ``[steps, 4]``."""
    out = []
    with torch.no_grad():
        for frames in episodes:
            state = None
            for frame in frames:
                q, state = net(torch.from_numpy(frame)[None, None], state)
                out.append(q[0, 0].double().numpy())
    return np.stack(out)


def _sim_q(path, episodes) -> tuple[np.ndarray, NetxSim]:
    sim = NetxSim(path)
    out = []
    for frames in episodes:
        sim.reset()
        out += [sim.step(frame) for frame in frames]
    return np.stack(out), sim


def test_netx_file_layout(tmp_path):
    torch.manual_seed(0)
    net = _relu_net()
    with torch.no_grad():
        for name in SYNAPSES:
            net.layers[name].synapse.bias.normal_(0, 0.1)
    path = export_netx(net, tmp_path / "armnet.h5")
    scales = netx_scaling(net)
    with h5py.File(path, "r") as f:
        layers = f["layer"]
        assert sorted(layers, key=int) == [str(i) for i in range(7)]
        types = [layers[str(i)]["type"][0].decode() for i in range(7)]
        assert types == ["input", "conv", "conv", "conv", "flatten", "dense", "dense"]
        assert [layers[str(i)].attrs["armnet_layer"] for i in range(7)] == list(NETX_LAYERS)
        shapes = [tuple(layers[str(i)]["shape"][()]) for i in range(7)]
        assert shapes == [(3, 40, 40), (24, 19, 19), (36, 9, 9), (36, 7, 7), (1764, 1, 1), (100,), (4,)]
        conv1 = layers["1"]
        assert (conv1["inChannels"][()], conv1["outChannels"][()], conv1["groups"][()]) == (3, 24, 1)
        assert [list(conv1[k][()]) for k in ("kernelSize", "stride", "padding", "dilation")] == [[3, 3], [2, 2], [0, 0], [1, 1]]
        assert (layers["5"]["inFeatures"][()], layers["5"]["outFeatures"][()]) == (1764, 100)
        c_prev = 255.0
        for i, name in zip((1, 2, 3, 5, 6), SYNAPSES):
            g = layers[str(i)]
            w = g["weight"][()]
            assert w.dtype == np.float32 and w.shape == tuple(net.layers[name].synapse.weight.shape)
            assert np.all(w == np.round(w)) and np.all(w % 2 == 0) and w.min() >= -256 and w.max() <= 254
            k, c = g.attrs["armnet_weight_factor"], g.attrs["armnet_value_scale"]
            assert (k, c) == (scales[name]["weight_factor"], scales[name]["value_scale"])
            # The largest factor that keeps the weights in 8 bits and the value scale under the cap:
            # full-range factors compound into 41-bit states (netx writes no weight exponents).
            full = 254 / 64 / net.layers[name].synapse.weight.detach().double().abs().max().item()
            assert k == pytest.approx(min(full, NETX_MAX_VALUE_SCALE / c_prev), rel=1e-12) and c <= NETX_MAX_VALUE_SCALE * (1 + 1e-12)
            c_prev = c
            assert np.abs(w / 64 / k - net.layers[name].synapse.weight.detach().numpy()).max() <= 1 / 64 / k + 1e-7
            assert g["neuron/type"][0].decode() == "SDNN"
            b = net.layers[name].synapse.bias.detach().double().numpy()
            if name == "output":
                assert "sigma_output" in g["neuron"] and "bias" not in g and "vThMant" not in g["neuron"]
                assert np.allclose(g.attrs["armnet_host_bias"], b * c)
            else:
                assert "sigma_output" not in g["neuron"] and g["neuron/activation"][0].decode() == "relu"
                # netx's vThMant and bias are values: it shifts them by 12 into state units itself.
                assert g["neuron/vThMant"][()] == round(0.5 * c)
                assert np.array_equal(g["bias"][()], np.round(b * c).astype(np.int32))
        assert int(layers["0"]["neuron/vThMant"][()]) == 1  # 0.5 grey level: on integers |d| >= 1
        assert "weight" not in layers["0"] and "bias" not in layers["0"]  # Lava feeds the frame as it is
        assert f.attrs["armnet_q_scale"] == scales["output"]["value_scale"]
    # The biases (random here, unlike a briefly trained net's) reach the simulator's Q-values.
    frames = np.random.default_rng(0).integers(0, 256, (3, 3, 40, 40), dtype=np.uint8)
    q_sim, _ = _sim_q(path, [frames])
    q_ref = _torch_q(netx_reference(net), [frames])
    # Lava's delta rule drops the bits its >> 6 shifts out (a 1/64 of a grey level at most per event).
    np.testing.assert_allclose(q_sim, q_ref, atol=1e-3 * np.abs(q_ref).max())


def test_the_weight_scaling_changes_nothing_in_exact_arithmetic(trained):
    """Scaled weights, biases, thresholds and input (unrounded, float64): every state is c_l times
    the original's (so the same events fire), and the Q-values c_output times."""
    net, episodes, _ = trained
    frames = torch.from_numpy(np.concatenate(episodes[:3]))[None].double()  # one long sequence
    ref = copy.deepcopy(net).double()
    scaled = copy.deepcopy(net).double()
    s = netx_scaling(net)
    scaled.layers["input"].delta.threshold *= s["input"]["value_scale"]
    with torch.no_grad():
        for name in SYNAPSES:
            syn = scaled.layers[name].synapse
            syn.weight.mul_(s[name]["weight_factor"])
            syn.bias.mul_(s[name]["value_scale"])
            if name != "output":
                scaled.layers[name].neuron.delta.threshold *= s[name]["value_scale"]
        q, state = ref(frames / 255)
        q_scaled, state_scaled = scaled(frames)  # float frames are taken as they are: grey levels
    torch.testing.assert_close(q_scaled / s["output"]["value_scale"], q, rtol=1e-9, atol=1e-9)
    for key, value in state.items():
        layer = key.rsplit("_", 1)[0]
        torch.testing.assert_close(state_scaled[key] / s[layer]["value_scale"], value, rtol=1e-9, atol=1e-9)
    assert (state["dense1_ref"] != 0).any()  # the events reach the last hidden layer


def test_the_simulator_reproduces_the_network_the_file_holds(trained, tmp_path):
    """The file run in fixed point vs PyTorch with the file's 8-bit weights (``netx_reference``),
    on the recorded episodes, state carried: the same action on >= 99% of steps."""
    net, episodes, _ = trained
    path = export_netx(net, tmp_path / "armnet.h5")
    q_sim, sim = _sim_q(path, episodes)
    q_ref = _torch_q(netx_reference(net), episodes)
    same = (q_sim.argmax(1) == q_ref.argmax(1)).mean()
    diff = np.abs(q_sim - q_ref).max(1)
    print(f"\nsimulator vs netx_reference: {len(q_sim)} steps, same action {same:.2%}, |dQ| max {diff.max():.2e} "
          f"median {np.median(diff):.2e}, state {sim.peak_state_bits} bits")
    assert len(q_sim) >= 200 and same >= 0.99
    # Most steps agree to rounding (measured: 4e-5 of the Q range: Lava's delta rule loses the
    # bits its >> 6 drops); a step where a fixed-point event fired differently may differ more.
    # A missing output bias alone shows as 1e-3.
    assert np.median(diff) < 2e-4 * np.abs(q_ref).max()


def test_the_files_weights_change_few_more_actions_than_camera_noise(trained, tmp_path):
    """The file vs the float network it came from. This network's own sensitivity sets the bar:
    at threshold 0.5 a 0.1% change of conv1 alone flips events, and so does +-1 grey level of
    camera noise (about 6% of the actions here). The file's weights are coarser than 8 bits per
    layer: to keep the states within 24 bits (netx has no weight exponents) they step by 1/32 in
    the model's units, and change about 14% (the full-range 8-bit grid of the earlier export,
    which Lava could not run, changed about 9%). A wrong scale, bias or threshold changes far more."""
    net, episodes, successes = trained
    q_float = _torch_q(net, episodes)
    q_sim, _ = _sim_q(export_netx(net, tmp_path / "armnet.h5"), episodes)
    rng = np.random.default_rng(1)
    noisy = [np.clip(e.astype(np.int16) + rng.integers(-1, 2, e.shape), 0, 255).astype(np.uint8) for e in episodes]
    q_noisy = _torch_q(net, noisy)
    same = (q_sim.argmax(1) == q_float.argmax(1)).mean()
    same_noisy = (q_noisy.argmax(1) == q_float.argmax(1)).mean()
    scale = np.abs(q_float).max()
    print(f"\nsimulator vs float: same action {same:.2%} (camera noise +-1: {same_noisy:.2%}), |dQ| max "
          f"{np.abs(q_sim - q_float).max():.3f} of |Q| up to {scale:.2f}; float policy centred {successes}/40")
    assert successes >= 30  # the net is a policy, not near ties
    assert same >= same_noisy - 0.15


def test_a_quantisation_aware_net_is_what_the_file_computes(trained_qat, trained, tmp_path):
    """The model=sigma_delta_netx way: a net trained with its weights fake-quantised on the
    file's own grid (``ArmNet.netx_factors``, the export's one rule: 8-bit weights with the value
    scale capped so that the states fit 24 bits). The simulator runs its file and takes the
    action of the PyTorch model itself (its ordinary forward, fake-quantisation on) on >= 99% of
    the steps (measured: 100%; 86% while the QAT grid was finer than the file's); the same
    weights run in float agree on far fewer (measured: 89%)."""
    net, episodes, successes = trained_qat
    assert net.quantize_weights
    path = export_netx(net, tmp_path / "armnet.h5")
    q_sim, sim = _sim_q(path, episodes)
    q_torch = _torch_q(net, episodes)
    same = (q_sim.argmax(1) == q_torch.argmax(1)).mean()
    diff = np.abs(q_sim - q_torch).max(1)
    # The same trained weights run in float: what the file would differ from without QAT.
    as_float = copy.deepcopy(net)
    as_float.quantize_weights = False
    same_float = (q_sim.argmax(1) == _torch_q(as_float, episodes).argmax(1)).mean()
    print(f"\nQAT: simulator vs the PyTorch model: {len(q_sim)} steps, same action {same:.2%} (vs its float weights: "
          f"{same_float:.2%}), |dQ| max {diff.max():.2e} median {np.median(diff):.2e}, state {sim.peak_state_bits} bits; "
          f"centred {successes}/40 (trained in float: {trained[2]}/40)")
    assert len(q_sim) >= 200 and same >= 0.99 and same > same_float
    assert successes >= 30  # fake-quantised training still learns the policy
    # The forward pass uses exactly the file's weights and biases (one rule, not two that agree
    # nearly), and netx_reference (those values put into a plain copy) holds the same values.
    params, ref = net.quantized_parameters(), netx_reference(net)
    assert not ref.quantize_weights
    with h5py.File(path, "r") as f:
        for i, name in zip((1, 2, 3, 5, 6), SYNAPSES):
            g = f["layer"][str(i)]
            k, c = g.attrs["armnet_weight_factor"], g.attrs["armnet_value_scale"]
            w = torch.from_numpy(g["weight"][()].astype(np.float64) / (64 * k)).float()
            assert torch.equal(params[name]["weight"], w) and torch.equal(ref.layers[name].synapse.weight, w), name
            if name != "output":
                b = torch.from_numpy(g["bias"][()] / c).float()
                assert torch.equal(params[name]["bias"], b) and torch.equal(ref.layers[name].synapse.bias, b), name


def test_lava_clock_gives_the_per_frame_q_values_a_delay_later(tmp_path):
    """``tick`` is Lava's clock (each synapse delivers on the next step): a frame's Q-values come
    out ``delay`` = 5 ticks later. With zero biases no layer sends anything before the frame
    reaches it, so every delayed tick equals ``step``'s per-frame Q-values to the bit."""
    torch.manual_seed(0)
    net = _relu_net()
    with torch.no_grad():
        for name in SYNAPSES:
            net.layers[name].synapse.bias.zero_()
    path = export_netx(net, tmp_path / "armnet.h5")
    frames = np.random.default_rng(0).integers(0, 256, (4, 3, 40, 40), dtype=np.uint8)
    per_frame, lava = NetxSim(path), NetxSim(path)
    assert lava.delay == 5
    fed = list(frames) + [frames[-1]] * lava.delay
    ticks = [lava.tick(f).copy() for f in fed]
    for t, frame in enumerate(frames):
        np.testing.assert_array_equal(ticks[t + lava.delay], per_frame.step(frame))
    assert per_frame.overflows == lava.overflows == 0 and per_frame.peak_state_bits <= 24


def test_netx_export_refuses_tanh_and_ann_nets(tmp_path):
    with pytest.raises(ValueError, match=r"dense_activation='relu'.*got 'tanh'.*model=sigma_delta_netx or model=sigma_delta_relu"):
        export_netx(ArmNet("sigma_delta"), tmp_path / "x.h5")
    with pytest.raises(ValueError, match=r"got kind='ann'.*model=sigma_delta_netx or model=sigma_delta_relu.*load a ReLU net's state_dict"):
        export_netx(ArmNet("ann", dense_activation="relu"), tmp_path / "x.h5")
    with pytest.raises(ValueError, match="got 'tanh'"):
        netx_reference(ArmNet("sigma_delta"))
    with pytest.raises(ValueError, match=r"local contrast normalisation \(model.local_norm_px=9\) is not possible"):
        export_netx(ArmNet("sigma_delta", dense_activation="relu", local_norm_px=9), tmp_path / "x.h5")
    # The message says what the chip would need (the README quotes it).
    with pytest.raises(ValueError, match=r"motion_compensation=true\) is not possible: .*the input's, conv1's and conv2's delta references rolled by 4, 2 and 1 px"):
        export_netx(ArmNet("sigma_delta", dense_activation="relu", motion_compensation=True), tmp_path / "x.h5")
    assert not (tmp_path / "x.h5").exists()


def test_the_simulator_checks_its_input(tmp_path):
    sim = NetxSim(export_netx(_relu_net(in_channels=1), tmp_path / "grey.h5"))
    assert sim.step(np.zeros((1, 40, 40), np.uint8)).shape == (4,)
    with pytest.raises(ValueError, match=r"uint8 \[1, 40, 40\]"):
        sim.step(np.zeros((3, 40, 40), np.uint8))


def test_relu_variant_from_the_config_and_old_configs_stay_tanh():
    from omegaconf import OmegaConf
    from omegaconf.errors import ValidationError

    from armnet_rl.config import Config, ConfigError, validate
    from test_training import make_cfg

    cfg = make_cfg("model=sigma_delta_relu")
    assert (cfg.model.kind, cfg.model.threshold, cfg.model.dense_activation) == ("sigma_delta", 0.5, "relu")
    old = OmegaConf.merge(OmegaConf.structured(Config), {"model": {"kind": "sigma_delta", "threshold": 0.5}})
    assert old.model.dense_activation == "tanh"
    with pytest.raises(ValidationError, match="'gelu', expected one of \\[tanh, relu\\]"):
        cfg.model.dense_activation = "gelu"  # refused by the schema's Choice type, as Hydra refuses the override
    built = Config()
    built.model.dense_activation = "gelu"  # a dataclass built in Python is checked by validate
    with pytest.raises(ConfigError, match="model.dense_activation='gelu'.*tanh, relu"):
        validate(built)


def test_the_deployable_variant_from_the_config():
    from omegaconf import OmegaConf
    from torchrl.data import OneHot

    from armnet_rl.agent import make_actor
    from armnet_rl.config import Config
    from armnet_rl.deploy import ArmController
    from test_training import make_cfg

    cfg = make_cfg("model=sigma_delta_netx")
    m = cfg.model
    assert (m.kind, m.threshold, m.dense_activation, m.quantize_weights) == ("sigma_delta", 0.5, "relu", True)
    assert make_actor(cfg, OneHot(4))[1].net.quantize_weights
    assert ArmController.from_weights(cfg, None).qnet.net.quantize_weights
    assert not make_cfg("model=sigma_delta_relu").model.quantize_weights
    old = OmegaConf.merge(OmegaConf.structured(Config), {"model": {"kind": "sigma_delta", "dense_activation": "relu"}})
    assert old.model.quantize_weights is False  # configs from before the field train as they did


def test_export_cli(tmp_path, capsys):
    from omegaconf import OmegaConf

    from armnet_rl.checkpoints import CHECKPOINT_VERSION
    from test_training import make_cfg

    cfg = make_cfg("model=sigma_delta_relu", "eval.select_best=false")
    net = ArmNet("sigma_delta", dense_activation="relu")
    (tmp_path / "checkpoints").mkdir()
    torch.save({"version": CHECKPOINT_VERSION, "config": OmegaConf.to_container(cfg, resolve=True), "frames": 0,
                "model": net.state_dict(), "model_kind": "sigma_delta", "seq": "fixed"}, tmp_path / "checkpoints" / "last.pt")
    assert main([f"run={tmp_path}", "format=netx"]) == 0
    assert NetxSim(tmp_path / "armnet_netx.h5").step(np.zeros((3, 40, 40), np.uint8)).shape == (4,)
    capsys.readouterr()
    # A TanH run (the paper's net) is refused before any check, and writes nothing.
    tanh = tmp_path / "tanh"
    (tanh / "checkpoints").mkdir(parents=True)
    torch.save({"version": CHECKPOINT_VERSION, "config": OmegaConf.to_container(make_cfg("model=sigma_delta", "eval.select_best=false"), resolve=True),
                "frames": 0, "model": ArmNet("sigma_delta").state_dict(), "model_kind": "sigma_delta", "seq": "fixed"},
               tanh / "checkpoints" / "last.pt")
    for argv, message in (([f"run={tmp_path}", "format=onnx"], "kind='ann'"),
                          ([f"run={tmp_path}"], "expected run=PATH and format=netx or format=onnx"),
                          ([f"run={tmp_path}", "netx"], "argument 'netx' is not valid: expected key=value"),
                          (["run=/nonexistent", "format=netx"], "not a directory"),
                          ([f"run={tmp_path}", "format=onnx", "check=5"], "check=5 is for format=netx"),
                          ([f"run={tmp_path}", "format=netx", "check=0"], "check=0 is not valid"),
                          ([f"run={tmp_path}", "format=netx", "check=5", "check=6"], "check= is given twice"),
                          ([f"run={tmp_path}", "format=netx", "model=ann"], "model=ann cannot change"),
                          ([f"run={tanh}", "format=netx", "check=5"], "dense_activation='relu'")):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "netx_check.json").exists() and not list(tanh.glob("*.h5")) and not list(tanh.glob("*.json"))


@pytest.mark.parametrize("seq", ["variable", "robot"])
def test_export_cli_checks_the_file_on_episodes_of_the_trained_policy(tmp_path, photo, capsys, seq):
    """``netx check=N`` on a briefly trained DQN run of the deployable variant (QAT): the run's
    selected weights play N greedy grid episodes in PyTorch, state carried and reset after max_len
    frames (the paper's variable mode) or only at each episode's start (the robot mode, README's
    check of ``robot_netx_l1_v64``), and the simulator, fed the same frames and reset at the same
    frames, takes PyTorch's action on >= 85% of the steps (measured: 100% of 297 and 290 steps in
    the two modes at 90e890b, 95% before; all of them with the earlier full-range file, which Lava
    could not run). About 10 s each."""
    import json

    from armnet_rl.training import run
    from test_training import SMALL, make_cfg

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # two shared cores; this net is faster without contention
    try:
        run(make_cfg("model=sigma_delta_netx", f"seq={seq}", "train.frames=160", *SMALL, *photo), tmp_path)
        capsys.readouterr()
        assert main([f"run={tmp_path}", "format=netx", "check=40"]) == 0
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    print(out)
    assert out.count("\n") == 1 and str(tmp_path / "netx_check.json") in out
    rep = json.loads((tmp_path / "netx_check.json").read_text())
    assert rep["file"] == str(tmp_path / "armnet_netx.h5") and (tmp_path / "armnet_netx.h5").is_file()
    assert rep["episodes"] == 40 and rep["steps"] >= rep["episodes"] and rep["max_len"] == (5 if seq == "variable" else None)
    # QAT trains on a finer grid than the Lava-runnable file holds (the floor below the measured 95-100%).
    assert 0 <= rep["agreement"] <= 1 and rep["agreement"] >= 0.85
    assert 0 <= rep["median_abs_q_diff"] <= rep["max_abs_q_diff"] and rep["max_abs_q"] > 0
    # In the model's Q units, the file's scale undone (a scale left in is 256 times off); the
    # file's coarser weights move the Q-values (measured: a median 0.2 of the largest |Q|).
    assert rep["median_abs_q_diff"] < 0.5 * rep["max_abs_q"]
    assert 0 <= rep["centred"] <= rep["episodes"]
    if seq == "variable":
        assert rep["resets"] > rep["episodes"]  # episodes outlast max_len: the mid-episode resets are checked too
    else:
        assert rep["resets"] == rep["episodes"] and rep["steps"] > 5 * rep["episodes"]  # one per episode, at its start
    best = torch.load(tmp_path / "checkpoints" / "best.pt", weights_only=False)
    assert rep["selected"]["frames"] == best["frames"]  # the weights evaluate.py reports on


def test_the_value_scale_is_the_nets_own_for_the_file_and_for_qat(tmp_path):
    """``netx_value_scale`` (``model.netx_value_scale``) caps the file's value scales and sets the QAT
    grid alike: the file written without an explicit scale holds the QAT forward's weights and biases."""
    torch.manual_seed(0)
    net = ArmNet("sigma_delta", dense_activation="relu", quantize_weights=True, netx_value_scale=64.0)
    with torch.no_grad():
        for name in SYNAPSES:
            net.layers[name].synapse.bias.normal_(0, 0.1)
    path = export_netx(net, tmp_path / "armnet.h5")
    params = net.quantized_parameters()
    with h5py.File(path, "r") as f:
        assert f.attrs["armnet_max_value_scale"] == 64.0
        for i, name in zip((1, 2, 3, 5, 6), SYNAPSES):
            g = f["layer"][str(i)]
            k, c = g.attrs["armnet_weight_factor"], g.attrs["armnet_value_scale"]
            assert c <= 64.0 * (1 + 1e-12)
            assert torch.equal(params[name]["weight"], torch.from_numpy(g["weight"][()].astype(np.float64) / (64 * k)).float())
            if name != "output":
                assert torch.equal(params[name]["bias"], torch.from_numpy(g["bias"][()] / c).float())
    with pytest.raises(ValueError, match="netx_value_scale"):
        ArmNet("sigma_delta", netx_value_scale=0)
