"""Typed configuration of a training run (Hydra structured configs).

The schema below is registered in Hydra's ConfigStore as ``base_config``; ``conf/config.yaml``
composes it with the groups ``env`` (far, close, varying), ``model`` (sigma_delta, sigma_delta_relu,
sigma_delta_netx, ann) and ``seq``
(fixed, variable). Hydra rejects unknown keys and wrong types when it composes; the checks
that need values (budgets > 0, names from a list) are in :func:`validate`.

Defaults follow the paper: threshold 0.5, weight decay 0, one optimisation per 10 collected
frames, a target copy every 50 optimisations, 5-frame sequences. Adam's lr is 1e-3 with a cosine
decay (the paper's constant 0.01 left the policy at chance level here), and a success bonus is
added to the reward (see README, Training).
"""
from __future__ import annotations

import dataclasses
import enum
import functools
import math
from dataclasses import dataclass, field
from typing import List, Optional

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from .augment import PRESETS
from .errors import ConfigError
from .models import DENSE_ACTIVATIONS, KINDS
from .panel_drawing import STYLES
from .task import MOVE_REWARDS, SCENARIOS, SEQS

__all__ = ["Choice", "Config", "ConfigError", "panels", "parse_panel", "register", "validate"]


class Choice(str, enum.Enum):
    """A config value from a fixed list. OmegaConf refuses any other name when Hydra composes the
    config (or a tool applies an override); the member reads, compares, hashes and prints as its
    plain string, so ``cfg.seq.mode == "fixed"`` and ``f"{cfg.model.kind}"`` work as before."""

    __str__ = str.__str__
    __format__ = str.__format__
    __repr__ = str.__repr__

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(m.value for m in cls)


def _choice(name: str, names) -> type[Choice]:
    return Choice(name, [(n, n) for n in names])


# The layers' own lists where they have one, so that a new option is added in one place.
Scenario = _choice("Scenario", SCENARIOS)
Augment = _choice("Augment", PRESETS)
PanelStyle = _choice("PanelStyle", STYLES)
MoveReward = _choice("MoveReward", MOVE_REWARDS)
ActionSet = _choice("ActionSet", ("paper", "fine"))  # fine: Scenario.fine_step_cm, set by the factories
ModelKind = _choice("ModelKind", KINDS)
DenseActivation = _choice("DenseActivation", DENSE_ACTIVATIONS)
SeqMode = _choice("SeqMode", SEQS)  # the env's frames and the Q-network's unroll
Learner = _choice("Learner", ("window", "stored"))
Storage = _choice("Storage", ("memory", "memmap"))
LossFunction = _choice("LossFunction", ("smooth_l1", "l2"))
LrSchedule = _choice("LrSchedule", ("cosine", "constant"))
Logger = _choice("Logger", ("csv", "tensorboard", "none"))


@dataclass
class SceneConfig:
    image: Optional[str] = None  # the user's panel photo; None: the built-in panel
    annotation: Optional[str] = None  # YAML with target_px and px_per_cm (needed with image)
    seed: int = 0  # built-in panel only: the panel of the validation and the final grid
    # Built-in panel only: plain (the paper's setting) | hard (look-alike thermostats, halved
    # contrast, uneven light, the target near the right edge) | decoys (plain with look-alike
    # thermostats, beyond the paper) | decoys_wide (the same, the target 12 cm from an edge or
    # more, not 14); armnet_rl.panel_drawing
    style: PanelStyle = PanelStyle.plain
    # Built-in panel only: train on these panels, one drawn per episode, each "STYLE-SEED" or a range
    # "STYLE-A:B" (seeds A to B-1), e.g. [plain-0:8] or [plain-0:4,hard-0:4]; empty: on `seed` and
    # `style` alone. Several need env.scene.px_per_cm (each panel's camera tables).
    panels: List[str] = field(default_factory=list)
    pad_px: Optional[int] = None  # None: the annotation's or 2000 px
    # Resample the scene to this scale (px/cm). The varying scenario needs one camera table
    # per view, as large as the padded image: 40 px/cm keeps 21 views at about 1 GB.
    px_per_cm: Optional[float] = None


