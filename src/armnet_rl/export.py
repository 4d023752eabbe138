"""Export a trained ArmNet for other runtimes: the command line, and the Lava-DL netx export.

* ONNX (the ANN kind) is :mod:`armnet_rl.onnx_export`.
* :func:`export_netx`: the sigma-delta kind with ReLU after dense 100 (``model=sigma_delta_netx``,
  or ``model=sigma_delta_relu``) as a Lava-DL netx HDF5 file in 8-bit fixed point that runs in
  Lava (``make check-lava``); :mod:`armnet_rl.netx_sim` runs such a file in numpy, frame by frame
  or Lava time step by time step, bit for bit as Lava does. :func:`netx_scaling` gives the per-layer factors,
  :func:`netx_reference` the PyTorch network with the file's 8-bit weights (to evaluate what
  the chip will run with the usual tools).

Command line (user errors print one line and exit 2)::

    python -m armnet_rl.export run=outputs/<run> format=netx            # -> <run>/armnet_netx.h5
    python -m armnet_rl.export run=outputs/<run> format=netx check=100  # and -> <run>/netx_check.json
    python -m armnet_rl.export run=outputs/<run> format=onnx            # -> <run>/armnet.onnx (ANN runs)
    python -m armnet_rl.export --help

Config overrides (``env=close``, ``env.scene.image=...``) apply to the run's saved config as in
``evaluate.py``. ``check=N`` runs the exported file in :mod:`armnet_rl.netx_sim` beside
the run's PyTorch policy on ``N`` greedy episodes from the evaluation grid, see :func:`check_netx_run`.
"""
from __future__ import annotations

import copy
import math
import sys
from pathlib import Path

import h5py
import numpy as np
import torch
from omegaconf import OmegaConf
from torchrl.modules import QValueActor

from .agent import make_scene, run_scenario
from .allocator import tune_malloc
from .cli import exit_on_user_error
from .deploy import ArmController
from .task import grid_starts
from .errors import ConfigError
from .evaluation import greedy_episodes, select_starts
from .files import atomic_path, write_json
from .models import INPUT_SCALE, ArmNet
from .netx_sim import NetxSim
from .onnx_export import export_onnx
from .overrides import help_text, split_args
from .qnet import STEP_KEY, SigmaDeltaQNet
from .reevaluate import load_run, trained_weights
from .sdnn import bias_value, threshold_value, weight_mantissa

__all__ = ["export_netx", "check_netx_run", "play_netx_episodes", "netx_reference",
           "netx_scaling", "NETX_LAYERS"]

#: The file's layers, in order: ``/layer/0`` is the input, ``/layer/6`` the Q-values.
NETX_LAYERS = ("input", "conv1", "conv2", "conv3", "flatten", "dense1", "output")
# File weights are ``weight x 64``, even integers in [-256, 254]; biases and thresholds are values
# (netx shifts them by 12). The input layer works in grey levels: the network's pixel p / 255 times
# 255 (INPUT_SCALE). The rounding rules are armnet_rl.sdnn's and the factors ArmNet.netx_factors',
# shared with quantize_weights, so that a model=sigma_delta_netx net is the file's network.


# ------------------------------------------------------------------------------ netx
def _check_netx(net: ArmNet) -> None:
    if net.kind != "sigma_delta":
        raise ConfigError(f"netx export needs a sigma-delta ArmNet with dense_activation='relu', got kind={net.kind!r}: "
                         "train model=sigma_delta_netx or model=sigma_delta_relu, or load a ReLU net's state_dict into "
                         "ArmNet('sigma_delta', dense_activation='relu')")
    if net.dense_activation != "relu":
        raise ConfigError(f"netx export needs dense_activation='relu' (netx's sigma-delta neurons are ReLU only), got "
                         f"{net.dense_activation!r}: train model=sigma_delta_netx or model=sigma_delta_relu; a TanH net's weights compute "
                         "something else under ReLU")
    if net.motion_compensation:
        raise ConfigError("netx export of a motion-compensated ArmNet (model.motion_compensation=true) is not possible: "
                         "netx's neurons cannot shift their delta references and sums by the camera's move; the chip "
                         "would need a per-move state shift before each frame: the input's, conv1's and conv2's delta references "
                         "rolled by 4, 2 and 1 px, and the sums they feed")
    if net.local_norm_px is not None:
        raise ConfigError(f"netx export of an ArmNet with local contrast normalisation (model.local_norm_px="
                          f"{net.local_norm_px}) is not possible: netx's input layer takes the camera's grey levels, "
                          "and the normalisation's division by a local standard deviation has no netx block")


