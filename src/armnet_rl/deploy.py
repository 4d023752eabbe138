"""On the robot: a step-by-step controller, the interfaces a robot implements, and a simulated robot.

* :class:`ArmController` loads a trained run and, for each full gripper-camera frame, returns
  the action, its Q-values and whether the target is considered centred. A sigma-delta policy
  runs in variable mode: one frame per call, its state carried from call to call.
* :class:`Camera` and :class:`Arm` are the two small protocols a robot implements.
* :class:`SimulatedCamera` and :class:`SimulatedArm` implement them on a
  :class:`~armnet_rl.scene.PanelScene`, with the faults of a real arm and camera: sway and drift
  of the arm, motion blur along the last move, white-balance and exposure shifts, noise.
* ``python -m armnet_rl.deploy run=PATH`` runs the paper's robot protocol in simulation: starts
  near the edges of the panel, at most 10 steps, the mean final distance in cm with and
  without camera faults, and a figure of the trajectories.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch
from matplotlib.figure import Figure

from .agent import make_run_qnet, make_scene, run_scenario
from .allocator import tune_malloc
from .augment import PRESETS, CameraFaults, apply, draw_gains, neutral_gains
from .cli import exit_on_user_error
from .errors import ConfigError
from .events import EventDrivenArmNet
from .files import save_figure, write_json
from .overrides import help_text, split_args
from .reevaluate import load_run, trained_weights
from .scene import PanelScene
from .sdnn import NO_MOVE
from .task import Revisits

__all__ = ["Arm", "ArmController", "Camera", "Decision", "SimulatedArm", "SimulatedCamera", "run_protocol"]

ENGINES = ("auto", "events", "dense")
_MOVES = np.array([[0.0, -1.0], [0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]])  # up, down, left, right (image axes)


class Camera(Protocol):
    """A gripper camera: ``read()`` returns the current frame ``[H, W, 3]`` uint8, RGB, any size.

    The frame should show the panel square-on; the controller crops its centre square, which is
    taken to span the view the policy was trained on (40 cm far, 20 cm close)."""

    def read(self) -> np.ndarray: ...


class Arm(Protocol):
    """An arm that moves the camera parallel to the panel: ``move(direction, step_cm)``.

    ``direction`` 0 up, 1 down, 2 left, 3 right, as seen in the camera image; ``step_cm`` how
    far (``Decision.direction`` and ``Decision.step_cm`` give both for any action set)."""

    def move(self, direction: int, step_cm: float) -> None: ...


@dataclass
class Decision:
    """What the controller decided for one frame."""

    action: int  # 0-3 up, down, left, right; 4-7 the same by the fine step (env.actions=fine); the last: stop (env.stop_action)
    q_values: np.ndarray  # [n_actions]: 4, or 8 with the fine action set (one more with the stop)
    # The policy stops (env.stop_action), or wants to undo its last move: it is as close as its steps allow.
    centred: bool
    step: int  # decisions since reset(), this one included
    done: bool  # centred, or the step limit reached
    direction: int = 0  # 0 up, 1 down, 2 left, 3 right: what Arm.move takes
    step_cm: float = 0.0  # how far to move: the run's step, or its fine step for actions 4-7
    # The memory of the points visited (avoid_revisits) replaced the greedy action, which led back
    # to a point this approach had been to; ``q_values`` are still the network's.
    revisit_avoided: bool = False


class ArmController:
    """Runs a trained policy on camera frames, one decision per frame.

    Args:
        run: a run directory (with ``checkpoints/last.pt``).
        max_steps: decisions per approach (the paper used 10 on the robot).
        bgr: frames come in OpenCV's BGR order (default RGB).

        avoid_revisits: a memory of the points visited (beyond the paper; ``eval.avoid_revisits``,
            :class:`armnet_rl.task.Revisits`): a move that leads back to a point this approach has
            been to is replaced by the best move that leads somewhere new, as the grid evaluation
            with ``eval.avoid_revisits=true`` plays, with one difference: undoing the last move
            still means centred, as without the memory, so a loop of two points ends the approach
            and the memory breaks the longer loops. (Replacing the undo too lost approaches of a
            policy trained with the stop action under arm drift: the point it wanted back to was
            the one to stop on, README, On the robot.) The points are the sums of the commanded
            moves: a memory of where the arm was told to go, not of where it went. None
            (default): the run's ``eval.avoid_revisits`` (with ``overrides``).
        engine: how the network runs. ``"events"``: event-driven (:mod:`armnet_rl.events`, numpy,
            sigma-delta on the CPU only): only the events' synapses are computed, so a frame
            costs in proportion to what changed. ``"dense"``: the PyTorch network, every layer
            in full (the ANN's only way). ``"auto"`` (default): events for a sigma-delta run on
            the CPU, dense otherwise. Both give the same Q-values (up to float rounding).

    A sigma-delta model runs in variable mode whatever it was trained with (that is what the
    robot does: one new frame per decision, state carried, and reset every ``seq.max_len``
    frames as in training; ``seq=robot``: never); an ANN runs frame by frame.
    ``reset()`` starts a new approach (zero state).
    """

    def __init__(self, run: str | Path, max_steps: int = 10, bgr: bool = False, device: str = "cpu",
                 engine: str = "auto", overrides: list[str] | None = None, avoid_revisits: bool | None = None):
        cfg, payload = load_run(Path(run), overrides)
        self._setup(cfg, trained_weights(Path(run), cfg, payload), max_steps, bgr, device, engine, avoid_revisits)

    @classmethod
    def from_weights(cls, cfg, weights: dict | None, max_steps: int = 10, bgr: bool = False,
                     device: str = "cpu", engine: str = "auto", avoid_revisits: bool | None = None) -> "ArmController":
        """A controller from a config and an ArmNet ``state_dict`` (None: untrained, for benchmarks)."""
        self = cls.__new__(cls)
        self._setup(cfg, weights, max_steps, bgr, device, engine, avoid_revisits)
        return self

    def _setup(self, cfg, weights, max_steps, bgr, device, engine, avoid_revisits) -> None:
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ConfigError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        if avoid_revisits is None:
            avoid_revisits = cfg.eval.avoid_revisits
        if not isinstance(avoid_revisits, bool):
            raise ConfigError(f"avoid_revisits must be True, False or None (the run's eval.avoid_revisits), got {avoid_revisits!r}")
        if engine not in ENGINES:
            raise ConfigError(f"engine must be one of {ENGINES}, got {engine!r}")
        self.cfg = cfg
        self.max_steps = max_steps
        self.bgr = bool(bgr)
        self.size = int(cfg.env.obs_size)
        self.grey = bool(cfg.env.grey)
        m = cfg.model
        self.scenario = run_scenario(cfg.env)
        self.qnet = make_run_qnet(cfg, "variable", self.scenario.n_actions, weights)
        self.qnet.net.to(device).eval()
        self.device = device
        sigma_delta = m.kind == "sigma_delta"
        if engine == "auto":
            engine = "events" if sigma_delta and torch.device(device).type == "cpu" else "dense"
        if engine == "events" and not (sigma_delta and torch.device(device).type == "cpu"):
            raise ConfigError(f"engine='events' runs a sigma-delta network on the CPU, got model.kind={m.kind!r} on device={device!r}")
        self.engine = engine
        self.events = EventDrivenArmNet(self.qnet.net) if engine == "events" else None
        # The variable mode's reset rule in training (SigmaDeltaQNet.max_len; None: never).
        self.max_len = self.qnet.max_len if sigma_delta else None
        self.revisits = Revisits(1, self.scenario) if avoid_revisits else None
        self.reset()

    def reset(self) -> None:
        """Start a new approach: zero state, step counter 0."""
        self._start_state()
        self.steps = 0
        self.last_action: int | None = None
        if self.revisits is not None:
            self.revisits.reset(np.ones(1, bool))

    def _start_state(self) -> None:
        self.state = None
        self.frames_in_state = 0
        if self.events is not None:
            self.events.reset()

    def preprocess(self, frame: np.ndarray) -> np.ndarray:
        """Centre square of a camera frame, shrunk to the policy's input: ``[C, size, size]`` uint8."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ConfigError(f"camera frame must be [H, W, 3] uint8, got shape {frame.shape} dtype {frame.dtype}")
        h, w = frame.shape[:2]
        side = min(h, w)
        y0, x0 = (h - side) // 2, (w - side) // 2
        square = frame[y0 : y0 + side, x0 : x0 + side]
        if self.bgr:
            square = cv2.cvtColor(square, cv2.COLOR_BGR2RGB)
        small = cv2.resize(square, (self.size, self.size), interpolation=cv2.INTER_AREA)
        if self.grey:
            return cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)[None]
        return np.ascontiguousarray(small.transpose(2, 0, 1))

    def step(self, frame: np.ndarray) -> Decision:
        """Decide on one camera frame (any size); advances the state by this frame."""
        obs = self.preprocess(frame)
        if self.max_len is not None and self.frames_in_state >= self.max_len:
            self._start_state()  # as SigmaDeltaQNet does after max_len frames
        # It knows what it commanded: the move that led to this frame (none on a fresh state).
        last = self.last_action
        stopped = last is not None and last == self.scenario.stop_index
        move = NO_MOVE if self.frames_in_state == 0 or last is None or stopped else last % 4
        q = self.events.step(obs, move) if self.events is not None else self._dense_step(obs, move)
        self.frames_in_state += 1
        self.steps += 1
        action = int(q.argmax())
        opposite = {0: 1, 1: 0, 2: 3, 3: 2}  # by direction; fine moves (4-7) undo fine moves
        stop = action == self.scenario.stop_index
        centred = stop or (last is not None and not stopped and last // 4 == action // 4
                           and opposite[last % 4] == action % 4)
        avoided = False
        if self.revisits is not None and not centred:
            # The greedy move leads back to a point visited before: the best move to a new point instead.
            free = self.revisits.unvisited()[0]
            if not free[action]:
                action, avoided = int(np.where(free, q, -np.inf).argmax()), True
                stop = action == self.scenario.stop_index
                centred = stop
            if not centred:
                self.revisits.record(np.array([action]))
        self.last_action = action
        return Decision(action, q, centred, self.steps, centred or self.steps >= self.max_steps,
                        direction=0 if stop else action % 4, step_cm=self.scenario.action_step_cm(action),
                        revisit_avoided=avoided)

    @torch.no_grad()
    def _dense_step(self, obs: np.ndarray, move: int) -> np.ndarray:
        """One frame through the PyTorch network, the state carried in ``self.state``."""
        net = self.qnet.net
        frames = torch.from_numpy(obs).to(self.device)[None, None]  # [1, 1, C, H, W]
        moves = torch.tensor([[move]], device=self.device) if net.motion_compensation else None
        q, state = net(frames, self.state, moves=moves)
        self.state = state if net.kind == "sigma_delta" else None
        return q[0, 0].cpu().numpy()


