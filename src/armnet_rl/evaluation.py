"""Evaluation: the greedy policy from grid starts, the paper's metrics, and its Figure 4.

:func:`evaluate` runs one greedy episode from each start (batched: ``batch`` starts are
stepped together) and returns the success rate, the final error in cm, the steps, the
synaptic operations per decision, and the *lattice limit*: moves put the view centre on a
lattice of spacing ``step`` through the start, so the best final error of a start is the
distance from the target to the nearest lattice point; its mean over the starts is the mean
error that a perfect policy would reach (about 0.383 x step).
"""
from __future__ import annotations

import contextlib
import gc
import math
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure
from torchrl.modules import QValueActor

from .agent import (input_threshold, learner_window, make_learner_qnet, make_scene, make_train_env, needs_window,
                    run_scenario)
from .allocator import release_free_memory
from .config import panels
from .envs import UNVISITED_KEY
from .task import grid_starts
from .files import save_figure
from .scene import PanelScene, builtin_name

__all__ = ["evaluate", "eval_summary", "fewest_steps", "greedy_episodes", "lattice_limit_cm", "learner_gap", "select_starts", "plot_final_positions"]


def select_starts(all_starts: np.ndarray, n: int | None) -> np.ndarray:
    """``n`` starts spread evenly over the grid (all of them when ``n`` is None or too big)."""
    if n is None or n >= len(all_starts):
        return all_starts
    idx = np.linspace(0, len(all_starts) - 1, n).round().astype(int)
    return all_starts[idx]


def lattice_limit_cm(starts_px: np.ndarray, target_px, step_px, px_per_cm: float) -> np.ndarray:
    """Best reachable final distance (cm) of each start ``[N, 2]``: its lattice's nearest point.

    ``step_px``: the lattice spacing, one number or one per start ``[N, 1]``."""
    off = np.mod(np.asarray(target_px)[None, :] - starts_px, step_px)
    off = np.minimum(off, step_px - off)
    return np.hypot(off[:, 0], off[:, 1]) / px_per_cm


def fewest_steps(starts_px: np.ndarray, target_px, step_px, radius_px, fine: int = 1, stop: bool = False) -> np.ndarray:
    """The fewest moves that end an episode from each start ``[N, 2]`` px in success: ``[N]`` int.

    An episode succeeds on the first move that lands within ``radius_px`` of the target, and the
    moves keep the view centre on the lattice of spacing ``step_px / fine`` through the start
    (``fine``: fine moves per coarse step, 1 for the paper's four moves). The moves to a lattice
    offset ``u`` (in fine moves, per axis) are whole steps and the rest in fine moves, or one step
    past and back, whichever is fewer. ``step_px`` and ``radius_px``: one number or one per start.
    At least one move: a start already inside the radius must still move (and may come back).
    -1 where no lattice point lies within the radius (no policy can succeed from there).
    With a stop action (``stop``) the best episode goes to the lattice point nearest the target and
    stops there: its fewest moves plus one, the stop (a start already there: 1).
    """
    starts = np.asarray(starts_px, dtype=np.float64).reshape(-1, 2)
    n = len(starts)
    unit = np.broadcast_to(np.asarray(step_px, dtype=np.float64).reshape(-1), (n,)) / fine
    radius = np.broadcast_to(np.asarray(radius_px, dtype=np.float64).reshape(-1), (n,))
    rel = (np.asarray(target_px, dtype=np.float64)[None] - starts) / unit[:, None]  # the target, in fine moves
    span = np.arange(-2 * fine - 1, 2 * fine + 2)  # lattice offsets around the target, wide enough for the radius
    base = np.round(rel)
    ux = base[:, 0, None, None] + span[None, :, None]  # [N, S, 1]
    uy = base[:, 1, None, None] + span[None, None, :]  # [N, 1, S]

    def moves(u):
        a = np.abs(u)
        q = a // fine
        return np.minimum(q + a - q * fine, q + 1 + (q + 1) * fine - a)

    total = moves(ux) + moves(uy)  # [N, S, S]
    dist = np.hypot(ux - rel[:, 0, None, None], uy - rel[:, 1, None, None]) * unit[:, None, None]
    if stop:
        nearest = dist.reshape(n, -1).min(1)
        ok = (dist <= nearest[:, None, None] * (1 + 1e-9)) & (nearest < radius)[:, None, None]
        best = np.where(ok, total + 1, np.inf).reshape(n, -1).min(1)
        return np.where(np.isfinite(best), best, -1).astype(np.int64)
    total = np.where(total == 0, 2, total)  # back at the start: one move out and one back
    ok = dist < radius[:, None, None]
    best = np.where(ok, total, np.inf).reshape(n, -1).min(1)
    return np.where(np.isfinite(best), best, -1).astype(np.int64)


