"""The research tools' arguments, in Hydra's override grammar like every other command here.

``python -m armnet_rl.lab.bench train frames=1600 threads=2 only=ann/fixed,sigma_delta/robot``,
``python -m armnet_rl.lab.experiments paper seeds=[0,1] dry_run=true``: each argument is parsed
by Hydra's own override parser (the one ``train.py`` and ``evaluate.py`` use), so quoting,
``null``, ``[a,b]`` lists and ``a,b`` (read as the list, not as a sweep: these tools run once)
mean what they mean there. Each tool declares its options as ``{name: Option(default, help,
...)}``; :func:`parse` checks each value's type, choices and minimum and raises
:class:`~armnet_rl.errors.ConfigError` (one line, exit code 2) for anything else. ``--help``
prints the options with their defaults.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep
from hydra.errors import HydraException

from ..errors import ConfigError

__all__ = ["Option", "parse", "usage"]


@dataclass(frozen=True)
class Option:
    """One ``name=value`` argument. ``kind``: int, float, bool, str, Path, or list (of strings:
    ``a,b`` or ``[a,b]``); by default the type of ``default``. ``choices``: the allowed values (of
    each item, for a list); ``minimum``: the smallest allowed number."""

    default: object
    help: str = ""
    kind: type | None = None
    choices: tuple = ()
    minimum: float | None = None


def usage(prog: str, options: dict[str, Option]) -> str:
    lines = [f"usage: {prog} " + " ".join(f"[{k}=...]" for k in options), "",
             "options (key=value in Hydra's syntax, the default shown; a list as a,b or [a,b]):"]
    for name, o in options.items():
        default = ",".join(map(str, o.default)) if isinstance(o.default, list) else o.default
        notes = [o.help] if o.help else []
        if o.choices:
            notes.append(f"one of {'|'.join(map(str, o.choices))}")
        lines.append(f"  {f'{name}={default}':<28} {'; '.join(notes)}".rstrip())
    return "\n".join(lines)


def parse(prog: str, argv: list[str], options: dict[str, Option]) -> SimpleNamespace:
    """The options' values from ``argv`` (``name=value`` each), defaults for the rest."""
    if any(a in ("-h", "--help") for a in argv):
        print(usage(prog, options))
        sys.exit(0)
    values = {name: o.default for name, o in options.items()}
    seen = set()
    parser = OverridesParser.create()
    for arg in argv:
        try:
            (override,) = parser.parse_overrides([arg])
        except HydraException:
            override = None
        name = override.key_or_group if override is not None else None
        if (override is None or name not in options or override.package is not None
                or override.is_delete() or override.is_add() or override.is_force_add()):
            raise ConfigError(f"{prog}: argument {arg!r} is not valid: expected key=value with key one of "
                              f"{', '.join(options)} (--help)")
        if name in seen:
            raise ConfigError(f"{prog}: {name}= is given twice: expected it once")
        seen.add(name)
        values[name] = _value(prog, name, override, options[name])
    return SimpleNamespace(**values)


def _value(prog: str, name: str, override, o: Option):
    kind = o.kind or type(o.default)
    raw = override.input_line.partition("=")[2]  # as typed
    value = override.value()
    if isinstance(value, ChoiceSweep):
        if kind is not list:
            raise ConfigError(f"{prog}: {name}={raw!r} is not valid: expected one value (this tool runs once)")
        value = value.list
    if value is None and o.default is None:
        return None
    expected = {bool: "true or false", int: "an integer", float: "a number", list: "a list"}.get(kind, "a string")
    if kind is list:
        value = [str(v) for v in (value if isinstance(value, list) else [value]) if str(v)]
    elif kind is bool and isinstance(value, bool):
        pass
    elif kind is int and isinstance(value, int) and not isinstance(value, bool):
        pass
    elif kind is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        value = float(value)
    elif kind in (str, Path) and not isinstance(value, (list, dict)):
        value = kind(value if isinstance(value, str) else raw)  # 1.50 stays 1.50
    elif kind not in (bool, int, float, str, Path):
        raise TypeError(f"option {name} has no known kind: {kind!r}")
    else:
        raise ConfigError(f"{prog}: {name}={raw!r} is not valid: expected {expected}")
    for item in value if kind is list else [value]:
        if o.choices and item not in o.choices:
            raise ConfigError(f"{prog}: {name}={raw!r} is not valid: expected {'each item ' if kind is list else ''}one of "
                              f"{', '.join(map(str, o.choices))}")
    if o.minimum is not None and value < o.minimum:
        raise ConfigError(f"{prog}: {name}={raw} is not valid: expected a number >= {o.minimum}")
    return value