# ---------------------------------------------------------------------- simulated robot
@dataclass
class SimulatedArm:
    """The camera's position on a panel, moved by commands with the errors of a real arm.

    ``sway_cm``: random error of each move (std, cm, as a legged robot's body sways);
    ``drift_cm``: a constant bias added to every move (x, y cm).
    """

    scene: PanelScene
    position_px: np.ndarray
    sway_cm: float = 0.0
    drift_cm: tuple[float, float] = (0.0, 0.0)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    last_move: int | None = None

    def move(self, direction: int, step_cm: float) -> None:
        move_cm = _MOVES[int(direction)] * step_cm + np.asarray(self.drift_cm) + self.rng.normal(0, self.sway_cm, 2)
        self.position_px = self.position_px + move_cm * self.scene.px_per_cm
        self.last_move = int(direction)

    def distance_cm(self) -> float:
        return float(np.hypot(*(self.position_px - np.asarray(self.scene.target_px)))) / self.scene.px_per_cm


@dataclass
class SimulatedCamera:
    """A gripper camera over a :class:`SimulatedArm`: ``read()`` gives ``[px, px, 3]`` uint8 RGB.

    ``faults`` (:class:`~armnet_rl.augment.CameraFaults`, default none): motion blur along the
    arm's last move, white-balance / exposure / contrast shifts drawn once per approach
    (``new_approach()``), and noise in every frame; the same operations as the training
    augmentation, at this camera's resolution. The arm's own errors are :class:`SimulatedArm`'s.
    """

    arm: SimulatedArm
    view_cm: float
    px: int = 240
    faults: CameraFaults = field(default_factory=CameraFaults)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(1))
    gains: np.ndarray = field(default_factory=lambda: neutral_gains(1, 3))

    def new_approach(self) -> None:
        half = 0.5 * self.view_cm * self.arm.scene.px_per_cm
        self.gains = draw_gains(self.rng, 1, 3, self.faults, centres_px=self.arm.position_px[None], half_view_px=half)

    def read(self) -> np.ndarray:
        scene = self.arm.scene
        view = int(round(self.view_cm * scene.px_per_cm))
        ph, pw = scene.padded_shape
        x0 = int(np.clip(round(self.arm.position_px[0] + scene.pad_px - view / 2), 0, pw - view))
        y0 = int(np.clip(round(self.arm.position_px[1] + scene.pad_px - view / 2), 0, ph - view))
        img = cv2.resize(scene.padded[y0 : y0 + view, x0 : x0 + view], (self.px, self.px), interpolation=cv2.INTER_AREA)
        move = -1 if self.arm.last_move is None else self.arm.last_move
        chw = apply(img.transpose(2, 0, 1)[None], self.faults, self.gains, np.array([move]), self.rng,
                    positions_px=np.asarray(self.arm.position_px, dtype=np.float64)[None])
        return np.ascontiguousarray(chw[0].transpose(1, 2, 0))


