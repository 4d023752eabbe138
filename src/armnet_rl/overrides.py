"""Hydra command-line overrides applied to a saved run's config: the tools take what ``train.py`` takes.

``evaluate.py``, ``python -m armnet_rl.deploy`` and ``python -m armnet_rl.export`` start from the
config a run was trained with (``checkpoints/last.pt`` or a shipped policy's
``.hydra/config.yaml``), not from today's defaults, and apply the user's overrides on top, in
Hydra's syntax:

- ``group=option`` (``env=close``, ``env=varying``, ``seq=variable``, ``seq=robot``): the keys
  that ``conf/<group>/<option>.yaml`` sets replace the run's, the rest of the run's config stays;
  Hydra composes the option file (``compose(config_name=None, overrides=["+group=option"])``).
- ``key=value`` (``eval.starts=500``, ``eval.views_cm=[20,30]``, ``env.scene.pad_px=null``):
  Hydra's value grammar; the key must exist in the schema and the value must have its type.

A run's model cannot change (``model=...``, ``model.kind``, ...): its weights were trained for it.
"""
from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from .config import register
from .errors import ConfigError

__all__ = ["CONF_DIR", "apply_overrides", "groups", "split_args"]

#: The Hydra config tree train.py composes from (the repository's ``conf/``).
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
#: Keys a saved run cannot change: its weights were trained for one model.
FROZEN = ("model", "model.kind", "model.dense_activation", "model.quantize_weights", "model.netx_value_scale")


def groups() -> dict[str, list[str]]:
    """The config groups a user can pick and their options: ``{"env": ["close", "far", "varying"], ...}``."""
    return {d.name: sorted(p.stem for p in d.glob("*.yaml")) for d in sorted(CONF_DIR.iterdir())
            if d.is_dir() and d.name not in ("hydra", "experiment")}


def split_args(argv: list[str], own: dict[str, object]) -> tuple[dict[str, str], list[str]]:
    """Split a tool's command line into its own ``key=value`` arguments (``own``: their defaults)
    and the config overrides. Every argument must have the form ``key=value``; a tool's own value
    is read in Hydra's grammar too (``run='a dir'`` is the string ``a dir``) and returned as text."""
    mine, given, overrides = dict(own), {}, []
    parser = OverridesParser.create()
    for arg in argv:
        key, eq, value = arg.partition("=")
        if not eq:
            raise ConfigError(f"argument {arg!r} is not valid: expected key=value (a tool option such as "
                              f"{', '.join(f'{k}=' for k in own)} or a config override such as env=close)")
        if key in own:
            try:
                parsed = parser.parse_overrides([arg])[0].value()
            except HydraException as exc:
                raise ConfigError(f"{arg} is not valid: {str(exc).splitlines()[0]}") from None
            if isinstance(parsed, str):
                value = parsed  # unquoted; a number or a list keeps the text as typed
            if key in given:
                raise ConfigError(f"{key}= is given twice ({given[key]!r} and {value!r}): expected it once")
            mine[key] = given[key] = value
        else:
            overrides.append(arg)
    return mine, overrides


def apply_overrides(cfg: DictConfig, overrides: list[str]) -> DictConfig:
    """``cfg`` (a structured run config) with Hydra command-line ``overrides`` applied, in order."""
    if not overrides:
        return cfg
    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except HydraException as exc:
        raise ConfigError(f"overrides {overrides} are not valid: {str(exc).splitlines()[0]}") from None
    known = groups()
    cfg = cfg.copy()
    for o in parsed:
        key = o.key_or_group
        if key in FROZEN:
            raise ConfigError(f"{o.input_line} cannot change: a run is evaluated with the model it was trained as")
        if o.is_delete() or o.is_add() or o.is_force_add() or o.is_sweep_override():
            raise ConfigError(f"{o.input_line} is not valid here: expected group=option or key=value")
        if key in known:
            option = o.value()
            if option not in known[key]:
                raise ConfigError(f"{o.input_line} is not valid: expected {key}= one of {', '.join(known[key])}")
            cfg = OmegaConf.merge(cfg, _group_option(key, option))
        else:
            try:
                OmegaConf.update(cfg, key, o.value(), merge=True)
            except OmegaConfBaseException as exc:
                raise ConfigError(f"{o.input_line} is not valid: {str(exc).splitlines()[0]}") from None
    return cfg


def _group_option(group: str, option: str) -> DictConfig:
    """Only the keys ``conf/<group>/<option>.yaml`` sets, at the group's place in the config."""
    register()
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        return compose(config_name=None, overrides=[f"+{group}={option}"])


def help_text(tool: str, own: dict[str, str], required: tuple[str, ...] = ()) -> str:
    """What ``--help`` prints: the tool's own arguments (``required`` ones without brackets), then
    the overrides it takes."""
    words = [f"usage: {tool} run=PATH",
             *(f"{k}={v}" if k in required else f"[{k}={v}]" for k, v in own.items() if k != "run"),
             "[group=option ...] [key=value ...]"]
    lines = [" ".join(words), "",
             "Starts from the run's saved config and applies Hydra overrides, as train.py takes them:"]
    lines += [f"  {g}={'|'.join(opts)}" for g, opts in groups().items() if g != "model"]
    lines += ["  key=value   any key of the schema (armnet_rl/config.py), e.g. eval.starts=500 env.scene.image=PATH",
              f"Cannot change: {', '.join(FROZEN)} (the weights were trained for the run's model)."]
    return "\n".join(lines)
