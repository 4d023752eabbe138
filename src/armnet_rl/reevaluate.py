"""Load a trained run and evaluate it again (the engine of ``evaluate.py``)."""
from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import OmegaConf

from . import agent as A
from .checkpoints import last_weights, load_checkpoint
from .config import Config, panels, validate
from .task import grid_starts
from .errors import ConfigError, RunError
from .evaluation import eval_summary, evaluate, evaluate_panels, evaluate_views, select_starts
from .files import copy_file, save_torch, save_yaml, write_json
from .scene import builtin_name
from .overrides import apply_overrides, split_args


def parse_args(argv: list[str]) -> tuple[Path, list[str]]:
    """``run=PATH`` and the config overrides (Hydra syntax, :mod:`armnet_rl.overrides`)."""
    own, overrides = split_args(argv, {"run": None})
    if own["run"] is None:
        raise ConfigError("missing run=PATH: the run directory to evaluate")
    return Path(own["run"]), overrides


def load_run(run: Path, overrides: list[str] | None = None):
    """The run's config, with Hydra ``overrides`` (``env=close``, ``eval.starts=500``), and its checkpoint."""
    if not run.is_dir():
        raise RunError(f"run={str(run)!r} is not a directory")
    ckpt, best, saved = run / "checkpoints" / "last.pt", run / "checkpoints" / "best.pt", run / ".hydra" / "config.yaml"
    if ckpt.is_file():
        payload = load_checkpoint(ckpt)
        config = payload["config"]
    elif best.is_file() and saved.is_file():
        # A shipped policy (ship_policy): the config and the selected weights, no training state.
        config = OmegaConf.load(saved)
        payload = {"frames": int(_load(best).get("frames", 0)), "model": None, "config": config}
    else:
        raise RunError(f"run={str(run)!r} is not a run directory: it has no checkpoints/last.pt "
                       "(nor a shipped policy's checkpoints/best.pt and .hydra/config.yaml)")
    cfg = apply_overrides(OmegaConf.merge(OmegaConf.structured(Config), config), overrides or [])
    validate(cfg)
    return cfg, payload


def trained_weights(run: Path, cfg, payload: dict, with_info: bool = False):
    """The weights a run reports on: ``best.pt`` (selected on validation starts) if the run
    selected one, else the last checkpoint's. With ``with_info``, also which ones:
    ``{"frames", "rule", ...}``."""
    best = run / "checkpoints" / "best.pt"
    if best.is_file() and (cfg.eval.select_best or payload.get("model") is None):
        data = _load(best)
        weights = data["model"]
        info = {k: v for k, v in data.items() if k not in ("model", "model_kind")}
    else:
        # eval.ema_decay=0 on the command line asks for the network's own weights.
        averaged = payload.get("average") is not None and cfg.eval.ema_decay > 0
        rule = "last, moving average" if averaged else "last"
        weights, info = last_weights(payload, averaged), {"frames": int(payload["frames"]), "rule": rule}
    return (weights, info) if with_info else weights


def _load(best: Path) -> dict:
    try:
        data = torch.load(best, map_location="cpu", weights_only=False)
        data["model"]
    except Exception:
        raise RunError(f"{str(best)!r} is not a readable checkpoint; delete it to use last.pt") from None
    return data


def ship_policy(run: Path, dest: Path) -> Path:
    """Copy what a user needs to run a trained policy into ``dest``: ``.hydra/config.yaml``,
    ``checkpoints/best.pt`` (the weights the run reports on; no replay buffer, no optimiser) and
    ``eval.json``. ``evaluate.py``, ``python -m armnet_rl.deploy`` and ``ArmController`` load it."""
    cfg, payload = load_run(run)
    weights, info = trained_weights(run, cfg, payload, with_info=True)
    cfg.resume = False
    save_yaml(cfg, dest / ".hydra" / "config.yaml")
    save_torch({"model": weights, "model_kind": str(cfg.model.kind), **info}, dest / "checkpoints" / "best.pt")
    if (run / "eval.json").is_file():
        copy_file(run / "eval.json", dest / "eval.json")
    return dest


def _scene_label(scene) -> str:
    """A scene's part of an evaluation file's name: a photo's file stem (``grace_hopper``), or the
    built-in panel's label (``builtin-hard-3``)."""
    return Path(str(scene.image)).stem if scene.image is not None else builtin_name(scene.seed, str(scene.style))


def reevaluate(argv: list[str]) -> dict:
    run, overrides = parse_args(argv)
    cfg, payload = load_run(run, overrides)
    scene = A.make_scene(cfg.env.scene)
    weights, selected = trained_weights(run, cfg, payload, with_info=True)
    probe = A.make_train_env(cfg, scene, num_envs=1)
    actor, qnet = A.make_actor(cfg, probe.action_spec, weights)
    probe.close()
    scenario = A.run_scenario(cfg.env)
    starts = select_starts(grid_starts(scene, scenario), cfg.eval.starts)
    with torch.no_grad():
        res = evaluate(cfg, actor, qnet, scene, starts)
    summary = eval_summary(cfg, res, payload["frames"])
    summary["selected"] = selected
    if cfg.eval.views_cm:
        with torch.no_grad():
            summary["by_view"] = evaluate_views(cfg, actor, qnet, scene, starts)
    if cfg.eval.panels:
        with torch.no_grad():
            summary["by_panel"] = evaluate_panels(cfg, actor, qnet, panels(cfg.eval.panels), cfg.eval.starts)
    summary["run"] = str(run)
    faults = "" if cfg.eval.augment == "none" else f"_{cfg.eval.augment}"
    # Another scene than the run's gets its own file, so that one evaluation does not overwrite another's.
    trained_on = OmegaConf.merge(OmegaConf.structured(Config), payload["config"]).env.scene
    label = _scene_label(cfg.env.scene)
    other = "" if label == _scene_label(trained_on) else f"_{label}"
    revisits = "_revisits" if cfg.eval.avoid_revisits else ""
    write_json(run / f"eval_{cfg.env.scenario}_{cfg.seq.mode}{faults}{other}{revisits}.json", summary)
    return summary