def _threshold(delta) -> float:
    th = delta.threshold
    return max(float(th.detach()) if isinstance(th, torch.Tensor) else float(th), 0.0)  # a learnable threshold acts clamped at 0


#: netx's fixed-point units (lava-nc 0.10 / lava-dl 0.6): weights ``w x 64``; biases and thresholds
#: (``vThMant``) in value units, shifted left by ``spike_exp + state_exp = 12`` into state units.
NETX_WEIGHT_UNIT = 64
NETX_VALUE_SHIFT = 12
NETX_BIAS_LIMIT = 1 << 19  # bias x 4096 must fit Lava's int32 bias


def netx_scaling(net: ArmNet, max_value_scale: float | None = None) -> dict[str, dict[str, float]]:
    """The positive factors of the netx export, per layer (float64): ``ArmNet.netx_factors`` as floats.

    Returns ``{"input": {"value_scale": 255.0}, "conv1": {"weight_factor": k, "value_scale": c},
    ..., "output": {...}}``: layer ``l``'s weights are multiplied by ``k_l`` and every value of that
    layer (sigma, activation, events, threshold, bias) by ``c_l = c_{l-1} * k_l``; see
    :meth:`~armnet_rl.models.ArmNet.netx_factors` for the rule (the largest 8-bit factor with
    ``c_l <= max_value_scale``, so that the states fit 24 bits). ``value_scale`` of the output is
    the factor of the Q-values.
    """
    scales = {"input": {"value_scale": INPUT_SCALE}}
    for name, (k, c) in net.netx_factors(max_value_scale).items():
        scales[name] = {"weight_factor": float(k), "value_scale": float(c)}
    return scales


def _mantissa(weight: torch.Tensor, k: float) -> np.ndarray:
    """The file's weights: ``k x weight x 64`` rounded to an even integer in [-256, 254], float64."""
    return weight_mantissa(weight, k).cpu().numpy()


def _bias_value(bias: torch.Tensor, c: float) -> np.ndarray:
    """The file's hidden biases: ``c x bias`` rounded to the nearest integer (netx's value units), float64."""
    return bias_value(bias, c).cpu().numpy()


def netx_reference(net: ArmNet, max_value_scale: float | None = None) -> ArmNet:
    """A copy of ``net`` whose weights and biases are the netx file's, in ``net``'s own units.

    Each weight becomes ``mantissa / 64 / k_l`` (the 8-bit value the file holds, scaled back),
    each hidden bias ``round(c_l b) / c_l``; the Q-values' bias stays as it is (the host adds it).
    Thresholds stay as they are. This is the network the file computes, up to the fixed-point
    rounding of events and thresholds, so it can be evaluated (``evaluate``, the robot protocol)
    to see what the file's weights cost a net trained in float (a ``model=sigma_delta_netx`` net
    already runs them: its copy computes the same). Fake-quantisation is switched off in the copy.
    """
    _check_netx(net)
    ref = copy.deepcopy(net)
    ref.quantize_weights = False  # its parameters are the file's values
    with torch.no_grad():
        for name, s in netx_scaling(net, max_value_scale).items():
            if name == "input":
                continue
            syn, k, c = ref.layers[name].synapse, s["weight_factor"], s["value_scale"]
            src = net.layers[name].synapse
            syn.weight.copy_(torch.from_numpy(_mantissa(src.weight, k) / (NETX_WEIGHT_UNIT * k)))
            if name != "output":
                syn.bias.copy_(torch.from_numpy(_bias_value(src.bias, c) / c))
    return ref


def _bytes(g, name: str, value: str) -> None:
    # netx reads strings as fixed-length ASCII (it decodes element 0), as slayer writes them.
    g.create_dataset(name, (1,), "S10", [value.encode("ascii")])