@dataclass
class EnvConfig:
    scenario: Scenario = Scenario.far  # far | close | varying (views of 20 to 40 cm, one per episode)
    num_envs: int = 16  # envs stepped together by the collector
    obs_size: int = 40
    grey: bool = False
    # None: the scenario's default (see armnet_rl.task.Scenario).
    step_cm: Optional[float] = None
    success_radius_cm: Optional[float] = None
    max_steps: Optional[int] = None
    final_reward_scale: Optional[float] = None
    success_reward: Optional[float] = None  # None: 10, the bonus for entering the success radius
    # Training starts (not the paper's; 0: uniform over the panel, as the paper): this fraction of
    # episodes starts within near_start_cm (null: three steps) of the target, on several panels of
    # each episode's own (armnet_rl.task.RandomStarts).
    near_starts: float = 0.0
    near_start_cm: Optional[float] = None
    augment: Augment = Augment.none  # camera faults in training: none | faults | light | light_band (armnet_rl.augment.PRESETS)
    # The share of training episodes that have them (drawn per episode; the rest see a perfect camera).
    augment_share: float = 1.0
    # paper: the four moves | fine: also four quarter-step moves, success radius 0.75 x the
    # quarter step (0.75 cm far) unless success_radius_cm is given
    actions: ActionSet = ActionSet.paper
    # A stop action (beyond the paper; armnet_rl.task.Scenario.stop_action): the episode ends when
    # the policy stops, and succeeds if it stopped within the success radius. false: the paper's
    # game, which ends on entering the radius.
    stop_action: bool = False
    # Beyond the paper (armnet_rl.task.Scenario.detour_cost): each action's reward minus this times
    # how much farther from the target it leaves the view than the best action would, in steps.
    # 0: the paper's +1/-1, under which every shortest path ties.
    detour_cost: float = 0.0
    # What a move earns (armnet_rl.task.Scenario.move_reward): sign | distance. sign: the paper's
    # +1/-1 for a move that goes closer/farther, however little. distance (beyond the paper): the
    # distance gained, in steps, so that a gain the camera cannot resolve earns as little as it is.
    move_reward: MoveReward = MoveReward.sign
    scene: SceneConfig = field(default_factory=SceneConfig)


@dataclass
class ModelConfig:
    kind: ModelKind = ModelKind.sigma_delta  # sigma_delta | ann
    threshold: float = 0.5  # hidden layers, in activation units (the paper's 0.5)
    # The input layer sees pixels in [0, 1]: the paper's 0.5 read in the camera's grey levels
    # (0.5 / 255) sends every change of one level or more, so the input is not degraded.
    # 0.5 here would never send a pixel darker than mid-grey.
    input_threshold: float = 0.5 / 255
    # The same in grey levels, for sweeps (e.g. model.input_levels=4); when set it replaces input_threshold.
    input_levels: Optional[float] = None
    learnable_threshold: bool = False
    scale_grad: float = 1.5
    tau_grad: float = 1.0
    # After dense 100: tanh (the paper) | relu (the variant Lava-DL netx deploys; conf/model/sigma_delta_relu.yaml).
    dense_activation: DenseActivation = DenseActivation.tanh
    # Fake-quantise every weight (and bias) in the forward pass as the netx export stores it (8 bits),
    # straight-through gradient: the trained net is the deployed one (conf/model/sigma_delta_netx.yaml).
    quantize_weights: bool = False
    # The netx file's largest value scale (armnet_rl.models.ArmNet.netx_factors): a state is
    # value x scale x 4096 in 24 bits, so the largest pre-activation (model units) must stay below
    # 2048 / scale. Also the QAT grid (conv1's weights step by 255 / (64 x scale), biases by 1 / scale).
    netx_value_scale: float = 256.0
    # Ego-motion compensation (beyond the paper): shift each conv layer's delta reference by the
    # camera's move before the next frame, so that only the revealed strip sends events
    # (armnet_rl.models). Assumes the camera moves by the commanded whole number of pixels.
    motion_compensation: bool = False
    # Local contrast normalisation of each frame before the first layer (beyond the paper;
    # armnet_rl.models.local_contrast_norm), over K x K px (an odd K, e.g. 9): the frame's
    # contrast, exposure and uneven light divide out. null: the paper's pixels / 255.
    local_norm_px: Optional[int] = None


