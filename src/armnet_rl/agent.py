"""The DQN agent: one factory per TorchRL part, each built from its config, and ``update()``.

Parts (TorchRL's reference-script layout): the training env (:func:`make_train_env`), the
Q-network and greedy actor (:func:`make_actor`), epsilon-greedy exploration
(:func:`make_exploration`), the collector (:func:`make_collector`), the prioritized replay
buffer (:func:`make_replay_buffer`, whose camera frames live once in a frame ring,
:func:`make_frame_store` and :mod:`armnet_rl.replay`), the DQN loss with its hard target update
(:func:`make_loss`), the optimiser (:func:`make_optimizer`), and one optimisation step
(:meth:`Agent.update`).

How the variable mode learns with its state
-------------------------------------------
In variable mode the sigma-delta policy acts on one frame per step and carries its state
(31,692 floats, 127 kB per env) in the TensorDict. The default learner (``seq.learner=window``)
does not store it. The state is a deterministic function of the frames seen since the last reset
(and, with motion compensation, of the moves between them), so the env keeps the last
``window`` frames under ``"frames"`` (and the moves under ``"moves"``) and the learner re-runs
the network from the zero state on the frames since the last reset (:class:`WindowQNet`).

- ``seq.max_len=N`` (the paper's variable mode): the policy resets every N frames and the
  window is N frames, so the learner's state is exactly the one the policy had when it acted,
  threshold effects included; the same on ``("next", "frames")`` gives the target's next state.
- ``seq.max_len=null`` (the robot's mode, ``seq=robot``): the policy never resets inside an
  episode. The learner re-runs the last ``seq.window`` frames (a burn-in, as R2D2's): exact for
  the first ``window`` steps of an episode, an approximation after, whose gap (Q and action
  against the acting policy) ``eval.json`` reports as ``learner_gap``.
- ``seq.learner=stored``: the buffer keeps the policy's state and next state with each
  transition (:class:`StoredStateQNet`), so the learner runs one frame from the very state the
  policy acted with: exact with the same weights, whatever the episode's length, and the
  cheapest per sample. The state it stores is the five delta references (``ArmNet(reference_state=True)``:
  each sum is recomputed from them with the current weights), not the layers' running sums, which
  hold what the weights of the time summed and would go stale as the weights change: with them a
  robot-mode run without motion compensation centred 5-26% of its validation starts. The price
  is memory: a state is 73 kB. Each is stored once, in a state ring beside the frame ring
  (:func:`make_state_store`): a transition's state is the previous step's next state, and an
  episode's first is the zero state, which takes no place. With weights that changed since the
  step was collected, the references are the ones the older policy built (R2D2's stale state,
  here only the activations).

Each transition is a sample on its own, so the prioritized sampler works as in the fixed mode.
The policy runs from the first collected frame (its warm-up actions are random, eps = 1), so
the state it acts with is the one the learner rebuilds from the episode's start.
"""
from __future__ import annotations

import contextlib
import math
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictPrioritizedReplayBuffer
from torchrl.envs import Compose, MultiStepTransform
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import EGreedyModule, QValueActor, set_recurrent_mode
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torchrl.objectives import DQNLoss, HardUpdate

from .augment import PRESETS
from .config import EnvConfig, ExplorationConfig, LossConfig, ModelConfig, OptimConfig, SceneConfig, panels, parse_panel
from .envs import make_env
from .errors import DivergedError, RunError
from .qnet import MOVES_KEY, STATE_KEY, make_qnet
from .replay import STATE_IDS, FrameStore, StackFrames, n_step_rows
from .scene import PanelScene, builtin_panel
from .task import RandomStarts, Scenario, scenario_from

#: Where the coarse-first curriculum writes the actions allowed (:class:`CoarseFirst`).
ACTION_MASK_KEY = "action_mask"

__all__ = [
    "Agent",
    "StoredStateQNet",
    "WindowQNet",
    "make_scene",
    "make_train_scenes",
    "make_validation_scenes",
    "make_train_env",
    "make_actor",
    "make_curriculum",
    "CoarseFirst",
    "make_exploration",
    "make_collector",
    "make_frame_store",
    "make_state_store",
    "make_replay_buffer",
    "make_loss",
    "make_optimizer",
    "buffer_exclude_keys",
]