ARM_ERRORS = {"sway_cm": 0.5, "drift_cm": (0.3, -0.2)}


def edge_starts(scene: PanelScene, n: int = 8, margin_cm: float = 8.0) -> np.ndarray:
    """``n`` starts spread around the panel, ``margin_cm`` in from its edges (x, y) px."""
    w, h = scene.size_px
    m = margin_cm * scene.px_per_cm
    t = (np.arange(n) + 0.5) / n * 2 * (w - 2 * m + h - 2 * m)  # walk the rectangle's perimeter
    a, b = w - 2 * m, h - 2 * m
    pts = []
    for s in t:
        if s < a:
            pts.append((m + s, m))
        elif s < a + b:
            pts.append((w - m, m + s - a))
        elif s < 2 * a + b:
            pts.append((w - m - (s - a - b), h - m))
        else:
            pts.append((m, h - m - (s - 2 * a - b)))
    return np.round(np.array(pts))


def reach_limit_cm(scene: PanelScene, start_px, step_cm: float, max_steps: int,
                   fine_step_cm: float | None = None) -> float:
    """The best final distance (cm) any policy can reach from ``start_px`` in ``max_steps`` moves.

    The moves are the four axis steps of ``step_cm`` (and, with the fine action set, of
    ``fine_step_cm``, a whole fraction of it), so the reachable points are the lattice points
    whose axis offsets need at most ``max_steps`` moves together. From the panel's far edges the
    target is further than ``max_steps`` steps away, and no policy gets below this bound.
    """
    m = 1 if fine_step_cm is None else int(round(step_cm / fine_step_cm))  # fine moves per step
    u = np.arange(-m * max_steps, m * max_steps + 1)  # offsets along one axis, in fine moves
    q = np.abs(u) // m
    # Fewest moves for an offset: whole steps and the rest in fine moves, or one step past and back.
    moves = np.minimum(q + np.abs(u) - q * m, q + 1 + (q + 1) * m - np.abs(u))
    i, j = np.meshgrid(u, u)
    ok = moves[:, None] + moves[None, :] <= max_steps
    d = (np.asarray(start_px, dtype=np.float64) - np.asarray(scene.target_px)) / scene.px_per_cm
    unit = step_cm / m
    return float(np.hypot(d[0] + unit * i[ok], d[1] + unit * j[ok]).min())


