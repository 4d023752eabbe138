"""The panel-centring task itself: scenarios, grid starts, and the vectorised task dynamics.

The arm's camera looks at a :class:`~armnet_rl.scene.PanelScene`; each action moves the view
centre ``p`` (px of the scene) by one step up, down, left or right; the episode ends when ``p``
is within the success radius of the target, when ``p`` leaves the panel, or at the step limit.
With a stop action (``Scenario.stop_action``, beyond the paper) entering the radius does not end
the episode: the policy ends it by stopping, and succeeds if it stops within the radius.
:class:`PanelTask` steps N such arms in one numpy call. It knows nothing of Gymnasium, TorchRL
or networks: :mod:`armnet_rl.envs` wraps it as environments.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from .augment import PRESETS, CameraFaults, apply, draw_gains, neutral_gains
from .camera import Camera
from .errors import ConfigError
from .scene import PanelScene, builtin_panel

__all__ = ["ACTIONS", "FINE_ACTIONS", "MOVE_REWARDS", "SCENARIOS", "SEQS", "Scenario", "PanelTask", "RandomStarts", "Revisits", "build_task",
           "grid_starts", "scenario_from"]

#: Action index -> name; moves are in image coordinates (y grows downwards). With a fine step
#: (``Scenario.fine_step_cm``) actions 4-7 are the same four directions by the fine step; with a
#: stop action (``Scenario.stop_action``) the last action is "stop" (``Scenario.stop_index``).
ACTIONS = ("up", "down", "left", "right")
FINE_ACTIONS = ACTIONS + ("fine up", "fine down", "fine left", "fine right")
_MOVES = np.array([[0.0, -1.0], [0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]])
#: What a move earns (``Scenario.move_reward``): the paper's sign of the gain, or the gain itself.
MOVE_REWARDS = ("sign", "distance")


@dataclass(frozen=True)
class Scenario:
    """One camera set-up of the paper and the episode rules that go with it.

    Attributes:
        name: label.
        view_cm: side of the square camera view on the panel (cm).
        distance_cm: camera-to-panel distance the view corresponds to (cm; informative).
        step_cm: how far one action moves the view centre (cm). The defaults are a tenth of
            the view, i.e. 4 px of the 40 px observation, so one move shifts the picture by a
            whole number of pixels. Moves put ``p`` on a lattice of spacing ``step_cm``
            through the start, so the best final error of a start is its lattice's distance
            to the target: 0.383 x step on average (1.53 cm for 4 cm), which is the paper's
            far-view 1.6 cm.
        success_radius_cm: the episode succeeds when the distance to the target is below this.
            The defaults (3 cm far, 1.5 cm close) are just above ``step / sqrt(2)``, the
            largest distance from a target to the nearest point of any lattice, so every
            start can succeed.
        max_steps: step limit (truncation).
        grid_spacing_cm: spacing of the evaluation grid of starts (cm), or None to use
            ``grid_shape``. Far: 1 cm gives the paper's 68 x 54 = 3672 starts.
        grid_shape: ``(nx, ny)`` of the evaluation grid when no spacing is given. Close:
            (78, 64) = the paper's 4992 starts (the paper gives only the count; 78 x 64 is the
            near-square grid with it, about 0.87 x 0.84 cm on the built-in panel).
        final_reward_scale: weight of the final reward ``scale * clip(1 - d_final / radius, -1, 1)``:
            ``+scale`` for ending on the target, 0 at the success radius, negative and
            proportional to the distance beyond it, down to ``-scale`` at twice the radius
            (bounded, so that one far failure does not swamp the Q-targets). A bonus of this size (default 5, five
            moves' worth) is what makes entering the radius clearly better than circling
            just outside it, which the +1/-1 move rewards alone pay almost as well.
        fine_step_cm: the optional fine action set: four more actions that move by this step
            (cm), so that the view can be placed between the points of the coarse lattice. A
            move's +1/-1 reward is scaled by its length over ``step_cm``, so that a fine move
            pays no more per cm than a coarse one. None: the paper's four moves.
        views_cm: varying distance: each episode draws its view side uniformly from these
            (cm), and its step, success radius and step limit scale with it (step and radius
            in proportion to the view, the step limit inversely), so that an episode at view
            ``v`` plays like this scenario at ``v``. None: every episode uses ``view_cm``.
        stop_action: one more action, "stop", the last: the episode then ends only when the
            policy stops (or leaves the panel, or at the step limit), and succeeds if it stopped
            within the success radius; entering the radius no longer ends it. The final reward
            grows as the stop nears the target, so the policy can learn to stop at the nearest
            lattice point rather than the first inside the radius (the paper's game ends there,
            0.2 cm above the lattice limit on average in the far view). False: the paper's game.
        success_reward: a bonus added when the episode succeeds (default 10). Without it,
            entering the radius near its edge pays almost nothing more than a two-move detour
            (a gap of about 0.2 in Q), and greedy policies circled just outside the radius:
            the ANN's validation success swung between 23% and 84%; with it, 99.6% of the
            grid (see README, Training).
        detour_cost: beyond the paper; 0 (the default) is the paper's game. Each action's reward
            is lowered by ``detour_cost * (d_after - d_best) / step_cm``: how much farther from
            the target it leaves the view than the best action from the same point would (the
            four moves, the fine ones with the fine set, staying put with the stop), in steps;
            0 for the best action, at most 2 per unit of cost. The paper's +1/-1 pays every move
            that goes closer alike, so all the shortest paths tie, and a policy may spend its
            first moves on the axis with the smaller offset; a robot with ten steps ends farther
            from the target then (README, "The robot's ten steps"). With the cost the move that
            shrinks the distance most (along the larger offset) is worth more: at an offset of
            (23, 30) cm the move along y by 0.2 x cost more than the one along x.
        move_reward: what a move earns (``MOVE_REWARDS``). ``"sign"`` (the paper's): +1 if it
            leaves the view closer to the target, -1 otherwise (times its length over
            ``step_cm``), however small the gain. ``"distance"`` (beyond the paper): the distance
            gained, in steps (``(d_before - d_after) / step_cm``): +1 for a whole step straight
            at the target as before, but a move between two points nearly as far from the target
            earns nearly nothing. With the stop, the paper's sign makes such a move worth more
            than stopping (+1 now and the stop one step later, against the stop now) when it
            gains even 0.01 cm, which the camera cannot see (0.02 px at the close view's 0.5
            cm/px): the greedy policy then circles between the two for its whole episode
            (README, "A stop action").
    """

    name: str
    view_cm: float
    distance_cm: float
    step_cm: float
    success_radius_cm: float
    max_steps: int
    grid_spacing_cm: float | None = 1.0
    grid_shape: tuple[int, int] | None = None
    final_reward_scale: float = 5.0
    success_reward: float = 10.0
    views_cm: tuple[float, ...] | None = None
    fine_step_cm: float | None = None
    stop_action: bool = False
    detour_cost: float = 0.0
    move_reward: str = "sign"

    @property
    def n_actions(self) -> int:
        return (4 if self.fine_step_cm is None else 8) + int(self.stop_action)

    @property
    def stop_index(self) -> int | None:
        """The stop action's index (the last), or None in the paper's game."""
        return self.n_actions - 1 if self.stop_action else None

    @property
    def action_names(self) -> tuple[str, ...]:
        moves = ACTIONS if self.fine_step_cm is None else FINE_ACTIONS
        return moves + (("stop",) if self.stop_action else ())

    def action_step_cm(self, action: int) -> float:
        """How far ``action`` moves the view (cm), in the direction ``ACTIONS[action % 4]`` (0 for a stop)."""
        if action == self.stop_index:
            return 0.0
        return self.step_cm if action < 4 else self.fine_step_cm

    def at_view(self, view_cm: float) -> "Scenario":
        """This scenario played at one view side ``view_cm`` (cm): step and success radius in
        proportion to the view, step limit inversely; no varying views."""
        k = float(view_cm) / self.view_cm
        return replace(self, name=f"{self.name}@{view_cm:g}cm", view_cm=float(view_cm), distance_cm=self.distance_cm * k,
                       step_cm=self.step_cm * k, success_radius_cm=self.success_radius_cm * k,
                       max_steps=max(1, round(self.max_steps / k)), views_cm=None,
                       fine_step_cm=None if self.fine_step_cm is None else self.fine_step_cm * k)

    @property
    def longest_episode(self) -> int:
        """The largest step limit over the views (the step limit without varying views)."""
        views = self.views_cm or (self.view_cm,)
        return max(max(1, round(self.max_steps * self.view_cm / v)) for v in views)

    def __post_init__(self) -> None:
        for name in ("view_cm", "step_cm", "success_radius_cm", "final_reward_scale", "success_reward", "detour_cost"):
            v = getattr(self, name)
            low = 0 if name in ("final_reward_scale", "success_reward", "detour_cost") else None  # 0 turns the term off
            bad = isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
            if bad or (v < 0 if low == 0 else v <= 0):
                bound = ">= 0" if low == 0 else "> 0"
                raise ConfigError(f"scenario {self.name!r}: {name} must be a number {bound}, got {v!r}")
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ConfigError(f"scenario {self.name!r}: max_steps must be an integer >= 1, got {self.max_steps!r}")
        if self.grid_spacing_cm is None and self.grid_shape is None:
            raise ConfigError(f"scenario {self.name!r}: give grid_spacing_cm or grid_shape")
        if self.grid_spacing_cm is not None and not self.grid_spacing_cm > 0:
            raise ConfigError(f"scenario {self.name!r}: grid_spacing_cm must be > 0, got {self.grid_spacing_cm!r}")
        if self.fine_step_cm is not None:
            f = self.fine_step_cm
            if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f < self.step_cm:
                raise ConfigError(f"scenario {self.name!r}: fine_step_cm must be a number in (0, step_cm={self.step_cm:g}), got {f!r}")
        if self.views_cm is not None:
            views = tuple(self.views_cm)
            if not views or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in views):
                raise ConfigError(f"scenario {self.name!r}: views_cm must be a non-empty list of numbers > 0, got {self.views_cm!r}")
            object.__setattr__(self, "views_cm", tuple(float(v) for v in views))
        if not isinstance(self.stop_action, bool):
            raise ConfigError(f"scenario {self.name!r}: stop_action must be true or false, got {self.stop_action!r}")
        if self.move_reward not in MOVE_REWARDS:
            raise ConfigError(f"scenario {self.name!r}: move_reward must be one of {list(MOVE_REWARDS)}, "
                              f"got {self.move_reward!r}")
        if self.grid_shape is not None and (len(self.grid_shape) != 2 or min(self.grid_shape) < 1):
            raise ConfigError(f"scenario {self.name!r}: grid_shape must be two integers >= 1, got {self.grid_shape!r}")


SCENARIOS: dict[str, Scenario] = {
    "far": Scenario("far", view_cm=40.0, distance_cm=50.0, step_cm=4.0, success_radius_cm=3.0, max_steps=50),
    "close": Scenario(
        "close", view_cm=20.0, distance_cm=25.0, step_cm=2.0, success_radius_cm=1.5, max_steps=100,
        grid_spacing_cm=None, grid_shape=(78, 64),
    ),
    # Varying distance: views of 20 to 40 cm (25 to 50 cm from the panel), 1 cm apart, one per
    # episode; at 40 px/cm (env.scene.px_per_cm) every view is a whole number of px per output px.
    "varying": Scenario(
        "varying", view_cm=40.0, distance_cm=50.0, step_cm=4.0, success_radius_cm=3.0, max_steps=50,
        views_cm=tuple(float(v) for v in range(20, 41)),
    ),
}

#: How a decision sees the task (``seq.mode``): a stack of the last frames (``fixed``, the env
#: stacks them) or the newest frame, with the network's state carried (``variable``). The env,
#: the Q-network and the config take this one list.
SEQS = ("fixed", "variable")


def scenario_from(scenario: str | Scenario = "far", **overrides) -> Scenario:
    """A :class:`Scenario` by name, with fields replaced by ``overrides`` (None is ignored)."""
    if isinstance(scenario, str):
        if scenario not in SCENARIOS:
            raise ConfigError(f"unknown scenario {scenario!r}: expected one of {sorted(SCENARIOS)}")
        scenario = SCENARIOS[scenario]
    names = {f.name for f in fields(Scenario)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"unknown scenario fields {unknown}: expected some of {sorted(names)}")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if "grid_shape" in overrides and "grid_spacing_cm" not in overrides:
        overrides["grid_spacing_cm"] = None
    return replace(scenario, **overrides) if overrides else scenario


def grid_starts(scene: PanelScene, scenario: Scenario) -> np.ndarray:
    """The evaluation starts ``[N, 2]`` (x, y) in px: a regular grid centred on the panel, row by row,
    every point on it (x in [0, w - 1], y in [0, h - 1] px, as ``PanelTask.on_panel``)."""
    w, h = scene.size_px
    if scenario.grid_spacing_cm is not None:
        d = scene.cm_to_px(scenario.grid_spacing_cm)
        # The points that fit in the w - 1 px between the first and the last pixel centre. (With
        # w / d + 1, a panel a whole number of spacings wide got a column half a px outside it,
        # rounded onto x = w: the photo's 512 px at 8 px per 1 cm, 140 of its 4940 starts.)
        nx, ny = int(math.floor((w - 1) / d)) + 1, int(math.floor((h - 1) / d)) + 1
        xs = (w - 1 - (nx - 1) * d) / 2 + d * np.arange(nx)
        ys = (h - 1 - (ny - 1) * d) / 2 + d * np.arange(ny)
    else:
        nx, ny = scenario.grid_shape
        xs = (np.arange(nx) + 0.5) * w / nx - 0.5
        ys = (np.arange(ny) + 0.5) * h / ny - 0.5
    gx, gy = np.meshgrid(np.rint(xs), np.rint(ys))
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


@dataclass(frozen=True)
class RandomStarts:
    """Random starts (``start="random"`` is ``RandomStarts()``): uniform over the panel, and with
    probability ``near_fraction`` uniform in the square of half-side ``near_cm`` (cm, default three
    steps) around the target instead, so that training sees the last moves onto the target more
    often. Every start is a whole px and outside the success radius."""

    near_fraction: float = 0.0
    near_cm: float | None = None

    def __post_init__(self):
        if not (isinstance(self.near_fraction, (int, float)) and 0 <= self.near_fraction <= 1):
            raise ConfigError(f"near_fraction={self.near_fraction!r} is not valid: expected a number in [0, 1]")
        if self.near_cm is not None and not (isinstance(self.near_cm, (int, float)) and self.near_cm > 0):
            raise ConfigError(f"near_cm={self.near_cm!r} is not valid: expected a number > 0 or None (three steps)")


class PanelTask:
    """The dynamics of N centring episodes at once, in numpy. No Gymnasium, no rendering loop.

    Positions are px of the unpadded scene, float64. All methods work on whole arrays.

    Rewards (as the paper): +1 for a move that brings ``p`` closer to the target, -1
    otherwise (a fine move: +-fine_step / step); at the end of an episode (any end) a final reward
    ``final_reward_scale * clip(1 - d_final / success_radius, -1, 1)`` is added (``d_final``
    the final distance): positive inside the success radius, negative and growing with the
    distance outside it, down to ``-final_reward_scale``. A stop (``Scenario.stop_action``) moves
    nothing and earns no move reward, only the final reward (and the success bonus within the radius).
    Beyond the paper, ``Scenario.move_reward="distance"`` pays a move the distance it gains
    instead (in steps), and ``Scenario.detour_cost`` charges each action what it gives away against the
    best one from the same point.
    """

    def __init__(self, scene: PanelScene | list[PanelScene], scenario: Scenario, num_envs: int,
                 camera: Camera | list[Camera], start="random", faults: CameraFaults = PRESETS["none"],
                 revisits: bool = False):
        """``camera``: the camera, or with ``scenario.views_cm`` one camera per view, in that order.
        ``revisits``: also track the points each episode visited (:class:`Revisits`); ``info()``
        then has ``"unvisited"`` ``[N, n_actions]``.

        ``scene``: the panel, or several panels of one size and scale (training on several seeds of
        the built-in panel): each episode then draws its panel, and ``camera`` is one list of
        cameras per panel. Starts and grid are the first panel's; a random start is drawn outside
        every panel's success radius."""
        scenes = list(scene) if isinstance(scene, (list, tuple)) else [scene]
        if len(scenes) > 1:
            sizes = {(s.size_px, s.px_per_cm) for s in scenes}
            if len(sizes) > 1:
                raise ConfigError(f"panels trained on together must share one size and scale: got "
                                  f"{', '.join(f'{w} x {h} px at {c:g} px/cm' for (w, h), c in sorted(sizes))}")
            if not (isinstance(camera, (list, tuple)) and len(camera) == len(scenes)):
                raise ConfigError(f"{len(scenes)} panels need one list of cameras each")
            self.scene_cameras = [list(c) if isinstance(c, (list, tuple)) else [c] for c in camera]
        else:
            self.scene_cameras = [list(camera) if isinstance(camera, (list, tuple)) else [camera]]
        scene = scenes[0]
        self.scenes = scenes
        self.faults = faults
        self.start_list = None
        self.random_starts = start if isinstance(start, RandomStarts) else RandomStarts()
        if isinstance(start, RandomStarts):
            start = "random"
        elif not isinstance(start, str):
            # An explicit list of starts [M, 2] px, walked in order like the grid.
            self.start_list = np.asarray(start, dtype=np.float64).reshape(-1, 2)
            if len(self.start_list) == 0:
                raise ConfigError("start list is empty: expected an array [M, 2] of (x, y) px, M >= 1")
            start = "grid"
        if start not in ("random", "grid"):
            raise ConfigError(f"start must be 'random', 'grid', a RandomStarts or an array [M, 2] of (x, y) px, "
                              f"got {start!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.cameras = self.scene_cameras[0]  # the first panel's, one per view
        views = scenario.views_cm or (scenario.view_cm,)
        for cameras in self.scene_cameras:
            if len(cameras) != len(views):
                raise ConfigError(f"{len(cameras)} cameras for {len(views)} views: expected one per view of {views}")
        self.camera = self.cameras[-1]
        self.scene, self.scenario, self.start = scene, scenario, start
        self.num_envs = num_envs
        # Per view: step, success radius and step limit, scaled from the scenario's view_cm.
        scale = np.asarray(views) / scenario.view_cm
        self.view_step_px = scene.cm_to_px(scenario.step_cm) * scale
        self.view_radius_px = scene.cm_to_px(scenario.success_radius_cm) * scale
        self.view_max_steps = np.array([max(1, round(scenario.max_steps / k)) for k in scale], dtype=np.int64)
        self.views_cm = np.asarray(views, dtype=np.float64)
        self.view = np.zeros(num_envs, dtype=np.int64)  # each env's view index
        self.target = np.asarray(scene.target_px, dtype=np.float64)
        self.targets = np.array([s.target_px for s in scenes], dtype=np.float64)  # [P, 2] px, one per panel
        self.panel = np.zeros(num_envs, dtype=np.int64)  # each env's panel index
        if start == "random":
            # Random starts are drawn outside the success radius: some pixel of the panel must be.
            w, h = scene.size_px
            corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], dtype=np.float64)
            farthest = min(np.hypot(*(corners - t).T).max() for t in self.targets)
            if farthest < self.view_radius_px.max():
                raise ConfigError(
                    f"every point of the {w} x {h} px panel lies within the success radius "
                    f"({scenario.success_radius_cm:g} cm = {self.view_radius_px.max():.0f} px) of the target: "
                    "no start can be drawn; use a larger scene or a smaller env.success_radius_cm")
            near = self.random_starts
            if near.near_fraction > 0 and near.near_cm is not None and np.sqrt(2) * scene.cm_to_px(near.near_cm) < self.view_radius_px.max():
                raise ConfigError(f"near starts within {near.near_cm:g} cm of the target all lie inside its success radius "
                                  f"({scenario.success_radius_cm:g} cm): expected a larger near_cm")
        self.grid_starts = grid_starts(scene, scenario)
        self.grid_cursor = 0
        self.positions = np.zeros((num_envs, 2))
        self.steps = np.zeros(num_envs, dtype=np.int64)
        # Camera faults (training augmentation): per-approach gains, and each env's last move.
        self.gains = neutral_gains(num_envs, self.camera.channels)
        self.faulty = np.ones(num_envs, dtype=bool)  # this approach has the faults (faults.share)
        self.moves = np.full(num_envs, -1)
        self.stopped = np.zeros(num_envs, dtype=bool)  # the last action was the stop (stop_action)
        self.revisits = Revisits(num_envs, scenario) if revisits else None

    # ---------------------------------------------------------------- queries
    @property
    def step_px(self) -> np.ndarray:
        """Each env's step ``[N]`` px (its episode's view decides it)."""
        return self.view_step_px[self.view]

    @property
    def radius_px(self) -> np.ndarray:
        """Each env's success radius ``[N]`` px."""
        return self.view_radius_px[self.view]

    def distance_px(self, positions: np.ndarray | None = None) -> np.ndarray:
        """Each env's distance ``[N]`` px to its panel's target; for given ``positions`` ``[M, 2]``,
        the distance to the nearest of the panels' targets."""
        if positions is None:
            t = self.targets[self.panel]
            return np.hypot(self.positions[:, 0] - t[:, 0], self.positions[:, 1] - t[:, 1])
        return np.min([np.hypot(positions[:, 0] - t[0], positions[:, 1] - t[1]) for t in self.targets], axis=0)

    def _best_distance_px(self) -> np.ndarray:
        """Each env's distance ``[N]`` px to its target after the action that leaves it nearest:
        one of the four moves (and the fine ones), or staying put where the stop action exists."""
        s = self.scenario
        lengths = [1.0] + ([s.fine_step_cm / s.step_cm] if s.fine_step_cm is not None else [])
        t = self.targets[self.panel]
        best = self.distance_px() if s.stop_action else np.full(self.num_envs, np.inf)
        for k in lengths:
            for move in _MOVES:
                p = self.positions + move * (self.step_px * k)[:, None]
                best = np.minimum(best, np.hypot(p[:, 0] - t[:, 0], p[:, 1] - t[:, 1]))
        return best

    def half_view_px(self) -> np.ndarray:
        """Half the side of each env's view ``[N]`` (panel px)."""
        ppc = np.array([s.px_per_cm for s in self.scenes])[self.panel]
        return 0.5 * self.views_cm[self.view] * ppc

    def on_panel(self, positions: np.ndarray) -> np.ndarray:
        w, h = self.scene.size_px
        return (positions[:, 0] >= 0) & (positions[:, 0] <= w - 1) & (positions[:, 1] >= 0) & (positions[:, 1] <= h - 1)

    def observe(self, rng: np.random.Generator | None = None, rows: np.ndarray | None = None) -> np.ndarray:
        """Observations ``[N, C, H, W]`` uint8; with camera faults, ``rng`` draws their noise.

        ``rows`` (bool ``[N]``, without faults only): the observations of those envs alone,
        ``[rows.sum(), C, H, W]`` (a partial reset renders only the envs it moved)."""
        positions, panel, view = self.positions, self.panel, self.view
        if self.faults.any:
            if rows is not None:
                raise ValueError("observe(rows=...) needs a camera without faults (their noise is drawn for every env)")
            jitter = rng.normal(0.0, self.scene.cm_to_px(self.faults.position_jitter_cm), positions.shape)
            positions = positions + (jitter if self.faults.share == 1 else jitter * self.faulty[:, None])
        if rows is not None:
            positions, panel, view = positions[rows], panel[rows], view[rows]
        if len(self.cameras) == 1 and len(self.scenes) == 1:
            obs = self.camera.observe(positions)
        else:
            obs = np.empty((len(positions), *self.camera.shape), np.uint8)
            for k, v in set(zip(panel.tolist(), view.tolist())):
                at = (panel == k) & (view == v)
                obs[at] = self.scene_cameras[k][v].observe(positions[at])
        if not self.faults.any:
            return obs
        faulted = apply(obs, self.faults, self.gains, self.moves, rng, positions_px=positions)
        # With faults.share < 1 the approaches without faults keep the perfect camera's frame (the
        # noise is drawn for every env all the same, so the generator's stream is one).
        return faulted if self.faults.share == 1 else np.where(self.faulty[:, None, None, None], faulted, obs)

    def info(self) -> dict[str, np.ndarray]:
        d = self.distance_px()
        return {
            "distance_cm": d / self.scene.px_per_cm,
            "position_px": self.positions.copy(),
            # With a stop action, only a stop within the radius succeeds.
            "success": (d < self.radius_px) & (self.stopped | (not self.scenario.stop_action)),
            "steps": self.steps.copy(),
            "view_cm": self.views_cm[self.view],
            # The camera's move that led to this frame (0-3 by direction; -1 at a start or after a stop).
            "move": self.moves.copy(),
        } | ({} if self.revisits is None else {"unvisited": self.revisits.unvisited()})

    # ---------------------------------------------------------------- transitions
    def draw_starts(self, count: int, rng: np.random.Generator, panels: np.ndarray | None = None) -> np.ndarray:
        """``count`` starts ``[count, 2]`` px: the next grid points in order, or random ones as
        :class:`RandomStarts` says (outside the success radius of every panel's target).
        ``panels`` ``[count]``: each start's panel, around whose target a near start is drawn
        (default: the first panel's)."""
        if self.start == "grid":
            starts = self.grid_starts if self.start_list is None else self.start_list
            idx = (self.grid_cursor + np.arange(count)) % len(starts)
            self.grid_cursor = int((self.grid_cursor + count) % len(starts))
            return starts[idx].copy()
        w, h = self.scene.size_px
        lo, hi = np.zeros(2), np.array([w, h], dtype=np.float64)
        near = self.random_starts
        if near.near_fraction > 0:
            # (Only then: the paper's runs draw exactly the random numbers they always drew.)
            half = self.scene.cm_to_px(near.near_cm) if near.near_cm is not None else 3 * self.view_step_px.max()
            target = self.target if panels is None else self.targets[panels]  # [2] or [count, 2]
            box_lo, box_hi = np.maximum(target - half, 0.0), np.minimum(target + half + 1, hi)
            pick = rng.random(count) < near.near_fraction
            lo = np.where(pick[:, None], box_lo, lo)
            hi = np.where(pick[:, None], box_hi, hi)
        else:
            lo, hi = np.broadcast_to(lo, (count, 2)), np.broadcast_to(hi, (count, 2))
        out = np.empty((count, 2))
        todo = np.arange(count)
        while len(todo):
            # Integer px, as grid starts are; resample starts already inside the success radius.
            out[todo] = np.floor(rng.uniform(lo[todo], hi[todo], size=(len(todo), 2)))
            todo = todo[self.distance_px(out[todo]) < self.view_radius_px.max()]
        return out

    def reset_drawn(self, mask: np.ndarray, rng: np.random.Generator) -> None:
        """Start new episodes where ``mask`` is True at starts drawn here (:meth:`draw_starts`).
        Near starts on several panels draw each episode's panel first, so that a near start lies
        near its own panel's target; otherwise the starts come first, as they always did."""
        n = int(np.sum(mask))
        if self.start == "random" and len(self.scenes) > 1 and self.random_starts.near_fraction > 0:
            panels = rng.integers(0, len(self.scenes), n)
            self.reset(mask, self.draw_starts(n, rng, panels), rng, panels)
        else:
            self.reset(mask, self.draw_starts(n, rng), rng)

    def reset(self, mask: np.ndarray, starts: np.ndarray, rng: np.random.Generator | None = None,
              panels: np.ndarray | None = None) -> None:
        """Start new episodes where ``mask`` is True; with several views or panels, ``rng`` draws
        each one's view, then its panel (``panels`` ``[mask.sum()]``: the panels, drawn already)."""
        if len(self.views_cm) > 1:
            if rng is None:
                raise ValueError("a scenario with views_cm draws a view per episode: reset needs an rng")
            self.view[mask] = rng.integers(0, len(self.views_cm), int(np.sum(mask)))
        if len(self.scenes) > 1:
            if panels is not None:
                self.panel[mask] = panels
            elif rng is None:
                raise ValueError("a task on several panels draws one per episode: reset needs an rng")
            else:
                self.panel[mask] = rng.integers(0, len(self.scenes), int(np.sum(mask)))
        self.positions[mask] = starts
        self.steps[mask] = 0
        self.moves[mask] = -1
        self.stopped[mask] = False
        if self.revisits is not None:
            self.revisits.reset(mask)
        if self.faults.any:
            self.gains[mask] = draw_gains(rng, int(np.sum(mask)), self.camera.channels, self.faults,
                                          centres_px=starts, half_view_px=self.half_view_px()[mask])
            if self.faults.share < 1:
                self.faulty[mask] = rng.random(int(np.sum(mask))) < self.faults.share

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Move every env by its action; returns ``(reward, terminated, truncated)``, each ``[N]``."""
        actions = np.asarray(actions)
        n = self.scenario.n_actions
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise ConfigError(f"actions must be {self.num_envs} integers in [0, {n}), got {actions!r}")
        if (actions < 0).any() or (actions >= n).any():
            raise ConfigError(f"actions must be integers in [0, {n}), got {actions!r}")
        before = self.distance_px()
        if self.scenario.detour_cost > 0:
            best = self._best_distance_px()
        stop = actions == self.scenario.stop_index if self.scenario.stop_action else np.zeros(len(actions), bool)
        self.stopped = stop
        self.moves = np.where(stop, -1, actions % 4)  # the direction (motion blur follows it); -1: none
        # Fine moves (actions 4-7) go the same four ways by the fine step, paid per cm moved.
        length = np.where(stop, 0.0, np.where(actions < 4, 1.0, (self.scenario.fine_step_cm or 0.0) / self.scenario.step_cm))
        self.positions = self.positions + _MOVES[self.moves % 4] * (self.step_px * length)[:, None]
        self.steps += 1
        if self.revisits is not None:
            self.revisits.record(actions)
        after = self.distance_px()
        if self.scenario.move_reward == "sign":
            reward = np.where(after < before, 1.0, -1.0) * length
        else:  # "distance": the gain in steps; a stop gains nothing
            reward = (before - after) / self.step_px
        if self.scenario.detour_cost > 0:
            reward -= self.scenario.detour_cost * (after - best) / self.step_px
        radius = self.radius_px
        inside = after < radius
        success = inside & stop if self.scenario.stop_action else inside
        terminated = success | stop | ~self.on_panel(self.positions)
        truncated = ~terminated & (self.steps >= self.view_max_steps[self.view])
        ended = terminated | truncated
        reward[ended] += self.scenario.final_reward_scale * np.clip(1.0 - after[ended] / radius[ended], -1.0, 1.0)
        reward[success] += self.scenario.success_reward
        return reward, terminated, truncated


class Revisits:
    """The lattice points each episode has moved the view centre to, and which actions lead back
    to one (beyond the paper: ``eval.avoid_revisits``).

    A greedy policy that reads only its frame repeats itself: back at a point it has left, it
    sees what it saw there and makes the same move again, a loop that lasts to the step limit.
    A controller knows the moves it commanded, so it can tell that a move leads back to where
    it was and take its next-best action instead. Positions are the sum of the commanded moves
    in steps from the start (a fine move is ``fine_step / step`` of one), so sway and drift of
    the arm change nothing. The stop leads nowhere new and stays allowed.

    The start is the exception until the episode first comes back to it: a start inside the
    success radius must still move (the paper's game), and its way to success is a move out and
    straight back. Any other point an episode has been to lies outside the radius (it did not end
    there), so coming back to it can never succeed; with the stop action (``Scenario.stop_action``)
    that no longer holds, since an episode may pass the point to stop on, and the memory keeps it
    from coming back (``ArmController`` lets an undo end the approach instead).

    Args: ``num_envs``; ``scenario`` (its action set and longest episode).
    """

    def __init__(self, num_envs: int, scenario: Scenario):
        self.n_actions = scenario.n_actions
        # Each action's move in steps, from the scenario's own lengths (a stop moves 0).
        self.moves = np.array([_MOVES[a % 4] * scenario.action_step_cm(a) / scenario.step_cm
                               for a in range(self.n_actions)])  # [n_actions, 2]
        self.is_move = np.arange(self.n_actions) != (scenario.stop_index if scenario.stop_action else -1)
        self.here = np.zeros((num_envs, 2))  # steps from the start
        # The points moved to, in order; unused rows hold NaN (equal to nothing).
        self.visited = np.full((num_envs, scenario.longest_episode, 2), np.nan)
        self.count = np.zeros(num_envs, dtype=np.int64)

    def reset(self, mask: np.ndarray) -> None:
        """Start new episodes where ``mask`` ``[N]`` is True: at the start, nothing visited."""
        self.here[mask] = 0.0
        self.visited[mask] = np.nan
        self.count[mask] = 0

    def record(self, actions: np.ndarray) -> None:
        """Every env took its action ``[N]`` (int)."""
        self.here = self.here + self.moves[actions]
        at = np.minimum(self.count, self.visited.shape[1] - 1)  # past the longest episode: overwrite the last
        self.visited[np.arange(len(actions)), at] = self.here
        self.count = at + 1

    def unvisited(self) -> np.ndarray:
        """``[N, n_actions]`` bool: the actions that lead to a point not visited yet, and the stop;
        every action where no move does (the policy is boxed in: it chooses freely)."""
        nxt = self.here[:, None, :] + self.moves[None]  # [N, A, 2]
        # Moves are sums of a few steps and quarter steps: equal points agree to float rounding.
        seen = (np.abs(nxt[:, :, None, :] - self.visited[:, None, :, :]) < 1e-6).all(-1).any(-1)  # [N, A]
        free = ~seen | ~self.is_move
        boxed = ~(free & self.is_move).any(1)
        free[boxed] = True
        return free


def build_task(scenario, scene, num_envs, start, obs_size, grey, scenario_overrides, augment="none",
               revisits: bool = False) -> PanelTask:
    if isinstance(augment, str):
        if augment not in PRESETS:
            raise ConfigError(f"augment must be one of {sorted(PRESETS)} or a CameraFaults, got {augment!r}")
        augment = PRESETS[augment]
    scenario = scenario_from(scenario, **scenario_overrides)
    if scene is None:
        scene = builtin_panel()
    scenes = list(scene) if isinstance(scene, (list, tuple)) else [scene]
    if not scenes:
        raise ConfigError("scene is an empty list: expected a PanelScene or a list of at least one")
    for s in scenes:
        if not isinstance(s, PanelScene):
            raise ConfigError(f"scene must be a PanelScene, a list of them or None (the built-in panel), "
                              f"got {type(s).__name__}")
    views = scenario.views_cm or (scenario.view_cm,)
    cameras = [[Camera(s, v, out_size=obs_size, grey=grey) for v in views] for s in scenes]
    if len(scenes) == 1:
        scenes, cameras = scenes[0], cameras[0]
    return PanelTask(scenes, scenario, num_envs, cameras, start=start, faults=augment, revisits=revisits)