# ---------------------------------------------------------------------- env
def make_scene(s: SceneConfig, panel: str | None = None) -> PanelScene:
    """The built-in panel (``env.scene.seed`` and ``.style``, or ``panel``, ``"STYLE-SEED"``), or the
    user's photo when ``env.scene.image`` is set, resampled to ``env.scene.px_per_cm`` when that is given.
    ``s``: the run's ``cfg.env.scene``."""
    extra = {} if s.pad_px is None else {"pad_px": s.pad_px}
    if s.image is not None:
        scene = PanelScene.from_file(s.image, s.annotation, **extra)
    else:
        style, seed = parse_panel(panel) if panel is not None else (str(s.style), s.seed)
        scene = builtin_panel(seed=seed, style=style, **extra)
    return scene if s.px_per_cm is None else scene.rescaled(s.px_per_cm)


def make_train_scenes(s: SceneConfig, scene: PanelScene) -> PanelScene | list[PanelScene]:
    """The panels training episodes are drawn on: ``scene`` (the run's :func:`make_scene`), or one
    per entry of ``env.scene.panels`` (``s``: ``cfg.env.scene``), ``scene`` reused where it is one of them."""
    names = panels(s.panels, "env.scene.panels")
    if not names:
        return scene
    own = f"{s.style}-{s.seed}"
    return [scene if name == own else make_scene(s, name) for name in names]


def make_validation_scenes(cfg, scene: PanelScene, train: PanelScene | list[PanelScene]) -> list[PanelScene]:
    """The panels of the periodic validation: ``[scene]`` (the run's own), or one per entry of
    ``eval.validation_panels``, the run's own panel or a training panel (``train``,
    :func:`make_train_scenes`) reused where it is one of them."""
    names = panels(cfg.eval.validation_panels, "eval.validation_panels")
    if not names:
        return [scene]
    s = cfg.env.scene
    own = f"{s.style}-{s.seed}"
    built = dict(zip(panels(s.panels, "env.scene.panels"), train)) if isinstance(train, list) else {}
    built.setdefault(own, scene)
    return [built[n] if n in built else make_scene(s, n) for n in names]


def scenario_overrides(e: EnvConfig) -> dict:
    return dict(step_cm=e.step_cm, success_radius_cm=e.success_radius_cm, max_steps=e.max_steps,
                final_reward_scale=e.final_reward_scale, success_reward=e.success_reward, stop_action=e.stop_action,
                detour_cost=e.detour_cost, move_reward=str(e.move_reward))


def run_scenario(e: EnvConfig, view_cm: float | None = None) -> Scenario:
    """The run's scenario (``e``: ``cfg.env``; ``env.scenario`` with the config's overrides), or it
    played at one view side ``view_cm`` (cm; see :meth:`Scenario.at_view`)."""
    scenario = scenario_from(e.scenario, **scenario_overrides(e))
    if e.actions == "fine":
        # A quarter step (1 cm in the far view) puts the lattice 4x finer; the success radius
        # shrinks with it, to just above the farthest a target can be from that lattice.
        fine = scenario.step_cm / 4
        radius = e.success_radius_cm or 0.75 * fine
        scenario = replace(scenario, fine_step_cm=fine, success_radius_cm=radius)
    return scenario if view_cm is None else scenario.at_view(view_cm)


def is_stateful(cfg) -> bool:
    """The variable-mode sigma-delta policy carries its state from step to step."""
    return cfg.seq.mode == "variable" and cfg.model.kind == "sigma_delta"


def needs_window(cfg) -> bool:
    """The learner re-runs the stateful policy on stored windows of frames (``seq.learner=window``)."""
    return is_stateful(cfg) and cfg.seq.learner == "window"


def stores_state(cfg) -> bool:
    """The replay buffer keeps the stateful policy's state and next state (``seq.learner=stored``)."""
    return is_stateful(cfg) and cfg.seq.learner == "stored"