@dataclass
class SeqConfig:
    mode: SeqMode = SeqMode.fixed  # fixed | variable
    frames: int = 5  # fixed: frames per decision
    # variable: the state resets after this many frames; null: never inside an episode (the
    # robot's mode, conf/seq/robot.yaml)
    max_len: Optional[int] = 5
    # variable sigma-delta: how the learner gets the state the policy acted with.
    # window: re-run the last `window` frames from the zero state (exact when they reach back to
    # the last reset); stored: the policy's state is stored with each transition (exact, 1 frame
    # per sample; its delta references, 73 kB, each state stored once).
    learner: Learner = Learner.window
    # learner=window: frames re-run per transition; null: max_len. Needed with max_len=null.
    window: Optional[int] = None


@dataclass
class CollectorConfig:
    frames_per_batch: int = 160  # per collector iteration, over all envs
    init_random_frames: int = 1000  # uniform random actions before the policy acts


@dataclass
class BufferConfig:
    capacity: int = 100_000
    storage: Storage = Storage.memory  # memory | memmap (LazyMemmapStorage under the run dir)
    # Frames the frame ring keeps beyond one per transition, for episode starts, as a fraction of
    # the capacity: enough while episodes average at least 1 / frame_reserve steps (armnet_rl.replay).
    frame_reserve: float = 0.25
    batch_size: int = 32
    alpha: float = 0.0  # prioritisation exponent; 0 samples uniformly (see README, Training), 0.6 is PER's usual
    beta_start: float = 0.4
    beta_end: float = 1.0


@dataclass
class LossConfig:
    gamma: float = 0.95
    # n-step returns (TorchRL's MultiStepTransform on the replay buffer's way in): the target of a
    # transition sums the next n rewards, discounted, and bootstraps from the observation n steps
    # on (fewer where the episode ends first, and then not at all if it terminated). 1: the paper's
    # one-step DQN. With a carried state the learner's next state is the policy's n steps on
    # (the stored state, or the window that ends there).
    n_steps: int = 1
    double_dqn: bool = False
    loss_function: LossFunction = LossFunction.smooth_l1  # smooth_l1 | l2
    target_update_period: int = 50  # optimisation steps between target-network copies
    # Sparsity: add synops_weight x sum(|event| x fan-out) / ANN MACs per frame of the learner's
    # online pass to the loss (Lava-DL's event-rate loss, weighted by each event's cost; the
    # target pass is not counted); 0: off, the paper's loss. The sparsity suite uses 0.25.
    synops_weight: float = 0.0


@dataclass
class OptimConfig:
    lr: float = 0.001  # the paper: 0.01, which diverges here (see README, Training)
    lr_schedule: LrSchedule = LrSchedule.cosine  # cosine (from lr down to 0 at train.frames) | constant
    weight_decay: float = 0.0
    frames_per_update: int = 10  # one optimisation step per this many collected frames
    max_grad_norm: float = 10.0