@torch.no_grad()
def evaluate(cfg, actor, qnet, scene: PanelScene, starts: np.ndarray | None = None, batch: int | None = None,
             count_activity: bool = True, view_cm: float | None = None, trace: bool = False) -> dict:
    """One greedy episode from each start; returns metrics and per-start arrays.

    Args:
        cfg: the run config (env, seq, model sections).
        actor: greedy ``QValueActor`` over ``qnet``.
        qnet: the Q-module (for its state primer and activity counter).
        starts: ``[N, 2]`` (x, y) px; default all grid starts of the scenario.
        batch: starts stepped together (default ``cfg.eval.batch``).
        view_cm: play the scenario at this one view side (cm); default the run's scenario,
            which for the varying scenario draws a view per episode.
        trace: also record each episode's path and Q-values (``per_start["path_px"]``
            ``[N, L + 1, 2]`` (x, y) px, the start first, and ``per_start["q"]`` ``[N, L, n_actions]``;
            ``L`` = the longest episode, NaN after an episode's end), for :mod:`armnet_rl.lab.diagnose`.

    Returns a dict with ``success_rate``, ``mean_error_cm``, ``median_error_cm``,
    ``lattice_limit_cm`` (mean), ``n_starts``, ``mean_steps``, ``mean_fewest_steps`` (the fewest
    moves that end each episode in success, :func:`fewest_steps`), ``mean_excess_steps`` and
    ``optimal_path_rate`` (steps beyond the fewest, and the share of shortest paths, over the
    centred starts), ``synops_per_decision``,
    ``ann_macs_per_decision``, ``event_rate``, ``layers`` (per-layer event rates and synops),
    and ``per_start`` arrays (``start_px``, ``final_px``, ``error_cm``, ``success``, ``steps``,
    ``fewest_steps``).
    """
    scenario = run_scenario(cfg.env, view_cm)
    if starts is None:
        starts = grid_starts(scene, scenario)
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
    batch = batch or cfg.eval.batch
    n = len(starts)
    final_px = np.zeros((n, 2))
    error_cm = np.zeros(n)
    success = np.zeros(n, bool)
    steps = np.zeros(n, np.int64)
    views = np.zeros(n)
    if trace:
        path_px = np.full((n, scenario.longest_episode + 1, 2), np.nan)
        q_trace = np.full((n, scenario.longest_episode, scenario.n_actions), np.nan)
    was_training = actor.training
    actor.eval()
    # The ANN spends all its MACs on every frame: there is nothing to count.
    count_activity = count_activity and qnet.net.kind == "sigma_delta"
    counter_ctx = qnet.count_activity() if count_activity else contextlib.nullcontext()
    def on_reset(lo, td):
        views[lo : lo + len(td)] = td["view_cm"].cpu().numpy()
        if trace:
            path_px[lo : lo + len(td), 0] = td["position_px"].cpu().numpy()

    def on_step(lo, t, out, finished):
        nxt = out["next"].cpu()
        going = ~finished.numpy()
        if trace:
            path_px[lo + np.flatnonzero(going), t + 1] = nxt["position_px"].numpy()[going]
            q_trace[lo + np.flatnonzero(going), t] = out["action_value"].cpu().numpy()[going]
        new = (nxt["done"].reshape(-1) & ~finished).numpy()
        if new.any():
            idx = lo + np.flatnonzero(new)
            final_px[idx] = nxt["position_px"].numpy()[new]
            error_cm[idx] = nxt["distance_cm"].numpy()[new]
            success[idx] = nxt["success"].numpy()[new]
            steps[idx] = nxt["step_count"].reshape(-1).numpy()[new]

    with counter_ctx as counter:
        greedy_episodes(cfg, actor, qnet, scene, starts, batch, on_step, on_reset, view_cm=view_cm,
                        avoid_revisits=cfg.eval.avoid_revisits)
        activity = counter.summary() if counter is not None else None
    actor.train(was_training)

    # Each episode's step follows its view (the same for all but in the varying scenario).
    # With the fine action set the lattice is the fine step's (it divides the coarse one).
    step_px = scene.cm_to_px(scenario.fine_step_cm or scenario.step_cm) * views / scenario.view_cm
    limit = lattice_limit_cm(starts, scene.target_px, step_px[:, None], scene.px_per_cm)
    # Path optimality: steps taken against the fewest that end the episode in success.
    coarse_px = scene.cm_to_px(scenario.step_cm) * views / scenario.view_cm
    fine = int(round(scenario.step_cm / scenario.fine_step_cm)) if scenario.fine_step_cm else 1
    radius_px = scene.cm_to_px(scenario.success_radius_cm) * views / scenario.view_cm
    fewest = fewest_steps(starts, scene.target_px, coarse_px, radius_px, fine, stop=scenario.stop_action)
    excess = (steps - fewest)[success]
    result = {
        "success_rate": float(success.mean()),
        "mean_error_cm": float(error_cm.mean()),
        "median_error_cm": float(np.median(error_cm)),
        "lattice_limit_cm": float(limit.mean()),
        "n_starts": int(n),
        "mean_steps": float(steps.mean()),
        "mean_fewest_steps": float(fewest.mean()),
        # Over the centred starts (a failed episode has no optimal length to compare with).
        "mean_excess_steps": float(excess.mean()) if excess.size else float("nan"),
        "optimal_path_rate": float((excess == 0).mean()) if excess.size else float("nan"),
        "scenario": scenario.name,
        "step_cm": scenario.step_cm,
        "per_start": {"start_px": starts, "final_px": final_px, "error_cm": error_cm, "success": success,
                      "steps": steps, "fewest_steps": fewest, "view_cm": views},
    }
    if trace:
        result["per_start"].update(path_px=path_px, q=q_trace)
    result.update(_activity_fields(activity, qnet))
    return result


