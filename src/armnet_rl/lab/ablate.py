"""Which of a held-out panel's edits fails a policy: ``python -m armnet_rl.lab.ablate run=PATH panel=hard-9``.

    python -m armnet_rl.lab.ablate run=outputs/experiments/panels/ann_plain8/s0 panel=hard-9
    python -m armnet_rl.lab.ablate run=... panel=hard-8 eval.starts=500
    python -m armnet_rl.lab.ablate run=... panel=decoys-64

A hard panel (``armnet_rl.panel_drawing``) is a plain-family layout with the target near the
right edge and five edits: look-alike thermostats, halved contrast, a light fall-off across the
panel, a shadow band and a glare spot. This plays the run's reported weights greedily on the
panel's grid (as ``evaluate.py`` does, with the same Hydra overrides on the run's saved config)
as it is, with each edit left out in turn, with the three light edits left out together, and
with all five left out (the rest of the panel is drawn bit for bit as with them), and writes
``ablation_<panel>.json`` into the run directory (or ``out=DIR``): per variant the edits left
out, success rate, mean error (cm) and the starts' count. An edit whose removal brings the
success rate back is what the policy cannot cope with. A decoys panel has one edit, its three
look-alikes: with and without them tells whether a policy needs them there, as a plain panel
(which has none) would show. Bad input exits with code 2.
"""
from __future__ import annotations

import sys
from pathlib import Path

import torch

from .. import agent as A
from ..allocator import tune_malloc
from ..cli import exit_on_user_error
from ..config import parse_panel
from ..errors import ConfigError
from ..evaluation import evaluate, select_starts
from ..files import write_json
from ..overrides import help_text, split_args
from ..panel_drawing import EDITS, HARD_EDITS
from ..reevaluate import load_run, trained_weights
from ..scene import builtin_panel
from ..task import grid_starts

__all__ = ["LIGHT", "VARIANTS", "ablate", "main"]

LIGHT = ("falloff", "band", "glare")
# The edits each variant leaves out, per family: none, each alone, (the hard family's) the light, all.
VARIANTS = {"hard": ((), *((e,) for e in HARD_EDITS), LIGHT, HARD_EDITS), "decoys": ((), EDITS["decoys"]),
            "decoys_wide": ((), EDITS["decoys_wide"])}
OWN = {"run": None, "panel": None, "out": None}


def ablate(argv: list[str]) -> dict:
    own, overrides = split_args(argv, OWN)
    if own["run"] is None:
        raise ConfigError("missing run=PATH: the run directory to evaluate")
    if own["panel"] is None:
        raise ConfigError("missing panel=hard-SEED: the panel whose edits to leave out (e.g. panel=hard-9, decoys-64)")
    style, seed = parse_panel(own["panel"])
    if style not in VARIANTS:
        *others, last = (f"{family}-SEED" for family in VARIANTS)
        raise ConfigError(f"panel={own['panel']!r} has no edits to leave out: expected {', '.join(others)} or {last}")
    run = Path(own["run"])
    dest = Path(own["out"]) if own["out"] else run
    cfg, payload = load_run(run, overrides)
    s = cfg.env.scene
    extra = {} if s.pad_px is None else {"pad_px": s.pad_px}
    scenario = A.run_scenario(cfg.env)
    actor = qnet = None
    variants = []
    for without in VARIANTS[style]:
        # Not cached on disk: eight variants of one panel would take 0.9 GB there.
        scene = builtin_panel(seed=seed, style=style, without=without, cache=False, **extra)
        scene = scene if s.px_per_cm is None else scene.rescaled(s.px_per_cm)
        if actor is None:
            probe = A.make_train_env(cfg, scene, num_envs=1)
            actor, qnet = A.make_actor(cfg, probe.action_spec, trained_weights(run, cfg, payload))
            probe.close()
        starts = select_starts(grid_starts(scene, scenario), cfg.eval.starts)
        with torch.no_grad():
            res = evaluate(cfg, actor, qnet, scene, starts, count_activity=False)
        variants.append({"without": list(without), "success_rate": res["success_rate"],
                         "mean_error_cm": res["mean_error_cm"], "n_starts": int(len(starts))})
        print(f"  without {', '.join(without) or 'nothing':<40} {res['success_rate']:.2%} centred, "
              f"{res['mean_error_cm']:.2f} cm", flush=True)
        del scene  # before the next variant is drawn: one 100 px/cm panel at a time
    out = {"run": str(run), "panel": own["panel"], "model": cfg.model.kind, "variants": variants}
    write_json(dest / f"ablation_{own['panel']}.json", out)
    out["out"] = str(dest)
    return out


def main(argv: list[str]) -> int:
    if any(a in ("-h", "--help") for a in argv):
        print(help_text("python -m armnet_rl.lab.ablate", {"run": "PATH", "panel": "hard-SEED|decoys-SEED",
                                                        "out": "DIR (default: the run directory)"}))
        return 0
    tune_malloc()
    out = ablate(argv)
    print(f"Wrote {out['out']}/ablation_{out['panel']}.json")
    return 0


if __name__ == "__main__":
    with exit_on_user_error():
        sys.exit(main(sys.argv[1:]))