def learner_window(cfg) -> int:
    """Frames the learner re-runs per transition (variable sigma-delta mode): ``seq.window``, or
    ``seq.max_len`` (the whole sequence since the last reset: exact)."""
    return cfg.seq.window or cfg.seq.max_len


def move_px(e: EnvConfig) -> int:
    """The camera's move in observation pixels (4: a step of a tenth of the view on 40 px; ``e``: ``cfg.env``).

    Motion compensation needs a whole multiple of 4 px; ``training.run`` refuses anything else at
    start-up with a :class:`~armnet_rl.config.ConfigError`."""
    scenario = run_scenario(e)
    return int(round(scenario.step_cm / scenario.view_cm * e.obs_size))


def make_train_env(cfg, scene: PanelScene, num_envs: int | None = None, start="random", seed: int | None = None,
                   augment: str | None = None, view_cm: float | None = None, revisits: bool = False):
    """The batched TorchRL env of the run (``[num_envs]``), as :func:`armnet_rl.envs.make_env`.

    ``augment``: camera faults; default the training's ``env.augment`` on ``env.augment_share``
    of the episodes. ``view_cm``: play the
    scenario at this one view side (evaluation of a varying-distance run). ``revisits``: also
    write ``"unvisited"`` (``eval.avoid_revisits``)."""
    if isinstance(start, str) and start == "random":
        start = RandomStarts(cfg.env.near_starts, cfg.env.near_start_cm)
    if augment is None:  # the training's faults, on env.augment_share of the episodes
        augment = replace(PRESETS[cfg.env.augment], share=cfg.env.augment_share)
    return make_env(
        run_scenario(cfg.env, view_cm), cfg.seq.mode, num_envs=num_envs or cfg.env.num_envs, scene=scene,
        frames=cfg.seq.frames, start=start, obs_size=cfg.env.obs_size, grey=cfg.env.grey, device=cfg.device,
        seed=seed, window=learner_window(cfg) if needs_window(cfg) else None, augment=augment,
        motion=bool(cfg.model.motion_compensation) and cfg.model.kind == "sigma_delta", revisits=revisits,
    )


