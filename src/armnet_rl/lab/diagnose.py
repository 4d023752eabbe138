"""Where and why a trained policy fails: ``python -m armnet_rl.lab.diagnose run=PATH [overrides]``.

    python -m armnet_rl.lab.diagnose run=outputs/<run>                     # the grid the run was evaluated on
    python -m armnet_rl.lab.diagnose run=outputs/<run> eval.starts=500 max_paths=40
    python -m armnet_rl.lab.diagnose run=pretrained/far_variable_sparse env=close

It plays the run's reported weights greedily from the grid starts (as ``evaluate.py`` does,
with the same Hydra overrides on the run's saved config), records each episode's path and
Q-values, and writes into the run directory (or ``out=DIR``):

- ``diagnosis.json``: success rate and path optimality (``mean_excess_steps``: moves beyond the
  fewest that end the episode in success, over the centred starts; ``optimal_path_rate``), the
  share of starts whose first move brings the view centre closer to the target
  (``first_move_closer``), and every failing start: start and end (px), error (cm), steps, the
  Q margin of its first decision (best minus second-best Q) and why it failed (:func:`failure_kind`),
  with the count of each kind; for a loop also ``loop_spread_cm`` (:func:`loop_spread_cm`): how
  much nearer the target the nearest point it circles through is than the farthest.
- ``diagnosis.png``: the panel with the failing episodes' paths (``max_paths`` of them) over the
  start grid coloured by outcome, and the grid coloured by the excess moves of each centred start.

Failure kinds: ``loop`` (the step limit, after coming back to a position it had left: the policy
circles), ``wander`` (the step limit without a revisit) and ``left_panel`` (the view centre left
the panel). Bad input exits with code 2.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure

from .. import agent as A
from ..allocator import tune_malloc
from ..cli import exit_on_user_error
from ..errors import ConfigError
from ..evaluation import evaluate, select_starts
from ..files import save_figure, write_json
from ..overrides import help_text, split_args
from ..reevaluate import load_run, trained_weights
from ..task import grid_starts

__all__ = ["FAILURE_KINDS", "diagnose", "failure_kind", "loop_spread_cm", "main"]

FAILURE_KINDS = ("loop", "wander", "left_panel")
OWN = {"run": None, "max_paths": "30", "out": None}


def failure_kind(path_px: np.ndarray, steps: int, max_steps: int) -> str:
    """Why an episode that did not centre ended: ``path_px`` ``[L + 1, 2]`` (x, y) px (NaN after its
    end), ``steps`` the moves it made, ``max_steps`` its step limit."""
    if steps < max_steps:
        return "left_panel"
    visited = np.round(path_px[: steps + 1], 3)
    return "loop" if len(np.unique(visited, axis=0)) < len(visited) else "wander"


def loop_spread_cm(path_px: np.ndarray, steps: int, target_px, px_per_cm: float, last: int = 12) -> float:
    """The spread of a looping episode's distances to the target over the points of its last
    ``last`` moves (the cycle it ends in; ``path_px`` as :func:`failure_kind`'s): the farthest
    minus the nearest, in cm. Near 0: it circles between points about as far from the target, which
    its camera may not tell apart (0.01 cm is 0.02 px of the close view)."""
    points = path_px[max(0, steps - last): steps + 1]
    d = np.linalg.norm(points - np.asarray(target_px, dtype=np.float64), axis=1) / px_per_cm
    return float(d.max() - d.min())


def diagnose(argv: list[str]) -> dict:
    own, overrides = split_args(argv, OWN)
    if own["run"] is None:
        raise ConfigError("missing run=PATH: the run directory to diagnose")
    try:
        max_paths = int(own["max_paths"])
    except ValueError:
        max_paths = -1
    if max_paths < 0:
        raise ConfigError(f"max_paths={own['max_paths']!r} is not valid: expected a whole number >= 0")
    run = Path(own["run"])
    dest = Path(own["out"]) if own["out"] else run
    cfg, payload = load_run(run, overrides)
    scene = A.make_scene(cfg.env.scene)
    scenario = A.run_scenario(cfg.env)
    probe = A.make_train_env(cfg, scene, num_envs=1)
    actor, qnet = A.make_actor(cfg, probe.action_spec, trained_weights(run, cfg, payload))
    probe.close()
    starts = select_starts(grid_starts(scene, scenario), cfg.eval.starts)
    with torch.no_grad():
        res = evaluate(cfg, actor, qnet, scene, starts, count_activity=False, trace=True)
    per = res["per_start"]
    path, q, steps, success = per["path_px"], per["q"], per["steps"], per["success"]
    # The episode's own step limit (a varying-distance episode's depends on its view).
    limits = np.maximum(1, np.rint(scenario.max_steps * scenario.view_cm / per["view_cm"])).astype(int)
    target = np.asarray(scene.target_px, dtype=np.float64)
    closer = np.linalg.norm(path[:, 1] - target, axis=1) < np.linalg.norm(path[:, 0] - target, axis=1)
    top2 = np.sort(q[:, 0], axis=1)[:, -2:]
    margin = top2[:, 1] - top2[:, 0]
    failing = []
    for i in np.flatnonzero(~success):
        kind = failure_kind(path[i], int(steps[i]), int(limits[i]))
        failing.append({"start_px": per["start_px"][i].tolist(), "final_px": per["final_px"][i].tolist(),
                        "error_cm": float(per["error_cm"][i]), "steps": int(steps[i]),
                        "first_q_margin": float(margin[i]), "kind": kind,
                        "loop_spread_cm": loop_spread_cm(path[i], int(steps[i]), target, scene.px_per_cm)
                        if kind == "loop" else None})
    kinds = {k: sum(f["kind"] == k for f in failing) for k in FAILURE_KINDS}
    out = {
        "run": str(run), "model": cfg.model.kind, "seq": cfg.seq.mode, "env": cfg.env.scenario,
        "n_starts": int(len(starts)), "success_rate": res["success_rate"], "mean_error_cm": res["mean_error_cm"],
        "lattice_limit_cm": res["lattice_limit_cm"], "mean_steps": res["mean_steps"],
        "mean_fewest_steps": res["mean_fewest_steps"], "mean_excess_steps": res["mean_excess_steps"],
        "optimal_path_rate": res["optimal_path_rate"], "first_move_closer": float(closer.mean()),
        "first_q_margin_centred": float(np.median(margin[success])) if success.any() else float("nan"),
        "first_q_margin_failing": float(np.median(margin[~success])) if (~success).any() else float("nan"),
        "failure_kinds": kinds, "failing": failing,
    }
    write_json(dest / "diagnosis.json", out)
    save_figure(_figure(scene, per, success, max_paths, out), dest / "diagnosis.png", dpi=120)
    out["out"] = str(dest)
    return out


def _figure(scene, per, success, max_paths: int, out: dict) -> Figure:
    fig = Figure(figsize=(13, 6))
    left, right = fig.subplots(1, 2)
    h, w = scene.image.shape[:2]
    for ax in (left, right):
        ax.imshow(scene.image, extent=(0, w, h, 0), alpha=0.5)
        ax.plot(*scene.target_px, marker="*", color="gold", markersize=16, markeredgecolor="k")
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_xticks([])
        ax.set_yticks([])
    s = per["start_px"]
    left.scatter(s[success, 0], s[success, 1], s=4, c="tab:green", label="centred")
    left.scatter(s[~success, 0], s[~success, 1], s=14, c="tab:red", marker="x", label="failed")
    for i in np.flatnonzero(~success)[:max_paths]:
        p = per["path_px"][i]
        p = p[~np.isnan(p[:, 0])]
        left.plot(p[:, 0], p[:, 1], lw=1, color="tab:red", alpha=0.7)
        left.plot(*p[-1], marker="o", markersize=3, color="k")
    left.legend(loc="lower right", fontsize=8)
    kinds = ", ".join(f"{k} {v}" for k, v in out["failure_kinds"].items())
    left.set_title(f"{out['success_rate']:.2%} centred of {out['n_starts']}; failed: {kinds}", fontsize=10)
    excess = (per["steps"] - per["fewest_steps"]).astype(float)
    sc = right.scatter(s[success, 0], s[success, 1], s=6, c=excess[success], cmap="viridis", vmin=0,
                       vmax=max(1.0, float(np.percentile(excess[success], 99))) if success.any() else 1.0)
    fig.colorbar(sc, ax=right, label="moves beyond the fewest")
    right.set_title(f"mean excess {out['mean_excess_steps']:.2f} moves, {out['optimal_path_rate']:.1%} shortest; "
                    f"first move closer {out['first_move_closer']:.1%}", fontsize=10)
    fig.tight_layout()
    return fig


def main(argv: list[str]) -> int:
    if any(a in ("-h", "--help") for a in argv):
        print(help_text("python -m armnet_rl.lab.diagnose", {"run": "PATH", "max_paths": "N (failing paths drawn, default 30)",
                                                         "out": "DIR (default: the run directory)"}))
        return 0
    tune_malloc()
    out = diagnose(argv)
    kinds = ", ".join(f"{k} {v}" for k, v in out["failure_kinds"].items())
    print(f"{out['run']}: {out['success_rate']:.2%} centred of {out['n_starts']} starts; failed: {kinds}; "
          f"mean excess {out['mean_excess_steps']:.2f} moves ({out['optimal_path_rate']:.1%} shortest); "
          f"first move closer {out['first_move_closer']:.1%}. Wrote {out['out']}/diagnosis.json and diagnosis.png")
    return 0


if __name__ == "__main__":
    with exit_on_user_error():
        sys.exit(main(sys.argv[1:]))