def run_protocol(controller: ArmController, scene: PanelScene, starts: np.ndarray, faults: bool, seed: int = 0) -> dict:
    """The robot protocol: from each start, at most ``controller.max_steps`` decisions.

    Besides the final distances (cm) and the best reachable (``reach_limit_cm``): each start's
    ``moves`` as letters (``U D L R`` coarse, ``u d l r`` fine), the share of all moves that
    brought the view closer to the target (``moves_closer``) and the share that were the
    steepest, i.e. no other move from that point would have left it nearer (``moves_steepest``;
    from far starts a shortest path that spends its first moves on the smaller offset is closer
    at every move, not steepest, and ends farther after ten). Measured on the commanded moves,
    before the arm's sway."""
    scenario = run_scenario(controller.cfg.env)
    rng = np.random.default_rng(seed)
    steps_cm = [scenario.step_cm] + ([scenario.fine_step_cm] if scenario.fine_step_cm is not None else [])
    finals, paths, moves, closer, steepest, avoided = [], [], [], [], [], 0
    for start in starts:
        arm = SimulatedArm(scene, np.asarray(start, dtype=np.float64), rng=rng, **(ARM_ERRORS if faults else {}))
        cam = SimulatedCamera(arm, scenario.view_cm, rng=rng, faults=PRESETS["faults" if faults else "none"])
        cam.new_approach()
        controller.reset()
        path, letters = [arm.position_px.copy()], ""
        while True:
            d = controller.step(cam.read())
            avoided += d.revisit_avoided
            if d.centred:
                break
            # Where the commanded move takes the view, against the other moves from the same point.
            off = (arm.position_px - np.asarray(scene.target_px)) / scene.px_per_cm
            after = {(k, a): float(np.hypot(*(off + _MOVES[a] * k))) for k in steps_cm for a in range(4)}
            closer.append(after[d.step_cm, d.direction] < float(np.hypot(*off)))
            steepest.append(after[d.step_cm, d.direction] <= min(after.values()) + 1e-9)
            letters += "UDLR"[d.direction] if d.step_cm == scenario.step_cm else "udlr"[d.direction]
            arm.move(d.direction, d.step_cm)
            path.append(arm.position_px.copy())
            if d.done:
                break
        finals.append(arm.distance_cm())
        paths.append(np.array(path))
        moves.append(letters)
    limit = [reach_limit_cm(scene, s, scenario.step_cm, controller.max_steps, scenario.fine_step_cm) for s in starts]
    return {"mean_final_distance_cm": float(np.mean(finals)), "final_distance_cm": finals, "paths": paths,
            "mean_reach_limit_cm": float(np.mean(limit)), "reach_limit_cm": limit,
            "moves": moves, "moves_closer": float(np.mean(closer)) if closer else None,
            "moves_steepest": float(np.mean(steepest)) if steepest else None, "revisits_avoided": avoided}