@torch.no_grad()
def learner_gap(cfg, actor, qnet, scene: PanelScene, starts: np.ndarray) -> dict:
    """How well the learner's Q (``agent.make_learner_qnet``: re-run on each step's stored window,
    or from the stored state) matches the Q the acting policy computed with its carried state,
    over greedy episodes from ``starts``.

    Zero gap (to float rounding) when the window holds every frame since the last reset
    (``seq.max_len`` set, no shorter ``seq.window``) or the state is stored; with
    ``seq.max_len=null`` and a window, the steps past the window differ.
    Returns ``steps``, ``same_action`` (fraction), ``mean_abs_dq`` / ``max_abs_dq`` (largest
    |difference| over the actions, mean and max over steps), and the same three for the steps
    past the window alone (``beyond_window_*``, with their count ``beyond_window_steps``).
    """
    learner = make_learner_qnet(cfg, qnet)
    window = learner_window(cfg) if needs_window(cfg) else None  # None: the stored state, no window
    was_training = actor.training
    actor.eval()
    dq, same, beyond = [], [], []

    def on_step(lo, t, out, finished):
        live = out[~finished]
        q_learn = learner(live.select(*learner.in_keys).clone())["action_value"]
        q_act = live["action_value"]
        dq.append((q_learn - q_act).abs().max(-1).values)
        same.append(q_learn.argmax(-1) == q_act.argmax(-1))
        beyond.append(live["step_count"].reshape(-1) >= window if window else torch.zeros(len(live), dtype=torch.bool))

    # All starts at once, with the training's camera (faults or none).
    greedy_episodes(cfg, actor, qnet, scene, np.asarray(starts, dtype=np.float64), len(starts), on_step,
                    augment=cfg.env.augment)
    actor.train(was_training)
    dq, same, beyond = torch.cat(dq), torch.cat(same), torch.cat(beyond)

    def stats(mask, prefix=""):
        n = int(mask.sum())
        return {f"{prefix}steps": n,
                f"{prefix}same_action": float(same[mask].float().mean()) if n else None,
                f"{prefix}mean_abs_dq": float(dq[mask].mean()) if n else None,
                f"{prefix}max_abs_dq": float(dq[mask].max()) if n else None}

    return {"episodes": len(starts), "learner": cfg.seq.learner, "window": window, **stats(torch.ones_like(beyond)),
            **stats(beyond, "beyond_window_")}


