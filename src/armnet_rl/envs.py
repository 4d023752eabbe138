"""The panel-centring task (:mod:`armnet_rl.task`) as Gymnasium environments and as the TorchRL
env used for training.

* :class:`PanelCenteringEnv`: one env (``gymnasium.make("armnet_rl/PanelCentering-v0")``).
* :class:`PanelCenteringVectorEnv`: N envs stepped in one numpy call.
* :func:`make_env`: the TorchRL env for training, a ``GymWrapper`` over the vector env.

Both Gymnasium envs run the same vectorised :class:`PanelTask` (the single env is a task of
one), so N single envs and one vector env of N give the same numbers bit for bit.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from torchrl.data import Unbounded
from torchrl.envs import CatFrames, InitTracker, RewardSum, StepCounter, TransformedEnv, UnsqueezeTransform
from torchrl.envs.gym_like import default_info_dict_reader
from torchrl.envs.libs.gym import GymWrapper

from .errors import ConfigError
from .scene import PanelScene
from .task import SEQS, PanelTask, Scenario, build_task

__all__ = ["PanelCenteringEnv", "PanelCenteringVectorEnv", "UNVISITED_KEY", "make_env"]

UNVISITED_KEY = "unvisited"  # [*B, n_actions] bool: the actions that lead to a point not visited yet

class _TaskViews:
    """What both Gymnasium envs expose of their :class:`PanelTask`."""

    task: PanelTask

    @property
    def grid_starts(self) -> np.ndarray:
        """The evaluation starts ``[N, 2]`` (x, y) px of this scenario."""
        return self.task.grid_starts

    @property
    def scene(self) -> PanelScene:
        return self.task.scene

    @property
    def scenario(self) -> Scenario:
        return self.task.scenario


class PanelCenteringEnv(_TaskViews, gym.Env):
    """Centre the target in the camera view by moving the arm; one episode at a time.

    Args:
        scenario: ``"far"`` (40 cm view, about 50 cm from the panel) or ``"close"`` (20 cm,
            about 25 cm), or a :class:`Scenario`.
        scene: the panel; default the built-in one.
        start: ``"random"`` (uniform over the panel), a :class:`~armnet_rl.task.RandomStarts`
            (some starts near the target), ``"grid"`` (the evaluation grid, start after start,
            in order; see ``grid_starts``) or an array ``[M, 2]`` of (x, y) px walked in the same way.
        obs_size: side of the observation in px.
        grey: one grey channel instead of RGB.
        **scenario_overrides: fields of :class:`Scenario` to change, e.g. ``step_cm=2.0``.

    Observation: ``uint8 [C, obs_size, obs_size]``. Actions: 0 up, 1 down, 2 left, 3 right
    (and 4-7 the same by the fine step, when the scenario has one).
    ``info``: ``distance_cm``, ``position_px`` (x, y), ``success``, ``steps``, ``view_cm``; with
    ``revisits=True`` also ``unvisited`` (the actions that lead to a point the episode has not
    visited, :class:`~armnet_rl.task.Revisits`).
    ``reset(options={"start_px": (x, y)})`` starts from a given position.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, scenario: str | Scenario = "far", scene: PanelScene | None = None, start: str = "random",
                 obs_size: int = 40, grey: bool = False, render_mode: str | None = None, augment="none",
                 revisits: bool = False, **scenario_overrides):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task = build_task(scenario, scene, 1, start, obs_size, grey, scenario_overrides, augment, revisits)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, self.task.camera.shape, np.uint8)
        self.action_space = spaces.Discrete(self.task.scenario.n_actions)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.task.grid_cursor = 0  # a seeded reset is reproducible: the grid walk starts again
        options = options or {}
        if "start_px" in options:
            self.task.reset(np.ones(1, bool), np.asarray(options["start_px"], dtype=np.float64).reshape(1, 2), self.np_random)
        else:
            self.task.reset_drawn(np.ones(1, bool), self.np_random)
        return self.task.observe(self.np_random)[0], _unbatch(self.task.info())

    def step(self, action):
        reward, terminated, truncated = self.task.step(np.array([int(action)]))
        obs = self.task.observe(self.np_random)[0]
        return obs, float(reward[0]), bool(terminated[0]), bool(truncated[0]), _unbatch(self.task.info())

    def render(self):
        if self.render_mode == "rgb_array":
            obs = self.task.scene_cameras[self.task.panel[0]][self.task.view[0]].observe(self.task.positions)[0]
            return np.repeat(np.repeat(obs.transpose(1, 2, 0), 4, 0), 4, 1).repeat(3 // obs.shape[0], axis=2)
        return None


def _unbatch(info: dict[str, np.ndarray]) -> dict[str, Any]:
    out = {}
    for k, v in info.items():
        v = v[0]
        out[k] = v.item() if np.ndim(v) == 0 else v
    return out


class PanelCenteringVectorEnv(_TaskViews, gym.vector.VectorEnv):
    """``num_envs`` centring episodes stepped in one numpy call (no loop over envs).

    Args: as :class:`PanelCenteringEnv`, plus ``num_envs`` and ``autoreset_mode``:
    ``"disabled"`` (the caller resets finished envs with ``reset(options={"reset_mask": m})``,
    what TorchRL's ``GymWrapper`` does) or ``"same_step"`` (finished envs restart within the
    step; their last observation and info are in ``info["final_obs"]`` / ``info["final_info"]``).

    ``reset(options={"start_px": array [N, 2]})`` (or ``[M, 2]`` with a ``reset_mask`` of M
    true values) starts from given positions. Info values are arrays ``[N, ...]``.
    """

    def __init__(self, num_envs: int = 8, scenario: str | Scenario = "far", scene: PanelScene | None = None,
                 start: str = "random", obs_size: int = 40, grey: bool = False,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.DISABLED, augment="none", revisits: bool = False,
                 **scenario_overrides):
        modes = {"disabled": AutoresetMode.DISABLED, "same_step": AutoresetMode.SAME_STEP}
        mode = modes.get(autoreset_mode, autoreset_mode) if isinstance(autoreset_mode, str) else autoreset_mode
        if mode not in modes.values():
            raise ConfigError(f"autoreset_mode must be 'disabled' or 'same_step', got {autoreset_mode!r}")
        self.autoreset_mode = mode
        self.task = build_task(scenario, scene, num_envs, start, obs_size, grey, scenario_overrides, augment, revisits)
        self.num_envs = num_envs
        self._obs = None  # the last observations returned [N, C, H, W] uint8
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.single_observation_space = spaces.Box(0, 255, self.task.camera.shape, np.uint8)
        self.single_action_space = spaces.Discrete(self.task.scenario.n_actions)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            # One generator for the batch: starts are drawn in one call, not env by env.
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(
                seed if isinstance(seed, int) else int(seed[0])
            )
            self.task.grid_cursor = 0  # a seeded reset is reproducible: the grid walk starts again
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        mask = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},), got shape {mask.shape}")
        if "start_px" in options:
            starts = np.asarray(options["start_px"], dtype=np.float64).reshape(-1, 2)
            if len(starts) == self.num_envs and mask.sum() != self.num_envs:
                starts = starts[mask]
            if len(starts) != mask.sum():
                raise ValueError(f"start_px must have {int(mask.sum())} rows (one per env reset), got {len(starts)}")
            self.task.reset(mask, starts, self.np_random)
        else:
            self.task.reset_drawn(mask, self.np_random)
        if self._obs is not None and not mask.all() and not self.task.faults.any:
            # A partial reset moves only the masked envs: the others' views are their last ones
            # (what TorchRL keeps for them anyway). Rendering only the moved ones halves the camera's
            # work of a grid evaluation, whose 1024 envs end a few at a time.
            obs = self._obs.copy()
            obs[mask] = self.task.observe(rows=mask)
        else:
            obs = self.task.observe(self.np_random)
        self._obs = obs
        return obs, self.task.info()

    def step(self, actions):
        reward, terminated, truncated = self.task.step(np.asarray(actions).astype(np.int64).reshape(self.num_envs))
        obs, info = self.task.observe(self.np_random), self.task.info()
        self._obs = obs
        ended = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            final_obs = np.empty(self.num_envs, dtype=object)
            final_info = {k: v.copy() for k, v in info.items()}
            for i in np.flatnonzero(ended):
                final_obs[i] = obs[i]
            self.task.reset_drawn(ended, self.np_random)
            obs, info = self.task.observe(self.np_random), self.task.info()
            self._obs = obs
            info.update(final_obs=final_obs, _final_obs=ended, final_info=final_info, _final_info=ended)
        return obs, reward, terminated, truncated, info