def export_netx(net: ArmNet, path: str | Path, max_value_scale: float | None = None) -> Path:
    """Write a trained sigma-delta ArmNet with ReLU after dense 100 as a Lava-DL netx HDF5 file.

    Refuses (one-line ``ValueError``) an ANN (``kind="ann"``) and the paper's TanH variant: netx's
    sigma-delta neurons compute ReLU only, so a TanH net would run as another function. Train
    ``model=sigma_delta_netx`` instead (or ``model=sigma_delta_relu``). Returns the path. The
    file runs in Lava-DL netx 0.6 (``lava.lib.dl.netx.hdf5.Network``), checked bit for bit
    against :mod:`armnet_rl.netx_sim` by ``make check-lava`` (``tools/check_lava.py``).

    **Layout** (lava-dl netx, as slayer's ``export_hdf5`` writes it): ``/layer/<i>/`` for
    ``i, name in enumerate(NETX_LAYERS)``: ``input, conv1, conv2, conv3, flatten, dense1, output``.
    Each has ``type`` (``input | conv | flatten | dense``) and ``shape`` (``[C, H, W]`` or ``[F]``;
    flatten ``[C*H*W, 1, 1]``). Convs: ``inChannels, outChannels, kernelSize, stride, padding,
    dilation, groups`` and ``weight [C_out, C_in, kH, kW]`` (PyTorch's cross-correlation layout,
    which netx flips for Lava itself); dense: ``inFeatures, outFeatures, weight [out, in]``, the
    inputs in PyTorch's ``C, H, W`` flatten order (netx's too). ``neuron/type = SDNN``; the
    output has ``neuron/sigma_output`` (netx makes it a plain ``Sigma``: no ReLU, no delta, no
    bias). netx reads no ``neuron/activation`` (its SDNN neurons are ReLU); the hidden layers
    carry ``relu`` as slayer writes it.

    **Units** (netx 0.6 with lava-nc 0.10's fixed-point models, spike_exp = state_exp = 6):
    weights are integer-valued float32, ``scaled weight x 64``: even values in [-256, 254]. A
    neuron's state is ``value x 4096``; ``neuron/vThMant`` and ``bias`` are *values* (netx shifts
    both left by 12), so ``vThMant = round(c_l x threshold)`` and ``bias = round(c_l x b)``, int32,
    per channel ``[C_out]`` or per unit ``[F]``. Graded events are ``value x 64`` (the state shifted
    right by 6, rounding down: what the shift drops is lost, not carried).

    **Input.** netx's input layer is a ``Delta`` neuron fed at ``net.in_layer.neuron.a_in``
    with integers (in value units), not a transform of the frame: feed the uint8 frame as it
    comes from the camera, reordered to netx's ``[W, H, C]``. The network sees p / 255 with the
    delta threshold ``input_threshold`` (default 0.5 / 255), so ``c_0 = 255``: the values are grey
    levels and the input's ``vThMant`` is ``ceil(255 x input_threshold)`` (1: on integers
    ``|d| >= 1`` is ``|d| >= 0.5``). There is no input ``weight``/``bias``: netx keeps them only as
    an unused ``transform`` (``2 w x - w + b``, for x in [0, 1]).

    **Weight scaling.** Every hidden activation is a ReLU, which is positively homogeneous:
    ``relu(c z) = c relu(z)`` for c > 0, and so is the delta encoder: ``|c d| >= c th`` exactly
    when ``|d| >= th``, and then it sends ``c d``. With the factors of :func:`netx_scaling`, the
    input multiplied by ``c_0``, layer l's weights by ``k_l`` and its bias and threshold by ``c_l``,
    every state is ``c_l`` times the original and the Q-values ``c_output`` times, so in exact
    arithmetic the same events fire and the argmax does not change. The factors are in the
    file: attributes ``armnet_weight_factor`` (k) and ``armnet_value_scale`` (c) on each layer
    group, ``armnet_input_scale`` (255) and ``armnet_q_scale`` (``c_output``) on the root.
    The Q-values' bias, which netx's sigma output cannot hold, is the attribute
    ``armnet_host_bias`` (scaled Q units, float64) on ``/layer/6``, for the host to add.

    **Precision against range.** netx has no weight exponent a file could set (it derives one
    for dense layers from the integers themselves, which changes nothing), so the 8-bit weights
    have 6 fractional bits in the units of their layer's values, and a factor ``k_l > 1`` that
    uses more of the range multiplies every later state. ``max_value_scale`` (default: the net's
    ``netx_value_scale``, ``model.netx_value_scale``, which QAT trains with) caps ``c_l``: the
    default (256) keeps the values near grey levels and a briefly trained ArmNet's states within
    24 bits (a 40k-frame robot-mode run needed 27: lower the scale for such a net, and train it
    with the same one), at the cost of coarse weights (a step of 1/32 in model units: dense1's weights, std about
    0.04, get a few levels). A ``model=sigma_delta_netx`` net is trained on this same grid
    (``ArmNet.netx_factors`` is the one rule), so the file holds its weights. A finer grid needs
    per-layer weight exponents (Loihi 2 has them; netx 0.6 does not write them and Lava's
    fixed-point conv ignores them). :func:`netx_reference` gives the PyTorch network with the
    file's weights, for a net trained in float.
    """
    _check_netx(net)
    path = Path(path)
    max_value_scale = net.netx_value_scale if max_value_scale is None else max_value_scale
    scales = netx_scaling(net, max_value_scale)
    in_shape = (net.in_channels, net.image_size, net.image_size)
    th_in = _threshold(net.layers["input"].delta)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["armnet_format"] = "armnet_rl netx export 2"
        f.attrs["armnet_input_scale"] = INPUT_SCALE
        f.attrs["armnet_q_scale"] = scales["output"]["value_scale"]
        f.attrs["armnet_max_value_scale"] = float(max_value_scale)
        f.attrs["armnet_description"] = (
            "ArmNet sigma-delta ReLU; each layer's weights x armnet_weight_factor, its values (bias, threshold, "
            "states) x armnet_value_scale; Q-values x armnet_q_scale; the output's bias is armnet_host_bias, "
            "added on the host; feed the uint8 frame (grey levels) to the input neuron's a_in as [W, H, C]")
        layers = f.create_group("layer")
        shape = in_shape
        for i, name in enumerate(NETX_LAYERS):
            block = net.layers[name]
            g = layers.create_group(str(i))
            g.attrs["armnet_layer"] = name
            out = block.out_shape(shape)
            if name == "input":
                _bytes(g, "type", "input")
                g["shape"] = np.array(shape)
                _bytes(g, "neuron/type", "SDNN")
                g["neuron/vThMant"] = threshold_value(th_in, INPUT_SCALE, integers=True)
                g.attrs["armnet_value_scale"] = INPUT_SCALE
                g.attrs["armnet_threshold"] = th_in
            elif name == "flatten":
                _bytes(g, "type", "flatten")
                g["shape"] = np.array([math.prod(shape), 1, 1])
            else:
                syn = block.synapse
                k, c = scales[name]["weight_factor"], scales[name]["value_scale"]
                mant = _mantissa(syn.weight, k).astype(np.float32)
                if name.startswith("conv"):
                    _bytes(g, "type", "conv")
                    g["shape"] = np.array(out)
                    g["inChannels"], g["outChannels"] = syn.in_channels, syn.out_channels
                    g["kernelSize"], g["stride"] = np.array(syn.kernel_size), np.array(syn.stride)
                    g["padding"], g["dilation"] = np.array(syn.padding), np.array(syn.dilation)
                    g["groups"] = syn.groups
                else:
                    _bytes(g, "type", "dense")
                    g["shape"] = np.array(out)
                    g["inFeatures"], g["outFeatures"] = syn.in_features, syn.out_features
                g["weight"] = mant
                _bytes(g, "neuron/type", "SDNN")
                if name == "output":
                    g["neuron/sigma_output"] = True
                    g.attrs["armnet_host_bias"] = syn.bias.detach().double().cpu().numpy() * c
                else:
                    bias = _bias_value(syn.bias, c)
                    th = _threshold(block.neuron.delta)
                    vth = threshold_value(th, float(c))
                    if np.abs(bias).max(initial=0) >= NETX_BIAS_LIMIT or vth >= NETX_BIAS_LIMIT:
                        raise ConfigError(f"{name}'s scaled bias {np.abs(bias).max():.3g} or threshold {vth} is not below "
                                         f"2**19 (netx shifts both by 12 into Lava's int32): lower max_value_scale")
                    g["bias"] = bias.astype(np.int32)
                    _bytes(g, "neuron/activation", "relu")
                    g["neuron/vThMant"] = vth
                    g.attrs["armnet_threshold"] = th
                g.attrs["armnet_weight_factor"] = k
                g.attrs["armnet_value_scale"] = c
            shape = out
    return path