@dataclass
class ExplorationConfig:
    eps_start: float = 1.0
    eps_end: float = 0.05
    annealing_frames: int = 20_000
    # With env.stop_action: the probability that a random action is the stop (the rest uniform over
    # the moves; armnet_rl.agent.StopShareEGreedy). null: uniform over every action, the stop
    # included (1/5 with the paper's moves, 1/9 with the fine set), TorchRL's EGreedyModule as it is.
    # Lower: exploring episodes last longer before a random stop ends them.
    random_stop: Optional[float] = None
    # The fine action set's curriculum (beyond the paper): for the first this many collected frames
    # the policy, its random actions and the learner's targets keep to the four coarse moves (and
    # the stop); every action after (armnet_rl.agent.CoarseFirst). 0: every action from the start.
    # Needs env.actions=fine and fewer frames than train.frames.
    coarse_frames: int = 0


@dataclass
class EvalConfig:
    starts: Optional[int] = None  # final evaluation: a subsample of the grid; None: all starts
    every_frames: int = 10_000  # periodic evaluation period (0: only at the end)
    periodic_starts: int = 256  # random starts (a fixed validation set, not grid points) of each periodic evaluation
    # Built-in panels the periodic validation (and so best.pt's selection) plays on, named as
    # env.scene.panels (e.g. [plain-0:8,decoys-0:8]): periodic_starts split evenly among them, each
    # panel its own fixed starts, the score over all of them. []: the run's own panel (env.scene.seed, .style).
    validation_panels: List[str] = field(default_factory=list)
    select_best: bool = True  # the final evaluation uses the weights that did best on the validation set
    # > 0: every evaluation (periodic, final, and so best.pt) uses an exponential moving average of
    # the weights, updated after each optimisation step with this decay (0.999: about the last
    # 1000 steps); 0: the weights themselves. The learner and the acting policy keep the weights.
    ema_decay: float = 0.0
    # Beyond the paper: every evaluation (periodic, final) plays the greedy policy with a memory of
    # the points its episode has commanded the camera to, and never moves back to one while another
    # move leads elsewhere (the start excepted until the first return; armnet_rl.task.Revisits): a
    # loop becomes the next-best move. false: the paper's greedy policy. Training (the exploring
    # policy, the learner) is unchanged; so is the controller, which stops at its first reversal.
    avoid_revisits: bool = False
    batch: int = 1024  # starts evaluated together
    augment: Augment = Augment.none  # camera faults during evaluation: none | faults | light | light_band
    views_cm: List[float] = field(default_factory=list)  # also evaluate on the grid at each of these view sides (cm)
    # Also evaluate on the grid of each of these built-in panels, "STYLE-SEED" or "STYLE-A:B" as
    # env.scene.panels (e.g. [plain-8:11,hard-0]): panels the run did not train on. eval.json's by_panel.
    panels: List[str] = field(default_factory=list)
    # Variable sigma-delta runs: grid starts on which eval.json's learner_gap compares the
    # learner's Q (re-run on the stored window) with the acting policy's, step by step.
    gap_starts: int = 200


@dataclass
class TrainConfig:
    frames: int = 40_000  # budget of collected frames (the far view reaches 99% within it)
    checkpoint_every_frames: int = 10_000
    checkpoint_buffer: bool = True  # include the replay buffer, so a resume is exact
    # Keep the replay buffer's checkpoint once the run has finished (eval.json written). A finished
    # run does not resume, and the buffer is most of a run's disk (a 100k robot run: 5.5 GB).
    keep_replay: bool = False
    compile: bool = False  # torch.compile the network