# ---------------------------------------------------------------------- TorchRL
def make_env(
    scenario: str | Scenario = "far",
    seq: str = "fixed",
    num_envs: int = 8,
    scene: PanelScene | None = None,
    frames: int = 5,
    start: str = "random",
    obs_size: int = 40,
    grey: bool = False,
    device: str = "cpu",
    seed: int | None = None,
    window: int | None = None,
    augment="none",
    motion: bool = False,
    revisits: bool = False,
    **scenario_overrides,
):
    """The TorchRL env for training: ``GymWrapper`` over :class:`PanelCenteringVectorEnv`.

    Batch size ``[num_envs]``. Keys: ``"observation"`` uint8, ``"action"`` one-hot of 4 (8 with a fine step),
    ``"distance_cm"``, ``"success"``, ``"position_px"``, ``"move"`` (int64, the direction of the
    move that led to this frame, -1 at a start; from ``info``), ``"step_count"``, ``"episode_reward"``.

    Args:
        seq: ``"fixed"``: the observation is the last ``frames`` camera frames
            ``[frames, C, H, W]`` (newest last). At reset the first frame is repeated
            (``CatFrames(padding="same")``), as a camera that has not moved yet would show,
            so a sigma-delta network sees no change before the first move.
            ``"variable"``: single frames ``[C, H, W]`` and an ``"is_init"`` flag
            (``InitTracker``), for a policy that carries its own state.
        augment: camera faults applied to every observation (``"none"``, ``"faults"`` or a
            :class:`~armnet_rl.augment.CameraFaults`): training augmentation.
        window: variable mode only: also keep the last ``window`` frames under ``"frames"``
            ``[window, C, H, W]`` (same padding as the fixed mode), so that a learner can
            re-run the stateful policy from zero on what it saw (see ``armnet_rl.agent``).
        revisits: also ``"unvisited"`` ``[num_envs, n_actions]`` bool, the actions that lead to
            a point the episode has not visited (:class:`~armnet_rl.task.Revisits`), for a
            policy with ``action_mask_key="unvisited"``.
        motion: also stack the moves beside the frames, ``"moves"`` ``[frames]`` (fixed mode) or
            ``[window]`` (variable mode with a window): the move before each frame, for a
            motion-compensated network.
        Other args as :class:`PanelCenteringVectorEnv`.
    """
    if seq not in SEQS:
        raise ConfigError(f"seq must be one of {SEQS}, got {seq!r}")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ConfigError(f"frames must be an integer >= 1, got {frames!r}")
    vec = PanelCenteringVectorEnv(num_envs, scenario, scene, start=start, obs_size=obs_size, grey=grey,
                                  autoreset_mode=AutoresetMode.DISABLED, augment=augment, revisits=revisits,
                                  **scenario_overrides)
    base = GymWrapper(vec, device=device)
    spec = {"distance_cm": Unbounded((num_envs,), dtype=torch.float64),
            "success": Unbounded((num_envs,), dtype=torch.bool),
            "position_px": Unbounded((num_envs, 2), dtype=torch.float64),
            "view_cm": Unbounded((num_envs,), dtype=torch.float64),
            "move": Unbounded((num_envs,), dtype=torch.int64)}
    if revisits:
        spec[UNVISITED_KEY] = Unbounded((num_envs, vec.task.scenario.n_actions), dtype=torch.bool)
    base.set_info_dict_reader(default_info_dict_reader(list(spec), spec=spec))
    env = TransformedEnv(base)
    if seq == "fixed":
        env.append_transform(UnsqueezeTransform(dim=-4, in_keys=["observation"], out_keys=["observation"]))
        env.append_transform(CatFrames(N=frames, dim=-4, in_keys=["observation"], out_keys=["observation"], padding="same"))
        if motion:
            _stack_moves(env, frames)
    else:
        env.append_transform(InitTracker())
        if window is not None:
            env.append_transform(UnsqueezeTransform(dim=-4, in_keys=["observation"], out_keys=["frames"]))
            env.append_transform(CatFrames(N=window, dim=-4, in_keys=["frames"], out_keys=["frames"], padding="same"))
            if motion:
                _stack_moves(env, window)
    env.append_transform(StepCounter())
    env.append_transform(RewardSum())
    if seed is not None:
        env.set_seed(seed)
    return env


def _stack_moves(env, n: int) -> None:
    """``"moves"`` ``[n]``: the last ``n`` moves, aligned with the frame stack (padded as it is)."""
    env.append_transform(UnsqueezeTransform(dim=-1, in_keys=["move"], out_keys=["moves"]))
    env.append_transform(CatFrames(N=n, dim=-1, in_keys=["moves"], out_keys=["moves"], padding="same"))
