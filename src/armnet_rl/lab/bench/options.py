"""The benchmarks' arguments, ``key=value`` as the other tools take them: ``bench train frames=1600 threads=2``.

Each benchmark declares its options as ``{name: Option(default, help, ...)}``; :func:`parse` checks
each value's type, choices and minimum, and raises :class:`~armnet_rl.errors.ConfigError` (one
line, exit code 2) for anything else. ``--help`` prints the options with their defaults.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from ...errors import ConfigError

__all__ = ["Option", "parse"]


@dataclass(frozen=True)
class Option:
    """One ``name=value`` argument. ``kind``: int, float, str, Path, or list (comma-separated
    strings); by default the type of ``default``. ``choices``: the allowed values (of each item,
    for a list); ``minimum``: the smallest allowed number."""

    default: object
    help: str = ""
    kind: type | None = None
    choices: tuple = ()
    minimum: float | None = None


def usage(prog: str, options: dict[str, Option]) -> str:
    lines = [f"usage: {prog} " + " ".join(f"[{k}=...]" for k in options), "", "options (key=value, the default shown):"]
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
    for arg in argv:
        name, eq, raw = arg.partition("=")
        if not eq or name not in options:
            raise ConfigError(f"{prog}: argument {arg!r} is not valid: expected key=value with key one of "
                              f"{', '.join(options)} (--help)")
        if name in seen:
            raise ConfigError(f"{prog}: {name}= is given twice: expected it once")
        seen.add(name)
        values[name] = _value(prog, name, raw, options[name])
    return SimpleNamespace(**values)


def _value(prog: str, name: str, raw: str, o: Option):
    kind = o.kind or type(o.default)
    try:
        if kind is list:
            value = [v for v in raw.split(",") if v]
        elif kind is bool:
            value = {"true": True, "false": False}[raw.lower()]
        elif kind in (int, float, str, Path):
            value = kind(raw)
        else:
            raise TypeError(f"option {name} has no known kind: {kind!r}")
    except (ValueError, KeyError):
        expected = {bool: "true or false", int: "an integer", float: "a number"}.get(kind, kind.__name__)
        raise ConfigError(f"{prog}: {name}={raw!r} is not valid: expected {expected}") from None
    for item in value if kind is list else [value]:
        if o.choices and item not in o.choices:
            raise ConfigError(f"{prog}: {name}={raw!r} is not valid: expected {'each item ' if kind is list else ''}one of "
                              f"{', '.join(map(str, o.choices))}")
    if o.minimum is not None and value < o.minimum:
        raise ConfigError(f"{prog}: {name}={raw} is not valid: expected a number >= {o.minimum}")
    return value