# ------------------------------------------------------------------------------ check on episodes
CHECK_EPISODES = 100


@torch.no_grad()
def play_netx_episodes(cfg, qnet, episodes: int = CHECK_EPISODES) -> tuple[list[list[tuple[np.ndarray, bool, np.ndarray]]], int, dict]:
    """``episodes`` greedy episodes of the run's policy, as :func:`check_netx_run` plays them.

    Returns ``(recorded, centred, info)``: per episode the list of ``(frame uint8 [C, H, W],
    reset, PyTorch's Q-values)`` per step (``reset``: the policy started from the zero state at
    that frame), the episodes PyTorch centred, and ``{"episodes", "scenario", "max_len", "augment"}``.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError(f"check={episodes!r} is not valid: expected an integer >= 1 (episodes)")
    if not isinstance(qnet, SigmaDeltaQNet):
        raise ValueError(f"the netx check needs the variable-mode sigma-delta Q-module, got {type(qnet).__name__}")
    # The episodes are played in variable mode on the CPU, whatever the run trained with.
    cfg = OmegaConf.merge(cfg, {"seq": {"mode": "variable"}, "device": "cpu"})
    scene = make_scene(cfg.env.scene)
    scenario = run_scenario(cfg.env)
    starts = select_starts(grid_starts(scene, scenario), episodes)
    n = len(starts)
    was_training = qnet.training
    qnet.eval()
    recorded: list[list[tuple[np.ndarray, bool, np.ndarray]]] = [[] for _ in starts]  # per episode: (frame, reset, Q) per step
    centred = 0
    actor = QValueActor(qnet, in_keys=list(qnet.in_keys), action_space="one_hot")

    def on_step(lo, t, out, finished):
        nonlocal centred
        obs = out["observation"].cpu().numpy()
        q = out["action_value"].cpu().double().numpy()
        # The module counts frames since its last reset: 1 where it started from zero.
        reset = (out.get(("next", *STEP_KEY)).reshape(-1) == 1).cpu().numpy()
        for j in np.flatnonzero(~finished.numpy()):
            recorded[lo + j].append((obs[j].copy(), bool(reset[j]), q[j]))
        nxt = out["next"].cpu()
        centred += int((nxt["success"].reshape(-1) & nxt["done"].reshape(-1) & ~finished).sum())

    greedy_episodes(cfg, actor, qnet, scene, starts, cfg.eval.batch, on_step)
    qnet.train(was_training)

    return recorded, centred, {"episodes": n, "scenario": scenario.name, "max_len": cfg.seq.max_len,
                               "augment": cfg.eval.augment}


@torch.no_grad()
def check_netx_run(cfg, qnet, path: str | Path, episodes: int = CHECK_EPISODES) -> dict:
    """The netx file ``path`` beside the run's PyTorch policy, on episodes that policy plays.

    ``qnet`` is the run's Q-module in variable mode (``ArmController(...).qnet``, a
    :class:`~armnet_rl.qnet.SigmaDeltaQNet` holding the weights the file was written from). It
    plays ``episodes`` greedy episodes of the run's scenario from starts spread over the
    evaluation grid (``select_starts(grid_starts(...))``, as evaluation does; all of the grid if it
    has fewer), one frame per decision, its state carried from frame to frame and reset at each
    episode and after ``seq.max_len`` frames, as the run's policy acts (the module's own rule),
    whatever ``seq.mode`` the run trained with. The camera is the evaluation's (``eval.augment``).
    The simulator (:class:`~armnet_rl.netx_sim.NetxSim`) is then fed the same frames and reset at
    the same frames; it does not act: both see what PyTorch's actions led to.

    Returns ``steps``, ``episodes``, ``agreement`` (fraction of steps where the simulator's
    argmax is PyTorch's), ``max_abs_q_diff`` / ``median_abs_q_diff`` (per step the largest
    |Q difference| over the actions, in the model's Q units, the file's ``armnet_q_scale``
    undone), ``max_abs_q`` (PyTorch's largest |Q|, for scale), ``centred`` (episodes PyTorch
    centred), ``resets`` (state resets, episode starts and ``max_len`` resets together: more than
    ``episodes`` once an episode outlasts ``max_len``), ``peak_state_bits`` and the settings used.
    """
    recorded, centred, info = play_netx_episodes(cfg, qnet, episodes)
    n, scenario_name = info["episodes"], info["scenario"]
    sim = NetxSim(path)
    q_torch, q_sim, resets = [], [], 0
    for steps in recorded:
        for t, (frame, reset, q) in enumerate(steps):
            if reset or t == 0:  # t == 0 is always a reset (is_init); the simulator starts from zero too
                sim.reset()
                resets += 1
            q_sim.append(sim.step(frame))
            q_torch.append(q)
    q_torch, q_sim = np.stack(q_torch), np.stack(q_sim)
    diff = np.abs(q_sim - q_torch).max(1)
    return {
        "file": str(path),
        "episodes": n,
        "steps": int(len(q_torch)),
        "agreement": float((q_sim.argmax(1) == q_torch.argmax(1)).mean()),
        "max_abs_q_diff": float(diff.max()),
        "median_abs_q_diff": float(np.median(diff)),
        "max_abs_q": float(np.abs(q_torch).max()),
        "centred": centred,
        "resets": resets,
        "peak_state_bits": sim.peak_state_bits,
        "scenario": scenario_name,
        "max_len": info["max_len"],
        "augment": info["augment"],
        "starts": "select_starts(grid_starts)",
    }


# ------------------------------------------------------------------------------ CLI
FORMATS = ("netx", "onnx")


def _parse(argv: list[str]) -> tuple[Path, str, int | None, list[str]]:
    """``run=PATH``, ``format=``, the check's episodes (None: no check) and the config overrides."""
    own, overrides = split_args(argv, {"run": None, "format": None, "check": None})
    if own["run"] is None or own["format"] not in FORMATS:
        raise ConfigError(f"arguments {argv} are not valid: expected run=PATH and format=netx or format=onnx")
    episodes = None
    if own["check"] is not None:
        if own["format"] != "netx":
            raise ConfigError(f"check={own['check']} is for format=netx: the check runs the netx file in armnet_rl.netx_sim")
        if not own["check"].isdigit() or int(own["check"]) < 1:
            raise ConfigError(f"check={own['check']} is not valid: expected check=N, N an integer >= 1 (episodes)")
        episodes = int(own["check"])
    return Path(own["run"]), own["format"], episodes, overrides


