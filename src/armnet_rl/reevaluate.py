"""Load a trained run and evaluate it again (the engine of ``evaluate.py``)."""
from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from .cli import _one_line
from .config import Config, ConfigError, validate
from .training import RunError, eval_summary, load_checkpoint, write_json

GROUPS = {"env": ("env.scenario", ("far", "close")), "seq": ("seq.mode", ("fixed", "variable"))}


def parse_args(argv: list[str]) -> tuple[Path, list[str]]:
    """``run=PATH`` plus overrides; ``env=``/``seq=`` pick the group as in ``train.py``."""
    run, dotlist = None, []
    for arg in argv:
        if "=" not in arg:
            raise ConfigError(f"argument {arg!r} is not valid: expected key=value (run=PATH, env=far|close, seq=fixed|variable)")
        key, value = arg.split("=", 1)
        if key == "run":
            run = Path(value)
        elif key in GROUPS:
            target, options = GROUPS[key]
            if value not in options:
                raise ConfigError(f"{key}={value!r} is not valid: expected one of {', '.join(options)}")
            dotlist.append(f"{target}={value}")
        elif key == "model":
            raise ConfigError("model= cannot change: a run is evaluated with the model kind it was trained as")
        elif key in ("model.kind", "model.dense_activation", "model.quantize_weights"):
            # The weights were trained for one kind and activation; another would load them silently.
            raise ConfigError(f"{key}= cannot change: a run is evaluated with the model it was trained as")
        else:
            dotlist.append(arg)
    if run is None:
        raise ConfigError("missing run=PATH: the run directory to evaluate")
    return run, dotlist


def load_run(run: Path, dotlist: list[str] | None = None):
    """The run's config (with overrides) and its checkpoint."""
    if not run.is_dir():
        raise RunError(f"run={str(run)!r} is not a directory")
    ckpt = run / "checkpoints" / "last.pt"
    if not ckpt.is_file():
        raise RunError(f"run={str(run)!r} is not a run directory: it has no checkpoints/last.pt")
    payload = load_checkpoint(ckpt)
    cfg = OmegaConf.merge(OmegaConf.structured(Config), payload["config"])
    if dotlist:
        try:
            cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(dotlist))
        except Exception as exc:
            raise ConfigError(f"override {dotlist} is not valid: {str(exc).splitlines()[0]}") from None
    validate(cfg)
    return cfg, payload


def trained_weights(run: Path, cfg, payload: dict, with_info: bool = False):
    """The weights a run reports on: ``best.pt`` (selected on validation starts) if the run
    selected one, else the last checkpoint's. With ``with_info``, also which ones:
    ``{"frames", "rule", ...}``."""
    best = run / "checkpoints" / "best.pt"
    if cfg.eval.select_best and best.is_file():
        try:
            import torch

            data = torch.load(best, map_location="cpu", weights_only=False)
            weights = data["model"]
        except Exception:
            raise RunError(f"{str(best)!r} is not a readable checkpoint; delete it to use last.pt") from None
        info = {k: v for k, v in data.items() if k not in ("model", "model_kind")}
    else:
        weights, info = payload["model"], {"frames": int(payload["frames"]), "rule": "last"}
    return (weights, info) if with_info else weights


def reevaluate(argv: list[str]) -> dict:
    import torch

    from . import agent as A
    from .evaluation import evaluate, evaluate_views, select_starts
    from .envs import grid_starts

    run, dotlist = parse_args(argv)
    cfg, payload = load_run(run, dotlist)
    scene = A.make_scene(cfg)
    probe = A.make_train_env(cfg, scene, num_envs=1)
    actor, qnet = A.make_actor(cfg, probe.action_spec)
    probe.close()
    weights, selected = trained_weights(run, cfg, payload, with_info=True)
    try:
        qnet.net.load_state_dict(weights)
    except (RuntimeError, KeyError) as exc:
        raise RunError(f"the checkpoint's weights do not fit model={cfg.model.kind}: {_one_line(exc)}") from None
    scenario = A.run_scenario(cfg)
    starts = select_starts(grid_starts(scene, scenario), cfg.eval.starts)
    with torch.no_grad():
        res = evaluate(cfg, actor, qnet, scene, starts)
    summary = eval_summary(cfg, res, payload["frames"])
    summary["selected"] = selected
    if cfg.eval.views_cm:
        with torch.no_grad():
            summary["by_view"] = evaluate_views(cfg, actor, qnet, scene, starts)
    summary["run"] = str(run)
    faults = "" if cfg.eval.augment == "none" else f"_{cfg.eval.augment}"
    write_json(run / f"eval_{cfg.env.scenario}_{cfg.seq.mode}{faults}.json", summary)
    return summary