@dataclass
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    seq: SeqConfig = field(default_factory=SeqConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    logger: Logger = Logger.csv  # csv | tensorboard | none
    seed: int = 0
    device: str = "cpu"
    resume: bool = False
    progress: bool = True  # tqdm progress bar


def panels(names, key: str = "eval.panels") -> list[str]:
    """Built-in panels named in ``env.scene.panels`` or ``eval.panels``, one ``"STYLE-SEED"`` each:
    ``["plain-0:3", "hard-5"]`` -> ``["plain-0", "plain-1", "plain-2", "hard-5"]``. Raises
    :class:`ConfigError` naming ``key`` and the bad entry."""
    out = []
    for name in names:
        style, _, seeds = str(name).rpartition("-")
        lo, colon, hi = seeds.partition(":")
        if style not in STYLES or not lo.isdigit() or (colon and not (hi.isdigit() and int(hi) > int(lo))):
            raise ConfigError(f"{key} entry {name!r} is not valid: expected STYLE-SEED or STYLE-FROM:TO with STYLE one "
                              f"of {', '.join(STYLES)} and whole seeds, FROM < TO (e.g. plain-8, hard-0:4)")
        out += [f"{style}-{k}" for k in (range(int(lo), int(hi)) if colon else [int(lo)])]
    return out


def parse_panel(name: str) -> tuple[str, int]:
    """``"hard-3"`` -> ``("hard", 3)``: one built-in panel, as :func:`panels` names it."""
    style, _, seed = panels([name])[0].rpartition("-")
    return style, int(seed)


def register() -> None:
    """Put the schema into Hydra's ConfigStore (idempotent)."""
    ConfigStore.instance().store(name="base_config", node=Config)


def _check_choice(value, name, choice: type[Choice]):
    if value not in choice.names():
        raise ConfigError(f"{name}={value!r} is not valid: expected one of {', '.join(choice.names())}")


def _no_unknown_keys(node: DictConfig, schema: type, prefix: str = "") -> None:
    """Hydra lets ``+key=value`` add a key the schema does not have; nothing would read it."""
    known = {f.name: f for f in dataclasses.fields(schema)}
    for key in node.keys():
        if key not in known:
            where = prefix.rstrip(".") or "the config"
            raise ConfigError(f"{prefix}{key} is not a config key: {where} has {', '.join(known)}")
        f = known[key]
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and isinstance(node[key], DictConfig):
            _no_unknown_keys(node[key], type(default), f"{prefix}{key}.")


@functools.cache
def _choice_fields(schema: type, prefix: str = "") -> tuple[tuple[str, type[Choice]], ...]:
    """Every Choice-typed field of the schema, dotted, with its type: ``(("env.scenario", Scenario), ...)``."""
    out = []
    for f in dataclasses.fields(schema):
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        if isinstance(default, Choice):
            out.append((prefix + f.name, type(default)))
        elif dataclasses.is_dataclass(default):
            out.extend(_choice_fields(type(default), f"{prefix}{f.name}."))
    return tuple(out)


def _positive(value, name, allow_zero=False):
    ok = isinstance(value, (int, float)) and math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise ConfigError(f"{name}={value!r} is not valid: expected a number {'>=' if allow_zero else '>'} 0")


def _get(cfg, dotted: str):
    return functools.reduce(getattr, dotted.split("."), cfg)


def _device(name: str) -> None:
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"device={name!r} is not valid: expected cpu, cuda or cuda:N") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={name!r} is not available: this machine has no CUDA GPU (use device=cpu)")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ConfigError(f"device={name!r} is not available: this machine has {torch.cuda.device_count()} GPU(s)")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"device={name!r} is not supported: expected cpu, cuda or cuda:N")