def main(argv: list[str] | None = None) -> int:
    """``python -m armnet_rl.export run=PATH format=netx [check=N]`` or ``format=onnx``, with config
    overrides: export a run's trained weights into the run (and check the netx file on N episodes)."""
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(help_text("python -m armnet_rl.export", {"format": "netx|onnx", "check": f"N (netx; e.g. {CHECK_EPISODES})"},
                        required=("format",)))
        return 0
    with exit_on_user_error():
        tune_malloc()
        run, fmt, episodes, overrides = _parse(argv)
        cfg, payload = load_run(run, overrides)
        weights, selected = trained_weights(run, cfg, payload, with_info=True)
        controller = ArmController.from_weights(cfg, weights)  # RunError if the weights do not fit
        net = controller.qnet.net
        if fmt == "onnx":
            print(export_onnx(net, run / "armnet.onnx"))
            return 0
        out = export_netx(net, run / "armnet_netx.h5")  # refuses a TanH or ANN run first
        if episodes is None:
            print(out)
            return 0
        report = check_netx_run(cfg, controller.qnet, out, episodes)
        report["selected"] = selected
        write_json(run / "netx_check.json", report)
        print(f"{out}: on {report['steps']} steps of {report['episodes']} episodes the simulator took PyTorch's action "
              f"{report['agreement']:.2%} of the time, |dQ| max {report['max_abs_q_diff']:.2e} median "
              f"{report['median_abs_q_diff']:.2e} (|Q| up to {report['max_abs_q']:.3g}); PyTorch centred "
              f"{report['centred']}/{report['episodes']}; {run / 'netx_check.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