def evaluate_views(cfg, actor, qnet, scene: PanelScene, starts: np.ndarray) -> dict:
    """The grid evaluation at each view side of ``cfg.eval.views_cm`` (a varying-distance run):
    ``{"<view>": {success_rate, mean_error_cm, ...}}``."""
    out = {}
    for v in cfg.eval.views_cm:
        r = evaluate(cfg, actor, qnet, scene, starts, view_cm=v)
        out[f"{v:g}"] = {k: r[k] for k in _BY_KEYS}
    return out


# What by_view and by_panel keep of each evaluation.
_BY_KEYS = ("success_rate", "mean_error_cm", "median_error_cm", "lattice_limit_cm", "n_starts", "mean_steps",
            "step_cm", "synops_exact_per_decision")


def evaluate_panels(cfg, actor, qnet, names: list[str], starts: int | None) -> dict:
    """The grid evaluation on each built-in panel of ``names`` (``eval.panels``, ``STYLE-SEED``:
    panels the run did not train on), each on its own grid, subsampled to ``starts`` as the run's:
    ``{"<name>": {success_rate, ...}}``. One panel's scene is built at a time, and let go before
    the next (at 100 px/cm a scene and its camera tables take about 0.6 GB)."""
    scenario = run_scenario(cfg.env)
    out = {}
    for name in names:
        scene = make_scene(cfg.env.scene, name)
        r = evaluate(cfg, actor, qnet, scene, select_starts(grid_starts(scene, scenario), starts))
        out[name] = {k: r[k] for k in _BY_KEYS}
    return out