def validate(cfg: DictConfig | Config) -> None:
    """Check values that the schema's types cannot; raises :class:`ConfigError` on the first bad one."""
    c = cfg
    if isinstance(c, DictConfig):
        _no_unknown_keys(c, Config)
    # The choices (env.scenario, model.kind, seq.mode, ...) are Choice enums: OmegaConf refuses any
    # other name when the config is composed. A Config built in Python skips that, so check here too.
    for name, choice in _choice_fields(Config):
        _check_choice(_get(c, name), name, choice)
    for name in ("env.num_envs", "env.obs_size", "seq.frames", "collector.frames_per_batch",
                 "buffer.capacity", "buffer.batch_size", "loss.target_update_period", "loss.n_steps", "optim.frames_per_update",
                 "train.frames", "eval.periodic_starts", "eval.batch", "eval.gap_starts", "exploration.annealing_frames",
                 "train.checkpoint_every_frames"):
        _positive(_get(c, name), name)
    for name in ("optim.lr", "optim.max_grad_norm"):
        _positive(_get(c, name), name)
    _positive(c.model.threshold, "model.threshold", allow_zero=True)
    _positive(c.model.netx_value_scale, "model.netx_value_scale")
    _positive(c.model.input_threshold, "model.input_threshold", allow_zero=True)
    if c.model.input_levels is not None:
        _positive(c.model.input_levels, "model.input_levels", allow_zero=True)
    k = c.model.local_norm_px
    if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 3 or k % 2 == 0 or k > c.env.obs_size):
        raise ConfigError(f"model.local_norm_px={k!r} is not valid: expected null or an odd number of px from 3 to "
                          f"env.obs_size={c.env.obs_size}")
    _positive(c.optim.weight_decay, "optim.weight_decay", allow_zero=True)
    _positive(c.loss.synops_weight, "loss.synops_weight", allow_zero=True)
    _positive(c.buffer.frame_reserve, "buffer.frame_reserve", allow_zero=True)
    if isinstance(c.env.augment_share, bool) or not (isinstance(c.env.augment_share, (int, float)) and 0 < c.env.augment_share <= 1):
        raise ConfigError(f"env.augment_share={c.env.augment_share!r} is not valid: expected a number in (0, 1]")
    if c.env.augment_share != 1 and c.env.augment == "none":
        raise ConfigError(f"env.augment_share={c.env.augment_share!r} needs camera faults, env.augment=faults, light or light_band "
                          "(a share of no faults)")
    if not (isinstance(c.env.near_starts, (int, float)) and 0 <= c.env.near_starts <= 1):
        raise ConfigError(f"env.near_starts={c.env.near_starts!r} is not valid: expected a number in [0, 1]")
    if c.env.near_start_cm is not None:
        _positive(c.env.near_start_cm, "env.near_start_cm")
    for name in ("seq.max_len", "seq.window"):
        if _get(c, name) is not None:
            _positive(_get(c, name), name)
    if (c.seq.mode == "variable" and c.model.kind == "sigma_delta" and c.seq.learner == "window"
            and c.seq.max_len is None and c.seq.window is None):
        raise ConfigError("seq.max_len=null (state carried through the episode) needs seq.window, the frames the "
                          "learner re-runs per transition: got None (seq=robot sets 8), or seq.learner=stored")
    if c.model.motion_compensation:
        if c.model.kind != "sigma_delta":
            raise ConfigError(f"model.motion_compensation=true needs model.kind=sigma_delta, got {c.model.kind!r}")
        if c.env.actions != "paper":
            raise ConfigError(f"model.motion_compensation=true needs env.actions=paper (whole-pixel moves after both "
                              f"stride-2 convs), got {c.env.actions!r}")
    _positive(c.collector.init_random_frames, "collector.init_random_frames", allow_zero=True)
    _positive(c.eval.every_frames, "eval.every_frames", allow_zero=True)
    for name in ("step_cm", "success_radius_cm", "max_steps"):
        v = getattr(c.env, name)
        if v is not None:
            _positive(v, f"env.{name}")
    for name in ("final_reward_scale", "success_reward", "detour_cost"):
        if getattr(c.env, name) is not None:
            _positive(getattr(c.env, name), f"env.{name}", allow_zero=True)
    if c.env.scene.px_per_cm is not None:
        _positive(c.env.scene.px_per_cm, "env.scene.px_per_cm")
    elif c.env.scenario == "varying":
        # One camera table per view, each as large as the padded scene: 6 GB at 100 px/cm.
        raise ConfigError("env.scenario=varying needs env.scene.px_per_cm (e.g. 40, as env=varying sets): "
                          "got None, which would build 21 full-resolution camera tables")
    for v in c.eval.views_cm:
        _positive(v, "eval.views_cm[...]")
    panels(c.eval.panels, "eval.panels")
    s = c.env.scene
    checked = panels(c.eval.validation_panels, "eval.validation_panels")
    if checked and s.image is not None:
        raise ConfigError(f"eval.validation_panels={list(c.eval.validation_panels)} names built-in panels: with "
                          f"env.scene.image={s.image!r} expected []")
    if len(checked) > 1 and s.px_per_cm is None:
        raise ConfigError(f"eval.validation_panels={list(c.eval.validation_panels)} needs env.scene.px_per_cm (e.g. 20): "
                          f"got None, which would build {len(checked)} full-resolution panels")
    if len(checked) > c.eval.periodic_starts:
        raise ConfigError(f"eval.validation_panels={list(c.eval.validation_panels)} names {len(checked)} panels: expected "
                          f"at most eval.periodic_starts={c.eval.periodic_starts}, a start on each")
    train = panels(s.panels, "env.scene.panels")
    if s.image is not None and (s.style != "plain" or train or s.seed != 0):
        raise ConfigError(f"env.scene.seed, .style and .panels are the built-in panel's: with env.scene.image={s.image!r} "
                          f"expected seed=0, style=plain and panels=[], got seed={s.seed}, style={s.style}, "
                          f"panels={list(s.panels)}")
    if len(train) > 1 and s.px_per_cm is None:
        raise ConfigError(f"env.scene.panels={list(s.panels)} needs env.scene.px_per_cm (e.g. 20): got None, which "
                          f"would build {len(train)} full-resolution panels and their camera tables (0.6 GB each)")
    if len(set(train)) != len(train):
        raise ConfigError(f"env.scene.panels={list(s.panels)} is not valid: expected each panel once")
    if c.eval.starts is not None:
        _positive(c.eval.starts, "eval.starts")
    if not (isinstance(c.eval.ema_decay, (int, float)) and 0 <= c.eval.ema_decay < 1):
        raise ConfigError(f"eval.ema_decay={c.eval.ema_decay!r} is not valid: expected a number in [0, 1)")
    if not 0 < c.loss.gamma <= 1:
        raise ConfigError(f"loss.gamma={c.loss.gamma!r} is not valid: expected a number in (0, 1]")
    for name in ("eps_start", "eps_end"):
        v = getattr(c.exploration, name)
        if not 0 <= v <= 1:
            raise ConfigError(f"exploration.{name}={v!r} is not valid: expected a number in [0, 1]")
    rs = c.exploration.random_stop
    if rs is not None:
        if isinstance(rs, bool) or not isinstance(rs, (int, float)) or not 0 <= rs <= 1:
            raise ConfigError(f"exploration.random_stop={rs!r} is not valid: expected a number in [0, 1] or null")
        if not c.env.stop_action:
            raise ConfigError(f"exploration.random_stop={rs!r} is not valid without a stop action: "
                              "expected env.stop_action=true, or exploration.random_stop=null")
    cf = c.exploration.coarse_frames
    if cf:
        if isinstance(cf, bool) or not isinstance(cf, int) or not 0 < cf < c.train.frames:
            raise ConfigError(f"exploration.coarse_frames={cf!r} is not valid: expected a whole number of frames in "
                              f"[0, train.frames={c.train.frames})")
        if c.env.actions != "fine":
            raise ConfigError(f"exploration.coarse_frames={cf!r} is not valid with env.actions={c.env.actions}: expected "
                              "env.actions=fine (the curriculum holds the fine moves back), or exploration.coarse_frames=0")
    _device(c.device)
    if c.collector.frames_per_batch % c.env.num_envs:
        raise ConfigError(
            f"collector.frames_per_batch={c.collector.frames_per_batch} is not valid: expected a multiple of "
            f"env.num_envs={c.env.num_envs}"
        )
    if (c.env.scene.image is None) != (c.env.scene.annotation is None):
        raise ConfigError(
            "env.scene.image and env.scene.annotation go together: got "
            f"image={c.env.scene.image!r}, annotation={c.env.scene.annotation!r}"
        )