# ---------------------------------------------------------------------- networks
class WindowQNet(TensorDictModuleBase):
    """Q of the variable-mode policy, re-computed from the frames it saw (see module doc).

    Reads ``"frames"`` ``[*B, W, C, H, W]`` (newest last), ``"step_count"`` ``[*B, 1]`` (steps
    since the episode start) and, with motion compensation, ``"moves"`` ``[*B, W]``; runs the
    sigma-delta network from the zero state on the last ``(step_count mod max_len) + 1`` frames
    (``max_len=None``: the last ``min(step_count + 1, W)``); writes ``"action_value"`` ``[*B, n]``.
    """

    def __init__(self, qnet, frames_key="frames", step_key="step_count"):
        super().__init__()
        self.qnet = qnet
        self.max_len = qnet.max_len
        self.in_keys = [frames_key, step_key] + ([MOVES_KEY] if qnet.motion_compensation else [])
        self.out_keys = ["action_value"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        frames = td.get(self.in_keys[0])
        window = frames.shape[-4]
        steps = td.get(self.in_keys[1]).reshape(td.batch_size)
        context = steps % self.max_len + 1 if self.max_len is not None else steps + 1
        start = (window - context).clamp(min=0)
        is_init = torch.arange(window, device=frames.device) == start.unsqueeze(-1)  # [*B, W]
        moves = td.get(MOVES_KEY) if self.qnet.motion_compensation else None
        q = self.qnet.q_sequence(frames, is_init, moves, grad_last_only=True)
        td.set("action_value", q[..., -1, :])
        return td


def input_threshold(m: ModelConfig) -> float:
    """The input layer's threshold in pixel units (pixels in [0, 1]): ``model.input_levels / 255``
    when the grey-level form is given, else ``model.input_threshold`` (``m``: ``cfg.model``)."""
    return m.input_threshold if m.input_levels is None else m.input_levels / 255.0


def make_run_qnet(cfg, seq: str, n_actions: int, weights: dict | None = None):
    """The run's Q-module (``seq``: ``"fixed"`` or ``"variable"``): the one place that reads ``cfg.model``.
    ``weights``: a trained ArmNet's ``state_dict`` to load (weights of another model: :class:`RunError`)."""
    m = cfg.model
    qnet = make_qnet(
        m.kind, seq, in_channels=1 if cfg.env.grey else 3, image_size=cfg.env.obs_size, n_actions=n_actions,
        threshold=m.threshold, input_threshold=input_threshold(m), learnable_threshold=m.learnable_threshold,
        scale_grad=m.scale_grad, tau_grad=m.tau_grad, max_len=cfg.seq.max_len,
        dense_activation=m.dense_activation, quantize_weights=m.quantize_weights, netx_value_scale=m.netx_value_scale,
        motion_compensation=m.motion_compensation, move_px=move_px(cfg.env) if m.motion_compensation else 4,
        # The stored-state learner keeps the references, not running sums that older weights summed.
        reference_state=stores_state(cfg), local_norm_px=m.local_norm_px,
    )
    if weights is not None:
        try:
            qnet.net.load_state_dict(weights)
        except (RuntimeError, KeyError) as exc:
            raise RunError(f"the checkpoint's weights do not fit model={m.kind}: {' '.join(str(exc).split())}") from None
    return qnet


class StoredStateQNet(TensorDictModuleBase):
    """Q of the variable-mode policy from the state it stored with the transition (see module doc).

    Reads what the acting module reads (``observation``, the ``sd_state`` keys, ``is_init`` and,
    with motion compensation, ``move``), runs one step from that state and writes only
    ``"action_value"`` ``[*B, n]``: the stored next state stays as it is, for the target's pass.
    """

    def __init__(self, qnet):
        super().__init__()
        self.qnet = qnet
        self.in_keys = list(qnet.in_keys)
        self.out_keys = ["action_value"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        with set_recurrent_mode(False):  # one step from the stored state (losses turn sequence mode on)
            out = self.qnet(td.select(*self.in_keys, strict=False))
        td.set("action_value", out.get("action_value"))
        return td


def make_learner_qnet(cfg, qnet) -> TensorDictModuleBase | None:
    """What the learner runs instead of the acting module, for a stateful policy (None otherwise)."""
    if needs_window(cfg):
        return WindowQNet(qnet)
    if stores_state(cfg):
        return StoredStateQNet(qnet)
    return None


class CoarseFirst(TensorDictModuleBase):
    """The fine action set's curriculum (``exploration.coarse_frames``): writes the actions allowed
    now under ``"action_mask"`` ``[*B, n_actions]`` (bool), which the greedy choice, the random
    actions and the learner's targets keep to (TorchRL's ``action_mask_key``).

    Until :meth:`set_frames` is told of ``coarse_frames`` collected frames, only the coarse moves
    (actions 0-3) and the stop are allowed; every action from then on. The rule is a function of
    the frame count alone, so a resumed run gets the same masks. Only training builds it: a trained
    policy (``evaluate.py``, the controller) has every action."""

    def __init__(self, n_actions: int, coarse_frames: int):
        super().__init__()
        self.in_keys, self.out_keys = [], [ACTION_MASK_KEY]
        index = torch.arange(n_actions)
        self.coarse = (index < 4) | (index >= 8)  # not the fine moves (4-7); the stop is the last
        self.coarse_frames = coarse_frames
        self.open = False

    def set_frames(self, frames: int) -> None:
        """``frames``: collected so far."""
        self.open = frames >= self.coarse_frames

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        allowed = torch.ones_like(self.coarse) if self.open else self.coarse
        td.set(ACTION_MASK_KEY, allowed.to(td.device).expand(*td.batch_size, len(allowed)).clone())
        return td


def make_curriculum(e: ExplorationConfig, n_actions: int) -> CoarseFirst | None:
    """The coarse-first curriculum (``e``: ``cfg.exploration``), or None without ``coarse_frames``."""
    return CoarseFirst(n_actions, e.coarse_frames) if e.coarse_frames else None


def _q_actor(module, action_spec, curriculum: CoarseFirst | None) -> QValueActor:
    if curriculum is None:
        return QValueActor(module, in_keys=list(module.in_keys), spec=action_spec, action_space="one_hot")
    return QValueActor(TensorDictSequential(module, curriculum), spec=action_spec, action_space="one_hot",
                       action_mask_key=ACTION_MASK_KEY)


def make_actor(cfg, action_spec, weights: dict | None = None, curriculum: CoarseFirst | None = None,
               ) -> tuple[QValueActor, TensorDictModuleBase]:
    """The greedy actor that acts in the env, and the Q-module it wraps (``.net`` is ArmNet, with
    ``weights`` loaded if given). ``curriculum``: its mask limits the greedy action (training)."""
    qnet = make_run_qnet(cfg, cfg.seq.mode, action_spec.shape[-1], weights)
    if cfg.train.compile:
        qnet.net.compile()  # in place: the state_dict keeps its names
    return _q_actor(qnet, action_spec, curriculum).to(cfg.device), qnet


def make_value_network(cfg, qnet, action_spec, curriculum: CoarseFirst | None = None) -> QValueActor:
    """What the loss trains: the acting actor's network, or its window re-run in variable mode.
    ``curriculum``: its mask limits the target's max (and double DQN's choice) to the actions allowed."""
    learner = make_learner_qnet(cfg, qnet)
    return _q_actor(qnet if learner is None else learner, action_spec, curriculum)


class StopShareEGreedy(EGreedyModule):
    """Epsilon-greedy whose random action is the stop with probability ``stop_share`` and one of
    the moves, uniformly, otherwise (TorchRL's ``EGreedyModule`` draws uniformly over every action).

    ``spec``: the env's one-hot action spec, the stop at ``stop_index``. The greedy action is
    kept with probability ``1 - eps``, whatever it is, the stop included."""

    def __init__(self, spec, stop_index: int, stop_share: float, **kwargs):
        moves = spec.clone()
        moves.update_mask(torch.arange(spec.space.n) != stop_index)  # rand() draws among the moves only
        super().__init__(moves, **kwargs)
        self.stop_index, self.stop_share = stop_index, stop_share

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action = tensordict.get(self.action_key)  # [*B, n_actions], one-hot
        u = torch.rand(tensordict.shape, device=self.eps.device)
        explore = (u < self.eps)[..., None]
        stop = (u < self.eps * self.stop_share)[..., None]  # a share of the exploring steps
        spec = self.spec[self.action_key]
        spec = spec.clone() if spec.shape == action.shape else spec.expand(action.shape)
        if self.action_mask_key is not None:  # the curriculum's mask, and never the stop
            spec.update_mask(tensordict.get(self.action_mask_key) & (torch.arange(action.shape[-1], device=action.device) != self.stop_index))
        move = spec.rand().to(action.device)
        stop_action = torch.zeros_like(action)
        stop_action[..., self.stop_index] = 1
        tensordict.set(self.action_key, torch.where(explore, torch.where(stop, stop_action, move), action))
        return tensordict


def make_exploration(e: ExplorationConfig, actor, action_spec, stop_index: int | None = None,
                     masked: bool = False) -> tuple[TensorDictSequential, EGreedyModule]:
    """Epsilon-greedy policy (``e``: ``cfg.exploration``); call ``egreedy.step(frames)`` as frames are collected.

    ``stop_index``: the stop action's index (``Scenario.stop_index``); with ``e.random_stop`` set,
    a random action is the stop with that probability (:class:`StopShareEGreedy`). ``masked``: the
    random actions keep to the actor's ``"action_mask"`` (:class:`CoarseFirst`)."""
    kwargs = dict(eps_init=e.eps_start, eps_end=e.eps_end, annealing_num_steps=e.annealing_frames,
                  action_mask_key=ACTION_MASK_KEY if masked else None)
    if e.random_stop is None:
        egreedy = EGreedyModule(action_spec, **kwargs)
    else:
        egreedy = StopShareEGreedy(action_spec, stop_index, e.random_stop, **kwargs)
    return TensorDictSequential(actor, egreedy), egreedy


def acts_in_warm_up(cfg) -> bool:
    """The policy, at eps = 1, takes the Collector's random warm-up frames (``training.collect``):
    a stateful policy, whose state must follow the episodes, and an exploration with its own share
    of random stops, and the coarse-first curriculum (the Collector's random actions are uniform
    over the env's action spec)."""
    return is_stateful(cfg) or cfg.exploration.random_stop is not None or cfg.exploration.coarse_frames > 0


def make_collector(cfg, env, policy) -> Collector:
    return Collector(
        env, policy, frames_per_batch=cfg.collector.frames_per_batch, total_frames=-1,
        # Some policies act during the warm-up too (acts_in_warm_up; training.collect: eps = 1): the
        # Collector's own random frames would leave a stateful policy's state at zero mid-episode.
        init_random_frames=0 if acts_in_warm_up(cfg) else cfg.collector.init_random_frames,
        device=cfg.device, storing_device="cpu", auto_register_policy_transforms=True,
    )


# ---------------------------------------------------------------------- replay and loss
def buffer_exclude_keys(cfg, qnet) -> list:
    """Keys that do not go into the replay buffer: the policy's state, and single frames that
    the stored window already holds."""
    keys = []
    if getattr(qnet, "state_keys", None) and not stores_state(cfg):
        keys += [STATE_KEY, ("next", STATE_KEY)]
    if needs_window(cfg):
        keys += ["observation", ("next", "observation")]
    if cfg.exploration.coarse_frames:
        keys += [ACTION_MASK_KEY]  # the learner's value network writes the mask of its time
    keys += ["collector"]
    return keys


def buffer_capacity(cfg) -> int:
    """Transitions the replay buffer holds: ``buffer.capacity``, or fewer when the run cannot fill it
    (the storage is allocated, and checkpointed, whole)."""
    return min(cfg.buffer.capacity, cfg.train.frames + cfg.collector.frames_per_batch)


def _scratch(folder: Path) -> Path:
    """An empty folder for a memory-mapped storage. What an earlier process of the run left there
    is a working copy (a resume rebuilds the storage from the checkpoint's row segments), and
    TensorDict refuses to map over existing files."""
    shutil.rmtree(folder, ignore_errors=True)
    return folder


def make_frame_store(cfg, run_dir: Path | None = None) -> FrameStore:
    """The frame ring behind the replay buffer (:mod:`armnet_rl.replay`): the fixed mode's stack
    (``seq.frames``), the learner's window (``"frames"``), or the single frame of the other modes."""
    if needs_window(cfg):
        key, n, stacked = "frames", learner_window(cfg), True
    elif cfg.seq.mode == "fixed":
        key, n, stacked = "observation", cfg.seq.frames, True
    else:
        key, n, stacked = "observation", 1, False
    scratch = _scratch(Path(run_dir or ".") / "frame_storage") if cfg.buffer.storage == "memmap" else None
    return FrameStore(key, n, stacked, buffer_capacity(cfg), cfg.collector.frames_per_batch,
                      reserve=cfg.buffer.frame_reserve, scratch_dir=scratch,
                      lag=cfg.loss.n_steps if cfg.loss.n_steps > 1 else 0)


def make_state_store(cfg, run_dir: Path | None = None) -> FrameStore | None:
    """The state ring of the stored-state learner (``seq.learner=stored``; None otherwise): each
    policy state once, an episode's first (the zero state) not at all (:mod:`armnet_rl.replay`)."""
    if not stores_state(cfg):
        return None
    scratch = _scratch(Path(run_dir or ".") / "state_storage") if cfg.buffer.storage == "memmap" else None
    return FrameStore(STATE_KEY, 1, False, buffer_capacity(cfg), cfg.collector.frames_per_batch,
                      scratch_dir=scratch, ids_key=STATE_IDS, zero_starts=True,
                      lag=cfg.loss.n_steps if cfg.loss.n_steps > 1 else 0)


def make_replay_buffer(cfg, frames: FrameStore, run_dir: Path | None = None,
                       states: FrameStore | None = None) -> TensorDictPrioritizedReplayBuffer:
    """Prioritized replay (priorities from the TD error) of transitions whose frames live in
    ``frames`` (and states in ``states``); sampling puts the frame stacks and states back
    (:class:`~armnet_rl.replay.StackFrames`)."""
    b = cfg.buffer
    capacity = buffer_capacity(cfg)
    if b.storage == "memmap":
        storage = LazyMemmapStorage(capacity, scratch_dir=_scratch(Path(run_dir or ".") / "buffer_storage"))
    else:
        storage = LazyTensorStorage(capacity)
    return TensorDictPrioritizedReplayBuffer(
        alpha=b.alpha, beta=b.beta_start, storage=storage, batch_size=b.batch_size, priority_key="td_error",
        transform=StackFrames(frames) if states is None else Compose(StackFrames(frames), StackFrames(states)),
    )


def make_multistep(c: LossConfig) -> MultiStepTransform | None:
    """n-step returns (``c.n_steps`` > 1, ``c``: ``cfg.loss``): TorchRL's ``MultiStepTransform``,
    applied to each collector batch on its way into the buffer (:func:`armnet_rl.replay.n_step_rows`);
    None for the paper's one-step DQN."""
    return MultiStepTransform(c.n_steps, c.gamma) if c.n_steps > 1 else None


def make_loss(c: LossConfig, value_network) -> tuple[DQNLoss, HardUpdate]:
    """TorchRL's DQN loss with its hard target update (``c``: ``cfg.loss``)."""
    loss = DQNLoss(value_network, loss_function=c.loss_function, delay_value=True, double_dqn=c.double_dqn)
    loss.make_value_estimator(gamma=c.gamma)
    # HardUpdate copies on every (N + 1)-th call of step(): N = period - 1 gives the period.
    target = HardUpdate(loss, value_network_update_interval=c.target_update_period - 1)
    return loss, target


def make_optimizer(o: OptimConfig, loss) -> torch.optim.Optimizer:
    """Adam on the loss module's parameters (``o``: ``cfg.optim``)."""
    return torch.optim.Adam(loss.parameters(), lr=o.lr, weight_decay=o.weight_decay)


def make_weight_average(decay: float, qnet) -> AveragedModel | None:
    """The moving average of the network's weights that evaluations use (``eval.ema_decay > 0``),
    torch's ``AveragedModel`` with an EMA rule: ``avg = decay x avg + (1 - decay) x w`` after each
    optimisation step; None when off (``decay``: ``cfg.eval.ema_decay``)."""
    if not decay:
        return None
    return AveragedModel(qnet.net, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)


# ---------------------------------------------------------------------- the learner
@dataclass
class Agent:
    """The learning half of a run: loss, target updater, optimiser, buffer, and counters."""

    cfg: object
    loss: DQNLoss
    target: HardUpdate
    optim: torch.optim.Optimizer
    buffer: TensorDictPrioritizedReplayBuffer
    frames: FrameStore
    qnet: TensorDictModuleBase | None = None  # for the sparsity loss (loss.synops_weight)
    exclude: tuple = ()  # keys of a collector batch that the buffer does not keep (buffer_exclude_keys)
    updates: int = 0
    states: FrameStore | None = None  # the stored-state learner's state ring (make_state_store)
    average: AveragedModel | None = None  # the weights' moving average for evaluation (make_weight_average)
    multistep: MultiStepTransform | None = None  # n-step returns (make_multistep)

    @contextlib.contextmanager
    def evaluation_weights(self):
        """Within the block ``qnet`` holds the weights an evaluation uses: the moving average
        (``eval.ema_decay``) if there is one, else its own; its own come back afterwards."""
        if self.average is None:
            yield
            return
        own = {k: v.clone() for k, v in self.qnet.net.state_dict().items()}
        self.qnet.net.load_state_dict(self.average.module.state_dict())
        try:
            yield
        finally:
            self.qnet.net.load_state_dict(own)

    def rings(self) -> list[FrameStore]:
        return [self.frames] + ([self.states] if self.states is not None else [])

    def store(self, data: TensorDictBase) -> torch.Tensor:
        """Add a collector batch ``[E, T]``: its new frames to the frame ring (and states to the
        state ring), its transitions (with numbers in their place) to the buffer; returns the
        buffer rows written ``[E * T]`` (environment-major, as ``data.reshape(-1)``). With n-step
        returns the transitions are each env's n steps behind (:func:`~armnet_rl.replay.n_step_rows`):
        the first batch writes ``E * (T - n)`` rows, every later one ``E * T``."""
        data = data.exclude(*self.exclude)
        if self.states is not None:
            data = self.states.add(data).reshape(data.batch_size)
        rows = self.frames.add(data)
        if self.multistep is not None:
            rows = n_step_rows(self.multistep, rows.reshape(data.batch_size))
            if rows is None:
                return torch.empty(0, dtype=torch.long)
        index = self.buffer.extend(rows)
        for ring in self.rings():
            ring.check(index, rows)
        return index

    def anneal_beta(self, frames: int) -> float:
        """Importance-sampling exponent, linear from beta_start to beta_end over the budget."""
        b = self.cfg.buffer
        frac = min(1.0, frames / max(1, self.cfg.train.frames))
        beta = b.beta_start + frac * (b.beta_end - b.beta_start)
        self.buffer.sampler.beta = beta
        return beta

    def anneal_lr(self, frames: int) -> float:
        """Learning rate at ``frames`` collected: constant, or cosine from ``optim.lr`` to 0
        over the budget. A function of the frame count, so a resumed run gets the same value."""
        o = self.cfg.optim
        lr = o.lr
        if o.lr_schedule == "cosine":
            frac = min(1.0, frames / max(1, self.cfg.train.frames))
            lr = 0.5 * o.lr * (1.0 + math.cos(math.pi * frac))
        for group in self.optim.param_groups:
            group["lr"] = lr
        return lr

    def bytes_per_transition(self) -> int:
        """Bytes the replay buffer holds per transition of its capacity: a transition's row
        (everything but its frames and states, which are numbers) and its share of the rings."""
        storage = self.buffer.storage
        if len(storage) == 0:
            return 0
        one = storage[0]
        row = sum(t.numel() * t.element_size() for t in one.values(True, True))
        return int(row + sum(ring.frame_bytes() for ring in self.rings()) / storage.max_size)

    def update(self, measure: bool = True) -> dict[str, float]:
        """One optimisation step on a prioritized sample; returns its loss, gradient norm and the
        synops per frame of the learner's forward pass (``nan`` without ``qnet``, or when it was
        not measured).

        With ``loss.synops_weight > 0`` the loss is ``DQN + synops_weight x penalty``, the penalty
        being ``sum(|event| x fan-out)`` per frame over the ANN's MACs (:class:`~armnet_rl.sdnn.EventCost`):
        Lava-DL's event-rate loss, weighted by what each event costs. Without the penalty the
        cost is only logged, and ``measure=False`` skips it (it took 9% of an ANN run's time); with
        the penalty, ``measure=False`` skips the exact synops count, which only the log reads.
        """
        batch = self.buffer.sample().to(self.cfg.device)
        measured = self.qnet is not None and (measure or self.cfg.loss.synops_weight > 0)
        with (self.qnet.measure_cost(count_synops=measure) if measured else contextlib.nullcontext()) as cost:
            out = self.loss(batch)
        loss = out["loss"]
        weight = self.cfg.loss.synops_weight
        if cost is not None and weight > 0:
            loss = loss + weight * cost.penalty()
        if not torch.isfinite(loss):
            raise DivergedError(f"non-finite loss {loss.item()} at optimisation step {self.updates}")
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.loss.parameters(), self.cfg.optim.max_grad_norm)
        self.optim.step()
        if self.average is not None:
            self.average.update_parameters(self.qnet.net)
        self.target.step()
        self.buffer.update_tensordict_priority(batch)
        self.updates += 1
        return {"loss": loss.item(), "grad_norm": float(grad_norm),
                "synops_per_frame": cost.synops_per_frame() if cost is not None else float("nan")}


def updates_per_batch(cfg) -> int:
    return max(1, math.floor(cfg.collector.frames_per_batch / cfg.optim.frames_per_update))