def greedy_episodes(cfg, actor, qnet, scene: PanelScene, starts: np.ndarray, batch: int, on_step, on_reset=None,
                    view_cm: float | None = None, augment: str | None = None, avoid_revisits: bool = False) -> None:
    """One greedy episode of ``actor`` from each start ``[N, 2]`` px, ``batch`` episodes stepped
    together in the run's TorchRL env: the one loop that :func:`evaluate` and the netx check
    (:func:`armnet_rl.export.play_netx_episodes`) play. An episode ends at its env's first done.

    ``on_reset(lo, td)``: after the reset of the chunk of starts ``lo ...`` (``td``: ``[B]``).
    ``on_step(lo, t, out, finished)``: after step ``t``; ``out`` holds what the policy saw and
    computed (``"observation"``, ``"action_value"``, the state it carried) and ``out["next"]``
    what the env returned; ``finished`` ``[B]``: the episodes that had ended before this step
    (their rows are auto-reset steps the policy did not act on). ``augment``: the camera faults,
    default ``eval.augment``. ``avoid_revisits``: the greedy choice keeps to the actions that lead
    to a point the episode has not visited (``eval.avoid_revisits``; :class:`armnet_rl.task.Revisits`).
    """
    scenario = run_scenario(cfg.env, view_cm)
    if avoid_revisits:
        # The same network; TorchRL's action mask (the env's "unvisited") limits its argmax.
        actor = QValueActor(qnet, in_keys=list(qnet.in_keys), spec=actor.spec["action"], action_space="one_hot",
                            action_mask_key=UNVISITED_KEY)
    for lo in range(0, len(starts), batch):
        chunk = starts[lo : lo + batch]
        env = make_train_env(cfg, scene, num_envs=len(chunk), start=chunk, augment=augment or cfg.eval.augment, seed=lo,
                             view_cm=view_cm, revisits=avoid_revisits)
        if hasattr(qnet, "make_tensordict_primer"):
            env.append_transform(qnet.make_tensordict_primer())
        td = env.reset()
        if on_reset is not None:
            on_reset(lo, td)
        finished = torch.zeros(len(chunk), dtype=torch.bool)
        for t in range(scenario.longest_episode):
            td = act_on_unfinished(actor, td, finished)
            out, td = env.step_and_maybe_reset(td)
            on_step(lo, t, out, finished)
            finished |= out["next", "done"].reshape(-1).cpu()
            if finished.all():
                break
        env.close()
        env = td = out = None
        # The chunk's tensors are garbage now, some of them in reference cycles (the env, its vector
        # env and specs) that only the cycle collector frees: collect them, then give the
        # heap's free pages back. Without both, memory grew by 0.3-0.7 GB with each chunk of the
        # robot mode (armnet_rl.allocator).
        gc.collect()
        release_free_memory()


def act_on_unfinished(actor, td, finished: torch.Tensor):
    """Run the policy only for the episodes still going: finished envs are never looked at
    again, so their (auto-reset) steps need no network pass. Their action is a zero vector."""
    if not finished.any():
        return actor(td)
    active = ~finished.to(td.device)
    sub = actor(td[active])
    out = td.clone(False)
    for key in sub.keys(True, True):
        if key not in out.keys(True, True):
            value = sub.get(key)
            out.set(key, torch.zeros((td.shape[0], *value.shape[1:]), dtype=value.dtype, device=value.device))
    out[active] = sub
    return out


def _activity_fields(activity: dict | None, qnet) -> dict:
    macs = int(qnet.net.macs_per_frame())
    if not activity or not activity.get("decisions"):
        # The ANN spends its MACs on every frame it sees; the fixed ANN sees one per decision.
        return {"synops_per_decision": float(macs), "synops_exact_per_decision": float(macs),
                "ann_macs_per_decision": float(macs), "event_rate": 1.0, "layers": {}}
    per = activity["per_decision"]
    total = per["total"]
    layers = {name: {"event_rate": row["event_rate"], "synops": row["synops"], "synops_exact": row["synops_exact"],
                     "macs": row["macs"]}
              for name, row in per.items() if name != "total"}
    out = {
        # Lava-DL's count (events x C_out x kernel area / stride area; dense: events x out).
        "synops_per_decision": float(total["synops"]),
        # Each event times its true fan-out: equals the ANN's MACs when every input fires.
        "synops_exact_per_decision": float(total["synops_exact"]),
        # What the ANN spends for one decision: one frame (it never needs more).
        "ann_macs_per_decision": float(macs),
        "event_rate": float(total["event_rate"]),
        "layers": layers,
    }
    frames = activity.get("per_frame", {})
    for group in ("first", "later"):
        row = frames.get(group, {}).get("total")
        if row is not None and activity["frames"].get(group):
            out[f"synops_per_{group}_frame"] = float(row["synops"])
            out[f"synops_exact_per_{group}_frame"] = float(row["synops_exact"])
    return out