def main(argv: list[str] | None = None) -> int:
    """``python -m armnet_rl.deploy run=PATH [starts=8] [max_steps=10] [seed=0] [overrides]``:
    the robot protocol in simulation (``seed``: the generator of the camera faults and the arm's
    sway), written to ``robot_protocol.json`` and ``.png`` (``robot_protocol_seed<seed>.*`` for
    another seed than 0; ``eval.avoid_revisits=true``: with the memory of the points visited,
    ``robot_protocol_revisits.*``, and the number of moves it replaced)."""
    argv = sys.argv[1:] if argv is None else argv
    own = {"run": None, "starts": 8, "max_steps": 10, "seed": 0}
    if any(a in ("-h", "--help") for a in argv):
        print(help_text("python -m armnet_rl.deploy", {k: v for k, v in own.items() if k != "run"}))
        return 0
    with exit_on_user_error():
        tune_malloc()
        args, overrides = split_args(argv, own)
        if args["run"] is None:
            raise ConfigError("missing run=PATH: the run directory whose policy runs the protocol")
        n, max_steps, seed = (_int_arg(args, k) for k in ("starts", "max_steps", "seed"))
        if n < 1:
            raise ConfigError(f"starts={n} is not valid: expected an integer >= 1")
        controller = ArmController(args["run"], max_steps=max_steps, overrides=overrides)
        scene = make_scene(controller.cfg.env.scene)  # e.g. a run trained on a photo that has moved since
    starts = edge_starts(scene, n)
    out = {}
    for faults in (False, True):
        res = run_protocol(controller, scene, starts, faults, seed)
        out["with_faults" if faults else "clean"] = res
    run = Path(args["run"])
    # Another faults seed, or the memory of the points visited, writes beside the default's, so
    # that several can be compared.
    name = ("robot_protocol" if seed == 0 else f"robot_protocol_seed{seed}") + ("_revisits" if controller.revisits else "")
    _plot(scene, starts, out, run / f"{name}.png")
    keep = ("mean_final_distance_cm", "final_distance_cm", "moves", "moves_closer", "moves_steepest")
    report = {k: {key: v[key] for key in keep} for k, v in out.items()}
    report.update(starts=len(starts), max_steps=max_steps, paper_mean_final_distance_cm=3.4,
                  mean_reach_limit_cm=out["clean"]["mean_reach_limit_cm"], reach_limit_cm=out["clean"]["reach_limit_cm"])
    report["seed"] = seed
    if controller.revisits is not None:
        report["avoid_revisits"] = True  # not the network's greedy policy alone: see ArmController
        report["revisits_avoided"] = {k: v["revisits_avoided"] for k, v in out.items()}
    write_json(run / f"{name}.json", report)
    print(f"clean camera: {report['clean']['mean_final_distance_cm']:.2f} cm, with faults: "
          f"{report['with_faults']['mean_final_distance_cm']:.2f} cm mean final distance over {len(starts)} starts "
          f"(best reachable in {max_steps} steps: {report['mean_reach_limit_cm']:.2f} cm; paper: 3.4 cm); figure: {run / f'{name}.png'}")
    return 0


def _int_arg(args: dict, key: str) -> int:
    try:
        return int(args[key])
    except ValueError:
        raise ConfigError(f"{key}={args[key]!r} is not valid: expected an integer") from None


def _plot(scene, starts, out, path):
    w, h = scene.size_px
    step = max(1, w // 1600)
    fig = Figure(figsize=(12, 5))  # not pyplot: no global state (see evaluation.plot_final_positions)
    axes = fig.subplots(1, 2)
    for ax, (name, res) in zip(axes, out.items()):
        ax.imshow(scene.image[::step, ::step], extent=(0, w, h, 0))
        for p in res["paths"]:
            ax.plot(p[:, 0], p[:, 1], "-o", ms=2, lw=1)
        ax.scatter(*scene.target_px, marker="*", s=160, c="yellow", edgecolors="k")
        ax.set_title(f"{name}: mean final distance {res['mean_final_distance_cm']:.2f} cm", fontsize=9)
        ax.set_axis_off()
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