def eval_summary(cfg, res: dict, frames: int) -> dict:
    """What ``eval.json`` holds: ``res`` of :func:`evaluate` without the per-start arrays, and the run's settings."""
    out = {k: v for k, v in res.items() if k != "per_start"}
    out.update(model=cfg.model.kind, seq=cfg.seq.mode, env=cfg.env.scenario, frames=int(frames), seed=int(cfg.seed),
               threshold=float(cfg.model.threshold) if cfg.model.kind == "sigma_delta" else None,
               input_threshold=float(input_threshold(cfg.model)) if cfg.model.kind == "sigma_delta" else None,
               scene=cfg.env.scene.image or builtin_name(cfg.env.scene.seed, str(cfg.env.scene.style)),
               augment=cfg.env.augment, eval_augment=cfg.eval.augment)
    if cfg.env.scene.panels:
        out["train_panels"] = panels(cfg.env.scene.panels, "env.scene.panels")
    if cfg.eval.avoid_revisits:
        out["avoid_revisits"] = True  # not the network's greedy policy alone: see EvalConfig
    return out



def plot_final_positions(scene: PanelScene, result: dict, path: str | Path, title: str = "") -> None:
    """The paper's Figure 4: the panel with each episode's final position, the target marked."""
    w, h = scene.size_px
    scale = max(1, int(math.ceil(max(w, h) / 1600)))
    small = scene.image[::scale, ::scale]
    per = result["per_start"]
    # A Figure, not pyplot: no global backend or figure list, so this is safe in a notebook too.
    fig = Figure(figsize=(8, 8 * h / w))
    ax = fig.subplots()
    ax.imshow(small, extent=(0, w, h, 0))
    ok = per["success"]
    fp = per["final_px"]
    ax.scatter(fp[ok, 0], fp[ok, 1], s=6, c="lime", edgecolors="black", linewidths=0.2, label=f"centred ({ok.sum()})")
    if (~ok).any():
        ax.scatter(fp[~ok, 0], fp[~ok, 1], s=8, c="red", marker="x", linewidths=0.6, label=f"not centred ({(~ok).sum()})")
    tx, ty = scene.target_px
    ax.scatter([tx], [ty], s=160, marker="*", c="yellow", edgecolors="black", linewidths=0.8, label="target")
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_axis_off()
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title or f"{result['success_rate']:.1%} centred, mean error {result['mean_error_cm']:.2f} cm", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


@torch.no_grad()
def trajectory(cfg, actor, qnet, scene: PanelScene, start_px) -> dict:
    """One greedy episode from ``start_px`` (x, y) px, step by step, for figures.

    Returns ``positions`` ``[T + 1, 2]`` px (start first), ``frames`` ``[T + 1, C, H, W]``
    uint8 (the newest camera frame at each position), ``actions`` ``[T]`` (0 up, 1 down, 2
    left, 3 right; 4-7 the fine moves, ``envs.FINE_ACTIONS``), ``distance_cm`` ``[T + 1]`` and ``success``.
    """
    scenario = run_scenario(cfg.env)
    env = make_train_env(cfg, scene, num_envs=1, start=np.asarray(start_px, dtype=np.float64).reshape(1, 2))
    if hasattr(qnet, "make_tensordict_primer"):
        env.append_transform(qnet.make_tensordict_primer())
    actor.eval()
    data = env.rollout(scenario.longest_episode, actor, break_when_any_done=True)
    env.close()
    data = data[0].cpu()
    obs = data["observation"]
    nxt = data["next", "observation"]
    if obs.ndim == 5:  # fixed mode: the newest frame of each stack
        obs, nxt = obs[:, -1], nxt[:, -1]
    return {
        "positions": np.concatenate([np.asarray(start_px, dtype=np.float64).reshape(1, 2),
                                     data["next", "position_px"].numpy()]),
        "frames": torch.cat([obs[:1], nxt]).numpy(),
        "actions": data["action"].argmax(-1).numpy(),
        "distance_cm": np.concatenate([data["distance_cm"][:1].numpy(), data["next", "distance_cm"].numpy()]),
        "success": bool(data["next", "success"][-1]),
    }
